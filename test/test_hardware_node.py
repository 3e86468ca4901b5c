"""controller_node with a hardware interface, over real DDS on localhost: the UDP drive in
its own process, the decimated topics, a stopped drive and a stopped controller, the trace;
and a rig's own interface class from outside the package, loaded by name."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ros_helpers import NodeSpinner, Processes, lease_domains, ros_domain  # noqa: E402

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.core.axis import STATE_NAMES  # noqa: E402
from hydraulic_arc.core.safety import Fault  # noqa: E402
from hydraulic_arc.nodes.common import CONTROL_QOS, DIAGNOSTICS_QOS, STATE_QOS  # noqa: E402
from hydraulic_arc.tools import analysis  # noqa: E402
from hydraulic_arc.tools.rigcheck_hardware import free_udp_port  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
NS = '/hw'
DOMAIN, = lease_domains(1)
I_FAULT, I_E = STATE_NAMES.index('fault'), STATE_NAMES.index('e')


def controller_argv(hardware: str, trace_dir: pathlib.Path, *params: str) -> list:
    return ['-m', 'hydraulic_arc.nodes.controller_node', '--ros-args', '-r', f'__ns:={NS}',
            '--params-file', str(CONFIG / 'controller.yaml'),
            '--params-file', str(CONFIG / 'controller_1ms.yaml'),
            '-p', 'control.sample_period_s:=0.001', '-p', 'autostart:=true',
            '-p', 'reference_mode:=hold', '-p', 'safety.sensor_timeout_s:=0.02',
            '-p', f'hardware:={hardware}', '-p', f'trace_dir:={trace_dir}', *params]


class Client(NodeSpinner):
    def __init__(self) -> None:
        node = rclpy.create_node('hw_test', namespace=NS)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        super().__init__(node, executor)
        self.states, self.joints, self.diag = [], [], {}
        node.create_subscription(JointState, 'controller_state', self.states.append, STATE_QOS)
        node.create_subscription(JointState, 'joint_states', self.joints.append, 10)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                 DIAGNOSTICS_QOS)
        self.target = node.create_publisher(Float64, 'target_angle', CONTROL_QOS)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith(f'{NS}/controller_node') or 'axis controller' in status.name:
                self.diag = {kv.key: kv.value for kv in status.values}

    def fault(self) -> int:
        return int(self.states[-1].position[I_FAULT]) if self.states else -1


def test_the_loop_in_the_controller_process_over_a_udp_drive(tmp_path):
    port = free_udp_port()
    procs = Processes(tmp_path, DOMAIN)
    with ros_domain(DOMAIN):
        rclpy.init()
        client = Client()
        try:
            device = procs.start('device', ['-m', 'hydraulic_arc.hardware.udp_device',
                                            '--port', str(port), '--rate', '1000',
                                            '--watchdog-s', '0.02'])
            ctrl = procs.start('ctrl', controller_argv(
                'hydraulic_arc.hardware.udp:UdpAxis', tmp_path,
                '-p', f'hardware_params.device_port:={port}', '-p', 'monitor_period_s:=0.01'))
            # The decimated controller_state, about 100 a second, and no fault.
            client.spin_until(lambda: len(client.states) > 30 and client.fault() == 0, 60.0,
                              'the decimated controller_state')
            n0, t0 = len(client.states), time.monotonic()
            client.spin_for(1.0)
            rate = (len(client.states) - n0) / (time.monotonic() - t0)
            assert 50 <= rate <= 110, rate
            assert client.joints and client.joints[-1].name == ['axis']
            client.target.publish(Float64(data=0.1))
            client.spin_for(1.5)
            assert client.fault() == 0, Processes.output(ctrl)[-2000:]
            assert abs(client.joints[-1].position[0] - 0.1) < 2e-3
            assert client.diag.get('hardware') == 'hydraulic_arc.hardware.udp:UdpAxis'
            assert int(client.diag['cycles']) > 1000
            # The drive stops for 200 ms: the sensor timeout latches and 0 V is written.
            os.kill(device.pid, signal.SIGSTOP)
            stopped_ns = time.time_ns()
            time.sleep(0.2)
            os.kill(device.pid, signal.SIGCONT)
            client.spin_until(lambda: client.fault() > 0, 10.0, 'the fault after the stall')
            assert client.fault() & Fault.SENSOR_TIMEOUT
            # The controller stops for 100 ms: the drive's own watchdog zeroes its valve.
            os.kill(ctrl.pid, signal.SIGSTOP)
            time.sleep(0.1)
            os.kill(ctrl.pid, signal.SIGCONT)
            client.spin_for(0.5)
            stats = json.loads(client.call(Trigger, f'{NS}/controller_node/loop_stats',
                                           Trigger.Request()).message)
            code, log = procs.stop(ctrl, signal.SIGINT)
            assert code == 0, log[-2000:]
            procs.stop(device, signal.SIGTERM)
        finally:
            client.executor.shutdown()
            client.node.destroy_node()
            rclpy.try_shutdown()
            procs.close()
    events = [json.loads(line) for line in Processes.output(device).splitlines()
              if line.startswith('{')]
    trips = [e for e in events if e.get('event') == 'watchdog']
    assert trips and trips[0]['valve_v'] == 0.0 and trips[0]['silent_ms'] >= 20.0
    assert stats['mode'] == 'hardware' and stats['cycles'] > 2000
    # The controller's own stall of 100 ms is an overrun past max_overrun_s (50 ms).
    assert stats['longest_missed'] >= 90
    (trace,) = tmp_path.glob('hardware_*.mcap')
    meta = recording.bag_metadata(trace)
    counts = meta['hydraulic_arc_trace']
    assert meta[recording.METADATA_NAME]['hardware'] == 'hydraulic_arc.hardware.udp:UdpAxis'
    raw = analysis.load_raw(trace)
    commands = raw[f'{NS}/valve_command']
    assert int(counts['lost']) == 0 and int(counts['cycles']) == len(commands.data)
    assert int(counts['cycles']) >= stats['cycles']
    # 0 V written from sensor_timeout_s (+ one cycle) after the stop on, to the end.
    values = np.frombuffer(b''.join(d[4:12] for d in commands.data), dtype='<f8')
    times = np.asarray(commands.log_times_ns)
    after = times > stopped_ns + int(0.022e9)
    assert after.any() and np.all(values[after] == 0.0), values[after][:5]
    assert np.any(values[times < stopped_ns] != 0.0)
    run = analysis.load_run(trace)
    assert run.t.size == int(counts['answered'])


def test_a_rigs_own_interface_class_runs_by_name(tmp_path):
    procs = Processes(tmp_path, DOMAIN)
    test_dir = str(pathlib.Path(__file__).resolve().parent)
    with ros_domain(DOMAIN):
        rclpy.init()
        client = Client()
        try:
            argv = controller_argv('rig_axis:RigAxis', tmp_path,
                                   '-p', 'hardware_params.gain_rad_s_per_v:=0.02',
                                   '-p', 'hardware_params.fail_after:=1500')
            code = (f'import sys; sys.path.insert(0, {test_dir!r}); '
                    'from hydraulic_arc.nodes.controller_node import main; sys.exit(main())')
            ctrl = procs.start('ctrl', ['-c', code, *argv[2:]])
            client.spin_until(lambda: client.diag.get('hardware') == 'rig_axis:RigAxis'
                              and len(client.states) > 5, 60.0, 'the rig class running')
            assert client.fault() == 0
            # Its read raises after 1500 cycles: hardware_error, named, and 0 V.
            client.spin_until(lambda: client.fault() > 0, 20.0, 'hardware_error')
            assert client.fault() & Fault.HARDWARE_ERROR
            history = json.loads(client.call(Trigger, f'{NS}/controller_node/fault_history',
                                             Trigger.Request()).message)
            code, log = procs.stop(ctrl, signal.SIGINT)
            assert code == 0, log[-2000:]
        finally:
            client.executor.shutdown()
            client.node.destroy_node()
            rclpy.try_shutdown()
            procs.close()
    assert 'hardware error: read(): OSError: bus timeout' in log
    first = history['faults'][0] if isinstance(history, dict) else history[0]
    assert 'bus timeout' in json.dumps(first)
