"""``rigcheck --hardware sim|udp``: the in-process loop at a rig's rate, measured from its trace.

Started as ``launch/hardware.launch.py`` starts a rig, each in a process group of its own on
localhost DDS (the run's ``ROS_DOMAIN_ID``; all killed on exit and on Ctrl-C):

- ``udp``: the emulated drive, ``python -m hydraulic_arc.hardware.udp_device`` (the plant on
  its own clock; with ``--rt-priority P`` at SCHED_FIFO P + 2, above the control thread: it
  stands for hardware the controller cannot delay), and ``controller_node`` with
  ``hardware:=hydraulic_arc.hardware.udp:UdpAxis``; ``--rt-cpu C`` puts both on core C;
- ``sim``: ``controller_node`` alone with ``hardware:=hydraulic_arc.hardware.sim:SimAxis``
  (the plant in the controller's process, on the wall clock).

The controller runs in namespace ``/axis`` with controller.yaml and the shipped gains for the
period, ``safety.sensor_timeout_s`` :data:`SENSOR_TIMEOUT_S` (a drive's samples are judged in
cycles, not in DDS's quarter second), its control thread at SCHED_FIFO P + 1 with
``--rt-priority``, and its full-rate trace in the ``--out`` folder. rigcheck configures and
activates it, holds for :data:`~hydraulic_arc.tools.rig_processes.HOLD_S`, sends ``--target``,
holds to ``--duration``, asks ``~/loop_stats``, deactivates (the trace closes) and reads the
trace back. The report: cycles, answered, overruns (their share of the cycles), deadlines
missed, wake-up lateness p50/p99/max, the cycle's work, faults, the trace's completeness
(every cycle in the bag, none lost), CPU % of one core per process (the trace writer
included) and tracking. Exit status 0 when every aim held (no fault, overruns ≤
:data:`OVERRUN_AIM_PERCENT` %, the trace complete, hold error ≤
:data:`~hydraulic_arc.tools.rig_processes.HOLD_ERROR_AIM_RAD`), 1 when one failed, 2 when the run
could not be measured.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import period_gains_file
from hydraulic_arc.tools.rig_processes import (DISCOVERY_S, HOLD_ERROR_AIM_RAD, HOLD_S,
                                               NAMESPACE, Processes, RigCheckError, RigClient,
                                               _mrad, cpu_seconds, machine_busy, tracking)

INTERFACES = {'sim': 'hydraulic_arc.hardware.sim:SimAxis',
              'udp': 'hydraulic_arc.hardware.udp:UdpAxis'}
#: The controller's sensor timeout in the in-process loop (s).
SENSOR_TIMEOUT_S = 0.02
#: Aim: overruns as a share of the cycles (%).
OVERRUN_AIM_PERCENT = 0.1
WRITER_MODULE = 'hydraulic_arc.hardware.trace'


def hardware_commands(mode: str, period_s: float, out_dir: pathlib.Path, device_port: int,
                      rt_priority: int = 0, config: pathlib.Path = CONFIG_DIR,
                      rt_cpu: Optional[int] = None) -> Dict[str, List[str]]:
    """Return the argv of the device (udp only) and the controller (hardware.launch.py's).

    ``rt_cpu``: the one core of the device and the control thread (the controller's
    ``cpu_affinity``); the other threads and processes keep the other cores.
    """
    py = [sys.executable, '-m']
    period = repr(float(period_s))
    commands: Dict[str, List[str]] = {}
    params = ['--params-file', str(config / 'controller.yaml')]
    gains = period_gains_file(period_s)
    if gains is not None:
        params += ['--params-file', str(config / gains)]
    controller = py + ['hydraulic_arc.nodes.controller_node', '--ros-args',
                       '-r', f'__ns:={NAMESPACE}', *params,
                       '-p', f'control.sample_period_s:={period}', '-p', 'autostart:=false',
                       '-p', 'reference_mode:=hold',
                       '-p', f'safety.sensor_timeout_s:={SENSOR_TIMEOUT_S!r}',
                       '-p', f'hardware:={INTERFACES[mode]}', '-p', f'trace_dir:={out_dir}']
    if mode == 'udp':
        commands['device'] = py + ['hydraulic_arc.hardware.udp_device', '--port',
                                   str(device_port), '--rate', repr(1.0 / period_s),
                                   '--rt-priority', str(device_priority(rt_priority))]
        if rt_cpu is not None:
            commands['device'] += ['--cpu', str(rt_cpu)]
        controller += ['-p', f'hardware_params.device_port:={device_port}']
    if rt_priority > 0:
        controller += ['-p', f'thread_priority:={min(rt_priority + 1, 99)}']
    if rt_cpu is not None:
        controller += ['-p', f'cpu_affinity:=[{rt_cpu}]']
    commands['controller'] = controller
    return commands


def device_priority(rt_priority: int) -> int:
    """The emulated drive's SCHED_FIFO priority: above the control thread's (P + 1).

    The drive stands for hardware of its own, which the controller cannot delay: on one
    core with the control thread, it must keep its clock however long a cycle runs.
    """
    return min(rt_priority + 2, 99) if rt_priority > 0 else 0


def free_udp_port() -> int:
    """Return a UDP port of 127.0.0.1 that nothing is bound to now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def writer_pid(parent: int) -> Optional[int]:
    """Return the pid of the trace writer child of ``parent`` (None: none found)."""
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            ppid = int(stat[stat.rindex(')') + 2:].split()[1])
            if ppid == parent and WRITER_MODULE in (entry / 'cmdline').read_text():
                return int(entry.name)
        except (OSError, ValueError):
            continue
    return None


def analyse_trace(path: pathlib.Path, target_rad: float, target_sent_ns: Optional[int]
                  ) -> Dict[str, Any]:
    """Measure the run from its trace bag: counts, faults and tracking."""
    from hydraulic_arc.bags import recording
    from hydraulic_arc.bags import wire
    from hydraulic_arc.core.axis import STATE_NAMES
    from hydraulic_arc.core.safety import fault_names
    from hydraulic_arc.tools import analysis

    raw = analysis.load_raw(path)
    state_topic, command_topic = (f'{NAMESPACE}/controller_state', f'{NAMESPACE}/valve_command')
    if state_topic not in raw or command_topic not in raw:
        raise RigCheckError(f'{path}: no {state_topic} or {command_topic} in the trace')
    states = wire.decode_joint_states(raw[state_topic].data)
    values, stamps = states.position, states.stamps_ns
    meta = recording.bag_metadata(path).get('hydraulic_arc_trace', {})
    i_e, i_yd, i_fault = (STATE_NAMES.index(n) for n in ('e', 'yd', 'fault'))
    faults = np.nan_to_num(values[:, i_fault]).astype(np.int64)
    bits = int(np.bitwise_or.reduce(faults)) if faults.size else 0
    faulted = np.flatnonzero(faults)
    e, yd = np.abs(values[:, i_e]), values[:, i_yd]
    track = tracking(e, yd, stamps, target_rad, target_sent_ns)
    t0 = int(stamps[0]) if stamps.size else 0
    return {'trace': {'path': str(path), 'cycles': int(meta.get('cycles', 0)),
                      'valve_commands': len(raw[command_topic].data),
                      'answered': len(raw[state_topic].data),
                      'lost': int(meta.get('lost', 0))},
            'faults': {'bits': bits, 'names': fault_names(bits),
                       'samples_with_fault': int(faulted.size),
                       'first_s': (float((stamps[faulted[0]] - t0) / 1e9) if faulted.size
                                   else None)},
            'tracking': track}


def run_hardware_check(mode: str, rate_hz: float, duration_s: float, target_rad: float,
                       out_dir: pathlib.Path, domain_id: int,
                       progress: Callable[[str], None] = lambda line: None,
                       rt_priority: int = 0, controller_params: Sequence[str] = (),
                       rt_cpu: Optional[int] = None) -> Dict[str, Any]:
    """Run the device (udp) and the controller; return the report (see the module doc)."""
    from lifecycle_msgs.msg import Transition
    from std_srvs.srv import Trigger

    from hydraulic_arc.tools.localhost_dds import localhost_env

    period_s = 1.0 / rate_hz
    if list(out_dir.glob('hardware_*.mcap')):
        raise RigCheckError(f'{out_dir} holds a hardware_*.mcap already: give an empty --out')
    env = localhost_env(domain_id, PYTHONUNBUFFERED='1')
    os.environ.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                       'ROS_DOMAIN_ID': str(domain_id)})
    commands = hardware_commands(mode, period_s, out_dir, free_udp_port(), rt_priority,
                                 rt_cpu=rt_cpu)
    for param in controller_params:
        commands['controller'] += ['-p', param]
    procs = Processes(env, out_dir)
    report: Dict[str, Any] = {
        'hardware': mode, 'interface': INTERFACES[mode], 'rate_hz': rate_hz,
        'sample_period_s': period_s, 'duration_s': duration_s, 'cpus': os.cpu_count(),
        'domain_id': domain_id, 'rt_priority': rt_priority, 'logs': str(out_dir),
        'controller_params': list(controller_params), 'rt_cpu': rt_cpu}
    driver = None
    try:
        driver = RigClient()
        driver.spin(DISCOVERY_S)
        driver.refuse_others(domain_id, ())
        for name in commands:
            procs.start(name, commands[name])
        alive = procs.check_alive
        stats_client = driver.node.create_client(Trigger, 'controller_node/loop_stats')
        driver.transition(Transition.TRANSITION_CONFIGURE, 'configure', 'inactive', alive)
        driver.refuse_others(domain_id, (f'{NAMESPACE}/controller_node',))
        progress(f'rigcheck: hardware {mode}, {rate_hz:g} Hz for {duration_s:g} s')
        pids = {name: proc.pid for name, proc in procs.procs.items()}
        driver.transition(Transition.TRANSITION_ACTIVATE, 'activate', 'active', alive)
        driver.spin(5.0, lambda: writer_pid(pids['controller']) is not None, alive)
        writer = writer_pid(pids['controller'])
        if writer is not None:
            pids['trace_writer'] = writer
        cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
        busy0, wall0, load0 = machine_busy(), time.monotonic(), os.getloadavg()
        driver.spin(HOLD_S, alive=alive)
        target_ns = time.time_ns()
        driver.send_target(target_rad)
        progress(f'rigcheck: target {target_rad:g} rad sent')
        driver.spin(max(duration_s - HOLD_S, 0.0), alive=alive)
        cpu1 = {name: cpu_seconds(pid) for name, pid in pids.items()}
        busy1, wall1 = machine_busy(), time.monotonic()
        stats = json.loads(driver.call(stats_client, Trigger.Request(),
                                       'controller_node loop_stats', alive=alive).message)
        driver.transition(Transition.TRANSITION_DEACTIVATE, 'deactivate', 'inactive', alive)
        report['loop'] = stats
        report['cpu_percent'] = {
            name: (None if cpu0[name] is None or cpu1[name] is None
                   else round(100.0 * (cpu1[name] - cpu0[name]) / (wall1 - wall0), 1))
            for name in pids}
        report['machine'] = {
            'busy_percent': (None if busy0 is None or busy1 is None else round(
                100.0 * (busy1[0] - busy0[0]) / max(busy1[1] - busy0[1], 1), 1)),
            'loadavg_1min_start': round(load0[0], 2),
            'loadavg_1min_end': round(os.getloadavg()[0], 2)}
        driver.close()
        driver = None
        report['exit_status'] = {name: procs.stop(name) for name in reversed(list(commands))}
        if 'device' in commands:
            lines = (out_dir / 'device.log').read_text(errors='replace').splitlines()
            summary = [json.loads(line) for line in lines if line.startswith('{"summary"')]
            report['device'] = summary[-1] if summary else {}
        traces = sorted(out_dir.glob('hardware_*.mcap'))
        if not traces:
            raise RigCheckError(f'no trace bag in {out_dir}: {procs.tail("controller", 3)}')
        report.update(analyse_trace(traces[-1], target_rad, target_ns))
    finally:
        if driver is not None:
            driver.close()
        procs.kill_all()
    report['aims'] = hardware_aims(report)
    return report


