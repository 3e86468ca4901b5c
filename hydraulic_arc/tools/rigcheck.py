"""The ``rigcheck`` verb: the rig loop at a rig's rate and load, measured from its own bag.

``python -m hydraulic_arc rigcheck [--rate HZ] [--duration S] [--sensor-qos Q] [--json]``
starts three processes, each in a process group of its own on localhost DDS
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the run's ``ROS_DOMAIN_ID``; all killed on
exit and on Ctrl-C), as ``launch/rig.launch.py`` and a rig driver would:

- ``actuator_sim_node`` as the driver: real time, wall-clock stamps, one
  ``sensor_msgs/JointState`` ``joint_states`` (joint ``vane``, position + velocity) and a
  ``FluidPressure`` ``load_pressure``, best effort or reliable (``--sensor-qos``);
- ``controller_node`` as rig.launch.py starts it: namespace ``/axis``, ``angle`` and
  ``velocity`` remapped to ``joint_states``, controller.yaml plus the shipped gains for the
  period (``controller_1ms.yaml``, ``_2ms.yaml``), ``reference_mode: hold``;
- ``recorder_node`` with the controller's remappings.

It refuses a ``ROS_DOMAIN_ID`` where other nodes run (its driver would feed their
controller). It configures and activates the controller, starts the driver, holds for
:data:`HOLD_S`, sends a ``target_angle`` of ``--target`` rad (a jerk-limited move) and
holds it until ``--duration`` has passed since the start. Then it reads the bag back
(the mcap reader, :func:`hydraulic_arc.tools.analysis.load_raw`) and reports:

- samples: published by the driver (its ``/diagnostics`` count), recorded, answered (a
  ``controller_state`` with the sample's stamp) and skipped (published − answered);
- sample age: ``controller_state`` DDS publish time minus its stamp (the sample's wall
  stamp), p50/p99/max, and how many answers came more than 20 ms late;
- faults: every fault bit seen in the answers (names from
  :func:`hydraulic_arc.core.safety.fault_names`) and when the first came;
- recorder drops: per driver topic, published − recorded;
- CPU % of one core per process, from ``/proc/PID/stat`` over the run, and the machine's
  busy share from ``/proc/stat`` (how loaded it was);
- tracking: max |e| during the move, after it (the hold), and at the end.

It measures whatever happens (faults included) and prints the table, or with ``--json``
one JSON object. Exit status 0 when every aim held (0 faults, 0 drops, age p99 ≤
:data:`AGE_P99_AIM_S`, hold error ≤ :data:`HOLD_ERROR_AIM_RAD`), 1 when the run was
measured and an aim failed, 2 on bad input or when the run could not be measured.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from hydraulic_arc.core.errors import CliError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import period_gains_file
from hydraulic_arc.tools.rig_processes import (DISCOVERY_S, DRIVER_STATUS, HOLD_ERROR_AIM_RAD,
                                               HOLD_S, NAMESPACE, RECORDER_STATUS,
                                               Processes, RigCheckError, RigClient, _mrad,
                                               _ms, _percentiles, fifo_permitted, machine_busy,
                                               tracking)

JOINT = 'vane'
#: Aim: sample age p99.
AGE_P99_AIM_S = 0.002
#: An answer this late counts as "late" in the report (s).
LATE_S = 0.020
PROCESSES = ('driver', 'controller', 'recorder')
#: The nodes rigcheck starts.
OUR_NODES = tuple(f'{NAMESPACE}/{name}' for name in ('actuator_sim_node', 'controller_node',
                                                     'recorder_node'))


def node_commands(period_s: float, duration_s: float, sensor_qos: str,
                  out_dir: pathlib.Path, bag_name: str, config: pathlib.Path = CONFIG_DIR,
                  recorder_params: Sequence[str] = (),
                  rt_priority: int = 0) -> Dict[str, List[str]]:
    """Return the argv of the driver, controller and recorder processes (rig.launch.py's).

    ``recorder_params`` are more ``NAME:=VALUE`` parameters of the recorder (e.g.
    ``batch_period_s:=0.005``). ``rt_priority`` > 0 runs the driver
    under ``chrt -f`` at that SCHED_FIFO priority (a rig driver runs at real-time priority)
    and gives the controller ``thread_priority`` one above it (rig.launch.py's
    ``thread_priority:=``) and the recorder 10 below it (``recorder_priority:=``).
    """
    py = [sys.executable, '-m']
    ns = ['-r', f'__ns:={NAMESPACE}']
    remaps = ['-r', 'angle:=joint_states', '-r', 'velocity:=joint_states']
    period = repr(float(period_s))
    chrt = ['chrt', '-f', str(rt_priority)] if rt_priority > 0 else []
    driver = chrt + py + ['hydraulic_arc.nodes.actuator_sim_node', '--ros-args', *ns,
                   '--params-file', str(config / 'actuator_sim.yaml'),
                   '-p', 'mode:=realtime', '-p', 'scenario:=p2p',
                   '-p', f'duration_s:={float(duration_s)!r}', '-p', 'stop_at_end:=true',
                   '-p', f'sample_period_s:={period}', '-p', 'autostart:=false',
                   '-p', 'joint_states:=true', '-p', f'joint_name:={JOINT}',
                   '-p', 'stamps:=wall', '-p', f'sensor_qos:={sensor_qos}']
    gains = period_gains_file(period_s)
    params = ['--params-file', str(config / 'controller.yaml')]
    if gains is not None:
        params += ['--params-file', str(config / gains)]
    controller = py + ['hydraulic_arc.nodes.controller_node', '--ros-args', *ns, *remaps,
                       *params, '-p', f'control.sample_period_s:={period}',
                       '-p', 'autostart:=false', '-p', 'reference_mode:=hold',
                       '-p', f'joint_name:={JOINT}',
                       '-p', f'sensor_qos:={sensor_qos}']
    if rt_priority > 0:
        controller += ['-p', f'thread_priority:={min(rt_priority + 1, 99)}']
    recorder = py + ['hydraulic_arc.nodes.recorder_node', '--ros-args', *ns, *remaps,
                     '-p', f'output_dir:={out_dir}', '-p', f'file_name:={bag_name}',
                     '-p', f'sample_period_s:={period}', '-p', f'sensor_qos:={sensor_qos}']
    if rt_priority > 0:
        recorder += ['-p', f'thread_priority:={max(rt_priority - 10, 1)}']
    for param in recorder_params:
        recorder += ['-p', param]
    return {'driver': driver, 'controller': controller, 'recorder': recorder}


def analyse_bag(path: pathlib.Path, published: Dict[str, Optional[int]], target_rad: float,
                target_sent_ns: Optional[int]) -> Dict[str, Any]:
    """
    Measure the run from its bag.

    :param path: the recorder's bag.
    :param published: driver topic (resolved) → messages the driver published (None:
        unknown).
    :param target_rad: the target sent.
    :param target_sent_ns: wall time it was sent (None: not sent).
    :return: the ``samples``, ``age_s``, ``faults``, ``recorder`` and ``tracking`` parts.
    """
    from hydraulic_arc.bags import wire
    from hydraulic_arc.core.axis import STATE_NAMES
    from hydraulic_arc.core.safety import fault_names
    from hydraulic_arc.tools import analysis

    raw = analysis.load_raw(path)
    state_topic = f'{NAMESPACE}/controller_state'
    joint_topic = f'{NAMESPACE}/joint_states'
    if state_topic not in raw or joint_topic not in raw:
        raise RigCheckError(f'{path}: no {state_topic} or {joint_topic} recorded '
                            f'(topics: {", ".join(sorted(raw)) or "none"})')
    joints = wire.decode_joint_states(raw[joint_topic].data)
    states = wire.decode_joint_states(raw[state_topic].data)
    publish_ns = np.asarray(raw[state_topic].publish_times_ns, dtype=np.int64)
    sample_stamps = np.unique(joints.stamps_ns)
    # The answer to a sample: the first controller_state with its stamp.
    _, first = np.unique(states.stamps_ns, return_index=True)
    first = np.sort(first)
    answered = first[np.isin(states.stamps_ns[first], sample_stamps)]
    values = states.position[answered]
    stamps = states.stamps_ns[answered]
    age_s = (publish_ns[answered] - stamps) / 1e9
    i_e, i_yd, i_fault = (STATE_NAMES.index(n) for n in ('e', 'yd', 'fault'))
    faults = np.nan_to_num(values[:, i_fault]).astype(np.int64) if values.size else \
        np.zeros(0, dtype=np.int64)
    bits = int(np.bitwise_or.reduce(faults)) if faults.size else 0
    faulted = np.flatnonzero(faults)
    t0 = int(stamps[0]) if stamps.size else 0
    n_published = published.get(joint_topic)
    report: Dict[str, Any] = {
        'samples': {'published': n_published, 'recorded': int(sample_stamps.size),
                    'answered': int(answered.size),
                    'skipped': (None if n_published is None
                                else int(n_published - answered.size)),
                    'skipped_recorded': int(sample_stamps.size
                                            - np.isin(sample_stamps, stamps).sum())},
        'age_s': {**_percentiles(age_s), 'late': int((age_s > LATE_S).sum()),
                  'late_limit_s': LATE_S},
        'faults': {'bits': bits, 'names': fault_names(bits),
                   'samples_with_fault': int(faulted.size),
                   'first_s': (float((stamps[faulted[0]] - t0) / 1e9) if faulted.size
                               else None)},
        'recorder': {topic: {'published': n, 'recorded': len(raw[topic].data)
                             if topic in raw else 0,
                             'dropped': (None if n is None else
                                         int(n - (len(raw[topic].data) if topic in raw
                                                  else 0)))}
                     for topic, n in published.items()},
    }
    e = np.abs(values[:, i_e]) if values.size else np.zeros(0)
    yd = values[:, i_yd] if values.size else np.zeros(0)
    track = tracking(e, yd, stamps, target_rad, target_sent_ns)
    report['tracking'] = track
    return report


def run_check(rate_hz: float, duration_s: float, sensor_qos: str, target_rad: float,
              out_dir: pathlib.Path, domain_id: int,
              progress: Callable[[str], None] = lambda line: None,
              recorder_params: Sequence[str] = (), rt_priority: int = 0,
              controller_params: Sequence[str] = ()) -> Dict[str, Any]:
    """Run the driver, controller and recorder; return the report (see the module doc)."""
    from hydraulic_arc.tools.localhost_dds import localhost_env

    period_s = 1.0 / rate_hz
    bag_name = 'rigcheck.mcap'
    bag = out_dir / bag_name
    if bag.exists():
        raise RigCheckError(f'{bag} exists: not overwriting it')
    env = localhost_env(domain_id, PYTHONUNBUFFERED='1')
    os.environ.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                       'ROS_DOMAIN_ID': str(domain_id)})
    commands = node_commands(period_s, duration_s, sensor_qos, out_dir, bag_name,
                             recorder_params=recorder_params, rt_priority=rt_priority)
    for param in controller_params:
        commands['controller'] += ['-p', param]
    procs = Processes(env, out_dir)
    report: Dict[str, Any] = {
        'rate_hz': rate_hz, 'sample_period_s': period_s, 'duration_s': duration_s,
        'sensor_qos': sensor_qos, 'bag': str(bag), 'logs': str(out_dir),
        'cpus': os.cpu_count(), 'domain_id': domain_id,
        'recorder_params': list(recorder_params), 'rt_priority': rt_priority,
        'controller_params': list(controller_params)}
    driver = None
    try:
        driver = RigClient()
        # A domain of its own: on a domain with other nodes (a rig's!) its driver would feed
        # their controller, and their topics would pollute the measurement.
        driver.spin(DISCOVERY_S)
        driver.refuse_others(domain_id, ())
        for name in ('recorder', 'controller', 'driver'):
            procs.start(name, commands[name])
        alive = procs.check_alive
        from lifecycle_msgs.msg import Transition
        driver.transition(Transition.TRANSITION_CONFIGURE, 'configure', 'inactive', alive)
        # Again, before the controller may command anything, once discovery has had the
        # start-up's seconds: exactly our nodes, once each.
        driver.refuse_others(domain_id, OUR_NODES)
        driver.transition(Transition.TRANSITION_ACTIVATE, 'activate', 'active', alive)
        driver.spin(30.0, lambda: driver.count(RECORDER_STATUS, 'count '
                                               f'{NAMESPACE}/joint_states') is not None,
                    alive)
        progress(f'rigcheck: {rate_hz:g} Hz for {duration_s:g} s, sensors {sensor_qos}')
        cpu0, busy0, wall0 = procs.cpu(), machine_busy(), time.monotonic()
        load0 = os.getloadavg()
        driver.start_driver(alive)
        driver.spin(HOLD_S, alive=alive)
        target_ns = time.time_ns()
        driver.send_target(target_rad)
        progress(f'rigcheck: target {target_rad:g} rad sent')
        finished = driver.spin(duration_s + 30.0, lambda: driver.status.get(
            DRIVER_STATUS, {}).get('state') == 'finished', alive)
        cpu1, busy1, wall1 = procs.cpu(), machine_busy(), time.monotonic()
        if not finished:
            raise RigCheckError(f'the driver did not finish within {duration_s + 30:g} s')
        joint_topic, pressure_topic = f'{NAMESPACE}/joint_states', f'{NAMESPACE}/load_pressure'
        n_published = driver.count(DRIVER_STATUS, 'published')
        # Let the recorder write what is still queued (its counts come once a second).
        driver.spin(30.0, lambda: (n_published is not None and all(
            (driver.count(RECORDER_STATUS, f'count {t}') or 0) >= n_published
            for t in (joint_topic, pressure_topic))), alive)
        driver.spin(1.5, alive=alive)     # and one status more: nothing else still queued
        report['cpu_percent'] = {
            name: (None if cpu0[name] is None or cpu1[name] is None
                   else round(100.0 * (cpu1[name] - cpu0[name]) / (wall1 - wall0), 1))
            for name in PROCESSES}
        report['machine'] = {
            'busy_percent': (None if busy0 is None or busy1 is None else round(
                100.0 * (busy1[0] - busy0[0]) / max(busy1[1] - busy0[1], 1), 1)),
            'loadavg_1min_start': round(load0[0], 2),
            'loadavg_1min_end': round(os.getloadavg()[0], 2)}
        report['recorder_line'] = ''
        driver.close()
        driver = None
        codes = {name: procs.stop(name) for name in ('driver', 'controller', 'recorder')}
        report['exit_status'] = codes
        log = (out_dir / 'recorder.log').read_text(errors='replace')
        closed = [line for line in log.splitlines() if 'closed ' in line]
        report['recorder_line'] = closed[-1].split('closed ', 1)[1] if closed else ''
        published = {joint_topic: n_published, pressure_topic: n_published}
        report.update(analyse_bag(bag, published, target_rad, target_ns))
        cpu_s = (None if cpu0['recorder'] is None or cpu1['recorder'] is None
                 else cpu1['recorder'] - cpu0['recorder'])
        from hydraulic_arc.bags import rosbag_mcap as rb
        # Every message of the bag (almost all of them came within the CPU window).
        messages = sum(n for _, n in rb.bag_topics(bag).values())
        report['recorder_messages'] = messages
        report['recorder_cpu_us_per_message'] = (
            None if cpu_s is None or not messages else round(1e6 * cpu_s / messages, 1))
    finally:
        if driver is not None:
            driver.close()
        procs.kill_all()
    report['aims'] = aims(report)
    return report


def aims(report: Dict[str, Any]) -> Dict[str, bool]:
    """Return each aim of the rig check and whether it held.

    Skipped samples are reported, not an aim: answering only the newest sample skips the
    ones a late wake-up left behind, by design; the faults say when that went on
    too long (``sample_stale``, ``overrun``).
    """
    p99 = report['age_s']['p99']
    hold = report['tracking']['hold_max_abs_e_rad']
    drops = [v['dropped'] for v in report['recorder'].values()]
    return {'no_fault': report['faults']['bits'] == 0,
            'no_recorder_drop': all(d == 0 for d in drops),
            f'age_p99_le_{AGE_P99_AIM_S * 1e3:g}ms': p99 is not None and p99 <= AGE_P99_AIM_S,
            f'hold_error_le_{HOLD_ERROR_AIM_RAD * 1e3:g}mrad':
                hold is not None and hold <= HOLD_ERROR_AIM_RAD}


def table(report: Dict[str, Any]) -> str:
    """Return the report as a text table."""
    s, a, f, t = report['samples'], report['age_s'], report['faults'], report['tracking']
    rows = [
        ('rate / duration', f"{report['rate_hz']:g} Hz, {report['duration_s']:g} s, "
                            f"sensors {report['sensor_qos']}"),
        ('scheduling', (f"SCHED_FIFO: driver {report['rt_priority']}, controller "
                        f"{min(report['rt_priority'] + 1, 99)}, recorder "
                        f"{max(report['rt_priority'] - 10, 1)}"
                        if report.get('rt_priority') else 'normal (no --rt-priority)')),
        ('samples published', s['published']),
        ('samples recorded', s['recorded']),
        ('samples answered', s['answered']),
        ('samples skipped', s['skipped'] if not s['published'] or s['skipped'] is None else
         f"{s['skipped']} ({100.0 * s['skipped'] / s['published']:.2f} %)"),
        ('sample age p50/p99/max', f"{_ms(a['p50'])} / {_ms(a['p99'])} / {_ms(a['max'])}"),
        (f"answers > {a['late_limit_s'] * 1e3:g} ms late", a['late']),
        ('faults', f"{f['names']}" + (f" (first at {f['first_s']:.3f} s, "
                                      f"{f['samples_with_fault']} samples)"
                                      if f['bits'] else '')),
    ]
    for topic, r in report['recorder'].items():
        rows.append((f'recorder drops {topic}', f"{r['dropped']} "
                                                 f"({r['recorded']} of {r['published']})"))
    for name, value in report['cpu_percent'].items():
        rows.append((f'CPU {name}', '-' if value is None else f'{value:.1f} % of a core'))
    rows.append(('recorder CPU per message', f"{report['recorder_cpu_us_per_message']} µs "
                                             f"({report['recorder_messages']} messages)"))
    m = report['machine']
    rows.append(('machine', f"{report['cpus']} CPUs, busy {m['busy_percent']} %, load "
                            f"{m['loadavg_1min_start']} → {m['loadavg_1min_end']}"))
    rows += [('|e| max during move', _mrad(t['move_max_abs_e_rad'])),
             ('|e| max while holding', _mrad(t['hold_max_abs_e_rad'])
              + ('' if t['hold_s'] is None else f" over {t['hold_s']:.1f} s")),
             ('|e| at the end', _mrad(t['final_abs_e_rad']))]
    failed = [name for name, ok in report['aims'].items() if not ok]
    rows.append(('aims', 'all held' if not failed else 'FAILED: ' + ', '.join(failed)))
    rows.append(('bag', report['bag']))
    width = max(len(r[0]) for r in rows)
    return '\n'.join(f'{name:{width}s}  {value}' for name, value in rows)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the rigcheck options."""
    parser.add_argument('--rate', type=float, default=1000.0, metavar='HZ',
                        help='driver and controller rate (default %(default)g Hz)')
    parser.add_argument('--duration', type=float, default=60.0, metavar='S',
                        help='run length from the driver start (default %(default)g s)')
    parser.add_argument('--sensor-qos', choices=('best_effort', 'reliable'),
                        default='reliable',
                        help="driver publishers and sensor subscriptions (default "
                             "%(default)s, rig.launch.py's; best_effort as most drivers)")
    parser.add_argument('--target', type=float, default=0.3, metavar='RAD',
                        help=f'target angle sent {HOLD_S:g} s after the start (default '
                             '%(default)g rad)')
    parser.add_argument('--out', type=pathlib.Path, default=None,
                        help='folder for the bag and the process logs (kept; must exist); '
                             'default: a new temporary folder')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default $ROS_DOMAIN_ID, else from the pid)')
    parser.add_argument('--recorder-param', action='append', default=[],
                        metavar='NAME:=VALUE',
                        help='one more recorder_node parameter (repeatable), e.g. '
                             'batch_period_s:=0.005')
    parser.add_argument('--rt-priority', type=int, default=0, metavar='PRIO',
                        help='run the driver at SCHED_FIFO priority PRIO (chrt -f) and the '
                             "controller's control thread at PRIO+1 (thread_priority), as on a "
                             'rig; needs CAP_SYS_NICE (docs/realtime.md); default 0: normal '
                             'scheduling')
    parser.add_argument('--controller-param', action='append', default=[],
                        metavar='NAME:=VALUE',
                        help='one more controller_node parameter (repeatable), e.g. '
                             'python_gc:=automatic')
    parser.add_argument('--rt-cpu', type=int, default=None, metavar='CORE',
                        help='with --hardware: run the control thread and the emulated drive '
                             'on this one core (cpu_affinity), the rest on the others')
    parser.add_argument('--hardware', choices=('sim', 'udp'), default=None,
                        help='check the in-process loop instead of the topic mode: the '
                             'simulated axis in the controller process (sim), or the emulated '
                             'UDP drive in a process of its own (udp), as hardware.launch.py '
                             'starts them')
    parser.add_argument('--json', action='store_true', help='print the report as JSON')


