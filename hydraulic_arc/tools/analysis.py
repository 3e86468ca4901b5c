"""Metrics and plots from recorded bags: ``python -m hydraulic_arc analyze BAG... [--plot DIR]``.

A pipeline in the shape of tracetools_analysis:

1. load: :func:`load_raw` reads the bag's messages undecoded (an ``.mcap`` file or a rosbag2
   folder with ``metadata.yaml``, e.g. from ``ros2 bag record -s mcap``); a bag whose
   writer was killed is read up to the damage with a ``TruncatedBagWarning``;
2. process: :func:`process` decodes the sensor and ``controller_state`` streams into arrays
   (vectorised for fixed-layout messages) and aligns them by header stamp;
3. data model: :class:`RunData`, one per bag;
4. metrics: :func:`run_metrics`, :func:`hydraulic_arc.core.metrics.tracking_metrics` with
   error = measured angle − y_d (from ``controller_state``);
5. plots: :func:`plot_runs`, several bags overlaid on one figure.

``T_estimate_rms_error_nm`` needs the true disturbance: it is null for a rig bag, and
computed from the scenario for a bag that says it came from a simulated plant (the
``hydraulic_arc`` metadata record of ``simulate --out``), via
:func:`hydraulic_arc.core.simulation.disturbance_series`. The module never imports rclpy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import warnings
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.bags import wire
from hydraulic_arc.core import rundata
from hydraulic_arc.core.errors import CliError, HydraulicArcError
from hydraulic_arc.core.controllers import INTERNALS

#: Topics (relative to the axis namespace) that analyze needs, and those it uses if present.
REQUIRED = ('angle', 'controller_state')
OPTIONAL = ('velocity', 'load_pressure', 'pressure_a', 'pressure_b', 'valve_command')


class AnalysisError(HydraulicArcError, ValueError):
    """A bag cannot be analysed; the message is one line naming the bag and what is missing."""


# ---------------------------------------------------------------------------------------------
# 1. Load

@dataclasses.dataclass
class RawTopic:
    """The undecoded messages of one topic, in file order."""

    topic: str
    msg_type: str
    qos_yaml: str
    type_hash: str
    log_times_ns: List[int] = dataclasses.field(default_factory=list)
    publish_times_ns: List[int] = dataclasses.field(default_factory=list)
    data: List[bytes] = dataclasses.field(default_factory=list)


def load_raw(path: 'str | pathlib.Path',
             wanted: Optional[Callable[[str], bool]] = None) -> Dict[str, RawTopic]:
    """
    Read the messages of a bag, undecoded.

    :param path: an ``.mcap`` file or a rosbag2 bag folder.
    :param wanted: keep only the topics for which this returns True; None keeps all.
    :return: ``{resolved topic: RawTopic}``.
    :raises hydraulic_arc.bags.rosbag_mcap.BagError: if the path is not a bag.
    """
    topics: Dict[str, RawTopic] = {}
    for schema, channel, message in rb.read_bag_raw(path, wanted, log_time_order=False):
        raw = topics.get(channel.topic)
        if raw is None:
            raw = RawTopic(channel.topic, schema.name if schema is not None else '',
                           channel.metadata.get('offered_qos_profiles', ''),
                           channel.metadata.get('topic_type_hash', ''))
            topics[channel.topic] = raw
        raw.log_times_ns.append(message.log_time)
        raw.publish_times_ns.append(message.publish_time)
        raw.data.append(message.data)
    return topics


# ---------------------------------------------------------------------------------------------
# 2. Process: CDR → arrays

# The decoders are the wire module's (one owner of CDR); named here as this step's API.
JointStates = wire.JointStates
decode_joint_states = wire.decode_joint_states
decode_fluid_pressure = wire.decode_fluid_pressure
decode_float64 = wire.decode_float64


# ---------------------------------------------------------------------------------------------
# 3. Data model

#: One recorded run: the package's one run-data container, built by :func:`process`.
RunData = rundata.RunData


def find_namespace(topics: Sequence[str], namespace: Optional[str] = None) -> str:
    """
    Return the namespace (``/`` or ``/axis1/``) whose ``angle`` topic the bag holds.

    :param topics: the bag's topics.
    :param namespace: the namespace asked for; None picks the only one there is.
    :raises AnalysisError: when none or several fit.
    """
    if namespace is not None:
        return '/' + namespace.strip('/') + '/' if namespace.strip('/') else '/'
    found = sorted({t[:-len('angle')] for t in topics
                    if t.endswith('/angle') and t[:-len('angle')] + 'controller_state' in topics})
    if len(found) == 1:
        return found[0]
    if not found:
        found = sorted({t[:-len('angle')] for t in topics if t.endswith('/angle')})
        if len(found) == 1:
            return found[0]
        return '/'
    raise AnalysisError(f"several axes in the bag ({', '.join(found)}): pick one with "
                        '--namespace')


def _gaps(stamps: np.ndarray, period_ns: Optional[int]) -> int:
    """Return how many samples are missing between consecutive stamps."""
    if stamps.size < 2 or not period_ns:
        return 0
    steps = np.round(np.diff(np.sort(stamps)) / period_ns).astype(np.int64)
    return int(np.sum(np.clip(steps - 1, 0, None)))


def _period_ns(stamps: np.ndarray) -> Optional[int]:
    if stamps.size < 2:
        return None
    diffs = np.diff(np.sort(stamps))
    diffs = diffs[diffs > 0]
    return int(np.median(diffs)) if diffs.size else None


def process(raw: Dict[str, RawTopic], path: str = '', namespace: Optional[str] = None,
            metadata: Optional[Dict[str, Dict[str, str]]] = None,
            require: Sequence[str] = REQUIRED, label: Optional[str] = None,
            bag_has: Optional[Sequence[str]] = None) -> RunData:
    """
    Turn a bag's messages into a :class:`RunData`.

    :param raw: from :func:`load_raw`.
    :param path: the bag's path (for labels and messages).
    :param namespace: the axis namespace; None detects it.
    :param metadata: the bag's metadata records
        (:func:`hydraulic_arc.bags.recording.bag_metadata`).
    :param require: topics (relative) that must be present.
    :param label: legend label; default: controller and bag name.
    :param bag_has: every topic of the bag (named when some are missing); default: ``raw``'s.
    :raises AnalysisError: naming the missing topics.
    """
    metadata = metadata or {}
    info = metadata.get(recording.METADATA_NAME, {})
    inputs = bag_inputs(info)
    if inputs and (namespace is None or _ns(namespace) == _ns(info.get('namespace', '/'))):
        ns = _ns(info.get('namespace', '/'))
    else:
        inputs = {}
        ns = find_namespace(list(raw), namespace)

    def topic_of(name: str) -> str:
        return inputs.get(name, ns + name)

    def has(name: str) -> bool:
        return topic_of(name) in raw and bool(raw[topic_of(name)].data)

    missing = [topic_of(name) for name in require if not has(name)]
    if missing:
        present = ', '.join(sorted(raw if bag_has is None else bag_has)) or 'none'
        raise AnalysisError(f"{path}: missing topic(s) {', '.join(missing)} "
                            f'(bag has: {present})')
    angle_topic = topic_of('angle')
    angle_js = decode_joint_states(raw[angle_topic].data)
    joint = _joint_index(angle_js.names, _joint_name(info), f'{path}: {angle_topic}')
    if angle_js.position.shape[1] <= joint:
        raise AnalysisError(f'{path}: {angle_topic} carries no position[{joint}]')
    angle_stamps, angle_rad = angle_js.stamps_ns, angle_js.position[:, joint]
    has_state = has('controller_state')
    if has_state:
        state = decode_joint_states(raw[topic_of('controller_state')].data)
        state_stamps = state.stamps_ns
        state_log = np.asarray(raw[topic_of('controller_state')].log_times_ns, dtype=np.int64)
        if 'yd' not in state.names:
            raise AnalysisError(f'{path}: {ns}controller_state has no yd entry in name[]')
    else:
        state_stamps = angle_stamps
        state_log = np.asarray(raw[angle_topic].log_times_ns, dtype=np.int64)
    # Align on the stamps present in both streams (first occurrence of each).
    stamps, i_angle, i_state = np.intersect1d(angle_stamps, state_stamps, assume_unique=False,
                                              return_indices=True)
    if stamps.size == 0:
        raise AnalysisError(f'{path}: no sample stamp appears in both {angle_topic} and '
                            f'{topic_of("controller_state")}')
    internals = np.full((stamps.size, len(INTERNALS)), np.nan)
    fault = None
    if has_state:
        for j, name in enumerate(state.names):
            if name in INTERNALS and j < state.position.shape[1]:
                internals[:, INTERNALS.index(name)] = state.position[i_state, j]
        if 'fault' in state.names:
            fault = state.position[i_state, state.names.index('fault')]
    configured = info.get('sample_period_s')
    period = (int(round(float(configured) * 1e9)) if configured else None) or _period_ns(stamps)
    velocity = np.full(stamps.size, np.nan)
    if has('velocity'):
        vel = (angle_js if topic_of('velocity') == angle_topic
               else decode_joint_states(raw[topic_of('velocity')].data))
        if vel.velocity.shape[1] > joint:
            velocity = _lookup(vel.stamps_ns, vel.velocity[:, joint], stamps)
    pressure = np.full(stamps.size, np.nan)
    # Pressure stamps may be skewed from the joint's (a driver's own card): nearest sample.
    tolerance = (period or 0) // 2
    if has('load_pressure'):
        p_stamps, p_values = decode_fluid_pressure(raw[topic_of('load_pressure')].data)
        pressure = _nearest(p_stamps, p_values, stamps, tolerance)
    elif has('pressure_a') and has('pressure_b'):
        # P_L = P_A − P_B (docs/nodes.md, "Topics"), each chamber matched to the sample.
        a_stamps, a_values = decode_fluid_pressure(raw[topic_of('pressure_a')].data)
        b_stamps, b_values = decode_fluid_pressure(raw[topic_of('pressure_b')].data)
        pressure = (_nearest(a_stamps, a_values, stamps, tolerance)
                    - _nearest(b_stamps, b_values, stamps, tolerance))
    dropped = {'angle': _gaps(angle_stamps, period)}
    if has_state:
        dropped['controller_state'] = _gaps(state_stamps, period)
    controller = info.get('controller', '')
    scenario = info.get('scenario', '')
    limit = float(info.get('command_limit_v', 10.0))
    true_dist = None
    setup = None
    if info.get('simulated_plant') == 'true':
        setup = recording.run_setup_from_metadata(info)
    if setup is not None:
        from hydraulic_arc.core.simulation import disturbance_series
        true_dist = disturbance_series(setup.scenario, stamps / 1e9)
    name = pathlib.Path(path).name if path else 'bag'
    from hydraulic_arc.tools.plotting import LABELS
    text = label or (f'{LABELS.get(controller, controller)} ({name})' if controller else name)
    unique_angle = np.unique(angle_stamps)
    unanswered = np.setdiff1d(unique_angle, stamps, assume_unique=True)
    lifecycle = _lifecycle(raw.get('/diagnostics'))
    measured = np.column_stack([angle_rad[i_angle], velocity, pressure])
    return RunData(scenario, controller, stamps / 1e9, measured, internals,
                   disturbance_nm=true_dist, fault=fault, command_limit_v=limit, label=text,
                   path=str(path), namespace=ns, stamps_ns=stamps,
                   log_times_ns=state_log[i_state], metadata=metadata,
                   counts={t: len(r.data) for t, r in raw.items()}, samples_dropped=dropped,
                   first_stamp_ns=int(unique_angle[0]) if unique_angle.size else None,
                   inactive_stamps_ns=unanswered,
                   sample_period_s=period / 1e9 if period else None, lifecycle=lifecycle,
                   inputs=dict(inputs))


def _ns(namespace: str) -> str:
    return '/' + namespace.strip('/') + '/' if namespace.strip('/') else '/'


def bag_inputs(info: Dict[str, str]) -> Dict[str, str]:
    """Return the recorder's input-to-topic mapping of a ``hydraulic_arc`` record ({} if none).

    recorder_node stores, for each controller input (``angle``, ``velocity``, ...), the topic
    it recorded for it: a driver's ``joint_states`` remapped to both ``angle`` and
    ``velocity`` is one topic in the bag, named twice here.
    """
    import yaml

    text = info.get('inputs')
    if not text:
        return {}
    try:
        mapping = yaml.safe_load(text)
    except yaml.YAMLError:
        return {}
    if not isinstance(mapping, dict):
        return {}
    return {str(k): str(v) for k, v in mapping.items()}


def _joint_name(info: Dict[str, str]) -> str:
    """Return the controller's ``joint_name`` parameter from the bag's provenance, or ''."""
    import yaml

    text = info.get('node_params')
    if not text:
        return ''
    try:
        (body,) = yaml.safe_load(text).values()
        value = body['ros__parameters'].get('joint_name', '')
    except (yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError):
        return ''
    return value if isinstance(value, str) else ''


def _joint_index(names: Sequence[str], joint: str, where: str) -> int:
    if not joint:
        return 0
    if joint not in names:
        raise AnalysisError(f"{where}: no joint '{joint}' in name[] ({', '.join(names)})")
    return list(names).index(joint)


def _lifecycle(diagnostics: Optional[RawTopic]) -> List[Tuple[int, str]]:
    """Return (time ns, lifecycle state) of each controller_node status on /diagnostics.

    The time is the message's log time: the recorder's clock, which is the sample clock
    (/clock in lock-step, the system clock on a rig), where a node's own header stamp may
    not be (its status timer runs on the steady clock).
    """
    if diagnostics is None:
        return []
    from mcap_ros2._dynamic import generate_dynamic

    full_type = recording.DIAGNOSTIC_ARRAY
    decode = generate_dynamic(full_type, rb.message_definition(full_type))[full_type]
    states: List[Tuple[int, str]] = []
    for data, stamp in zip(diagnostics.data, diagnostics.log_times_ns):
        try:
            msg = decode(data)
        except Exception:  # noqa: BLE001 - an undecodable status is skipped, not fatal
            continue
        for status in msg.status:
            if 'controller' not in status.name:
                continue
            for kv in status.values:
                if kv.key == 'lifecycle':
                    states.append((stamp, kv.value))
    states.sort(key=lambda entry: entry[0])   # stable: equal times keep their order
    return states


def _nearest(stamps: np.ndarray, values: np.ndarray, wanted: np.ndarray,
             tolerance_ns: int) -> np.ndarray:
    """Return the values whose stamp is nearest each wanted stamp, NaN beyond the tolerance."""
    out = np.full(wanted.size, np.nan)
    if not stamps.size:
        return out
    order = np.argsort(stamps, kind='stable')
    sorted_stamps, sorted_values = stamps[order], values[order]
    right = np.clip(np.searchsorted(sorted_stamps, wanted), 0, len(stamps) - 1)
    left = np.clip(right - 1, 0, len(stamps) - 1)
    pick = np.where(np.abs(sorted_stamps[left] - wanted) < np.abs(sorted_stamps[right] - wanted),
                    left, right)
    hit = np.abs(sorted_stamps[pick] - wanted) <= tolerance_ns
    out[hit] = sorted_values[pick[hit]]
    return out


def _lookup(stamps: np.ndarray, values: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Return values at the wanted stamps (NaN where a stamp is absent)."""
    order = np.argsort(stamps, kind='stable')
    sorted_stamps = stamps[order]
    idx = np.clip(np.searchsorted(sorted_stamps, wanted), 0, max(len(stamps) - 1, 0))
    out = np.full(wanted.size, np.nan)
    if stamps.size:
        hit = sorted_stamps[idx] == wanted
        out[hit] = values[order][idx[hit]]
    return out


