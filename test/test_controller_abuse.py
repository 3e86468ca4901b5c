"""controller_node under abuse, over real DDS: lifecycle requests, stamps, a second
commander, a duplicate name, bad start-up parameters, and the rig adapters.

Every test runs on ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` with this module's own
domain id and stops every process it starts (:class:`ros_helpers.Processes`).
"""

import json
import math
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import GetState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Bool, Float64, Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from hydraulic_arc.core.axis import I_FAULT, STATE_NAMES  # noqa: E402
from hydraulic_arc.core.safety import Fault  # noqa: E402
from hydraulic_arc.nodes.common import (CONTROL_QOS, DIAGNOSTICS_QOS,  # noqa: E402
                                        STATE_QOS, ns_to_stamp)

import ros_helpers  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
DOMAIN = ros_helpers.lease_domains(1)[0]    # claimed: no other run on this machine has it
PERIOD_NS = 200_000
I_U = STATE_NAMES.index('u')
I_YD = STATE_NAMES.index('yd')
# The test's stamps start in 1970, not on this host's clock: no sample-age check.
BASE = ['-m', 'hydraulic_arc.nodes.controller_node', '--ros-args',
        '--params-file', str(CONFIG / 'controller.yaml'),
        '-p', 'safety.sensor_timeout_s:=2.0', '-p', 'safety.max_sample_age_s:=0.0']