def run(args: argparse.Namespace) -> int:
    """Run the check and print its report; see the module doc for the exit status."""
    from hydraulic_arc.tools.demo import _domain_id

    if not 1.0 <= args.rate <= 20000.0:
        raise CliError(f'--rate must lie in 1..20000 Hz, got {args.rate:g}')
    if not 2.0 * HOLD_S <= args.duration <= 86400.0:
        raise CliError(f'--duration must lie in {2 * HOLD_S:g}..86400 s, got {args.duration:g}')
    if not abs(args.target) <= 1.0:
        raise CliError(f'--target must lie in -1..1 rad, got {args.target:g}')
    if not 0 <= args.rt_priority <= 98:
        raise CliError(f'--rt-priority must lie in 0..98, got {args.rt_priority}')
    if args.rt_priority and not fifo_permitted(args.rt_priority):
        raise CliError(f'--rt-priority {args.rt_priority}: SCHED_FIFO is not permitted here '
                       '(needs CAP_SYS_NICE or an rtprio limit: docs/realtime.md)')
    for flag, params in (('--recorder-param', args.recorder_param),
                         ('--controller-param', args.controller_param)):
        for param in params:
            if ':=' not in param:
                raise CliError(f'{flag} {param!r}: give it as NAME:=VALUE')
    if args.out is None:
        out = pathlib.Path(tempfile.mkdtemp(prefix='hydraulic_arc_rigcheck_'))
    else:
        out = args.out
        if not out.is_dir():
            raise CliError(f'--out {out} is not a folder')
    domain = _domain_id(args.domain_id)
    progress = (lambda line: print(line, file=sys.stderr, flush=True))
    if args.rt_cpu is not None and (not args.hardware or args.rt_cpu not in
                                    os.sched_getaffinity(0)):
        raise CliError(f'--rt-cpu {args.rt_cpu}: needs --hardware and a core of '
                       f'{sorted(os.sched_getaffinity(0))}')
    if args.hardware:
        from hydraulic_arc.tools.rigcheck_hardware import hardware_table, run_hardware_check
        try:
            report = run_hardware_check(args.hardware, args.rate, args.duration, args.target,
                                        out, domain, progress, args.rt_priority,
                                        args.controller_param, args.rt_cpu)
        except RigCheckError as err:
            print(f'hydraulic_arc: error: rigcheck: {err} (logs in {out})', file=sys.stderr)
            return 2
        print(json.dumps(report) if args.json else hardware_table(report))
        return 0 if all(report['aims'].values()) else 1
    try:
        report = run_check(args.rate, args.duration, args.sensor_qos, args.target, out,
                           domain, progress, args.recorder_param, args.rt_priority,
                           args.controller_param)
    except RigCheckError as err:
        print(f'hydraulic_arc: error: rigcheck: {err} (logs in {out})', file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else table(report))
    return 0 if all(report['aims'].values()) else 1
