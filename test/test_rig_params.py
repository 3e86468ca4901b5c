"""Real ROS 2 test: the shipped params files apply under a namespace, typos are named.

Issue 8, item 2: files keyed ``controller_node:`` were silently ignored under ``/axis``.
The nodes run as processes on localhost DDS (a domain of this module); the values are read
back through each node's GetParameters service, as ``ros2 param get`` does.
"""

import os
import pathlib
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from ros_helpers import Processes, ros_domain  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
DOMAIN = 100 + os.getpid() % 60


def _get(node, executor, service: str, names: list, timeout_s: float = 30.0) -> list:
    client = node.create_client(GetParameters, service)
    deadline = time.monotonic() + timeout_s
    while not client.service_is_ready():
        assert time.monotonic() < deadline, f'{service} never came up'
        executor.spin_once(timeout_sec=0.05)
    future = client.call_async(GetParameters.Request(names=names))
    while not future.done():
        assert time.monotonic() < deadline, f'{service} did not answer'
        executor.spin_once(timeout_sec=0.05)
    return future.result().values


def test_params_files_apply_in_a_namespace_and_unknown_entries_are_named(tmp_path):
    extra = tmp_path / 'site.yaml'
    # A site file as a user writes one: a changed soft limit, a typo'd gain name, and a plant
    # value for the simulator (the same /** key reaches both nodes).
    extra.write_text('/**:\n  ros__parameters:\n    safety:\n      soft_angle_max_rad: 1.25\n'
                     '    control:\n      ks_1: 5000.0\n')
    sim_extra = tmp_path / 'plant.yaml'
    sim_extra.write_text('/**:\n  ros__parameters:\n    plant:\n      inertia_kgm2: 31.5\n')
    procs = Processes(tmp_path, DOMAIN)
    try:
        ctrl = procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node', '--ros-args',
                                    '-r', '__ns:=/axis',
                                    '--params-file', str(CONFIG / 'controller.yaml'),
                                    '--params-file', str(extra)])
        procs.start('sim', ['-m', 'hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
                            '-r', '__ns:=/axis', '-p', 'autostart:=false',
                            '--params-file', str(CONFIG / 'actuator_sim.yaml'),
                            '--params-file', str(sim_extra)])
        with ros_domain(DOMAIN):
            rclpy.init()
            try:
                node = rclpy.create_node('test_rig_params')
                executor = SingleThreadedExecutor()
                executor.add_node(node)
                ks1, soft, limit = _get(node, executor, '/axis/controller_node/get_parameters',
                                        ['control.ks1', 'safety.soft_angle_max_rad',
                                         'safety.soft_angle_min_rad'])
                inertia, = _get(node, executor, '/axis/actuator_sim_node/get_parameters',
                                ['plant.inertia_kgm2'])
                node.destroy_node()
            finally:
                rclpy.try_shutdown()
        # 6000 is controller.yaml's tuned gain; the paper's default (400) means ignored.
        assert ks1.double_value == 6000.0
        assert soft.double_value == 1.25 and limit.double_value == -3.0
        assert inertia.double_value == 31.5
        deadline = time.monotonic() + 10.0
        while 'control.ks_1' not in procs.output(ctrl) and time.monotonic() < deadline:
            time.sleep(0.1)
        log = procs.output(ctrl)
        warning = [line for line in log.splitlines() if 'match no parameter' in line]
        # The one entry that matches no declared parameter is named, nothing else is.
        assert len(warning) == 1 and 'control.ks_1' in warning[0], log
        assert '/axis/controller_node' in warning[0]
    finally:
        procs.close()