class Axis(ros_helpers.Spinner):
    """The test's view of one controller in namespace ``ns``: sensors in, answers out."""

    def __init__(self, node, executor, ns: str, sensor_qos=CONTROL_QOS,
                 chambers: bool = False, multi: bool = False, separate: bool = False) -> None:
        self.node, self.executor, self.ns = node, executor, ns
        self.states, self.commands, self.diags, self.enable = [], [], [], []
        node.create_subscription(JointState, f'{ns}/controller_state', self.states.append,
                                 STATE_QOS)
        node.create_subscription(Float64MultiArray if multi else Float64,
                                 f'{ns}/valve_command',
                                 lambda m: self.commands.append(m.data), CONTROL_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append,
                                 DIAGNOSTICS_QOS)
        node.create_subscription(Bool, f'{ns}/valve_enable',
                                 lambda m: self.enable.append(m.data),
                                 QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.joint = node.create_publisher(JointState, f'{ns}/angle' if separate
                                           else f'{ns}/joint_states', sensor_qos)
        self.velocity = (node.create_publisher(JointState, f'{ns}/velocity', sensor_qos)
                         if separate else None)
        names = ('pressure_a', 'pressure_b') if chambers else ('load_pressure',)
        self.pressures = [node.create_publisher(FluidPressure, f'{ns}/{n}', sensor_qos)
                          for n in names]
        self.ns_stamp = 10 ** 9
        self.resend = sensor_qos is not CONTROL_QOS

    def call(self, srv_type, name: str, request, timeout: float = 20.0, retry_s: float = 2.0):
        """Call ``name`` of this axis's controller (a full name passes through as it is)."""
        full = name if name.startswith('/') else f'{self.ns}/controller_node/{name}'
        return super().call(srv_type, full, request, timeout, retry_s)

    def transition(self, transition_id: int) -> bool:
        return self.change_state(f'{self.ns}/controller_node', transition_id)

    def lifecycle_state(self) -> str:
        return self.call(GetState, 'get_state', GetState.Request()).current_state.label

    def wait_ready(self) -> None:
        self.spin_until(lambda: self.joint.get_subscription_count() >= 1
                        and all(p.get_subscription_count() for p in self.pressures),
                        30.0, 'sensor subscriptions')
        self.spin_for(0.3)

    def sample(self, theta: float, omega: float = 0.0, pressures=(0.0,), names=('axis',),
               stamp_ns: int | None = None, wait: bool = True):
        """Publish one sample (next stamp unless given); return the state answering it."""
        if stamp_ns is None:
            self.ns_stamp += PERIOD_NS
            stamp_ns = self.ns_stamp
        stamp = ns_to_stamp(stamp_ns)
        js = JointState(name=list(names), position=[theta] * len(names),
                        velocity=[omega] * len(names))
        js.header.stamp = stamp
        n = len(self.states)
        self.joint.publish(js)
        if self.velocity is not None:
            self.velocity.publish(js)
        for pub, value in zip(self.pressures, pressures):
            msg = FluidPressure(fluid_pressure=value)
            msg.header.stamp = stamp
            pub.publish(msg)
        if not wait:
            return None
        deadline = time.monotonic() + 5.0
        resend_at = time.monotonic() + 0.3
        while len(self.states) <= n:
            assert time.monotonic() < deadline, 'timed out waiting for controller_state'
            # Until the answer is here, not a fixed 0.3 s per sample (that made the 250
            # samples of the hold test take 81 s).
            self.executor.spin_once(timeout_sec=0.01)
            if len(self.states) <= n and self.resend and time.monotonic() > resend_at:
                resend_at = time.monotonic() + 0.3
                # Best effort may lose a message: send the same sample again (a sample
                # that was answered already is not answered twice).
                self.joint.publish(js)
                for pub, value in zip(self.pressures, pressures):
                    msg = FluidPressure(fluid_pressure=value)
                    msg.header.stamp = stamp
                    pub.publish(msg)
        return self.states[-1]

    def diag(self):
        for array in reversed(self.diags):
            for status in array.status:
                if status.name.startswith('controller_node'):
                    return status
        return None


@pytest.fixture(scope='module')
def ros():
    with ros_helpers.ros_domain(DOMAIN):
        rclpy.init()
        node = rclpy.create_node('abuse_test')
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        yield node, executor
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def procs(tmp_path):
    p = ros_helpers.Processes(tmp_path, DOMAIN)
    yield p
    p.close()


def start(procs, ros, ns: str, *params: str, extra=(), **axis_kw) -> Axis:
    argv = BASE + list(extra) + ['-r', f'__ns:=/{ns}']
    if not axis_kw.get('separate'):
        argv += ['-r', 'angle:=joint_states', '-r', 'velocity:=joint_states']
    for p in params:
        argv += ['-p', p]
    procs.start(ns, argv)
    return Axis(*ros, f'/{ns}', **axis_kw)


def fault(state) -> ros_helpers.FaultCode:
    """The state's fault code; a failed assertion on it names the bits and the stamp."""
    return ros_helpers.state_fault(state, I_FAULT)


def test_invalid_lifecycle_transitions_answer_false_and_the_node_keeps_running(ros, procs):
    axis = start(procs, ros, 'life')
    assert axis.lifecycle_state() == 'unconfigured'
    assert axis.transition(Transition.TRANSITION_CONFIGURE)
    for _ in range(2):                                   # deactivate while inactive, twice
        assert not axis.transition(Transition.TRANSITION_DEACTIVATE)
    assert axis.lifecycle_state() == 'inactive'
    assert axis.transition(Transition.TRANSITION_ACTIVATE)
    assert not axis.transition(Transition.TRANSITION_CONFIGURE)   # configure while active
    assert not axis.transition(Transition.TRANSITION_ACTIVATE)    # activate while active
    assert axis.lifecycle_state() == 'active'
    axis.wait_ready()
    axis.sample(0.0)
    state = axis.sample(-0.002)                      # still controlling: behind, drive up
    assert fault(state) == 0 and state.position[I_U] > 0.0
    assert procs._started[0][0].poll() is None       # the process is alive


@pytest.mark.parametrize('value', ['-5.0', '.nan', 'abc'])
def test_bad_start_up_parameter_is_one_line_without_traceback(tmp_path, value):
    # No params file: one keyed '/**' that sets control.k1 wins over -p (rcl's merge order).
    out = subprocess.run([sys.executable, '-m', 'hydraulic_arc.nodes.controller_node',
                          '--ros-args', '-p', f'control.k1:={value}'],
                         capture_output=True, text=True, timeout=60, cwd=ROOT,
                         env=ros_helpers.ros_env(DOMAIN))
    text = out.stdout + out.stderr
    assert out.returncode != 0
    assert 'Traceback' not in text
    errors = [line for line in text.splitlines() if line.startswith('error:')]
    assert len(errors) == 1 and "'control.k1'" in errors[0], text


def test_hold_on_activation_enable_and_target_move(ros, procs):
    axis = start(procs, ros, 'hold', 'autostart:=true')
    axis.wait_ready()
    axis.spin_until(lambda: axis.enable and axis.enable[-1], 10.0, 'valve_enable true')
    states = [axis.sample(0.2) for _ in range(50)]
    assert all(s.position[I_YD] == 0.2 for s in states)         # holds the measured angle
    assert all(abs(s.position[I_U]) < 0.1 for s in states)       # no motion commanded
    pub = ros[0].create_publisher(Float64, '/hold/target_angle', CONTROL_QOS)
    axis.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0, 'target sub')
    pub.publish(Float64(data=0.25))
    axis.spin_for(0.3)
    states = [axis.sample(0.2) for _ in range(200)]
    assert 0.2 < states[-1].position[I_YD] < 0.25                 # moving, jerk-limited
    axis.sample(math.nan)
    axis.spin_until(lambda: axis.enable and not axis.enable[-1], 10.0, 'valve_enable false')
    # A target while faulted is refused with a warning, after the accepted one was logged
    # at info: rclpy 7.1 raises "Logger severity cannot be changed between calls" when one
    # line is logged at both severities, and the node dies of it.
    proc = procs._started[0][0]
    pub.publish(Float64(data=0.1))
    axis.spin_until(lambda: 'target_angle ignored' in procs.output(proc), 10.0,
                    'target refused')
    axis.spin_for(0.3)
    assert proc.poll() is None, procs.output(proc)[-2000:]
    # A best-effort driver against the reliable default: a warning names the topic.
    ros[0].create_publisher(FluidPressure, '/hold/load_pressure',
                            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    axis.spin_until(lambda: '/hold/load_pressure: a publisher offers a QoS'
                    in procs.output(proc), 10.0, 'incompatible QoS warning')


def test_shutdown_after_a_planned_move_leaks_no_ruckig_object(ros, procs):
    """SIGINT after a target move (ruckig plans it) exits cleanly, without nanobind's
    "leaked" report of ruckig objects still alive when the interpreter shut down."""
    axis = start(procs, ros, 'quiet', 'autostart:=true')
    axis.wait_ready()
    axis.spin_until(lambda: axis.enable and axis.enable[-1], 10.0, 'valve_enable true')
    states = [axis.sample(0.2) for _ in range(50)]
    pub = ros[0].create_publisher(Float64, '/quiet/target_angle', CONTROL_QOS)
    axis.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0, 'target sub')
    pub.publish(Float64(data=0.25))
    axis.spin_for(0.3)
    states = [axis.sample(0.2) for _ in range(200)]
    assert 0.2 < states[-1].position[I_YD] < 0.25, states[-1]     # the planned move runs
    proc = procs._started[0][0]
    code, output = procs.stop(proc, signal.SIGINT)
    assert code is not None, output[-2000:]
    assert 'moving to 0.25 rad' in output                         # ruckig planned it
    leaks = [line for line in output.splitlines() if 'nanobind' in line and 'leak' in line]
    assert leaks == [], '\n'.join(leaks[:5])


