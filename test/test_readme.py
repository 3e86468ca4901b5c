"""The README's parameter tables are the ones the parameter metadata generates."""

import pathlib

import pytest

from hydraulic_arc.core.params import ControllerParams, PlantParams, SensorParams
from hydraulic_arc.core.safety import SafetyParams, markdown_table, parameter_table

README = (pathlib.Path(__file__).resolve().parent.parent / 'README.md').read_text()


@pytest.mark.parametrize('cls, prefix', [(ControllerParams, 'control.'),
                                         (SafetyParams, 'safety.'),
                                         (PlantParams, 'plant.'),
                                         (SensorParams, 'sensor.')])
def test_parameter_table_in_readme_is_current(cls, prefix):
    assert markdown_table(parameter_table(cls, prefix)) in README


def test_node_option_tables_in_readme_are_current():
    pytest.importorskip('rclpy')
    from hydraulic_arc.nodes.actuator_sim_node import ActuatorSimOptions
    from hydraulic_arc.nodes.controller_node import ControllerNodeOptions

    for cls in (ActuatorSimOptions, ControllerNodeOptions):
        assert markdown_table(parameter_table(cls)) in README
