"""A fault trace from a running rig loop: a 200 ms SIGSTOP of the controller (real DDS).

The driver is actuator_sim_node in real-time mode with wall stamps (as in
``test_realtime_rig``), the controller holds the axis, and recorder_node records with
``trace_on_fault``. The stall latches ``overrun`` or ``sample_stale``; the recorder writes a
trace bag beside the run's bag with ``trace_before_s`` before and ``trace_after_s`` after
the fault, which ``analyze`` reads with the fault marked.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy')

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ros_helpers import Processes, Spinner, lease_domains, ros_domain, ros_env  # noqa: E402

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.nodes.common import STATE_QOS  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
NS = '/trc'
PERIOD = '0.002'                 # 500 Hz: what the 2-core machine keeps (test_realtime_rig)
BEFORE_S, AFTER_S = 2.0, 1.0
DOMAIN, = lease_domains(1)


class Client(Spinner):
    def __init__(self) -> None:
        self.node = rclpy.create_node('test_recorder_rig')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.states = []
        self.node.create_subscription(JointState, f'{NS}/controller_state',
                                      self.states.append, STATE_QOS)


def _traces(folder: pathlib.Path) -> dict:
    return {p: recording.bag_metadata(p).get(recording.METADATA_NAME, {})
            for p in folder.glob('trace_*.mcap')}


def test_a_stalled_controller_leaves_a_trace_with_its_context(tmp_path):
    out = tmp_path / 'bags'
    out.mkdir()
    procs = Processes(tmp_path, DOMAIN)
    with ros_domain(DOMAIN):
        rclpy.init()
        client = Client()
        try:
            procs.start('driver', [
                '-m', 'hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
                '--params-file', str(CONFIG / 'actuator_sim.yaml'), '-r', f'__ns:={NS}',
                '-p', 'mode:=realtime', '-p', 'stamps:=wall', '-p', 'scenario:=sine',
                '-p', 'stop_at_end:=false', '-p', 'autostart:=true',
                '-p', f'sample_period_s:={PERIOD}'])
            ctrl = procs.start('ctrl', [
                '-m', 'hydraulic_arc.nodes.controller_node', '--ros-args',
                '--params-file', str(CONFIG / 'controller.yaml'),
                '--params-file', str(CONFIG / 'controller_2ms.yaml'), '-r', f'__ns:={NS}',
                '-p', 'autostart:=true', '-p', 'reference_mode:=hold',
                '-p', f'control.sample_period_s:={PERIOD}',
                '-p', 'safety.max_sample_age_s:=0.1'])
            rec = procs.start('recorder', [
                '-m', 'hydraulic_arc.nodes.recorder_node', '--ros-args', '-r', f'__ns:={NS}',
                '-p', f'output_dir:={out}', '-p', 'file_name:=run.mcap',
                '-p', f'sample_period_s:={PERIOD}', '-p', 'trace_on_fault:=true',
                '-p', f'trace_before_s:={BEFORE_S}', '-p', f'trace_after_s:={AFTER_S}'])
            client.spin_until(lambda: len(client.states) > 50, 60.0, 'the controller answering')
            # A start-up on a loaded machine may latch a fault: reset until the controller
            # has answered BEFORE_S + 1 s without one (the context the trace is to hold).
            deadline = time.monotonic() + 60.0
            while True:
                client.call(Trigger, f'{NS}/controller_node/reset_fault', Trigger.Request())
                seen = len(client.states)
                client.spin_for(BEFORE_S + 1.0)
                if all(int(m.position[-1]) == 0 for m in client.states[seen:]):
                    break
                assert time.monotonic() < deadline, 'the controller kept faulting'
            stop_ns = time.time_ns()
            os.kill(ctrl.pid, signal.SIGSTOP)
            time.sleep(0.2)
            os.kill(ctrl.pid, signal.SIGCONT)

            def stall_trace():
                return [(p, m) for p, m in _traces(out).items()
                        if int(m.get('trace_fault_time_ns', 0)) >= stop_ns]
            client.spin_until(stall_trace, 30.0, 'the trace of the stall')
            code, log = procs.stop(rec, signal.SIGINT)
            assert code == 0, log
        finally:
            client.executor.shutdown()
            client.node.destroy_node()
            rclpy.try_shutdown()
            procs.close()
    (trace, meta), = stall_trace()
    # Which bits a stall latches is the controller's decision (overrun, sample_stale,
    # stamp_implausible, sample_period_mismatch, sensor_timeout were seen); each is named.
    assert meta['trace_fault'] not in ('', 'none'), meta['trace_fault']
    assert trace.parent == out and trace.name.startswith('trace_')
    # Named after the first fault of the trace (which bit a stall latches first is the
    # controller's decision: overrun, sample_stale or stamp_implausible were all seen).
    first_names = meta['trace_faults'].split()[0].split(':')[1]
    assert trace.name.endswith(f'_{first_names}.mcap'), (trace.name, meta['trace_faults'])
    # The same provenance as the run's bag (the controller answered the parameter query).
    run_meta = recording.bag_metadata(out / 'run.mcap')[recording.METADATA_NAME]
    assert meta['params'] == run_meta['params'] and meta['controller'] == run_meta['controller']
    fault_ns, end_ns = int(meta['trace_fault_time_ns']), int(meta['trace_end_ns'])
    angle = [m.log_time for _, c, m in rb.read_bag_raw(trace) if c.topic == f'{NS}/angle']
    # BEFORE_S before the fault and AFTER_S after the last fault, to within 50 ms (the
    # driver publishes every 2 ms; the machine may pause it).
    # A trace never overlaps an earlier one: where a fault of the loaded start-up was traced
    # less than BEFORE_S before, this one starts where that one ended.
    start_ns = int(meta['trace_start_ns'])
    earlier = [int(m['trace_end_ns']) for p, m in _traces(out).items() if p != trace
               and int(m['trace_end_ns']) < fault_ns]
    assert start_ns == max([fault_ns - int(BEFORE_S * 1e9)] + [e + 1 for e in earlier])
    assert 0 <= (angle[0] - start_ns) / 1e9 <= 0.05, (start_ns, angle[0])
    assert AFTER_S <= (end_ns - fault_ns) / 1e9 and 0 <= (end_ns - angle[-1]) / 1e9 <= 0.05
    # analyze reads it with the fault marked: the time after the fault is excluded, as
    # faulted, or as not active where the stalled controller answered nothing. The stall
    # begins before the fault latches (at the SIGSTOP), and nothing before the SIGSTOP is
    # excluded (0.3 s of margin: the driver and the recorder on a loaded machine).
    plots = tmp_path / 'plots'
    proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'analyze', str(trace),
                           '--namespace', NS, '--plot', str(plots), '--json'], cwd=ROOT,
                          env=ros_env(DOMAIN), capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads(proc.stdout)
    excluded = metrics['excluded']
    out_s = excluded['faulted_s'] + excluded['inactive_s']
    assert excluded['faulted_samples'] >= 1, excluded
    assert AFTER_S - 0.1 <= out_s <= (end_ns - stop_ns) / 1e9 + 0.3, excluded
    assert (plots / 'overview.png').is_file()
