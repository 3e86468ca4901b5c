"""Load a complete run set-up (plant, sensors, controller, scenario) from ``config/``.

The files are ROS 2 params files, the same the nodes load, each keyed ``/**:`` so that it
applies under any namespace: ``actuator_sim.yaml`` (``plant.*``, ``sensor.*``),
``controller.yaml`` / ``controller_paper_gains.yaml`` (``control.*``, ``safety.*``) and
``scenarios.yaml`` (``scenarios.<name>.*``). Files keyed by node name (``controller_node:``,
the old form) are still read, with a deprecation warning (:func:`~hydraulic_arc.core.params.
node_params`).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any, Mapping

from hydraulic_arc.core.params import (CONFIG_DIR, ConfigError, ControllerParams, PlantParams,
                                  ScenarioParams, SensorParams, node_params, subtree)
from hydraulic_arc.core.safety import SafetyParams

SCENARIOS = ('sine', 'sine_dist', 'fast_sine', 'fast_sine_dist', 'p2p', 'p2p_dist')
#: The identification excitations beside the paper's six (docs/commissioning.md); the first
#: is a reference any controller tracks (nodes included), the others run open loop (the valve
#: PRBS, and the slow sweep across the valve's null).
EXCITE_SCENARIOS = ('excite', 'excite_valve', 'excite_null')
CONTROLLERS = ('arcv', 'dcarc', 'pid')
GAIN_SETS = {'tuned': 'controller.yaml', 'paper': 'controller_paper_gains.yaml'}
#: Shipped overlays of the tuned gains for other sample periods (s): only the values that
#: differ from ``controller.yaml`` (tuned at 0.2 ms), read on top of it (docs/gains.md,
#: "Tuned gains", "Gains for other sample periods").
PERIOD_GAINS = {0.001: 'controller_1ms.yaml', 0.002: 'controller_2ms.yaml'}


def period_gains_file(sample_period_s: float) -> str | None:
    """Return the shipped overlay of tuned gains for a sample period, None for 0.2 ms/other."""
    for period, name in PERIOD_GAINS.items():
        if abs(sample_period_s - period) <= 1e-9:
            return name
    return None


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


def load_scenario(name: str, config_dir: pathlib.Path = CONFIG_DIR, duration_s: float = 0.0,
                  scenarios_file: str | pathlib.Path = '') -> ScenarioParams:
    """Return one scenario by name: the package's one scenario lookup (CLI, nodes, tools).

    :param config_dir: the folder holding ``scenarios.yaml``.
    :param duration_s: overrides the scenario's duration when > 0.
    :param scenarios_file: a ``scenarios.yaml`` elsewhere (a node's ``scenarios_file``
        parameter); its folder replaces ``config_dir``.
    :raises ConfigError: for an unknown name, listing the known ones, or a bad file.
    """
    if scenarios_file:
        scenarios_file = pathlib.Path(scenarios_file)
        if scenarios_file.name != 'scenarios.yaml':
            raise ConfigError(f'{scenarios_file}: the scenarios file must be named '
                              'scenarios.yaml')
        config_dir = scenarios_file.parent
    scenarios = load_scenarios(config_dir)
    if name not in scenarios:
        raise ConfigError(f"unknown scenario '{name}' (known: {', '.join(scenarios)})")
    scenario = scenarios[name]
    if duration_s > 0.0:
        scenario = scenario.replace(duration_s=float(duration_s))
    return scenario


def load_controller(controller: str, gains: str = 'tuned',
                    config_dir: pathlib.Path = CONFIG_DIR,
                    overrides: Mapping[str, Any] | None = None,
                    params_file: str | pathlib.Path | None = None,
                    sample_period_s: float | None = None) -> ControllerParams:
    """Return the controller parameters of a gain set, for one control law.

    :param controller: 'arcv', 'dcarc' or 'pid'.
    :param gains: 'tuned' or 'paper', the shipped files.
    :param overrides: single values to change.
    :param params_file: a user params file whose ``control.*`` entries (keyed ``/**:``, or
        the old ``controller_node:``) overlay the gain set (a partial file is fine, e.g.
        ``config/controller_1ms.yaml``).
    :param sample_period_s: run at this period; with ``gains='tuned'`` the shipped overlay
        for it (:data:`PERIOD_GAINS`) is read first, so the gains fit the period.
    """
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller '{controller}' (known: {', '.join(CONTROLLERS)})")
    if gains not in GAIN_SETS:
        raise ConfigError(f"unknown gain set '{gains}' (known: {', '.join(GAIN_SETS)})")
    path = _config_path(config_dir, GAIN_SETS[gains])
    values = subtree(node_params(path, 'controller_node'), 'control')
    source = str(path)
    overlay = period_gains_file(sample_period_s) if sample_period_s is not None else None
    if overlay is not None and gains == 'tuned':
        values.update(subtree(node_params(_config_path(config_dir, overlay),
                                          'controller_node'), 'control'))
        source = f'{path} + {overlay}'
    if sample_period_s is not None:
        values['sample_period_s'] = float(sample_period_s)
    if params_file is not None:
        extra = subtree(node_params(params_file, 'controller_node'), 'control')
        values.update(extra)
        source = f'{path} + {params_file}'
    values.update(overrides or {})
    values['controller'] = controller
    return ControllerParams.from_mapping(values, f'{source}: control')


def load_safety(gains: str = 'tuned', config_dir: pathlib.Path = CONFIG_DIR,
                params_file: str | pathlib.Path | None = None) -> SafetyParams:
    """Return the ``safety.*`` values of a gain set's file (a params file overlaying them).

    :return: the values, defaults for keys the files lack.
    """
    if gains not in GAIN_SETS:
        raise ConfigError(f"unknown gain set '{gains}' (known: {', '.join(GAIN_SETS)})")
    path = _config_path(config_dir, GAIN_SETS[gains])
    values = subtree(node_params(path, 'controller_node'), 'safety')
    if params_file is not None:
        values.update(subtree(node_params(params_file, 'controller_node'), 'safety'))
    return SafetyParams.from_mapping(values, f'{path}: safety', require_all=False)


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
               params_file: str | pathlib.Path | None = None,
               sample_period_s: float | None = None) -> RunSetup:
    """Return the set-up of one (scenario, controller) run from the config files.

    :param sample_period_s: see :func:`load_controller`; None: the files' period.
    """
    plant, sensor = load_plant(config_dir)
    return RunSetup(scenario, load_scenario(scenario, config_dir),
                    load_controller(controller, gains, config_dir, params_file=params_file,
                                    sample_period_s=sample_period_s),
                    plant, sensor)
