"""Write a simulated run as the MCAP bag a live lock-step run would have recorded.

``python -m hydraulic_arc simulate --out run.mcap`` calls :func:`write_simulation_bag`.
Per sample k (stamp k·T_s as ROS time, log time the same) the bag holds, in this order,
what the lock-step nodes publish: ``/clock``, ``angle``, ``velocity``, ``load_pressure``,
``valve_command`` and ``controller_state``; ``/diagnostics`` a few times a second; and a
Metadata record ``hydraulic_arc`` with the scenario, the controller, the gain set and one
params-file YAML holding every parameter of the run (readable by ``--params``).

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
from hydraulic_arc.core.controllers import INTERNALS

#: Name of the MCAP Metadata record with the run's set-up.
METADATA_NAME = 'hydraulic_arc'
#: Version of the content of that record.
METADATA_FORMAT = '1'
#: Joint name in ``angle`` / ``velocity`` (``name[0]``).
JOINT_NAME = 'axis'
#: Default period of the ``/diagnostics`` messages of an offline bag (s), as the nodes.
DIAGNOSTICS_PERIOD_S = 0.25
#: ``controller_state`` ``name[]``: the internals, then the fault code (0 = none), exactly
#: what ``controller_node`` publishes (``controller_node.STATE_NAMES``; a test checks).
CONTROLLER_STATE_NAMES: Tuple[str, ...] = tuple(INTERNALS) + ('fault',)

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

def params_yaml(setup: Any) -> str:
    """
    Return one params-file YAML with every parameter of a run.

    Nodes ``actuator_sim_node`` (``plant.*``, ``sensor.*``), ``controller_node``
    (``control.*``) and ``/**`` (``scenarios.<name>.*``), the layout of ``config/``.

    :param setup: a :class:`hydraulic_arc.core.setup_config.RunSetup`.
    """
    doc = {
        'actuator_sim_node': {'ros__parameters': {'plant': setup.plant.to_mapping(),
                                                  'sensor': setup.sensor.to_mapping()}},
        'controller_node': {'ros__parameters': {'control': setup.controller.to_mapping()}},
        '/**': {'ros__parameters': {'scenarios': {
            setup.scenario_name or 'run': setup.scenario.to_mapping()}}},
    }
    return yaml.safe_dump(doc, sort_keys=False)


def gain_set_name(controller: Any) -> str:
    """Return 'tuned' or 'paper' when controller params equal a shipped gain set, else 'custom'."""
    from hydraulic_arc.core.params import ConfigError
    from hydraulic_arc.core.setup_config import GAIN_SETS, load_controller

    for gains in GAIN_SETS:
        try:
            if load_controller(controller.controller, gains) == controller:
                return gains
        except (ConfigError, OSError):
            continue
    return 'custom'


def run_metadata(setup: Any, source: str) -> Dict[str, str]:
    """
    Return the ``hydraulic_arc`` Metadata record of a run.

    :param setup: a :class:`hydraulic_arc.core.setup_config.RunSetup`.
    :param source: what produced the bag, e.g. ``simulate``.
    """
    return {
        'format': METADATA_FORMAT,
        'source': source,
        'package_version': __version__,
        'scenario': setup.scenario_name,
        'controller': setup.controller.controller,
        'gains': gain_set_name(setup.controller),
        'sample_period_s': repr(float(setup.controller.sample_period_s)),
        'command_limit_v': repr(float(setup.controller.command_limit_v)),
        'simulated_plant': 'true',
        'params': params_yaml(setup),
    }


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

    :param path: an ``.mcap`` file or a rosbag2 bag folder; a truncated file is scanned.
    """
    found: Dict[str, Dict[str, str]] = {}
    for file_path in rb.bag_files(path):
        for name, data in _metadata_of_file(file_path).items():
            found.setdefault(name, data)
    return found


def run_setup_from_metadata(meta: Mapping[str, str]) -> Optional[Any]:
    """
    Rebuild the :class:`~hydraulic_arc.core.setup_config.RunSetup` stored in a bag, if any.

    :param meta: the ``hydraulic_arc`` record (see :func:`bag_metadata`).
    :return: the set-up, or None when the record carries no parameters.
    :raises hydraulic_arc.core.params.ConfigError: if the stored parameters are invalid.
    """
    from hydraulic_arc.core.params import (ConfigError, ControllerParams, PlantParams,
                                      ScenarioParams, SensorParams)
    from hydraulic_arc.core.setup_config import RunSetup

    text = meta.get('params')
    if not text:
        return None
    try:
        doc = yaml.safe_load(text)
        sim = doc['actuator_sim_node']['ros__parameters']
        control = doc['controller_node']['ros__parameters']['control']
        (name, scenario), = doc['/**']['ros__parameters']['scenarios'].items()
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise ConfigError(f'bag metadata: unreadable params ({err})') from None
    return RunSetup(str(name), ScenarioParams.from_mapping(scenario, 'bag metadata'),
                    ControllerParams.from_mapping(control, 'bag metadata'),
                    PlantParams.from_mapping(sim['plant'], 'bag metadata'),
                    SensorParams.from_mapping(sim['sensor'], 'bag metadata'))


__all__ = ['CdrTemplate', 'SAMPLE_TOPICS', 'METADATA_NAME', 'JOINT_NAME',
           'bag_metadata', 'encode_samples', 'float64_template', 'clock_template',
           'fluid_pressure_template', 'joint_state_template', 'params_yaml',
           'run_metadata', 'run_setup_from_metadata', 'sample_stamps_ns',
           'write_simulation_bag']
