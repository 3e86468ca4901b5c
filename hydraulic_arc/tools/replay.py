"""Run a controller open loop over a bag's sensor streams: ``python -m hydraulic_arc replay``.

``replay BAG --controller C [--gains tuned|paper] [--params FILE] [--out NEW.mcap]`` feeds
the recorded angle, velocity and load pressure, sample by sample in stamp order, to a fresh
:class:`hydraulic_arc.core.controllers.Controller` (the class ``controller_node`` runs) and
compares what it commands with what was commanded. The reference y_d, ẏ_d, ÿ_d is taken
from the recorded ``controller_state`` when the bag has it, else rebuilt from the scenario
in the bag's ``hydraulic_arc`` metadata (as the controller node does, from the first
sample's measured state). ``--out`` writes a copy of the bag with ``replay/valve_command``
and ``replay/controller_state`` beside the originals, at the same log times.

Open loop: the plant does not see the replayed command, so the comparison means "what this
controller would have commanded in that state". The safety supervisor of the node is not
replayed (a limited or faulted sample differs). With the same controller and gains as the
recording, replay reproduces a ``simulate --out`` or lock-step bag exactly (max |Δu| = 0).
The module never imports rclpy.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any, Dict, List, Tuple

import numpy as np

from hydraulic_arc.tools import analysis
from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.core.controllers import INTERNALS, Controller
from hydraulic_arc.core.params import CONFIG_DIR, ConfigError, ControllerParams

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


def replay_run(run: analysis.RunData, params: ControllerParams) -> Dict[str, Any]:
    """
    Step a controller over a run's samples.

    :param run: from :func:`hydraulic_arc.tools.analysis.load_run`.
    :param params: the controller and its gains.
    :return: ``{'command_v', 'internals', 'recorded_command_v', 'reference_source'}``.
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
    if not np.all(np.isfinite(ref)):
        ref = reference_from_metadata(run, params.sample_period_s)
        source = 'scenario metadata'
    controller = Controller(params)
    out = np.empty((n, len(INTERNALS)))
    step = controller.step
    theta = run.angle_rad.tolist()
    omega = run.velocity_rad_s.tolist()
    p_l = pressure.tolist()
    yd, yd1, yd2 = (row.tolist() for row in ref)
    internals = controller.internals
    for k in range(n):
        step(theta[k], omega[k], p_l[k], yd[k], yd1[k], yd2[k])
        out[k] = internals
    return {'command_v': out[:, _I['u']], 'internals': out,
            'recorded_command_v': run.signal('u'), 'reference_source': source}


def summary(run: analysis.RunData, result: Dict[str, Any], params: ControllerParams,
            gains: str) -> Dict[str, Any]:
    """Return the comparison of replayed and recorded commands."""
    du = result['command_v'] - result['recorded_command_v']
    finite = np.isfinite(du)
    return {
        'bag': run.path,
        'recorded_controller': run.controller,
        'controller': params.controller,
        'gains': gains,
        'samples': int(run.stamps_ns.size),
        'reference_source': result['reference_source'],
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
    state = np.column_stack([result['internals'], np.zeros(run.stamps_ns.size)])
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
    parser.add_argument('--controller', required=True, help='arcv, dcarc or pid')
    parser.add_argument('--gains', default='tuned', choices=('tuned', 'paper'),
                        help='shipped gain set (default tuned)')
    parser.add_argument('--params', type=pathlib.Path, default=None,
                        help='params file whose controller_node.control.* entries overlay '
                             'the gain set')
    parser.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR)
    parser.add_argument('--namespace', default=None,
                        help='axis namespace of the topics (default: the only one there is)')
    parser.add_argument('--out', type=pathlib.Path, default=None, metavar='NEW.mcap',
                        help='write the bag with replay/valve_command and '
                             'replay/controller_state added')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')


def run(args: argparse.Namespace) -> int:
    """Run ``replay``: print the command comparison; exit status 0."""
    from hydraulic_arc.tools.cli import CliError
    from hydraulic_arc.core.setup_config import load_controller

    params = load_controller(args.controller, args.gains, args.config_dir,
                             params_file=args.params)
    try:
        data = analysis.load_run(args.bag, args.namespace, require=('angle',))
    except analysis.AnalysisError as err:
        raise CliError(str(err)) from None
    result = replay_run(data, params)
    report = summary(data, result, params, args.gains)
    if args.out is not None:
        meta = {'controller': params.controller, 'gains': args.gains,
                'params_file': str(args.params or ''), 'source_bag': str(args.bag),
                'controller_params': _yaml(params.to_mapping())}
        try:
            report['messages_written'] = write_replay_bag(args.out, args.bag, data, result,
                                                          meta)
        except rb.BagError as err:
            raise CliError(str(err)) from None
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


__all__ = ['replay_run', 'summary', 'write_replay_bag', 'reference_from_metadata']