def test_future_stamp_faults_without_blocking_and_reset_resynchronises(ros, procs):
    axis = start(procs, ros, 'stamp', 'autostart:=true')
    axis.wait_ready()
    for _ in range(3):
        assert fault(axis.sample(0.0)) == 0
    state = axis.sample(0.0, stamp_ns=axis.ns_stamp + 3600 * 10 ** 9)    # 1 h ahead
    assert fault(state) & Fault.STAMP_IMPLAUSIBLE and state.position[I_U] == 0.0
    assert axis.commands[-1] == 0.0
    state = axis.sample(0.0)                         # real samples still answered
    assert fault(state) & Fault.STAMP_IMPLAUSIBLE
    axis.spin_until(lambda: axis.diag() is not None and 'stamp implausible'
                    in axis.diag().message, 5.0, 'stamp diagnostics')
    axis.sample(0.0)
    result = axis.call(Trigger, 'reset_fault', Trigger.Request())
    assert result.success, result.message
    assert fault(axis.sample(0.0)) == 0
    state = axis.sample(-0.002)
    assert fault(state) == 0 and state.position[I_U] > 0.0


def test_second_commander_faults_and_names_the_node(ros, procs):
    axis = start(procs, ros, 'foreign', 'autostart:=true')
    axis.wait_ready()
    axis.sample(0.0)
    # The command publisher offers a deadline and a liveliness lease for drivers to watch.
    # Its node's name comes with discovery, after the endpoint: wait for it (the answer to a
    # sample can come first; the name reads _NODE_NAME_UNKNOWN_ until then).
    axis.spin_until(lambda: [i.node_name for i in ros[0].get_publishers_info_by_topic(
        '/foreign/valve_command')] == ['controller_node'], 10.0, 'the publisher named')
    infos = ros[0].get_publishers_info_by_topic('/foreign/valve_command')
    assert len(infos) == 1 and infos[0].node_name == 'controller_node'
    assert infos[0].qos_profile.deadline.nanoseconds == 50_000_000
    assert infos[0].qos_profile.liveliness_lease_duration.nanoseconds == 500_000_000
    other = ros[0].create_publisher(Float64, '/foreign/valve_command', CONTROL_QOS)
    axis.spin_until(lambda: axis.diag() is not None and 'another publisher'
                    in axis.diag().message, 10.0, 'foreign commander diagnostics')
    assert '/abuse_test' in axis.diag().message
    state = axis.sample(-0.002)
    assert fault(state) & Fault.FOREIGN_COMMANDER and state.position[I_U] == 0.0
    assert not axis.call(Trigger, 'reset_fault', Trigger.Request()).success
    ros[0].destroy_publisher(other)
    # The graph check runs every 0.5 s; the publisher's removal takes its time to be seen.
    deadline = time.monotonic() + 20.0
    while True:
        axis.spin_for(0.5)
        axis.sample(0.0)
        result = axis.call(Trigger, 'reset_fault', Trigger.Request())
        if result.success or time.monotonic() > deadline:
            break
        assert 'another publisher' in result.message, result.message
    assert result.success, result.message


