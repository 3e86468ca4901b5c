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
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.bags import wire
from hydraulic_arc.core import rundata
from hydraulic_arc.core.errors import CliError, HydraulicArcError
from hydraulic_arc.core.controllers import INTERNALS

#: Topics (relative to the axis namespace) that analyze needs, and those it uses if present.
REQUIRED = ('angle', 'controller_state')
OPTIONAL = ('velocity', 'load_pressure', 'valve_command')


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
    :param metadata: the bag's metadata records (:func:`hydraulic_arc.bags.recording.bag_metadata`).
    :param require: topics (relative) that must be present.
    :param label: legend label; default: controller and bag name.
    :param bag_has: every topic of the bag (named when some are missing); default: ``raw``'s.
    :raises AnalysisError: naming the missing topics.
    """
    metadata = metadata or {}
    ns = find_namespace(list(raw), namespace)
    missing = [ns + name for name in require if ns + name not in raw or not raw[ns + name].data]
    if missing:
        present = ', '.join(sorted(raw if bag_has is None else bag_has)) or 'none'
        raise AnalysisError(f"{path}: missing topic(s) {', '.join(missing)} "
                            f'(bag has: {present})')
    angle_js = decode_joint_states(raw[ns + 'angle'].data)
    if angle_js.position.shape[1] < 1:
        raise AnalysisError(f'{path}: {ns}angle carries no position[0]')
    angle_stamps, angle_rad = angle_js.stamps_ns, angle_js.position[:, 0]
    has_state = ns + 'controller_state' in raw and raw[ns + 'controller_state'].data
    if has_state:
        state = decode_joint_states(raw[ns + 'controller_state'].data)
        state_stamps = state.stamps_ns
        state_log = np.asarray(raw[ns + 'controller_state'].log_times_ns, dtype=np.int64)
        if 'yd' not in state.names:
            raise AnalysisError(f'{path}: {ns}controller_state has no yd entry in name[]')
    else:
        state_stamps = angle_stamps
        state_log = np.asarray(raw[ns + 'angle'].log_times_ns, dtype=np.int64)
    # Align on the stamps present in both streams (first occurrence of each).
    stamps, i_angle, i_state = np.intersect1d(angle_stamps, state_stamps, assume_unique=False,
                                              return_indices=True)
    if stamps.size == 0:
        raise AnalysisError(f'{path}: no sample stamp appears in both {ns}angle and '
                            f'{ns}controller_state')
    internals = np.full((stamps.size, len(INTERNALS)), np.nan)
    fault = None
    if has_state:
        for j, name in enumerate(state.names):
            if name in INTERNALS and j < state.position.shape[1]:
                internals[:, INTERNALS.index(name)] = state.position[i_state, j]
        if 'fault' in state.names:
            fault = state.position[i_state, state.names.index('fault')]
    velocity = np.full(stamps.size, np.nan)
    if ns + 'velocity' in raw and raw[ns + 'velocity'].data:
        vel = decode_joint_states(raw[ns + 'velocity'].data)
        if vel.velocity.shape[1] >= 1:
            velocity = _lookup(vel.stamps_ns, vel.velocity[:, 0], stamps)
    pressure = np.full(stamps.size, np.nan)
    if ns + 'load_pressure' in raw and raw[ns + 'load_pressure'].data:
        p_stamps, p_values = decode_fluid_pressure(raw[ns + 'load_pressure'].data)
        pressure = _lookup(p_stamps, p_values, stamps)
    period = _period_ns(stamps)
    dropped = {'angle': _gaps(angle_stamps, period)}
    if has_state:
        dropped['controller_state'] = _gaps(state_stamps, period)
    info = metadata.get(recording.METADATA_NAME, {})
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
    measured = np.column_stack([angle_rad[i_angle], velocity, pressure])
    return RunData(scenario, controller, stamps / 1e9, measured, internals,
                   disturbance_nm=true_dist, fault=fault, command_limit_v=limit, label=text,
                   path=str(path), namespace=ns, stamps_ns=stamps,
                   log_times_ns=state_log[i_state], metadata=metadata,
                   counts={t: len(r.data) for t, r in raw.items()}, samples_dropped=dropped)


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
    names = tuple(REQUIRED) + tuple(OPTIONAL)
    try:
        raw = load_raw(path, lambda topic: topic.rsplit('/', 1)[-1] in names)
        metadata = recording.bag_metadata(path)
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
    Return the DESIGN.md metrics of a recorded run, plus ``bag`` and ``samples_dropped``.

    ``T_estimate_rms_error_nm`` is null unless the bag came from a simulated plant whose
    scenario it records.
    """
    from hydraulic_arc.core.metrics import tracking_metrics

    metrics = tracking_metrics(run.scenario, run.controller, run.t, run.error,
                               run.internals, run.command_limit_v, run.disturbance_nm)
    metrics['bag'] = run.path
    metrics['samples_dropped'] = dict(run.samples_dropped)
    if run.fault is not None:
        metrics['fault_fraction'] = float(np.mean(np.nan_to_num(run.fault) != 0))
    return metrics


# ---------------------------------------------------------------------------------------------
# 5. Plots

def plot_runs(runs: Sequence[RunData], folder: 'str | pathlib.Path',
              title: Optional[str] = None) -> List[pathlib.Path]:
    """
    Write ``overview.png`` and ``tracking_errors.png`` with all runs overlaid.

    :return: the files written.
    """
    from hydraulic_arc.tools import plotting

    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    title = title or ' vs '.join(run.label for run in runs)
    files = [folder / 'overview.png', folder / 'tracking_errors.png']
    plotting.overview(runs, title, files[0])
    plotting.tracking_errors(runs, title, files[1])
    return files


# ---------------------------------------------------------------------------------------------
# Command line

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``analyze`` arguments."""
    parser.add_argument('bags', nargs='+', type=pathlib.Path, metavar='BAG',
                        help='.mcap files or rosbag2 folders (metadata.yaml)')
    parser.add_argument('--plot', type=pathlib.Path, default=None, metavar='DIR',
                        help='write overview.png and tracking_errors.png (runs overlaid)')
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
            print(f'# {item.path}')
            for key, value in metrics.items():
                print(f'{key:28s} {value}')
    if args.plot is not None:
        for path in plot_runs(runs, args.plot, args.title):
            if not args.json:
                print(f'wrote {path}')
    return 0
