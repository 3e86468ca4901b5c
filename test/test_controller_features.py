"""controller_node's overspeed fault and fault history, over real DDS.

A controller_node process is fed samples by this test's node, as in
test_controller_abuse.py. Every process runs on ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
with a domain id of 90-99 leased for this module, and every process started is stopped
(:class:`ros_helpers.Processes`).
"""

import json
import math
import pathlib

import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Bool, Float64  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from hydraulic_arc.core.axis import I_FAULT, STATE_NAMES  # noqa: E402
from hydraulic_arc.core.safety import Fault  # noqa: E402
from hydraulic_arc.nodes.common import (CONTROL_QOS, DIAGNOSTICS_QOS,  # noqa: E402
                                        STATE_QOS, ns_to_stamp)

import ros_helpers  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOMAIN = ros_helpers.lease_domains(1, range(90, 100))[0]
PERIOD_NS = 200_000
I_U = STATE_NAMES.index('u')
# The test's stamps start in 1970, not on this host's clock: no sample-age check; a long
# timeout, since the test publishes samples one by one.
BASE = ['-m', 'hydraulic_arc.nodes.controller_node', '--ros-args',
        '--params-file', str(ROOT / 'config' / 'controller.yaml'),
        '-p', 'safety.sensor_timeout_s:=2.0', '-p', 'safety.max_sample_age_s:=0.0',
        '-p', 'safety.overspeed_rad_s:=2.0', '-p', 'autostart:=true',
        '-r', 'angle:=joint_states', '-r', 'velocity:=joint_states']


class Rig(ros_helpers.Spinner):
    """The test's side of one controller in namespace ``ns``: samples in, answers out."""

    def __init__(self, node, executor, ns: str) -> None:
        self.node, self.executor, self.ns = node, executor, ns
        self.states, self.commands, self.diags, self.enable = [], [], [], []
        node.create_subscription(JointState, f'{ns}/controller_state', self.states.append,
                                 STATE_QOS)
        node.create_subscription(Float64, f'{ns}/valve_command',
                                 lambda m: self.commands.append(m.data), CONTROL_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append,
                                 DIAGNOSTICS_QOS)
        node.create_subscription(Bool, f'{ns}/valve_enable',
                                 lambda m: self.enable.append(m.data),
                                 QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.joint = node.create_publisher(JointState, f'{ns}/joint_states', CONTROL_QOS)
        self.pressure = node.create_publisher(FluidPressure, f'{ns}/load_pressure',
                                              CONTROL_QOS)
        self.stamp_ns = 10 ** 9

    def trigger(self, name: str):
        """Call the controller's Trigger service ``name``."""
        return self.call(Trigger, f'{self.ns}/controller_node/{name}', Trigger.Request())

    def transition(self, transition_id: int) -> bool:
        return self.change_state(f'{self.ns}/controller_node', transition_id)

    def wait_ready(self) -> None:
        self.spin_until(lambda: self.joint.get_subscription_count() >= 1
                        and self.pressure.get_subscription_count() >= 1, 30.0,
                        'sensor subscriptions')
        self.wait_controller_matched()
        self.spin_until(lambda: self.enable and self.enable[-1], 10.0, 'valve_enable true')

    def sample(self, theta: float, omega: float = 0.0, p_l: float = 0.0):
        """Publish the next sample; return the controller_state answering it."""
        self.stamp_ns += PERIOD_NS
        stamp = ns_to_stamp(self.stamp_ns)
        js = JointState(name=['axis'], position=[theta], velocity=[omega])
        js.header.stamp = stamp
        msg = FluidPressure(fluid_pressure=p_l)
        msg.header.stamp = stamp
        n = len(self.states)
        self.joint.publish(js)
        self.pressure.publish(msg)
        self.spin_until(lambda: len(self.states) > n, 5.0, 'controller_state')
        return self.states[-1]

    def history(self) -> dict:
        result = self.trigger('fault_history')
        assert result.success
        return json.loads(result.message)


@pytest.fixture(scope='module')
def ros():
    with ros_helpers.ros_domain(DOMAIN):
        rclpy.init()
        node = rclpy.create_node('features_test')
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


def start(procs, ros, ns: str, *params: str) -> Rig:
    argv = BASE + ['-r', f'__ns:=/{ns}']
    for p in params:
        argv += ['-p', p]
    procs.start(ns, argv)
    rig = Rig(*ros, f'/{ns}')
    rig.wait_ready()
    return rig


def fault(state) -> ros_helpers.FaultCode:
    return ros_helpers.state_fault(state, I_FAULT)


def test_overspeed_latches_zero_volts_and_valve_enable_false(ros, procs):
    rig = start(procs, ros, 'speed', 'valve_offset:=0.25')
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
    result = rig.trigger('reset_fault')
    assert not result.success and 'overspeed' in result.message, result.message
    rig.sample(-0.002, omega=0.5)
    result = rig.trigger('reset_fault')
    assert result.success, result.message
    rig.spin_until(lambda: rig.enable and rig.enable[-1], 5.0, 'valve_enable true again')
    assert fault(rig.sample(-0.002)) == 0


def test_fault_history_lists_the_faults_in_order_and_survives_reset_and_reactivation(ros, procs):
    rig = start(procs, ros, 'history')
    assert rig.history()['faults'] == []
    rig.sample(0.0)
    rig.sample(0.001, omega=3.0)                           # overspeed
    rig.sample(0.001)
    assert rig.trigger('reset_fault').success
    rig.sample(0.001)
    rig.sample(math.nan)                                   # sensor implausible
    rig.sample(0.001)
    assert rig.trigger('reset_fault').success
    answer = rig.history()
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
    faults = rig.history()['faults']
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