def load_run(path: 'str | pathlib.Path', namespace: Optional[str] = None,
             require: Sequence[str] = REQUIRED, label: Optional[str] = None) -> RunData:
    """
    Load and process one bag (steps 1-3).

    :raises AnalysisError: if the bag is not a bag or lacks what is needed.
    """
    names = tuple(REQUIRED) + tuple(OPTIONAL) + ('diagnostics',)
    try:
        metadata = recording.bag_metadata(path)
        mapped = set(bag_inputs(metadata.get(recording.METADATA_NAME, {})).values())
        raw = load_raw(path, lambda topic: topic in mapped
                       or topic.rsplit('/', 1)[-1] in names)
        # load_raw keeps only the topics analyze reads: name the others too when some lack
        # (a damaged bag has already been reported once by load_raw).
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', rb.TruncatedBagWarning)
            bag_has = list(rb.bag_topics(path))
    except rb.BagError as err:
        raise AnalysisError(str(err)) from None
    try:
        return process(raw, str(path), namespace, metadata, require, label, bag_has)
    except wire.WireError as err:
        raise AnalysisError(f'{path}: {err}') from None


# ---------------------------------------------------------------------------------------------
# 4. Metrics

def run_metrics(run: RunData) -> Dict[str, Any]:
    """
    Return the metrics object of a recorded run, plus ``bag`` and ``samples_dropped``.

    The figures describe control only: samples with a latched fault (the command was 0 V
    and the reference frozen, so |e| there is the freeze, not the law) and sensor samples
    the controller did not answer (not active) are left out, and ``excluded`` says how
    many and how long (at the configured sample period). ``T_estimate_rms_error_nm`` is
    null unless the bag came from a simulated plant whose scenario it records.

    :raises AnalysisError: when no sample is left to analyse.
    """
    from hydraulic_arc.core.metrics import tracking_metrics

    keep = ~run.faulted
    if not keep.any():
        raise AnalysisError(f'{run.path}: every controlled sample is faulted: nothing to '
                            'analyse')
    true = run.disturbance_nm
    metrics = tracking_metrics(run.scenario, run.controller, run.t[keep], run.error[keep],
                               run.internals[keep], run.command_limit_v,
                               None if true is None else true[keep])
    metrics['bag'] = run.path
    metrics['samples_dropped'] = dict(run.samples_dropped)
    period = run.sample_period_s or 0.0
    faulted = int(np.count_nonzero(~keep))
    total = run.stamps_ns.size + run.inactive_samples
    metrics['excluded'] = {
        'faulted_samples': faulted, 'faulted_s': faulted * period,
        'inactive_samples': int(run.inactive_samples),
        'inactive_s': run.inactive_samples * period,
        'fraction': (faulted + run.inactive_samples) / total if total else 0.0}
    if run.fault is not None:
        metrics['fault_fraction'] = float(np.mean(run.faulted))
    return metrics


