"""Shared fixtures: the repository on sys.path and the shipped configuration."""

import pathlib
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
