"""actuator_sim_node's parameters: validation in the on-set callback, effects in post-set.

One node in this process on localhost DDS (domain 78), no other process: what is checked is
that an accepted change reaches the running simulation and a refused one leaves it as it was.
"""

import pathlib
import sys

import pytest

rclpy = pytest.importorskip('rclpy')

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from ros_helpers import lease_domains, ros_domain  # noqa: E402

DOMAIN = lease_domains(1)[0]            # claimed: no other run on this machine has it


@pytest.fixture()
def sim_node():
    from hydraulic_arc.nodes.actuator_sim_node import ActuatorSimNode

    with ros_domain(DOMAIN):
        context = rclpy.Context()
        rclpy.init(context=context)
        node = ActuatorSimNode(context=context)
        try:
            yield node
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)


def test_accepted_changes_reach_the_simulation(sim_node):
    from rclpy.parameter import Parameter

    result, = sim_node.set_parameters([Parameter('command_limit_v', value=5.0)])
    assert result.successful
    assert sim_node.options.command_limit_v == 5.0
    assert sim_node._limit(9.0) == 5.0                 # the new limit is the one applied
    result, = sim_node.set_parameters([Parameter('plant.inertia_kgm2', value=25.0)])
    assert result.successful and sim_node.sim.plant.inertia_kgm2 == 25.0


def test_refused_changes_keep_the_old_values(sim_node):
    from rclpy.parameter import Parameter

    before = sim_node.options
    result, = sim_node.set_parameters([Parameter('sensor.angle_noise_std_rad', value=1e-3)])
    assert not result.successful and 'restart the node' in result.reason
    assert sim_node.get_parameter('sensor.angle_noise_std_rad').value == 0.0
    result, = sim_node.set_parameters([Parameter('command_limit_v', value=-1.0)])
    assert not result.successful                        # out of the descriptor's range
    assert sim_node.options is before and sim_node.options.command_limit_v == 10.0
