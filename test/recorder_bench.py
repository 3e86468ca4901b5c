"""Measure the recorder's ring buffer: memory at 1 and 5 kHz, CPU per message with and without.

Usage: python test/recorder_bench.py [--seconds S] [--domain ID]. Prints one JSON object:

- ``memory``: a ring buffer of the default trace window (trace_before_s 5 + trace_after_s 1
  + 1 s) fed seven topics (a lock-step sample's, with their CDR sizes) at 1 and 5 kHz each,
  in this process: the bytes it counts (its bound) and the memory tracemalloc sees;
- ``cpu``: recorder_node in a process of its own recording a paced 1 kHz run (six topics,
  ``bag_publisher.py --paced``) for S seconds, with ``trace_on_fault`` off and on: the
  recorder's CPU time (``/proc/PID/stat``) per message recorded, and its peak RSS (VmHWM).

DDS runs on localhost in ``ROS_DOMAIN_ID`` ``--domain`` (default 69).
"""

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time
import tracemalloc

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

from hydraulic_arc.bags.ring import RingBuffer  # noqa: E402

TOPICS = "['angle','velocity','load_pressure','valve_command','controller_state','/clock']"


def ring_memory(rate_hz: float, keep_s: float = 7.0, fed_s: float = 10.0) -> dict:
    from test_recorder_trace import SAMPLE_SIZES, _feed

    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    ring = RingBuffer(keep_s, 1 << 34)
    _feed(ring, rate_hz, fed_s)
    held = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    return {'rate_hz_per_topic': rate_hz, 'topics': len(SAMPLE_SIZES), 'kept_s': keep_s,
            'messages': ring.messages, 'counted_mib': round(ring.nbytes / 2 ** 20, 1),
            'tracemalloc_mib': round(held / 2 ** 20, 1)}


def _cpu_s(pid: int) -> float:
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _hwm_mib(pid: int) -> float:
    for line in pathlib.Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) / 1024
    return float('nan')


def recorder_cpu(src: pathlib.Path, trace: bool, domain: int) -> dict:
    from ros_helpers import ros_env

    from hydraulic_arc.bags import rosbag_mcap as rb

    env = ros_env(domain)
    with tempfile.TemporaryDirectory() as out:
        rec = subprocess.Popen([sys.executable, '-m', 'hydraulic_arc.nodes.recorder_node',
                                '--ros-args', '-p', f'output_dir:={out}',
                                '-p', 'file_name:=bench.mcap', '-p', f'topics:={TOPICS}',
                                '-p', 'sample_period_s:=0.001',
                                '-p', f'trace_on_fault:={"true" if trace else "false"}'],
                               env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            time.sleep(3.0)
            cpu0 = _cpu_s(rec.pid)
            subprocess.run([sys.executable, str(ROOT / 'test' / 'bag_publisher.py'), str(src),
                            '--paced', '--until-recorded', '60', '--linger', '0'], env=env,
                           cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
            cpu = _cpu_s(rec.pid) - cpu0
            hwm = _hwm_mib(rec.pid)
        finally:
            os.killpg(rec.pid, signal.SIGINT)
            rec.wait(timeout=30)
        messages = sum(n for _, n in rb.bag_topics(pathlib.Path(out) / 'bench.mcap').values())
    return {'trace_on_fault': trace, 'messages': messages, 'cpu_s': round(cpu, 2),
            'us_per_message': round(cpu / messages * 1e6, 1), 'peak_rss_mib': round(hwm, 1)}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--domain', type=int, default=69)
    args = parser.parse_args()
    from test_recording import short_run

    from hydraulic_arc.bags import recording

    report = {'memory': [ring_memory(1000.0), ring_memory(5000.0)]}
    with tempfile.TemporaryDirectory() as folder:
        result, setup = short_run('sine_dist', 'arcv', duration_s=args.seconds)
        src = pathlib.Path(folder) / 'src.mcap'
        recording.write_simulation_bag(src, result, setup, decimate=5, diagnostics_period_s=0)
        report['cpu'] = [recorder_cpu(src, False, args.domain),
                         recorder_cpu(src, True, args.domain)]
    print(json.dumps(report, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