def test_second_node_of_the_same_name_refuses_to_start(ros, procs):
    first = start(procs, ros, 'dup')
    first.lifecycle_state()                          # the first is up and discovered
    second = procs.start('dup2', BASE + ['-r', '__ns:=/dup'])
    code, text = procs.wait(second, 30.0)
    assert 'Traceback' not in text
    if code is None:
        # A second controller refuses to start, or faults. Where discovery of the first outlasts
        # the second's start-up look (a loaded machine), the second comes up and each sees
        # the other's command publisher: a latched foreign_commander fault (0 V) naming it.
        assert 'another publisher on the valve command topic: /dup/controller_node' in text
    else:
        assert code != 0, text
        errors = [line for line in text.splitlines() if line.startswith('error:')]
        assert len(errors) == 1 and 'another node named /dup/controller_node' in errors[0]
    assert first.lifecycle_state() == 'unconfigured'         # the first runs on


def test_rig_adapters_joint_name_chambers_best_effort_multiarray(ros, procs):
    best = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    axis = start(procs, ros, 'rig', 'autostart:=true', 'joint_name:=vane',
                 'pressure_source:=chambers', 'sensor_qos:=best_effort',
                 'velocity_source:=angle_message', 'valve_message:=float64_multi_array',
                 'valve_offset:=0.5', 'valve_invert:=true',
                 sensor_qos=best, chambers=True, multi=True)
    axis.wait_ready()
    names = ('other', 'vane')
    axis.sample(0.0, pressures=(10e6, 10e6), names=names)
    state = axis.sample(-0.002, pressures=(10e6, 10e6), names=names)
    assert fault(state) == 0 and state.position[I_U] > 0.0
    sent = 0.5 - state.position[I_U]                      # offset 0.5, inverted, scale 1
    axis.spin_until(lambda: axis.commands and len(axis.commands[-1]) == 1
                    and abs(axis.commands[-1][0] - sent) < 1e-12, 5.0, 'adapted command')
    state = axis.sample(-0.002, pressures=(10e6, 10e6), names=('other',))
    assert fault(state) & Fault.JOINT_MISSING and state.position[I_U] == 0.0
    axis.spin_until(lambda: axis.diag() is not None and "'vane'" in axis.diag().message,
                    5.0, 'joint diagnostics')


