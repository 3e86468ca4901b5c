"""Shared fixtures: the repository on sys.path and the shipped configuration; the markers.

Marker ``ros``: a test that needs rclpy (a module that skips itself without it, or a test
that imports rclpy, starts nodes or uses ``ros_helpers``). ``pytest -m "not ros" test``
runs the pure tiers alone: the core, the bags and the tools without ROS.
"""

import inspect
import pathlib
import re
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hydraulic_arc.core.setup_config import load_plant, load_setup  # noqa: E402


@pytest.fixture(scope='session')
def plant_params():
    """Return the Section 4 plant of config/actuator_sim.yaml."""
    return load_plant()[0]


@pytest.fixture(scope='session')
def setup_for():
    """Return a function (scenario, controller, gains) -> RunSetup."""
    return load_setup


#: A module that skips itself without rclpy, at its top level.
_ROS_MODULE = re.compile(r"^\w*\s*=?\s*pytest\.importorskip\('rclpy", re.MULTILINE)
#: A test that needs rclpy by its own code.
_ROS_TEST = re.compile(r"importorskip\('rclpy|import rclpy|from rclpy|ros_helpers|Processes\(")


def pytest_configure(config):
    config.addinivalue_line('markers', 'ros: needs rclpy (ROS 2 wheels or a Jazzy install); '
                            'DDS, where started, on loopback')
    config.addinivalue_line('markers', 'realtime: runs a loop on real deadlines (the '
                            'in-process control thread, the UDP drive): it needs the CPU '
                            'when its deadlines come, not a starved or idle-class share')


def pytest_collection_modifyitems(config, items):
    """Mark the tests that need rclpy ``ros``."""
    modules: dict = {}
    for item in items:
        module = getattr(item, 'module', None)
        if module is None:
            continue
        if module not in modules:
            try:
                modules[module] = bool(_ROS_MODULE.search(inspect.getsource(module)))
            except (OSError, TypeError):
                modules[module] = False
        ros = modules[module]
        if not ros:
            try:
                ros = bool(_ROS_TEST.search(inspect.getsource(item.function)))
            except (OSError, TypeError):
                ros = False
        if ros:
            item.add_marker(pytest.mark.ros)
