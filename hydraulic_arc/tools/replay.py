"""Run the axis core open loop over a bag's sensor streams: ``python -m hydraulic_arc replay``.

``replay BAG [--controller C] [--gains tuned|paper] [--params FILE] [--out NEW.mcap]`` feeds
the recorded angle, velocity and load pressure, sample by sample in the order the
controller answered them (log time), to a fresh
:class:`hydraulic_arc.core.axis.Axis` (what ``controller_node`` runs per sample: stamp
checks, the control law, the safety supervisor) and compares what it commands with what
was commanded.

Parameters: by default the bag's own, from its ``hydraulic_arc`` metadata record
(``params``: every ``control.*`` and ``safety.*`` value, DESIGN.md "Bags"); ``--controller``,
``--gains`` or ``--params`` choose the shipped gain set (overlaid by the file) instead. The
summary says which were used (``params_source``, ``safety_source``). Without ``safety.*``
values in the bag (a ``simulate`` bag: no supervisor ran), the supervisor's defaults are used
with the command ramp off, as ``simulate`` runs.

The reference y_d, ẏ_d, ÿ_d is the recorded ``controller_state``'s where it is finite, else
rebuilt from the scenario in the metadata (as the node does, from the first sample's
measured state), else the axis core's own hold. The steady clock of the axis core is the
log time of each sample's ``controller_state`` (when the controller's answer reached the
recorder), so stamp and timeout checks see what the node saw; a fault reset is not in a
bag, so one is replayed where the recorded fault bits go from latched to clear. With the
same parameters, replay reproduces the recorded command and the recorded fault bits.

Open loop: the plant does not see the replayed command, so the comparison means "what this
controller would have commanded in that state". The module never imports rclpy.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from hydraulic_arc.tools import analysis
from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.core.axis import I_FAULT, Axis, AxisOptions
from hydraulic_arc.core.controllers import INTERNALS
from hydraulic_arc.core.params import CONFIG_DIR, ConfigError, ControllerParams
from hydraulic_arc.core.safety import LATCHING, SafetyParams

_I = {name: i for i, name in enumerate(INTERNALS)}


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


def replay_params(run: analysis.RunData, controller: Optional[str], gains: Optional[str],
                  params_file: Optional[pathlib.Path],
                  config_dir: pathlib.Path = CONFIG_DIR) -> Tuple[ControllerParams, SafetyParams,
                                                                   str, str]:
    """
    Choose the parameters of a replay: the bag's own unless a gain set is asked for.

    :return: (control, safety, params_source, safety_source).
    :raises ConfigError: when neither the bag nor the arguments give a controller.
    """
    from hydraulic_arc.core.setup_config import load_controller

    control, safety = params_from_metadata(run.metadata.get(recording.METADATA_NAME, {}))
    if controller is None and gains is None and params_file is None and control:
        params = ControllerParams.from_mapping(control, f'{run.path}: bag metadata control')
        source = 'bag metadata'
    else:
        name = controller or (control or {}).get('controller') or run.controller
        if name not in ('arcv', 'dcarc', 'pid'):
            raise ConfigError(f'{run.path}: the bag records no controller parameters; give '
                              '--controller')
        params = load_controller(name, gains or 'tuned', config_dir, params_file=params_file)
        source = f"shipped {gains or 'tuned'} gains" + (f' + {params_file}' if params_file
                                                        else '')
    if params_file is not None:
        from hydraulic_arc.core.params import node_params, subtree
        given = subtree(node_params(params_file, 'controller_node'), 'safety')
        if given:
            limits = SafetyParams.from_mapping(given, f'{params_file}: controller_node.safety',
                                               require_all=False)
            return params, limits, source, str(params_file)
    if safety:
        limits = SafetyParams.from_mapping(safety, f'{run.path}: bag metadata safety',
                                           require_all=False)
        return params, limits, source, 'bag metadata'
    return (params, SafetyParams().replace(command_ramp_s=0.0), source,
            'defaults, command ramp off (the bag records no safety.* values)')


def replay_run(run: analysis.RunData, params: ControllerParams,
               safety: Optional[SafetyParams] = None) -> Dict[str, Any]:
    """
    Step the axis core over a run's samples.

    :param run: from :func:`hydraulic_arc.tools.analysis.load_run`.
    :param params: the controller and its gains.
    :param safety: the supervisor's limits (default: defaults with the command ramp off).
    :return: ``{'command_v', 'internals', 'fault', 'recorded_command_v', 'recorded_fault',
        'reference_source', 'resets'}``.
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
    return {'command_v': out[:, _I['u']], 'internals': out, 'fault': fault,
            'recorded_command_v': run.signal('u'), 'recorded_fault': recorded_fault,
            'reference_source': source, 'resets': resets}


