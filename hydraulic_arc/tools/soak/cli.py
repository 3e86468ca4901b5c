"""The soak verb: the run (nodes, start, events, finish) and its command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import signal
import sys
import time
from typing import Any, Callable

import numpy as np

from hydraulic_arc.core.errors import CliError
from hydraulic_arc.core.safety import fault_names
from hydraulic_arc.tools.demo import _domain_id
from hydraulic_arc.tools.soak.checks import read_bag_counts, run_checks, stall_times_from_bag
from hydraulic_arc.tools.soak.event import (ACTIVATE, CONFIGURE, DEACTIVATE, RSS_PERIOD_S,
                                            SCENARIO, Event)
from hydraulic_arc.tools.soak.harness import Soak
from hydraulic_arc.tools.soak.injectors import INJECTORS, schedule
from hydraulic_arc.tools.soak.processes import ProcessGroups, rss_mib, soak_commands
from hydraulic_arc.tools.soak.report import rss_report, summarise, table


def _progress_word(event: Event) -> str:
    """Say how an event went, as far as the soak can tell while it runs.

    A stall's 0 V is judged at the end by the bag's publish times (stall_times_from_bag):
    the soak's own receipt can be late where the stopped simulator held up the soak's
    process too, so a late live figure is not yet a failure.
    """
    if event.ok:
        return 'ok'
    if (event.kind == 'stall' and event.detected and event.recovered
            and event.time_to_zero_s is not None):
        return (f'0 V received {event.time_to_zero_s * 1e3:.0f} ms after the stop; '
                f'judged by the bag at the end')
    return 'FAILED: ' + event.detail


def run_soak(minutes: float, seed: int, domain: int, out_dir: pathlib.Path,
             progress: Callable[[str], None]) -> dict[str, Any]:
    """Run the soak; return the report (see the module docstring)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from rclpy.executors import SingleThreadedExecutor

    run_s = 60.0 * minutes
    out_dir.mkdir(parents=True, exist_ok=True)
    bag = (out_dir / 'soak.mcap').resolve()
    if bag.exists():
        raise CliError(f'{bag} exists: not overwriting it')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    children = ProcessGroups(dict(os.environ, PYTHONUNBUFFERED='1'))
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    rss: list[tuple[float, float]] = []
    report: dict[str, Any] = {'minutes': minutes, 'seed': seed, 'domain_id': domain,
                              'bag': str(bag), 'logs': str(children.logdir)}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        node = rclpy.create_node('hydraulic_arc_soak')
        # Not the nodes' EventsExecutor: in rclpy 7.1 it fails ("null argument to internal
        # routine") when a service response arrives; the subscriptions drain their queues.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        soak = Soak(node, executor, children)
        for command in soak_commands(bag):
            children.start(command)
        _start(soak, report, progress)
        controller_pid = children.proc('controller_node').pid
        soak.counting = True
        soak.t_start = time.monotonic()
        next_rss = 0.0
        progress(f'soak: {minutes:g} min, seed {seed}, domain {domain}, bag {bag}')
        for gap, kind in schedule(rng, list(INJECTORS)):
            since = time.monotonic()
            soak.spin(gap)
            bits = soak.unexpected_fault(since)
            if bits:      # a fault that no injection caused: recorded, reset, recovered
                why = soak.load_evidence(since, bits)
                # The supervisor caught it (detected); a failure unless the load explains it.
                event = Event('unexpected', f'fault {fault_names(bits)}', soak.elapsed(),
                              'no fault between events', detected=True, unexpected_bits=bits,
                              load_evidence=why)
                ok, message = soak.reset_fault()
                event.detail = f'restore: {message}'
                soak.check_recovery(event, ok)
                events.append(event)
                progress(f'{event.t_s:7.1f} s fault without an injection, {fault_names(bits)}: '
                         f"{'load: ' + why if why else 'NO load seen: a failure'}; {message}")
            if soak.elapsed() >= next_rss:
                value = rss_mib(controller_pid)
                if value is not None:
                    rss.append((soak.elapsed(), value))
                next_rss = soak.elapsed() + RSS_PERIOD_S
            # M minutes, and at least the first round: every kind once.
            if soak.elapsed() >= run_s and {e.kind for e in events} >= set(INJECTORS):
                break
            event = INJECTORS[kind](soak, rng)
            events.append(event)
            progress(f'{event.t_s:7.1f} s {event.kind:9s} {event.variant:40s} '
                     f'{_progress_word(event)}')
        value = rss_mib(controller_pid)
        if value is not None:
            rss.append((soak.elapsed(), value))
        soak.counting = False
        report['duration_s'] = soak.elapsed()
        stats = soak.trigger(soak.loop_stats)[1]
        report['loop_stats'] = json.loads(stats) if stats.startswith('{') else stats
        _finish(soak, report, bag, events)
        node.destroy_node()
    finally:
        signal.signal(signal.SIGTERM, previous)
        rclpy.try_shutdown()
        children.stop()         # SIGINT first: the recorder closes its bag
        children.kill_all()
    report['events'] = [dataclasses.asdict(e) | {'ok': e.ok} for e in events]
    report['by_kind'] = summarise(events)
    report['rss_mib'] = rss_report(rss, run_s)
    report['outputs'] = {'valve_commands': soak.n_commands, 'controller_states': soak.n_states,
                         'foreign_commands': soak.n_foreign, 'bad': soak.n_bad,
                         'bad_examples': soak.bad_outputs}
    report['checks'] = run_checks(report, events)
    report['ok'] = all(c['ok'] for c in report['checks'].values())
    return report


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