# ---------------------------------------------------------------------------------------------
# 5. Plots

def run_bounds(run: RunData) -> Dict[str, Tuple[float, float]]:
    """Return the bounds of Ω_ψ (15) the run's controller used (its metadata, else defaults)."""
    from hydraulic_arc.core.params import ConfigError, ControllerParams

    params = ControllerParams()
    try:
        stored = recording.controller_params_from_metadata(
            run.metadata.get(recording.METADATA_NAME, {}))
    except ConfigError:
        stored = None
    if stored is not None:
        params = stored[0]
    return {'J': (params.inertia_min_kgm2, params.inertia_max_kgm2),
            'B': (params.damping_min_nms_per_rad, params.damping_max_nms_per_rad),
            'T': (params.disturbance_min_nm, params.disturbance_max_nm)}


def inactive_spans(run: RunData) -> List[Tuple[float, float]]:
    """Return the (start, end) spans (s from the first sample) the controller did not answer.

    Runs of sensor samples without a controller_state (lifecycle not active), each sample
    counting one sample period; a gap in the sensor stream itself is missing data, not
    inactivity, and is not included.
    """
    stamps = run.inactive_stamps_ns
    if not stamps.size:
        return []
    period_ns = int(round((run.sample_period_s or 0.0) * 1e9)) or 1
    zero = run.first_stamp_ns if run.first_stamp_ns is not None else int(stamps[0])
    breaks = np.nonzero(np.diff(stamps) > 2 * period_ns)[0]
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [stamps.size - 1]])
    return [((int(stamps[a]) - zero) / 1e9, (int(stamps[b]) + period_ns - zero) / 1e9)
            for a, b in zip(starts, ends)]