def summary(run: analysis.RunData, result: Dict[str, Any], params: ControllerParams,
            params_source: str, safety_source: str = '') -> Dict[str, Any]:
    """Return the comparison of replayed and recorded commands and fault bits."""
    du = result['command_v'] - result['recorded_command_v']
    finite = np.isfinite(du)
    replayed_fault = np.nan_to_num(result['fault'], nan=-1).astype(np.int64)
    recorded_fault = result['recorded_fault']
    return {
        'bag': run.path,
        'recorded_controller': run.controller,
        'controller': params.controller,
        'params_source': params_source,
        'safety_source': safety_source,
        'samples': int(run.stamps_ns.size),
        'reference_source': result['reference_source'],
        'fault_samples_recorded': int(np.count_nonzero(recorded_fault)),
        'fault_samples_replayed': int(np.count_nonzero(replayed_fault > 0)),
        'fault_mismatch_samples': int(np.count_nonzero(replayed_fault != recorded_fault)),
        'resets_replayed': result['resets'],
        'command_rms_difference_v': float(np.sqrt(np.mean(du[finite] ** 2)))
        if finite.any() else None,
        'command_max_abs_difference_v': float(np.max(np.abs(du[finite])))
        if finite.any() else None,
        'replayed_max_abs_command_v': float(np.max(np.abs(result['command_v']))),
    }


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
                        help="arcv, dcarc or pid with a shipped gain set (default: the bag's "
                             'own parameters from its metadata)')
    parser.add_argument('--gains', default=None, choices=('tuned', 'paper'),
                        help='shipped gain set instead of the bag\'s parameters (tuned when '
                             '--controller or --params is given)')
    parser.add_argument('--params', type=pathlib.Path, default=None,
                        help='params file whose controller_node.control.* entries overlay '
                             'the gain set, and whose safety.* entries are the limits')
    parser.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR)
    parser.add_argument('--namespace', default=None,
                        help='axis namespace of the topics (default: the only one there is)')
    parser.add_argument('--out', type=pathlib.Path, default=None, metavar='NEW.mcap',
                        help='write the bag with replay/valve_command and '
                             'replay/controller_state added')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')


def run(args: argparse.Namespace) -> int:
    """Run ``replay``: print the command comparison; exit status 0."""
    if args.out is not None:
        rb.check_output(args.out)  # before the work, not after it
    data = analysis.load_run(args.bag, args.namespace, require=('angle',))
    params, safety, source, safety_source = replay_params(data, args.controller, args.gains,
                                                         args.params, args.config_dir)
    result = replay_run(data, params, safety)
    report = summary(data, result, params, source, safety_source)
    if args.out is not None:
        meta = {'controller': params.controller, 'params_source': source,
                'params_file': str(args.params or ''), 'source_bag': str(args.bag),
                'controller_params': _yaml(params.to_mapping())}
        report['messages_written'] = write_replay_bag(args.out, args.bag, data, result, meta)
        report['out'] = str(args.out)
    if args.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f'{key:30s} {value}')
    return 0


def _yaml(mapping: Dict[str, Any]) -> str:
    import yaml
    return yaml.safe_dump(mapping, sort_keys=False)


__all__ = ['replay_run', 'replay_params', 'params_from_metadata', 'summary',
           'write_replay_bag', 'reference_from_metadata']