def test_replay_reproduces_a_recorded_run_with_faults(ros, procs, tmp_path):
    """controller_node recorded by recorder_node: implausible samples, a 1 h stamp, resets."""
    from hydraulic_arc.tools import analysis, replay

    params = tmp_path / 'limits.yaml'
    # The tuned gains and these limits for any namespace ('/**'), for node and replay alike.
    from hydraulic_arc.core.params import node_params
    control = {k: v for k, v in node_params(CONFIG / 'controller.yaml', 'controller_node').items()
               if k.startswith('control.')}
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        **control, 'safety.sensor_timeout_s': 2.0, 'safety.command_ramp_s': 0.0}}}))
    axis = start(procs, ros, 'rec', 'autostart:=true', extra=['--params-file', str(params)],
                 separate=True)
    topics = "['angle','velocity','load_pressure','valve_command','controller_state']"
    recorder = procs.start('recorder', ['-m', 'hydraulic_arc.nodes.recorder_node',
                                        '--ros-args', '-r', '__ns:=/rec',
                                        '-p', f'output_dir:={tmp_path}',
                                        '-p', 'file_name:=faults.mcap',
                                        '-p', f'topics:={topics}'])
    axis.spin_until(lambda: axis.joint.get_subscription_count() >= 2
                    and axis.pressures[0].get_subscription_count() >= 2, 30.0, 'recorder')
    axis.spin_for(0.5)
    reset = lambda: axis.call(Trigger, 'reset_fault', Trigger.Request())  # noqa: E731
    theta = [1e-4 * math.sin(0.05 * i) for i in range(200)]
    for i, th in enumerate(theta):
        if i == 60:
            axis.sample(math.nan)                                  # sensor implausible
        if i == 100:
            assert reset().success
        if i == 140:
            axis.sample(th, stamp_ns=axis.ns_stamp + 3600 * 10 ** 9)   # stamp 1 h ahead
        if i == 170:
            assert reset().success
        axis.sample(th, omega=1e-3)
    axis.spin_for(1.0)
    code, text = procs.stop(recorder)
    assert code == 0, text
    run = analysis.load_run(tmp_path / 'faults.mcap', '/rec/')
    assert run.stamps_ns.size == 202
    control, limits, source, safety_source = replay.replay_params(run, 'arcv', None, params)
    result = replay.replay_run(run, control, limits)
    report = replay.summary(run, result, control, source, safety_source)
    assert report['fault_samples_recorded'] > 50               # the faults are in the bag
    assert report['fault_mismatch_samples'] == 0, report       # replayed at the same samples
    assert report['resets_replayed'] == 2
    assert report['command_max_abs_difference_v'] <= 1e-9, report


# -- the overspeed fault and the fault history ------------------------------------------------
def start_featured(procs, ros, ns: str, *params: str) -> Axis:
    """A controller with the overspeed at 2 rad/s, active and enabled."""
    axis = start(procs, ros, ns, 'autostart:=true', 'safety.overspeed_rad_s:=2.0', *params)
    axis.wait_ready()
    axis.wait_controller_matched()
    axis.spin_until(lambda: axis.enable and axis.enable[-1], 10.0, 'valve_enable true')
    return axis


