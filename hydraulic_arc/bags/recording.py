"""Write a simulated run as the MCAP bag a live lock-step run would have recorded.

``python -m hydraulic_arc simulate --out run.mcap`` calls :func:`write_simulation_bag`.
Per sample k (stamp k·T_s as ROS time, log time the same) the bag holds, in this order,
what the lock-step nodes publish: ``/clock``, ``angle``, ``velocity``, ``load_pressure``,
``valve_command`` and ``controller_state``; ``/diagnostics`` a few times a second; and a
Metadata record ``hydraulic_arc`` (:func:`provenance`; docs/recording.md) with the controller,
the scenario, the sample period, the package version and ``params``, a ``/**:`` params file of
every ``control.*`` and ``safety.*`` value (readable by ``--params`` and ``--params-file``);
a simulated run adds its plant and scenario (:func:`run_metadata`).

Speed: the fixed-layout messages are CDR-encoded in bulk with numpy by
:class:`hydraulic_arc.bags.wire.CdrTemplate` (a structured array per topic, one
``tobytes``), not one message at a time through the generic encoder, and written with
:meth:`hydraulic_arc.bags.rosbag_mcap.BagWriter.write_interleaved`. Each template checks at
construction that its bytes equal the generic encoder's for the same message (which in
turn equals what DDS carries; see the tests), so the fast path cannot silently write
different bytes. The module never imports rclpy.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from mcap.reader import make_reader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
import numpy as np
import yaml

from hydraulic_arc import __version__
from hydraulic_arc.bags import rosbag_mcap as rb
# The templates are wire's; recording re-exports them (``recording.joint_state_template``).
from hydraulic_arc.bags.wire import (CLOCK, DIAGNOSTIC_ARRAY, FLOAT64,  # noqa: F401
                                     FLUID_PRESSURE, JOINT_STATE, CdrTemplate, clock_template,
                                     float64_template, fluid_pressure_template,
                                     joint_state_template)
from hydraulic_arc.core.axis import STATE_NAMES
from hydraulic_arc.core.controllers import INTERNALS

#: Name of the MCAP Metadata record with the run's set-up.
METADATA_NAME = 'hydraulic_arc'
#: Version of the content of that record.
METADATA_FORMAT = '2'
#: Joint name in ``angle`` / ``velocity`` (``name[0]``).
JOINT_NAME = 'axis'
#: Default period of the ``/diagnostics`` messages of an offline bag (s), as the nodes.
DIAGNOSTICS_PERIOD_S = 0.25
#: ``controller_state`` ``name[]``: the internals, then the fault code (0 = none): the axis
#: core's row, which ``controller_node`` publishes.
CONTROLLER_STATE_NAMES: Tuple[str, ...] = STATE_NAMES

#: Topics of one lock-step sample, in publication order, with their types.
SAMPLE_TOPICS: Tuple[Tuple[str, str], ...] = (
    ('/clock', CLOCK),
    ('angle', JOINT_STATE),
    ('velocity', JOINT_STATE),
    ('load_pressure', FLUID_PRESSURE),
    ('valve_command', FLOAT64),
    ('controller_state', JOINT_STATE),
)


# ---------------------------------------------------------------------------------------------
# The messages of one sample, as the lock-step nodes publish them

def sample_stamps_ns(t: np.ndarray) -> np.ndarray:
    """Return the ROS stamps (integer ns) of sample instants ``t`` (s): round(t·1e9)."""
    return np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def encode_samples(stamps_ns: np.ndarray, measured: np.ndarray,
                   internals: np.ndarray, names: Sequence[str] = INTERNALS,
                   fault_code: Optional[np.ndarray] = None) -> Dict[str, List[bytes]]:
    """
    Return the CDR messages of every sample, per topic of :data:`SAMPLE_TOPICS`.

    :param stamps_ns: (n,) sample stamps.
    :param measured: (n, 3) measured angle (rad), velocity (rad/s), load pressure (Pa).
    :param internals: (n, len(names)) controller internals, ``u`` among them.
    :param names: the internals' names.
    :param fault_code: (n,) fault code appended as ``fault`` (zeros when None), so that
        ``controller_state`` carries :data:`CONTROLLER_STATE_NAMES`.
    :return: ``{topic: [bytes, ...]}``.
    """
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    measured = np.asarray(measured, dtype=np.float64)
    internals = np.asarray(internals, dtype=np.float64)
    u = internals[:, list(names).index('u')]
    faults = np.zeros(len(stamps_ns)) if fault_code is None else np.asarray(fault_code)
    state = np.column_stack([internals, faults.astype(np.float64)])
    names = list(names) + ['fault']
    return {
        '/clock': clock_template().pack(stamps_ns),
        'angle': joint_state_template([JOINT_NAME], n_position=1).pack(
            stamps_ns, position=measured[:, 0]),
        'velocity': joint_state_template([JOINT_NAME], n_velocity=1).pack(
            stamps_ns, velocity=measured[:, 1]),
        'load_pressure': fluid_pressure_template().pack(
            stamps_ns, fluid_pressure=measured[:, 2], variance=np.zeros(len(stamps_ns))),
        'valve_command': float64_template().pack(data=u),
        'controller_state': joint_state_template(names, n_position=len(names)).pack(
            stamps_ns, position=state),
    }


# ---------------------------------------------------------------------------------------------
# Writing

def nest(flat: Mapping[str, Any]) -> Dict[str, Any]:
    """Return dotted parameter names as nested mappings (``control.k1`` -> control: k1:)."""
    tree: Dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split('.')
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def params_file_yaml(values: Mapping[str, Any]) -> str:
    """Return a params file (``/**:`` ``ros__parameters:``, any namespace) of nested values."""
    return yaml.safe_dump({'/**': {'ros__parameters': dict(values)}}, sort_keys=False)


def params_yaml(setup: Any, safety: Any = None) -> str:
    """
    Return the params file of a run's ``control.*`` and ``safety.*`` values (``/**:``).

    It is what ``--params`` (offline) and ``--params-file`` (controller_node) read.

    :param setup: a :class:`hydraulic_arc.core.setup_config.RunSetup`.
    :param safety: its :class:`hydraulic_arc.core.safety.SafetyParams`; None: the defaults.
    """
    from hydraulic_arc.core.safety import SafetyParams

    safety = safety if safety is not None else SafetyParams()
    return params_file_yaml({'control': setup.controller.to_mapping(),
                             'safety': safety.to_mapping()})


#: The controller's inputs and outputs (relative: they resolve in the node's namespace and
#: follow its remappings), diagnostics and parameter changes: recorder_node's default
#: ``topics`` (here, without rclpy, so that rig.launch.py can adjust them).
RECORDER_TOPICS = ('angle', 'velocity', 'load_pressure',
                   'pressure_a:sensor_msgs/msg/FluidPressure',
                   'pressure_b:sensor_msgs/msg/FluidPressure',
                   'target_angle:std_msgs/msg/Float64', 'valve_command',
                   'valve_enable:std_msgs/msg/Bool', 'controller_state', '/diagnostics',
                   '/parameter_events:rcl_interfaces/msg/ParameterEvent')


def provenance(source: str, controller: str, scenario: str, sample_period_s: float,
               control: Mapping[str, Any], safety: Mapping[str, Any],
               **extra: Any) -> Dict[str, str]:
    """
    Return the ``hydraulic_arc`` Metadata record of a bag (docs/recording.md).

    Keys: ``format``, ``source``, ``version`` (and ``package_version``, the format-1 name),
    ``controller``, ``scenario``, ``sample_period_s``, ``command_limit_v`` and ``params``:
    a params file (``/**:``) of every ``control.*`` and ``safety.*`` value.

    :param source: what wrote the bag: ``simulate``, ``recorder_node``.
    :param control: ``control.*`` values by name (without the prefix); likewise ``safety``.
    :param extra: more keys, converted to strings.
    """
    record = {
        'format': METADATA_FORMAT,
        'source': source,
        'version': __version__,
        'package_version': __version__,
        'controller': str(controller),
        'scenario': str(scenario),
        'sample_period_s': repr(float(sample_period_s)),
        'command_limit_v': repr(float(control.get('command_limit_v', 10.0))),
        'params': params_file_yaml({'control': dict(control), 'safety': dict(safety)}),
    }
    record.update({key: str(value) for key, value in extra.items()})
    return record


def gain_set_name(controller: Any) -> str:
    """Return 'tuned' or 'paper' when controller params equal a shipped gain set, else 'custom'."""
    from hydraulic_arc.core.params import ConfigError
    from hydraulic_arc.core.setup_config import GAIN_SETS, load_controller

    for gains in GAIN_SETS:
        try:
            if load_controller(controller.controller, gains,
                               sample_period_s=controller.sample_period_s) == controller:
                return gains
        except (ConfigError, OSError):
            continue
    return 'custom'


def run_metadata(setup: Any, source: str, safety: Any = None) -> Dict[str, str]:
    """
    Return the ``hydraulic_arc`` Metadata record of a simulated run.

    Besides :func:`provenance`: ``gains``, ``simulated_plant: true``, ``plant`` (the
    ``plant.*`` and ``sensor.*`` params file) and ``scenario_params`` (``scenarios.<name>.*``),
    from which :func:`run_setup_from_metadata` rebuilds the run.

    :param setup: a :class:`hydraulic_arc.core.setup_config.RunSetup`.
    :param source: what produced the bag, e.g. ``simulate``.
    :param safety: the :class:`hydraulic_arc.core.safety.SafetyParams` of the run; None: the
        ``safety.*`` of ``config/controller.yaml`` with ``command_ramp_s`` 0.
    """
    if safety is None:
        from hydraulic_arc.core.setup_config import load_safety
        # simulate runs no supervisor: the file's limits, with the start-up command ramp off
        # (what ran), so that a replay with the bag's own values reproduces the commands.
        safety = load_safety()
        if 'command_ramp_s' in safety.to_mapping():
            safety = safety.replace(command_ramp_s=0.0)
    return provenance(
        source, setup.controller.controller, setup.scenario_name,
        setup.controller.sample_period_s, setup.controller.to_mapping(), safety.to_mapping(),
        gains=gain_set_name(setup.controller), simulated_plant='true',
        plant=params_file_yaml({'plant': setup.plant.to_mapping(),
                                'sensor': setup.sensor.to_mapping()}),
        scenario_params=params_file_yaml({'scenarios': {
            setup.scenario_name or 'run': setup.scenario.to_mapping()}}))


def _diagnostics(stamp_ns: int, k: int, n: int, setup: Any) -> List[Tuple[str, str, bytes]]:
    """Return the two OK DiagnosticArrays the nodes publish, one status each (as they do)."""
    sim = rb.diagnostic_status(
        'actuator_sim_node: simulated axis', rb.OK, 'running', 'hydraulic_arc',
        {'mode': 'lockstep', 'state': 'running', 'step': k, 'steps_total': n})
    ctrl = rb.diagnostic_status(
        'controller_node: axis controller', rb.OK, 'ok', 'hydraulic_arc',
        {'lifecycle': 'active', 'controller': setup.controller.controller,
         'scenario': setup.scenario_name, 'fault': 'none', 'fault_code': 0, 'samples': k + 1})
    return [('/diagnostics', DIAGNOSTIC_ARRAY,
             rb.encode(DIAGNOSTIC_ARRAY, rb.diagnostic_array(stamp_ns, [status])))
            for status in (sim, ctrl)]


def write_simulation_bag(path: 'os.PathLike[str] | str', result: Any, setup: Any,
                         decimate: int = 1, chunk_size: int = rb.DEFAULT_CHUNK_SIZE,
                         compression: str = 'zstd',
                         diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S) -> Dict[str, Any]:
    """
    Write a simulated run as the bag a live lock-step run records.

    :param path: ``*.mcap`` file, or a rosbag2 bag folder to create.
    :param result: a :class:`hydraulic_arc.core.simulation.SimResult`.
    :param setup: the :class:`hydraulic_arc.core.setup_config.RunSetup` it ran with.
    :param decimate: keep every N-th sample (1 = all, what a live run carries).
    :param chunk_size: MCAP chunk size (bytes).
    :param compression: ``zstd``, ``lz4`` or ``none``.
    :param diagnostics_period_s: period of the ``/diagnostics`` messages (s); 0 for none.
    :return: ``{'path', 'samples', 'messages'}``.
    :raises hydraulic_arc.bags.rosbag_mcap.BagError: if the bag cannot be written.
    """
    if int(decimate) < 1:
        raise rb.BagError(f'decimate must be a positive integer, got {decimate}')
    keep = slice(None, None, int(decimate))
    stamps = sample_stamps_ns(result.t)[keep]
    streams = encode_samples(stamps, result.measured[keep], result.internals[keep])
    extra: Dict[int, List[Tuple[str, str, bytes]]] = {}
    if diagnostics_period_s > 0 and len(stamps):
        period_ns = int(round(diagnostics_period_s * 1e9))
        next_ns = int(stamps[0])
        for k, stamp in enumerate(stamps.tolist()):
            if stamp >= next_ns:
                extra[k] = _diagnostics(stamp, k, len(stamps), setup)
                next_ns = stamp + period_ns
    with rb.BagWriter(path, chunk_size=chunk_size, compression=compression) as bag:
        bag.add_metadata(METADATA_NAME, run_metadata(setup, 'simulate'))
        bag.write_interleaved(SAMPLE_TOPICS, [streams[t] for t, _ in SAMPLE_TOPICS], stamps,
                              extra)
    return {'path': str(path), 'samples': int(len(stamps)), 'messages': bag.message_count}


# ---------------------------------------------------------------------------------------------
# Reading the metadata back

def _metadata_of_file(path: pathlib.Path) -> Dict[str, Dict[str, str]]:
    found: Dict[str, Dict[str, str]] = {}
    with open(path, 'rb') as stream:
        try:
            reader = make_reader(stream)
            for record in reader.iter_metadata():
                found[record.name] = dict(record.metadata)
            return found
        except Exception:  # noqa: BLE001 - a cut file has no summary: scan it instead
            pass
        stream.seek(0)
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Metadata):
                    found[record.name] = dict(record.metadata)
        except Exception:  # noqa: BLE001 - stop at the damage, keep what came before
            pass
    return found


def bag_metadata(path: 'os.PathLike[str] | str') -> Dict[str, Dict[str, str]]:
    """
    Return the MCAP Metadata records of a bag by name (``hydraulic_arc``, ``rosbag2``, ...).

    :param path: an ``.mcap`` file or a rosbag2 bag folder (its files in the order of
        ``metadata.yaml``; the last record of each name wins); a truncated file is scanned.
    """
    found: Dict[str, Dict[str, str]] = {}
    # The last record of a name wins, across a split recording's files too: the recorder
    # writes the complete provenance once the controller has answered, and each later file
    # starts with it.
    for file_path in rb.bag_files(path):
        found.update(_metadata_of_file(file_path))
    return found


def _yaml_of(meta: Mapping[str, str], key: str) -> Dict[str, Any]:
    """Return the ``ros__parameters`` of a params-file YAML stored in the record."""
    from hydraulic_arc.core.params import ConfigError

    try:
        doc = yaml.safe_load(meta[key])
        (body,) = doc.values()
        return body['ros__parameters']
    except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as err:
        raise ConfigError(f'bag metadata: unreadable {key} ({err})') from None


def controller_params_from_metadata(meta: Mapping[str, str]) -> Optional[Tuple[Any, Any]]:
    """
    Return the (ControllerParams, SafetyParams) stored in a bag's ``hydraulic_arc`` record.

    Reads format 2 (``params``: ``/**:`` with ``control`` and ``safety``, every bag the
    package writes now) and format 1 (``params``: ``controller_node:`` with ``control``).

    :return: None when the record carries no parameters.
    :raises hydraulic_arc.core.params.ConfigError: if the stored parameters are invalid.
    """
    from hydraulic_arc.core.params import ControllerParams
    from hydraulic_arc.core.safety import SafetyParams

    if not meta.get('params'):
        return None
    if meta.get('format', '1') == '1':
        body = _legacy_params(meta)['controller_node']['ros__parameters']
    else:
        body = _yaml_of(meta, 'params')
    # A bag from an earlier version lacks the parameters added since; their defaults are
    # what that version did (each new feature defaults to off), so they are filled in.
    control = ControllerParams.from_mapping(body.get('control', {}), 'bag metadata: control',
                                            require_all=False)
    safety = SafetyParams.from_mapping(body.get('safety') or {}, 'bag metadata: safety',
                                       require_all=False)
    return control, safety


def _legacy_params(meta: Mapping[str, str]) -> Dict[str, Any]:
    from hydraulic_arc.core.params import ConfigError

    try:
        doc = yaml.safe_load(meta['params'])
        doc['controller_node']['ros__parameters']['control']
        return doc
    except (yaml.YAMLError, KeyError, TypeError) as err:
        raise ConfigError(f'bag metadata: unreadable params ({err})') from None


def run_setup_from_metadata(meta: Mapping[str, str]) -> Optional[Any]:
    """
    Rebuild the :class:`~hydraulic_arc.core.setup_config.RunSetup` of a simulated run's bag.

    :param meta: the ``hydraulic_arc`` record (see :func:`bag_metadata`).
    :return: the set-up, or None when the record carries no plant and scenario (a rig bag).
    :raises hydraulic_arc.core.params.ConfigError: if the stored parameters are invalid.
    """
    from hydraulic_arc.core.params import (ConfigError, PlantParams, ScenarioParams,
                                           SensorParams)
    from hydraulic_arc.core.setup_config import RunSetup

    if not meta.get('params'):
        return None
    try:
        if meta.get('format', '1') == '1':
            doc = _legacy_params(meta)
            sim = doc['actuator_sim_node']['ros__parameters']
            scenarios = doc['/**']['ros__parameters']['scenarios']
        else:
            if not meta.get('plant') or not meta.get('scenario_params'):
                return None
            sim = _yaml_of(meta, 'plant')
            scenarios = _yaml_of(meta, 'scenario_params')['scenarios']
        (name, scenario), = scenarios.items()
        plant, sensor = sim['plant'], sim['sensor']
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ConfigError(f'bag metadata: unreadable params ({err})') from None
    control, _ = controller_params_from_metadata(meta)
    # As in controller_params_from_metadata: keys added since the bag was written default.
    return RunSetup(str(name), ScenarioParams.from_mapping(scenario, 'bag metadata',
                                                           require_all=False), control,
                    PlantParams.from_mapping(plant, 'bag metadata', require_all=False),
                    SensorParams.from_mapping(sensor, 'bag metadata', require_all=False))


__all__ = ['CdrTemplate', 'RECORDER_TOPICS', 'SAMPLE_TOPICS', 'METADATA_NAME', 'JOINT_NAME',
           'bag_metadata', 'controller_params_from_metadata', 'encode_samples',
           'float64_template', 'clock_template', 'fluid_pressure_template',
           'joint_state_template', 'params_yaml', 'params_file_yaml', 'provenance',
           'run_metadata', 'run_setup_from_metadata', 'sample_stamps_ns', 'write_simulation_bag']