#: How long the soak waits for the controller's services after starting the nodes (s).
START_WAIT_S = 90.0


def _start(soak: Soak, report: dict[str, Any], progress: Callable[[str], None]) -> None:
    """Configure and activate the controller, start the simulator and the motion."""
    # The nodes import numpy, numba and rclpy first: on a small, loaded machine their
    # services come up tens of seconds after the start (10 s is each call's own wait).
    soak.spin(START_WAIT_S, soak.change.service_is_ready)
    for transition, label in ((CONFIGURE, 'configure'), (ACTIVATE, 'activate')):
        if not soak.transition(transition):
            soak.spin(0.2)
            log = soak.children.logdir / 'controller_node.log'
            raise RuntimeError(f'controller_node refused to {label}: {soak.children.tail(log)}')
    # The recorder must be listening before the first sample is published.
    soak.spin(30.0, lambda: soak.node.count_subscribers('/controller_state') >= 2
              and soak.node.count_subscribers('/angle') >= 3)
    started, message = soak.trigger(soak.sim_start)
    end = time.monotonic() + 30.0
    while not started and time.monotonic() < end:     # endpoints not matched yet
        soak.spin(0.1)
        started, message = soak.trigger(soak.sim_start)
    if not started:
        raise RuntimeError(f'actuator_sim_node did not start: {message}')
    if not soak.spin(10.0, lambda: len(soak.states) > 10):
        raise RuntimeError('no controller_state after the simulator started')
    for name in ('control.command_limit_v', 'safety.following_error_limit_rad',
                 'safety.sensor_timeout_s', 'safety.command_ramp_s', 'reference_mode',
                 'safety.max_overrun_s', 'safety.stamp_window_s',
                 'control.sample_period_s'):
        soak.node_params[name] = soak.param(name)
    soak.limit_v = float(soak.node_params['control.command_limit_v'])
    soak.error_limit = float(soak.node_params['safety.following_error_limit_rad'])
    report['controller'] = {'parameters': soak.node_params, 'motion': soak.start_motion()}
    progress(f"controller: {report['controller']}")
    first = Event('start', SCENARIO, 0.0, 'tracking')
    soak.check_recovery(first)
    if not first.recovered:
        raise RuntimeError(f'the axis does not track at the start of the soak:{first.detail}')


def _finish(soak: Soak, report: dict[str, Any], bag: pathlib.Path,
            events: list[Event]) -> None:
    """Deactivate, stop simulator and controller, let the recorder catch up, read the bag
    (its counts, and the stalls' 0 V timed by its publish times)."""
    report['final_deactivate'] = soak.transition(DEACTIVATE)
    soak.spin(0.3)
    windows = {t: (c[1], c[2]) for t, c in soak.received.items() if c[0]}
    report['child_exit_status'] = soak.children.stop(
        names=['actuator_sim_node', 'controller_node'])
    # Every message counted by the soak was sent before this point.
    want = {t: c[0] for t, c in soak.received.items() if c[0]}
    caught_up = soak.spin(60.0, lambda: all(soak.recorder_counts.get(t, 0) >= n
                                            for t, n in want.items()))
    report['child_exit_status'].update(soak.children.stop(names=['recorder_node'],
                                                          timeout_s=30.0))
    counts = read_bag_counts(bag, windows) if bag.exists() else {}
    stall_times_from_bag(bag, events, float(soak.node_params['safety.sensor_timeout_s']))
    report['bag_topics'] = {t: {'received': want[t], 'in_bag': counts.get(t, 0)}
                            for t in want}
    report['recorder_caught_up'] = caught_up


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the soak verb's options to ``parser``."""
    parser.add_argument('--minutes', type=float, default=10.0, metavar='M',
                        help='length of the run (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=0, metavar='K',
                        help='seed of the injector (numpy Generator; default: %(default)s)')
    parser.add_argument('--json', type=pathlib.Path, default=None, metavar='FILE',
                        help='write the report as JSON to this file')
    parser.add_argument('--out', type=pathlib.Path, default=None, metavar='DIR',
                        help='folder of the bag soak.mcap (default: out/soak/<time>)')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a free one claimed '
                        'for the run)')


def run(args: argparse.Namespace) -> int:
    """Run the soak verb; return 0 when every check passed, 1 when one failed."""
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        raise CliError(f'--minutes must be positive, got {args.minutes}')
    domain = _domain_id(args.domain_id)
    out = args.out or pathlib.Path('out') / 'soak' / time.strftime('%Y%m%d_%H%M%S')
    try:
        import rclpy  # noqa: F401 - only to fail early with a clear message
    except ImportError:
        raise CliError('rclpy is not importable: pip install -r requirements-ros.txt, or '
                       'source a ROS 2 Jazzy install') from None
    try:
        report = run_soak(args.minutes, args.seed, domain, out,
                          lambda line: print(line, file=sys.stderr, flush=True))
    except RuntimeError as exc:
        print(f"hydraulic_arc: error: soak stopped: {' '.join(str(exc).split())}",
              file=sys.stderr)
        return 1
    print(table(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1, default=str) + '\n')
    return 0 if report['ok'] else 1