def hardware_aims(report: Dict[str, Any]) -> Dict[str, bool]:
    """Return each aim of the hardware check and whether it held."""
    loop, trace = report['loop'], report['trace']
    hold = report['tracking']['hold_max_abs_e_rad']
    return {'no_fault': report['faults']['bits'] == 0,
            f'overruns_le_{OVERRUN_AIM_PERCENT:g}pct':
                loop.get('overrun_percent', 100.0) <= OVERRUN_AIM_PERCENT,
            'trace_complete': (trace['lost'] == 0 and trace['cycles'] >= loop['cycles']
                               and trace['valve_commands'] == trace['cycles']),
            f'hold_error_le_{HOLD_ERROR_AIM_RAD * 1e3:g}mrad':
                hold is not None and hold <= HOLD_ERROR_AIM_RAD}


def _us(value: Optional[float]) -> str:
    return '-' if value is None else f'{value:.1f} µs'


def hardware_table(report: Dict[str, Any]) -> str:
    """Return the hardware report as a text table."""
    loop, trace, f, t = report['loop'], report['trace'], report['faults'], report['tracking']
    late, work = loop['wake_late_us'], loop['work_us']
    prio = report.get('rt_priority')
    rows = [
        ('hardware', f"{report['hardware']} ({report['interface']})"),
        ('rate / duration', f"{report['rate_hz']:g} Hz, {report['duration_s']:g} s"),
        ('scheduling', (f"SCHED_FIFO: control thread {min(prio + 1, 99)}"
                        + (f", device {device_priority(prio)}" if report['hardware'] == 'udp'
                           else '')
                        if prio else 'normal (no --rt-priority)')
         + (f"; on core {report['rt_cpu']}" if report.get('rt_cpu') is not None else '')),
        ('cycles', loop['cycles']),
        ('cycles with a new sample', f"{loop['answered']} ({loop['no_sample']} without)"),
        ('overruns', f"{loop['overruns']} ({loop['overrun_percent']:.3f} % of cycles), "
                     f"{loop['missed_deadlines']} deadlines missed, at most "
                     f"{loop['longest_missed']} in a row"),
        ('wake-up late p50/p99/max', f"{_us(late['p50'])} / {_us(late['p99'])} / "
                                     f"{_us(late['max'])}"),
        ('work per cycle mean/max', f"{_us(work['mean'])} / {_us(work['max'])}"),
        ('garbage collections', f"{loop.get('gc_collections')} (longest "
                                f"{_us(loop.get('gc_longest_us'))})"),
        ('faults', f"{f['names']}" + (f" (first at {f['first_s']:.3f} s, "
                                      f"{f['samples_with_fault']} samples)" if f['bits'] else '')),
        ('trace', f"{trace['cycles']} cycles ({trace['valve_commands']} commands, "
                  f"{trace['answered']} samples), {trace['lost']} lost"),
    ]
    if 'device' in report:
        d = report['device']
        rows.append(('device', f"{d.get('cycles')} cycles, {d.get('sent')} samples sent, "
                               f"{d.get('overruns')} overruns, watchdog trips "
                               f"{d.get('watchdog_trips')}"))
    for name, value in report['cpu_percent'].items():
        rows.append((f'CPU {name}', '-' if value is None else f'{value:.1f} % of a core'))
    m = report['machine']
    rows.append(('machine', f"{report['cpus']} CPUs, busy {m['busy_percent']} %, load "
                            f"{m['loadavg_1min_start']} → {m['loadavg_1min_end']}"))
    rows += [('|e| max during move', _mrad(t['move_max_abs_e_rad'])),
             ('|e| max while holding', _mrad(t['hold_max_abs_e_rad'])
              + ('' if t['hold_s'] is None else f" over {t['hold_s']:.1f} s")),
             ('|e| at the end', _mrad(t['final_abs_e_rad']))]
    failed = [name for name, ok in report['aims'].items() if not ok]
    rows.append(('aims', 'all held' if not failed else 'FAILED: ' + ', '.join(failed)))
    rows.append(('trace bag', trace['path']))
    width = max(len(r[0]) for r in rows)
    return '\n'.join(f'{name:{width}s}  {value}' for name, value in rows)