def decorations(run: RunData) -> Dict[str, Any]:
    """Return what :func:`hydraulic_arc.tools.plotting.signals` draws besides the signals.

    Time from the run's first sensor sample, so that overlaid runs line up at their starts
    whatever the wall-clock time they were recorded at; faulted samples; the spans without
    control; the bounds of Ω_ψ (15); the lifecycle changes from /diagnostics.
    """
    zero = run.first_stamp_ns if run.first_stamp_ns is not None else 0
    lifecycle: List[Tuple[float, str]] = []
    for when, state in run.lifecycle:
        if (not lifecycle or lifecycle[-1][1] != state) and when >= zero:
            lifecycle.append(((when - zero) / 1e9, state))
    return {'t': run.t_rel, 'faulted': run.faulted, 'inactive': inactive_spans(run),
            'bounds': run_bounds(run), 'lifecycle': lifecycle}


def plot_runs(runs: Sequence[RunData], folder: 'str | pathlib.Path',
              title: Optional[str] = None) -> List[pathlib.Path]:
    """
    Write ``overview.png``, ``tracking_errors.png`` and ``signals.png``, runs overlaid.

    Every figure's time starts at each run's first sensor sample.

    :return: the files written.
    """
    from hydraulic_arc.tools import plotting

    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    title = title or ' vs '.join(run.label for run in runs)
    decor = [decorations(run) for run in runs]
    # The same runs on the plots' time axis (copies: the runs keep their stamps' times).
    shown = [dataclasses.replace(run, t=d['t']) for run, d in zip(runs, decor)]
    files = [folder / 'overview.png', folder / 'tracking_errors.png', folder / 'signals.png']
    plotting.overview(shown, title, files[0])
    plotting.tracking_errors(shown, title, files[1])
    plotting.signals(runs, decor, title, files[2])
    return files