def fault_history(axis: Axis) -> dict:
    """The controller's ``~/fault_history`` answer."""
    result = axis.call(Trigger, 'fault_history', Trigger.Request())
    assert result.success
    return json.loads(result.message)


def test_overspeed_latches_zero_volts_and_valve_enable_false(ros, procs):
    rig = start_featured(procs, ros, 'speed', 'valve_offset:=0.25')
    rig.sample(0.0)
    state = rig.sample(-0.002, omega=1.9)                  # below the speed: controlling
    assert fault(state) == 0 and state.position[I_U] != 0.0
    state = rig.sample(-0.002, omega=2.5)
    assert fault(state) == Fault.OVERSPEED and state.position[I_U] == 0.0
    # 0 V is the offset, exactly (the valve adapter's stop, no slew, no compensation).
    rig.spin_until(lambda: rig.commands and rig.commands[-1] == 0.25, 5.0, '0 V sent')
    rig.spin_until(lambda: rig.enable and not rig.enable[-1], 5.0, 'valve_enable false')
    state = rig.sample(-0.002, omega=0.5)                  # latched: still 0 V
    assert fault(state) == Fault.OVERSPEED and state.position[I_U] == 0.0
    rig.sample(-0.002, omega=2.5)
    result = rig.call(Trigger, 'reset_fault', Trigger.Request())
    assert not result.success and 'overspeed' in result.message, result.message
    rig.sample(-0.002, omega=0.5)
    result = rig.call(Trigger, 'reset_fault', Trigger.Request())
    assert result.success, result.message
    rig.spin_until(lambda: rig.enable and rig.enable[-1], 5.0, 'valve_enable true again')
    assert fault(rig.sample(-0.002)) == 0


def test_fault_history_lists_the_faults_in_order_and_survives_reset_and_reactivation(ros, procs):
    rig = start_featured(procs, ros, 'history')
    assert fault_history(rig)['faults'] == []
    rig.sample(0.0)
    rig.sample(0.001, omega=3.0)                           # overspeed
    rig.sample(0.001)
    assert rig.call(Trigger, 'reset_fault', Trigger.Request()).success
    rig.sample(0.001)
    rig.sample(math.nan)                                   # sensor implausible
    rig.sample(0.001)
    assert rig.call(Trigger, 'reset_fault', Trigger.Request()).success
    answer = fault_history(rig)
    assert answer['capacity'] == 8 and answer['total'] == 2
    first, second = answer['faults']
    assert first['names'] == 'overspeed' and first['bits'] == 1024
    assert first['omega_rad_s'] == 3.0 and first['theta_rad'] == 0.001
    assert first['stamp_ns'] == 10 ** 9 + 2 * PERIOD_NS
    assert second['names'] == 'sensor_implausible' and second['theta_rad'] is None
    assert second['stamp_ns'] == 10 ** 9 + 5 * PERIOD_NS
    assert [f['cleared_by'] for f in answer['faults']] == ['reset_fault'] * 2
    assert first['time_s'] <= first['cleared_s'] <= second['time_s'] <= second['cleared_s']
    # A third fault, cleared by a deactivate/activate: the history keeps all three.
    rig.sample(0.001, omega=-2.5)
    assert rig.transition(Transition.TRANSITION_DEACTIVATE)
    assert rig.transition(Transition.TRANSITION_ACTIVATE)
    faults = fault_history(rig)['faults']
    assert [f['names'] for f in faults] == ['overspeed', 'sensor_implausible', 'overspeed']
    assert faults[2]['omega_rad_s'] == -2.5 and faults[2]['cleared_by'] == 'activate'
    assert faults[:2] == answer['faults']
    # /diagnostics carries the same list.
    rig.diags.clear()

    def diagnosed():
        for array in rig.diags:
            for status in array.status:
                if status.name == 'controller_node: axis controller':
                    values = {kv.key: kv.value for kv in status.values}
                    return json.loads(values['fault_history'])
        return None
    rig.spin_until(lambda: diagnosed() is not None, 5.0, 'diagnostics')
    assert diagnosed() == faults
