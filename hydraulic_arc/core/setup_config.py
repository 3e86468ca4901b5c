"""Load a complete run set-up (plant, sensors, controller, scenario) from ``config/``.

The files are ROS 2 params files, the same the nodes load:
``actuator_sim.yaml`` (node ``actuator_sim_node``: ``plant.*``, ``sensor.*``),
``controller.yaml`` / ``controller_paper_gains.yaml`` (node ``controller_node``:
``control.*``) and ``scenarios.yaml`` (``/**``: ``scenarios.<name>.*``).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any, Mapping

from hydraulic_arc.core.params import (CONFIG_DIR, ConfigError, ControllerParams, PlantParams,
                                  ScenarioParams, SensorParams, node_params, subtree)

SCENARIOS = ('sine', 'sine_dist', 'fast_sine', 'fast_sine_dist', 'p2p', 'p2p_dist')
#: The identification excitations beside the paper's six (README, "Commissioning"); the first
#: is a reference any controller tracks (nodes included), the second runs open loop (simulate).
EXCITE_SCENARIOS = ('excite', 'excite_valve')
CONTROLLERS = ('arcv', 'dcarc', 'pid')
GAIN_SETS = {'tuned': 'controller.yaml', 'paper': 'controller_paper_gains.yaml'}


@dataclasses.dataclass(frozen=True)
class RunSetup:
    """Everything one closed-loop run needs."""

    scenario_name: str
    scenario: ScenarioParams
    controller: ControllerParams
    plant: PlantParams
    sensor: SensorParams


def _config_path(config_dir: pathlib.Path, name: str) -> pathlib.Path:
    path = config_dir / name
    if not path.is_file():
        raise ConfigError(f'{path}: no such configuration file')
    return path


def load_scenarios(config_dir: pathlib.Path = CONFIG_DIR) -> dict[str, ScenarioParams]:
    """Return every scenario defined in ``scenarios.yaml``."""
    path = _config_path(config_dir, 'scenarios.yaml')
    flat = subtree(node_params(path, '/**'), 'scenarios')
    names = sorted({key.split('.', 1)[0] for key in flat})
    return {name: ScenarioParams.from_mapping(subtree(flat, name),
                                              f'{path}: scenarios.{name}')
            for name in names}


def load_scenario(name: str, config_dir: pathlib.Path = CONFIG_DIR) -> ScenarioParams:
    """Return one scenario by name.

    :raises ConfigError: for an unknown name, listing the known ones.
    """
    scenarios = load_scenarios(config_dir)
    if name not in scenarios:
        raise ConfigError(f"unknown scenario '{name}' (known: {', '.join(scenarios)})")
    return scenarios[name]


def load_controller(controller: str, gains: str = 'tuned',
                    config_dir: pathlib.Path = CONFIG_DIR,
                    overrides: Mapping[str, Any] | None = None,
                    params_file: str | pathlib.Path | None = None) -> ControllerParams:
    """Return the controller parameters of a gain set, for one control law.

    :param controller: 'arcv', 'dcarc' or 'pid'.
    :param gains: 'tuned' or 'paper', the shipped files.
    :param overrides: single values to change.
    :param params_file: a user params file whose ``controller_node.control.*`` entries
        overlay the gain set (a partial file is fine).
    """
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller '{controller}' (known: {', '.join(CONTROLLERS)})")
    if gains not in GAIN_SETS:
        raise ConfigError(f"unknown gain set '{gains}' (known: {', '.join(GAIN_SETS)})")
    path = _config_path(config_dir, GAIN_SETS[gains])
    values = subtree(node_params(path, 'controller_node'), 'control')
    source = str(path)
    if params_file is not None:
        extra = subtree(node_params(params_file, 'controller_node'), 'control')
        values.update(extra)
        source = f'{path} + {params_file}'
    values.update(overrides or {})
    values['controller'] = controller
    return ControllerParams.from_mapping(values, f'{source}: controller_node.control')


def load_plant(config_dir: pathlib.Path = CONFIG_DIR) -> tuple[PlantParams, SensorParams]:
    """Return the true plant and sensor parameters of ``actuator_sim.yaml``."""
    return load_plant_file(_config_path(config_dir, 'actuator_sim.yaml'))


def load_plant_file(path: str | pathlib.Path) -> tuple[PlantParams, SensorParams]:
    """Return the plant and sensor parameters of a file in ``actuator_sim.yaml``'s format."""
    path = pathlib.Path(path)
    flat = node_params(path, 'actuator_sim_node')
    plant = PlantParams.from_mapping(subtree(flat, 'plant'), f'{path}: plant')
    sensor = SensorParams.from_mapping(subtree(flat, 'sensor'), f'{path}: sensor')
    return plant, sensor


def load_setup(scenario: str, controller: str, gains: str = 'tuned',
               config_dir: pathlib.Path = CONFIG_DIR,
               params_file: str | pathlib.Path | None = None) -> RunSetup:
    """Return the set-up of one (scenario, controller) run from the config files."""
    plant, sensor = load_plant(config_dir)
    return RunSetup(scenario, load_scenario(scenario, config_dir),
                    load_controller(controller, gains, config_dir, params_file=params_file),
                    plant, sensor)