# ---------------------------------------------------------------------------------------------
# Command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``analyze`` arguments."""
    parser.add_argument('bags', nargs='+', type=pathlib.Path, metavar='BAG',
                        help='.mcap files or rosbag2 folders (metadata.yaml)')
    parser.add_argument('--plot', type=pathlib.Path, default=None, metavar='DIR',
                        help='write overview.png, tracking_errors.png and signals.png (runs '
                             'overlaid, time from each run\'s first sample)')
    parser.add_argument('--json', action='store_true',
                        help='print one metrics JSON object per bag, one per line')
    parser.add_argument('--namespace', default=None,
                        help='axis namespace of the topics (default: the only one there is)')
    parser.add_argument('--label', action='append', default=None,
                        help='legend label, once per bag in order')
    parser.add_argument('--title', default=None, help='figure title')


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    return value


def run(args: argparse.Namespace) -> int:
    """Run ``analyze``: metrics of each bag, optionally plots; exit status 0."""

    labels = args.label or []
    if labels and len(labels) != len(args.bags):
        raise CliError(f'--label given {len(labels)} times for {len(args.bags)} bags')
    runs = []
    for i, bag in enumerate(args.bags):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always', rb.TruncatedBagWarning)
            runs.append(load_run(bag, args.namespace, label=labels[i] if labels else None))
        for warning in caught:
            print(f'hydraulic_arc: warning: {warning.message}', file=sys.stderr, flush=True)
    for item in runs:
        metrics = _json_safe(run_metrics(item))
        if args.json:
            print(json.dumps(metrics))
        else:
            info = item.metadata.get(recording.METADATA_NAME, {})
            print(f'# {item.path}')
            print(f"# controller {item.controller or 'unknown'}, scenario "
                  f"{item.scenario or 'unknown'}, sample period "
                  f"{info.get('sample_period_s', 'unknown')} s, recorded by "
                  f"{info.get('source', 'unknown')} (the bag's {recording.METADATA_NAME} "
                  'metadata)' if info else '# no hydraulic_arc metadata in the bag')
            for key, value in metrics.items():
                print(f'{key:28s} {value}')
    if args.plot is not None:
        for path in plot_runs(runs, args.plot, args.title):
            if not args.json:
                print(f'wrote {path}')
    return 0
