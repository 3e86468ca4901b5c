"""Run the axis core open loop over a bag's sensor streams: ``python -m hydraulic_arc replay``.

``replay BAG [--controller C] [--gains tuned|paper] [--params FILE] [--out NEW.mcap]`` feeds
the recorded angle, velocity and load pressure, sample by sample in the order the
controller answered them (log time), to a fresh
:class:`hydraulic_arc.core.axis.Axis` (what ``controller_node`` runs per sample: stamp
checks, the control law, the safety supervisor) and compares what it commands with what
was commanded.

Parameters: by default the bag's own, from its ``hydraulic_arc`` metadata record
(``params``: every ``control.*`` and ``safety.*`` value, docs/recording.md); ``--controller``,
``--gains`` or ``--params`` choose a shipped gain set instead, the one for the bag's sample
period as ``rig.launch.py``'s ``gains_file auto`` chooses it
(:func:`hydraulic_arc.core.setup_config.period_gains_file`: ``controller.yaml``, then
``controller_1ms.yaml`` or ``controller_2ms.yaml``), overlaid by the ``--params`` file. A
period with no shipped gains needs ``--params``. The summary says which were used
(``params_source``, ``gains_files``, ``sample_period_s``, ``safety_source``). Without
``safety.*`` values in the bag (a ``simulate`` bag: no supervisor ran), the supervisor's
defaults are used with the command ramp off, as ``simulate`` runs.

The reference y_d, ẏ_d, ÿ_d is the recorded ``controller_state``'s where it is finite, else
rebuilt from the scenario in the metadata (as the node does, from the first sample's
measured state), else the axis core's own hold. The steady clock of the axis core is the
log time of each sample's ``controller_state`` (when the controller's answer reached the
recorder), so stamp and timeout checks see what the node saw; a fault reset is not in a
bag, so one is replayed where the recorded fault bits go from latched to clear. With the
same parameters, replay reproduces the recorded command and the recorded fault bits, except
the bits that depend on the node's wall clock (:data:`WALL_CLOCK_FAULTS`): the summary names
those (``unreproducible_faults``), and says on stderr when most replayed samples faulted.

Open loop: the plant does not see the replayed command, so the comparison means "what this
controller would have commanded in that state". The module never imports rclpy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from hydraulic_arc.tools import analysis
from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.core.axis import I_FAULT, Axis, AxisOptions
from hydraulic_arc.core.controllers import INTERNALS
from hydraulic_arc.core.params import (CONFIG_DIR, ConfigError, ControllerParams, node_params,
                                       subtree)
from hydraulic_arc.core.safety import LATCHING, Fault, SafetyParams, fault_names
from hydraulic_arc.core.setup_config import (GAIN_SETS, PERIOD_GAINS, load_controller,
                                             period_gains_file)

_I = {name: i for i, name in enumerate(INTERNALS)}

#: Fault bits that a replay cannot reproduce: they come from the node's wall clock, not from
#: the samples. ``sensor_timeout`` fires on the watchdog between samples (a bag holds only the
#: answers), ``sample_stale`` compares the stamp with the system time at the answer, and
#: ``overrun`` counts samples the node skipped or time its process did not run (neither is in
#: a bag: the replay answers every recorded sample at once).
WALL_CLOCK_FAULTS = Fault.SENSOR_TIMEOUT | Fault.SAMPLE_STALE | Fault.OVERRUN
#: Stamp spacing this close to a shipped period (relative) is taken as that period when a bag
#: records no period of its own (a driver's wall stamps jitter around theirs).
PERIOD_MATCH = 0.05


def reference_from_metadata(run: analysis.RunData, period_s: float) -> np.ndarray:
    """
    Rebuild the (3, n) reference at the bag's samples from its scenario metadata.

    :raises ConfigError: when the bag records no scenario.
    """
    from hydraulic_arc.core.simulation import scenario_reference

    setup = recording.run_setup_from_metadata(run.metadata.get(recording.METADATA_NAME, {}))
    if setup is None:
        raise ConfigError(f'{run.path}: no controller_state reference and no scenario '
                          'metadata to rebuild it from')
    if np.all(np.isnan(run.velocity_rad_s)):
        raise ConfigError(f'{run.path}: needs {run.namespace}velocity to start the reference')
    period_ns = int(round(period_s * 1e9))
    k = np.round((run.stamps_ns - run.stamps_ns[0]) / period_ns)
    return scenario_reference(setup.scenario, k * period_s, float(run.angle_rad[0]),
                              float(run.velocity_rad_s[0]))


def params_from_metadata(meta: Dict[str, str]) -> Tuple[Optional[Dict[str, Any]],
                                                      Optional[Dict[str, Any]]]:
    """
    Return the ``control.*`` and ``safety.*`` values stored in a bag's metadata record.

    ``params`` may be a ROS params file (``controller_node:`` or ``/**:`` with
    ``ros__parameters``), a mapping with ``control`` and ``safety`` sub-mappings, or flat
    dotted keys (``control.k1``).

    :return: (control values or None, safety values or None).
    :raises ConfigError: when ``params`` is not YAML.
    """
    import yaml

    text = meta.get('params')
    if not text:
        return None, None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f'bag metadata: unreadable params ({err})') from None
    if not isinstance(doc, dict):
        return None, None
    found: Dict[str, Dict[str, Any]] = {}

    def visit(node: Any) -> None:
        if not isinstance(node, dict):
            return
        for key, value in node.items():
            if key in ('control', 'safety') and isinstance(value, dict):
                found.setdefault(key, {}).update(value)
            elif isinstance(key, str) and key.startswith(('control.', 'safety.')):
                group, name = key.split('.', 1)
                found.setdefault(group, {})[name] = value
            elif key in ('controller_node', '/**', 'ros__parameters') or \
                    (isinstance(key, str) and key.endswith('controller_node')):
                visit(value)
    visit(doc)
    return found.get('control'), found.get('safety')


@dataclasses.dataclass(frozen=True)
class ReplaySetup:
    """What a replay runs with, and where each part came from (for the summary)."""

    control: ControllerParams
    safety: SafetyParams
    params_source: str
    safety_source: str
    #: The files read for the gains, in order; empty for the bag's own parameters.
    gains_files: Tuple[str, ...]
    #: The bag's sample period (s) and where it came from.
    sample_period_s: Optional[float]
    sample_period_source: str


def bag_sample_period(run: analysis.RunData,
                      config_dir: pathlib.Path = CONFIG_DIR) -> Tuple[float, str]:
    """
    Return the sample period a bag was recorded at, and where it was read.

    In this order: the bag's ``control.sample_period_s`` (the controller's T_s), the
    ``sample_period_s`` of the ``hydraulic_arc`` record (what the recorder or ``simulate``
    was given; the recorder's own parameter until the controller's values came), the median
    stamp spacing (a shipped period within :data:`PERIOD_MATCH` of it is taken as that one).

    :raises ConfigError: when none of them gives a positive period.
    """
    meta = run.metadata.get(recording.METADATA_NAME, {})
    control, _ = params_from_metadata(meta)
    for text, source in (((control or {}).get('sample_period_s'), 'bag params'),
                         (meta.get('sample_period_s'), 'bag metadata')):
        try:
            value = float(text)
        except (TypeError, ValueError):
            continue
        if math.isfinite(value) and value > 0.0:
            return value, source
    spacing = np.diff(np.unique(run.stamps_ns))
    if spacing.size == 0:
        raise ConfigError(f'{run.path}: no sample period in the bag and too few samples to '
                          'measure one')
    measured = float(np.median(spacing)) * 1e-9
    for period in _shipped_periods('tuned', config_dir):
        if abs(measured - period) <= PERIOD_MATCH * period:
            return period, f'stamps (median spacing {measured * 1e3:.6g} ms)'
    return measured, f'stamps (median spacing {measured * 1e3:.6g} ms)'


def _file_period(path: pathlib.Path) -> Optional[float]:
    value = subtree(node_params(path, 'controller_node'), 'control').get('sample_period_s')
    return None if value is None else float(value)


def _shipped_periods(gains: str, config_dir: pathlib.Path) -> List[float]:
    """Return the sample periods (s) a shipped gain set has gains for."""
    path = config_dir / GAIN_SETS[gains]
    periods = [p for p in [_file_period(path)] if p is not None] if path.is_file() else []
    if gains == 'tuned':
        periods += [p for p, name in PERIOD_GAINS.items() if (config_dir / name).is_file()]
    return sorted(periods)


def shipped_gains_files(gains: str, sample_period_s: float,
                        config_dir: pathlib.Path = CONFIG_DIR) -> Optional[List[pathlib.Path]]:
    """
    Return the shipped files that hold a gain set for a sample period, None when none do.

    The choice of ``rig.launch.py``'s ``gains_file auto`` and of
    :func:`hydraulic_arc.core.setup_config.load_controller`: the gain set's file, then the
    tuned overlay for the period (:func:`~hydraulic_arc.core.setup_config.period_gains_file`)
    where one is shipped. A period that is neither the file's own nor an overlay's has none.
    """
    base = config_dir / GAIN_SETS[gains]
    if not base.is_file():
        raise ConfigError(f'{base}: no such configuration file')
    overlay = period_gains_file(sample_period_s) if gains == 'tuned' else None
    if overlay is not None:
        return [base, config_dir / overlay]
    own = _file_period(base)
    if own is not None and abs(own - sample_period_s) <= 1e-9:
        return [base]
    return None


def replay_setup(run: analysis.RunData, controller: Optional[str], gains: Optional[str],
                 params_file: Optional[pathlib.Path],
                 config_dir: pathlib.Path = CONFIG_DIR) -> ReplaySetup:
    """
    Choose the parameters of a replay: the bag's own unless a gain set is asked for.

    A gain set asked for (``controller``, ``gains`` or ``params_file``) is the shipped one
    for the bag's sample period (:func:`shipped_gains_files`), run at that period, with
    ``params_file``'s ``control.*`` on top (its ``sample_period_s`` too, where it has one).

    :raises ConfigError: when neither the bag nor the arguments give a controller, or the
        bag's period has no shipped gains and no ``params_file`` gives them.
    """
    control, safety = params_from_metadata(run.metadata.get(recording.METADATA_NAME, {}))
    period: Optional[float] = None
    period_source = ''
    files: Tuple[str, ...] = ()
    if controller is None and gains is None and params_file is None and control:
        params = ControllerParams.from_mapping(control, f'{run.path}: bag metadata control')
        source = 'bag metadata'
        period, period_source = params.sample_period_s, 'bag params'
    else:
        name = controller or (control or {}).get('controller') or run.controller
        if name not in ('arcv', 'dcarc', 'pid'):
            raise ConfigError(f'{run.path}: the bag records no controller parameters; give '
                              '--controller')
        gains = gains or 'tuned'
        period, period_source = bag_sample_period(run, config_dir)
        shipped = shipped_gains_files(gains, period, config_dir)
        if shipped is None and params_file is None:
            listed = ', '.join(f'{p * 1e3:g}' for p in _shipped_periods(gains, config_dir))
            raise ConfigError(
                f'{run.path}: no shipped {gains} gains for its sample period '
                f'{period * 1e3:g} ms ({period_source}; shipped: {listed} ms); give --params '
                'FILE with control.* gains for it')
        params = load_controller(name, gains, config_dir, params_file=params_file,
                                 sample_period_s=period)
        files = tuple(str(f) for f in (shipped or [config_dir / GAIN_SETS[gains]]))
        if params_file is not None:
            files += (str(params_file),)
        source = f'shipped {gains} gains' + (f' + {params_file}' if params_file else '')
    if params_file is not None:
        given = subtree(node_params(params_file, 'controller_node'), 'safety')
        if given:
            limits = SafetyParams.from_mapping(given, f'{params_file}: controller_node.safety',
                                               require_all=False)
            return ReplaySetup(params, limits, source, str(params_file), files, period,
                               period_source)
    if safety:
        limits = SafetyParams.from_mapping(safety, f'{run.path}: bag metadata safety',
                                           require_all=False)
        return ReplaySetup(params, limits, source, 'bag metadata', files, period,
                           period_source)
    return ReplaySetup(params, SafetyParams().replace(command_ramp_s=0.0), source,
                       'defaults, command ramp off (the bag records no safety.* values)',
                       files, period, period_source)


def replay_params(run: analysis.RunData, controller: Optional[str], gains: Optional[str],
                  params_file: Optional[pathlib.Path],
                  config_dir: pathlib.Path = CONFIG_DIR) -> Tuple[ControllerParams, SafetyParams,
                                                                   str, str]:
    """
    Return the first four of :func:`replay_setup`: (control, safety, params_source,
    safety_source).
    """
    setup = replay_setup(run, controller, gains, params_file, config_dir)
    return setup.control, setup.safety, setup.params_source, setup.safety_source


def replay_run(run: analysis.RunData, params: ControllerParams,
               safety: Optional[SafetyParams] = None) -> Dict[str, Any]:
    """
    Step the axis core over a run's samples.

    :param run: from :func:`hydraulic_arc.tools.analysis.load_run`.
    :param params: the controller and its gains.
    :param safety: the supervisor's limits (default: defaults with the command ramp off).
    :return: ``{'command_v', 'internals', 'fault', 'recorded_command_v', 'recorded_fault',
        'reference_source', 'resets', 'first_fault'}``; ``first_fault`` is (sample index,
        fault bits, the supervisor's reason) of the first answer with a latched fault, or
        None.
    :raises ConfigError: if the sensor streams needed are absent.
    """
    n = run.stamps_ns.size
    if np.all(np.isnan(run.velocity_rad_s)):
        raise ConfigError(f'{run.path}: missing topic {run.namespace}velocity')
    pressure = run.load_pressure_pa
    if params.controller != 'pid' and np.all(np.isnan(pressure)):
        raise ConfigError(f'{run.path}: missing topic {run.namespace}load_pressure '
                          f'({params.controller} needs it)')
    if params.controller == 'pid':
        pressure = np.nan_to_num(pressure)
    ref = run.internals[:, [_I['yd'], _I['yd_dot'], _I['yd_ddot']]].T
    source = 'controller_state'
    if not np.any(np.isfinite(ref[0])):
        try:
            ref = reference_from_metadata(run, params.sample_period_s)
            source = 'scenario metadata'
        except ConfigError:
            source = 'axis core (hold)'
    if safety is None:
        safety = SafetyParams().replace(command_ramp_s=0.0)
    axis = Axis(params, safety, AxisOptions())
    axis.activate()
    out = np.empty((n, len(INTERNALS)))
    fault = np.zeros(n)
    recorded_fault = (run.fault if run.fault is not None else np.zeros(n)).astype(np.int64)
    latching = int(LATCHING)
    stamps = run.stamps_ns.tolist()
    now = (run.log_times_ns * 1e-9).tolist()
    theta = run.angle_rad.tolist()
    omega = run.velocity_rad_s.tolist()
    p_l = pressure.tolist()
    yd, yd1, yd2 = (row.tolist() for row in ref)
    resets = 0
    previous = 0
    first_fault: Optional[Tuple[int, int, str]] = None
    # In the order the controller answered (log time), not stamp order: a sample stamped
    # an hour ahead came between its neighbours.
    for k in np.argsort(run.log_times_ns, kind='stable').tolist():
        recorded = int(recorded_fault[k])
        if previous & latching and not recorded & latching:
            axis.reset_fault(now[k])
            resets += 1
        previous = recorded
        axis.tick(now[k])
        reference = (yd[k], yd1[k], yd2[k]) if math.isfinite(yd[k]) else None
        if not axis.step(stamps[k], theta[k], omega[k], p_l[k], now[k], reference=reference):
            out[k] = np.nan
            fault[k] = np.nan
            continue
        out[k] = axis.state[:I_FAULT]
        fault[k] = axis.state[I_FAULT]
        if first_fault is None and axis.supervisor.latched:
            first_fault = (k, int(axis.supervisor.latched), axis.supervisor.reason)
    return {'command_v': out[:, _I['u']], 'internals': out, 'fault': fault,
            'recorded_command_v': run.signal('u'), 'recorded_fault': recorded_fault,
            'reference_source': source, 'resets': resets, 'first_fault': first_fault}


def summary(run: analysis.RunData, result: Dict[str, Any], params: ControllerParams,
            params_source: str, safety_source: str = '',
            setup: Optional[ReplaySetup] = None) -> Dict[str, Any]:
    """
    Return the comparison of replayed and recorded commands and fault bits.

    ``unreproducible_faults``: the recorded samples with each :data:`WALL_CLOCK_FAULTS` bit
    (by name; empty when none), and ``fault_mismatch_samples_reproducible_bits`` the samples
    whose other bits differ. ``faulted_fraction``: the answered samples with a latched
    fault; ``first_fault`` the first of them (sample index in answer order, seconds after
    the first stamp, the bits, the supervisor's reason) or None.

    :param setup: where the parameters came from (adds ``gains_files``, ``sample_period_s``,
        ``sample_period_source``).
    """
    du = result['command_v'] - result['recorded_command_v']
    finite = np.isfinite(du)
    replayed_fault = np.nan_to_num(result['fault'], nan=-1).astype(np.int64)
    recorded_fault = result['recorded_fault']
    answered = replayed_fault >= 0
    latched = answered & (replayed_fault & int(LATCHING) != 0)
    reproducible = ~int(WALL_CLOCK_FAULTS)
    first = result.get('first_fault')
    first_fault = None
    if first is not None:
        k, bits, reason = first
        first_fault = {'sample': int(k),
                       'time_s': float((run.stamps_ns[k] - run.stamps_ns.min()) * 1e-9),
                       'fault': fault_names(bits), 'reason': reason}
    report = {
        'bag': run.path,
        'recorded_controller': run.controller,
        'controller': params.controller,
        'params_source': params_source,
    }
    if setup is not None:
        report.update({'gains_files': list(setup.gains_files),
                       'sample_period_s': setup.sample_period_s,
                       'sample_period_source': setup.sample_period_source})
    report.update({
        'safety_source': safety_source,
        'samples': int(run.stamps_ns.size),
        'reference_source': result['reference_source'],
        'fault_samples_recorded': int(np.count_nonzero(recorded_fault)),
        'fault_samples_replayed': int(np.count_nonzero(replayed_fault > 0)),
        'fault_mismatch_samples': int(np.count_nonzero(replayed_fault != recorded_fault)),
        'unreproducible_faults': {
            fault.name.lower(): int(np.count_nonzero(recorded_fault & int(fault)))
            for fault in Fault if fault & WALL_CLOCK_FAULTS
            and np.any(recorded_fault & int(fault))},
        'fault_mismatch_samples_reproducible_bits': int(np.count_nonzero(
            np.where(answered, replayed_fault & reproducible, -1)
            != recorded_fault & reproducible)),
        'faulted_fraction': float(np.count_nonzero(latched) / max(np.count_nonzero(answered),
                                                                  1)),
        'first_fault': first_fault,
        'resets_replayed': result['resets'],
        'command_rms_difference_v': float(np.sqrt(np.mean(du[finite] ** 2)))
        if finite.any() else None,
        'command_max_abs_difference_v': float(np.max(np.abs(du[finite])))
        if finite.any() else None,
        'replayed_max_abs_command_v': float(np.nanmax(np.abs(result['command_v'])))
        if np.any(np.isfinite(result['command_v'])) else None,
    })
    return report


def notices(report: Dict[str, Any]) -> List[str]:
    """
    Return the one-line notes on stderr that a summary calls for.

    One names the recorded faults a replay cannot reproduce; one says that most replayed
    samples were answered with a latched fault (0 V), with the first fault and its cause,
    so that a table of zeros is not taken for the controller's answer.
    """
    lines = []
    unreproducible = report.get('unreproducible_faults') or {}
    if unreproducible:
        listed = ', '.join(f'{name} ({count} samples)' for name, count in
                           unreproducible.items())
        lines.append(f'replay: recorded faults that a replay cannot reproduce (they come from '
                     f"the node's wall clock): {listed}")
    first = report.get('first_fault')
    if report.get('faulted_fraction', 0.0) > 0.5 and first is not None:
        lines.append(f"replay: {report['faulted_fraction']:.0%} of the replayed samples "
                     f"faulted (0 V); the first fault: {first['fault']} at sample "
                     f"{first['sample']} ({first['time_s']:.3f} s): {first['reason']}")
    return lines


def write_replay_bag(path: 'str | pathlib.Path', source: 'str | pathlib.Path',
                     run: analysis.RunData, result: Dict[str, Any],
                     meta: Dict[str, str]) -> int:
    """
    Copy a bag (every message, bytes as recorded) and add the replayed topics.

    ``<ns>replay/valve_command`` (Float64) and ``<ns>replay/controller_state`` (JointState,
    the names of ``controller_state``) are written at the log times of the recorded
    ``controller_state`` messages of the same samples.

    :return: the number of messages written.
    """
    raw = analysis.load_raw(source)
    entries: List[Tuple[int, int, str, str, bytes, int, str, str]] = []
    for order, (topic, item) in enumerate(raw.items()):
        for log, pub, data in zip(item.log_times_ns, item.publish_times_ns, item.data):
            entries.append((log, order, topic, item.msg_type, data, pub, item.qos_yaml,
                            item.type_hash))
    ns = run.namespace
    commands = recording.float64_template().pack(data=result['command_v'])
    state = np.column_stack([result['internals'], result['fault']])
    names = list(recording.CONTROLLER_STATE_NAMES)
    states = recording.joint_state_template(names, n_position=len(names)).pack(
        run.stamps_ns, position=state)
    late = len(raw)
    for log, cmd, st in zip(run.log_times_ns.tolist(), commands, states):
        entries.append((log, late, ns + 'replay/valve_command', recording.FLOAT64, cmd, log,
                        None, None))
        entries.append((log, late + 1, ns + 'replay/controller_state', recording.JOINT_STATE,
                        st, log, None, None))
    entries.sort(key=lambda e: (e[0], e[1]))
    with rb.BagWriter(path) as bag:
        for name, data in run.metadata.items():
            if name != 'rosbag2':
                bag.add_metadata(name, data)
        bag.add_metadata('hydraulic_arc_replay', meta)
        for log, _, topic, msg_type, data, pub, qos, type_hash in entries:
            bag.write_raw(topic, msg_type, data, log, pub, qos_yaml=qos or None,
                          topic_type_hash=type_hash or None)
    return bag.message_count


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``replay`` arguments."""
    parser.add_argument('bag', type=pathlib.Path, metavar='BAG',
                        help='.mcap file or rosbag2 folder with the sensor topics')
    parser.add_argument('--controller', default=None,
                        help="arcv, dcarc or pid with the shipped gains for the bag's sample "
                             "period (default: the bag's own parameters from its metadata)")
    parser.add_argument('--gains', default=None, choices=('tuned', 'paper'),
                        help='shipped gain set instead of the bag\'s parameters (tuned when '
                             '--controller or --params is given)')
    parser.add_argument('--params', type=pathlib.Path, default=None,
                        help='params file whose controller_node.control.* entries overlay '
                             'the gain set (needed for a period without shipped gains), and '
                             'whose safety.* entries are the limits')
    parser.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR)
    parser.add_argument('--namespace', default=None,
                        help='axis namespace of the topics (default: the only one there is)')
    parser.add_argument('--out', type=pathlib.Path, default=None, metavar='NEW.mcap',
                        help='write the bag with replay/valve_command and '
                             'replay/controller_state added')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')


def run(args: argparse.Namespace) -> int:
    """Run ``replay``: print the command comparison (notes on stderr); exit status 0.

    A replay that faulted is a valid result (exit 0); bad input raises a
    :class:`ConfigError` or :class:`~hydraulic_arc.tools.analysis.AnalysisError`, which the
    CLI prints as one line with exit status 2.
    """
    if args.out is not None:
        rb.check_output(args.out)  # before the work, not after it
    data = analysis.load_run(args.bag, args.namespace, require=('angle',))
    setup = replay_setup(data, args.controller, args.gains, args.params, args.config_dir)
    params, source = setup.control, setup.params_source
    result = replay_run(data, params, setup.safety)
    report = summary(data, result, params, source, setup.safety_source, setup)
    if args.out is not None:
        meta = {'controller': params.controller, 'params_source': source,
                'params_file': str(args.params or ''), 'source_bag': str(args.bag),
                'controller_params': _yaml(params.to_mapping())}
        report['messages_written'] = write_replay_bag(args.out, args.bag, data, result, meta)
        report['out'] = str(args.out)
    for line in notices(report):
        print(line, file=sys.stderr)
    if args.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f'{key:30s} {value}')
    return 0


def _yaml(mapping: Dict[str, Any]) -> str:
    import yaml
    return yaml.safe_dump(mapping, sort_keys=False)


__all__ = ['replay_run', 'replay_setup', 'replay_params', 'ReplaySetup', 'bag_sample_period',
           'shipped_gains_files', 'params_from_metadata', 'summary', 'notices',
           'write_replay_bag', 'reference_from_metadata', 'WALL_CLOCK_FAULTS']
