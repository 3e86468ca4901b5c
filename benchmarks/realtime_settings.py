"""Measure what each real-time setting of controller_node does on this machine.

For each configuration, actuator_sim_node runs as a driver (real-time mode, wall stamps,
1 kHz, sensor noise so that the held axis gets commands) and controller_node holds the
axis with that configuration for ``--seconds``; the age of every answer (DDS source
timestamp of controller_state minus its sample's stamp) and the controller's loop_stats
are collected. The safety limits on age and overrun are off here so that every run lasts
the whole time. One JSON line per configuration, then a Markdown table.

    .venv/bin/python benchmarks/realtime_settings.py --seconds 10 --domain 152

Starts DDS on localhost only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the given domain).
"""

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))

CONFIGS = [
    ('python_gc automatic (before this change)', ['-p', 'python_gc:=automatic']),
    ('python_gc between_samples (default)', []),
    ('+ thread_priority 80', ['-p', 'thread_priority:=80']),
    ('+ thread_priority 80, lock_memory', ['-p', 'thread_priority:=80',
                                           '-p', 'lock_memory:=true']),
    ('+ thread_priority 80, lock_memory, cpu_affinity [1]',
     ['-p', 'thread_priority:=80', '-p', 'lock_memory:=true', '-p', 'cpu_affinity:=[1]']),
]


def run(label, extra, seconds, domain, folder):
    import rclpy
    from std_srvs.srv import Trigger
    from ros_helpers import Processes, ros_domain
    import test_realtime_rig as rig

    procs = Processes(folder, domain)
    with ros_domain(domain):
        rclpy.init()
        client = rig.Client()
        try:
            rig.PERIOD, rig.GAINS = '0.001', 'controller_1ms.yaml'
            procs.start('driver', rig.driver_argv())
            procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node',
                                 *rig.controller_args('-p', 'safety.max_sample_age_s:=0.0',
                                                      '-p', 'safety.max_overrun_s:=0.0',
                                                      *extra)])
            client.spin_until(lambda: len(client.states) > 100, 60.0, 'answers')
            client.call(Trigger, f'{rig.NS}/controller_node/reset_fault', Trigger.Request())
            start = len(client.states)
            client.spin_for(seconds)
            states = client.states[start:]
            stats = json.loads(client.call(Trigger, f'{rig.NS}/controller_node/loop_stats',
                                           Trigger.Request()).message)
        finally:
            client.close()
            rclpy.try_shutdown()
            procs.close()
    from hydraulic_arc.core.safety import fault_names

    ages = np.array([(p - rig._stamp_ns(s)) / 1e6 for p, s in states])
    due = stats['samples'] + stats['skipped_samples'] + stats['missing_samples']
    faults = sorted({fault_names(int(s.position[rig.I_FAULT])) for _, s in states})
    return {'config': label, 'answers': len(states), 'answers_per_s': len(states) / seconds,
            'faults_seen': faults,
            'age_ms_p50': float(np.percentile(ages, 50)),
            'age_ms_p99': float(np.percentile(ages, 99)), 'age_ms_max': float(ages.max()),
            'skipped_fraction': stats['skipped_samples'] / due if due else None,
            'overruns': stats['overruns'], 'compute_us_p50': stats['compute_us_p50'],
            'latency_us_p99': stats['latency_us_p99'],
            'faulted_answers': int(sum(1 for _, s in states if s.position[rig.I_FAULT]))}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--domain', type=int, default=152)
    parser.add_argument('--reverse', action='store_true', help='run the configurations '
                        'last to first (a drift of the machine load shows as a difference)')
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for label, extra in (CONFIGS[::-1] if args.reverse else CONFIGS):
            row = run(label, extra, args.seconds, args.domain, pathlib.Path(folder))
            print(json.dumps(row), flush=True)
            rows.append(row)
    print(f'\nload average at the end: {os.getloadavg()[0]:.1f}; cores: {os.cpu_count()}')
    print('| configuration | answers/s | age p50 / p99 / max (ms) | skipped | overruns |')
    print('|---|---|---|---|---|')
    for r in rows:
        print(f"| {r['config']} | {r['answers_per_s']:.0f} | {r['age_ms_p50']:.2f} / "
              f"{r['age_ms_p99']:.1f} / {r['age_ms_max']:.1f} | "
              f"{100 * r['skipped_fraction']:.1f} % | {r['overruns']} |")


if __name__ == '__main__':
    main()
