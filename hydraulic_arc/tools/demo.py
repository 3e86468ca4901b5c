"""The ``demo`` verb: the simulated axis and the controller as two ROS 2 processes.

``python -m hydraulic_arc demo`` starts ``actuator_sim_node`` and ``controller_node`` (and
any :data:`EXTRA_NODES`, e.g. the recorder) as separate processes on localhost DDS
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, its own ``ROS_DOMAIN_ID``), configures and
activates the controller through its lifecycle services, starts the simulator, collects
``controller_state`` and prints the metrics object (docs/cli.md) with the loop speed.

In lock-step mode the metrics equal ``python -m hydraulic_arc simulate`` for the same
scenario and controller (``--compare`` checks it to 1e-9 relative). ``--compose`` runs
both nodes in one process with one executor (:mod:`hydraulic_arc.nodes.composed`). The
``loop`` block carries the speed and the controller's own ``~/loop_stats``: latency from
the sample's last message to the command publish (``latency_us_p50``, ``latency_us_p99``)
and, in real time, ``late_fraction``. rclpy is imported only when the demo runs, so
``--help`` works without ROS.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Sequence

import numpy as np

from hydraulic_arc.core.controllers import I_E, INTERNALS
from hydraulic_arc.core.metrics import result_metrics, tracking_metrics
from hydraulic_arc.core.errors import ConfigError, HydraulicArcError
from hydraulic_arc.core.excitation import OPEN_LOOP_REFERENCES
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import (CONTROLLERS, EXCITE_SCENARIOS, GAIN_SETS, SCENARIOS,
                                             RunSetup, load_setup)
from hydraulic_arc.core.simulation import DEFAULT_SUBSTEPS, disturbance_series, simulate
from hydraulic_arc.tools.localhost_dds import apply_localhost, claim_domain, lease_domains


@dataclasses.dataclass
class NodeCommand:
    """One child process of the demo: a name (for messages) and its argv."""

    name: str
    argv: list[str]


#: Hook for more processes (the recorder): functions (args, setup, config_dir) returning a
#: NodeCommand, or None to start nothing. They start after the simulator and controller.
EXTRA_NODES: list[Callable[[argparse.Namespace, RunSetup, pathlib.Path],
                           NodeCommand | None]] = []

#: Sensor timeout of the controller in lock-step runs (s of wall clock).
LOCKSTEP_SENSOR_TIMEOUT_S = 5.0

#: Default sample period of --mode realtime (s): at 0.2 ms two processes on a small machine
#: answer only a few samples in a hundred in time (docs/nodes.md); at 2 ms most of them.
REALTIME_PERIOD_S = 0.002

#: Relative tolerance of ``--compare`` (the core guarantees bit identity; 1e-9 is the spec).
COMPARE_RTOL = 1e-9


def add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo verb's options to ``parser``."""
    parser.add_argument('--scenario', default='sine_dist',
                        choices=SCENARIOS + EXCITE_SCENARIOS,
                        help='scenario of config/scenarios.yaml (default: %(default)s)')
    parser.add_argument('--controller', default='arcv', choices=CONTROLLERS,
                        help='control law (default: %(default)s)')
    parser.add_argument('--mode', default='lockstep', choices=('lockstep', 'realtime'),
                        help='lockstep: the simulator owns /clock and waits for each '
                        'command; realtime: wall-clock sampling (default: %(default)s)')
    parser.add_argument('--gains', default='tuned', choices=tuple(GAIN_SETS),
                        help='gain set (default: %(default)s)')
    parser.add_argument('--duration', type=float, default=1.0, metavar='S',
                        help='simulated seconds; 0 runs the full scenario '
                        '(default: %(default)s)')
    parser.add_argument('--period', type=float, default=None, metavar='S',
                        help='sample period of both nodes (default: the config\'s 0.2 ms in '
                        f'lockstep, {REALTIME_PERIOD_S * 1e3:g} ms in realtime, which is what '
                        'rclpy keeps up with on a small machine)')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a free one claimed '
                        'for the run)')
    parser.add_argument('--compose', action='store_true',
                        help='run the simulator and the controller in one process with one '
                        'executor (hydraulic_arc.nodes.composed), still over DDS topics')
    parser.add_argument('--compare', action='store_true',
                        help='also run simulate and report whether the metrics agree')
    parser.add_argument('--timeout', type=float, default=300.0, metavar='S',
                        help='give up after this many wall seconds (default: %(default)s)')
    parser.add_argument('--record', metavar='MCAP', default=None,
                        help='record the run with recorder_node into this file (default: '
                        'out/demo/<scenario>_<controller>_<time>.mcap)')
    parser.add_argument('--no-record', action='store_true', help='do not record the run')
    parser.add_argument('--json', action='store_true', help='print only the metrics JSON')
    parser.add_argument('--save', metavar='NPZ', default=None,
                        help='also write the collected controller_state (t, k, internals, '
                        'fault) to this .npz file')


#: Name of the recorder's status on /diagnostics, whose ``count <topic>`` values tell the
#: demo when everything is on disk.
RECORDER_STATUS = 'recorder_node: bag'
#: The controller's status in /diagnostics (controller_node._publish_diagnostics).
CONTROLLER_STATUS = 'controller_node: axis controller'


def bag_path(args: argparse.Namespace) -> pathlib.Path | None:
    """Return the file the demo records into, or None with ``--no-record``.

    The default name is timestamped once per run and kept on ``args``, so the recorder and
    the metrics name the same file.
    """
    if getattr(args, 'no_record', False):
        return None
    if not getattr(args, 'record', None):
        stamp = time.strftime('%Y%m%d_%H%M%S')
        args.record = str(pathlib.Path('out') / 'demo'
                          / f'{args.scenario}_{args.controller}_{stamp}.mcap')
    return pathlib.Path(args.record).resolve()


def recorder_command(args: argparse.Namespace, setup: RunSetup,
                     config: pathlib.Path) -> NodeCommand | None:
    """Return the recorder process of the run (all topics, /clock in lock-step)."""
    path = bag_path(args)
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    sim_time = 'true' if args.mode == 'lockstep' else 'false'
    return NodeCommand('recorder_node', [
        sys.executable, '-m', 'hydraulic_arc.nodes.recorder_node', '--ros-args',
        '-p', f'output_dir:={path.parent}', '-p', f'file_name:={path.name}',
        '-p', f'use_sim_time:={sim_time}',
        '-p', f'sample_period_s:={float(setup.controller.sample_period_s)!r}'])


EXTRA_NODES.append(recorder_command)


def _domain_id(requested: int | None) -> int:
    """Return the run's ROS_DOMAIN_ID: the one asked for, $ROS_DOMAIN_ID, else a free one.

    A free one is claimed (:func:`~hydraulic_arc.tools.localhost_dds.lease_domains`) for the
    life of the run, so no other run on this machine gets it; one asked for is claimed too
    where nobody holds it (a test that leased it for this child does), so that later
    automatic leases avoid it.
    """
    if requested is not None:
        if not 0 <= requested <= 232:
            raise ConfigError(f'--domain-id must lie in 0..232, got {requested}')
        claim_domain(requested)
        return requested
    env = os.environ.get('ROS_DOMAIN_ID', '')
    if env.isdigit():
        claim_domain(int(env))
        return int(env)
    return lease_domains(1)[0]


def node_commands(args: argparse.Namespace, setup: RunSetup,
                  config: pathlib.Path) -> list[NodeCommand]:
    """Return the simulator and controller processes (then :data:`EXTRA_NODES`)."""
    py = [sys.executable, '-m']
    duration = repr(float(setup.scenario.duration_s))
    period = repr(float(setup.controller.sample_period_s))
    gains = config / GAIN_SETS[args.gains]
    sim = py + ['hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
                '--params-file', str(config / 'actuator_sim.yaml'),
                '-p', f'mode:={args.mode}', '-p', f'scenario:={args.scenario}',
                '-p', f'duration_s:={duration}', '-p', f'sample_period_s:={period}',
                '-p', f'substeps:={DEFAULT_SUBSTEPS}', '-p', 'autostart:=false']
    ctrl = py + ['hydraulic_arc.nodes.controller_node', '--ros-args',
                 '--params-file', str(gains),
                 '-p', f'control.controller:={args.controller}',
                 '-p', f'scenario:={args.scenario}', '-p', f'duration_s:={duration}',
                 '-p', f"use_sim_time:={'true' if args.mode == 'lockstep' else 'false'}"]
    ctrl += ['-p', f'control.sample_period_s:={period}',
             '-p', f'control.accel_filter_hz:={float(setup.controller.accel_filter_hz)!r}',
             # demo runs the scenario on activation with the full limit at once, as
             # simulate does (the rig default holds the angle and ramps the limit).
             '-p', 'reference_mode:=scenario', '-p', 'safety.command_ramp_s:=0.0']
    if args.mode == 'lockstep':
        # The loop runs at whatever pace the CPUs allow: a stall of a shared machine is no
        # sensor failure, so the wall-clock sensor timeout is relaxed.
        ctrl += ['-p', f'safety.sensor_timeout_s:={LOCKSTEP_SENSOR_TIMEOUT_S!r}']
    if getattr(args, 'compose', False):
        # One process, one executor; each node gets its own ROS arguments (cli_args).
        commands = [NodeCommand('composed', py + [
            'hydraulic_arc.nodes.composed', '--sim-args', shlex.join(sim[3:]),
            '--controller-args', shlex.join(ctrl[3:])])]
    else:
        commands = [NodeCommand('actuator_sim_node', sim),
                    NodeCommand('controller_node', ctrl)]
    for extra in EXTRA_NODES:
        command = extra(args, setup, config)
        if command is not None:
            commands.append(command)
    return commands


class _Children:
    """The demo's child processes; stops every one of them, whatever happens."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        self.logdir = pathlib.Path(tempfile.mkdtemp(prefix='hydraulic_arc_demo_'))
        self.procs: list[tuple[str, subprocess.Popen, pathlib.Path]] = []

    def start(self, command: NodeCommand) -> None:
        log = self.logdir / f'{command.name}.log'
        with open(log, 'wb') as out:
            proc = subprocess.Popen(command.argv, stdout=out, stderr=subprocess.STDOUT,
                                    env=self.env, stdin=subprocess.DEVNULL)
        self.procs.append((command.name, proc, log))

    def check_alive(self) -> None:
        for name, proc, log in self.procs:
            if proc.poll() is not None:
                raise RuntimeError(f'{name} exited with status {proc.returncode}: '
                                   f'{self.tail(log)}')

    @staticmethod
    def tail(log: pathlib.Path) -> str:
        try:
            lines = log.read_text(errors='replace').strip().splitlines()
        except OSError:
            return ''
        return lines[-1] if lines else '(no output)'

    def stop(self, timeout_s: float = 30.0) -> dict[str, int]:
        """Send SIGINT to every child, then SIGKILL what is left; return exit statuses.

        The grace is long because a clean exit (rclpy shutdown, the recorder's last chunk)
        can take many seconds on a heavily loaded machine: a child SIGKILLed after it had
        finished would fail the run on its exit status.
        """
        for _, proc, _ in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        codes = {}
        for name, proc, _ in self.procs:
            try:
                codes[name] = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait()
        return codes


class DemoError(HydraulicArcError):
    """The closed loop did not run to its end; the message names why and where the logs are."""


@dataclasses.dataclass
class DemoResult:
    """What one closed-loop run of the demo gives: its metrics and the loop figures."""

    metrics: dict[str, Any]          #: the metrics object, with ``loop`` in it
    exit_status: dict[str, int]      #: each child process's exit status
    logdir: str                      #: where the children's logs are

    @property
    def loop(self) -> dict[str, Any]:
        """Return the ``loop`` block: speed and the controller's ``~/loop_stats``."""
        return self.metrics['loop']

    @property
    def steps_per_s(self) -> float:
        """Return the answered samples per wall second."""
        return float(self.loop['steps_per_s'])

    def figure(self, key: str) -> float | None:
        """Return a number of the ``loop`` block (e.g. ``latency_us_p99``), None if absent."""
        value = self.loop.get(key)
        return None if value is None else float(value)

    @property
    def failed(self) -> dict[str, int]:
        """Return the children that exited with a non-zero status."""
        return {name: code for name, code in self.exit_status.items() if code != 0}


def demo_options(**overrides: Any) -> argparse.Namespace:
    """Return the demo's options: its command-line defaults with ``overrides`` applied.

    :param overrides: option names as attributes (``mode='realtime'``, ``no_record=True``).
    :raises ConfigError: for a name the demo has no option for.
    """
    parser = argparse.ArgumentParser()
    add_demo_arguments(parser)
    args = parser.parse_args([])
    for key, value in overrides.items():
        if not hasattr(args, key):
            raise ConfigError(f'demo has no option {key!r}')
        setattr(args, key, value)
    return args


def _setup(args: argparse.Namespace) -> RunSetup:
    """Return the run's set-up from the options (duration and period applied)."""
    setup = load_setup(args.scenario, args.controller, args.gains)
    if args.duration is not None and args.duration < 0:
        raise ConfigError(f'--duration must be >= 0, got {args.duration:g}')
    if args.duration:
        setup = dataclasses.replace(
            setup, scenario=setup.scenario.replace(duration_s=float(args.duration)))
    period = args.period or (REALTIME_PERIOD_S if args.mode == 'realtime' else None)
    if period is not None:
        ctrl = setup.controller
        # Keep the acceleration estimator below Nyquist at a slower sampling.
        setup = dataclasses.replace(setup, controller=ctrl.replace(
            sample_period_s=float(period),
            accel_filter_hz=min(ctrl.accel_filter_hz, 0.2 / period)))
    return setup


def run_closed_loop(args: argparse.Namespace) -> DemoResult:
    """
    Run the closed loop once (the demo without its printing): what ``bench`` measures.

    Sets localhost discovery on the run's domain in this process (rclpy reads it at init).

    :param args: from :func:`demo_options` or the command line.
    :return: the metrics, the loop figures and the children's exit statuses.
    :raises ConfigError: for bad options.
    :raises DemoError: when rclpy is missing or the loop does not run to its end.
    """
    setup = _setup(args)
    apply_localhost(_domain_id(args.domain_id))
    try:
        import rclpy  # noqa: F401 - only to fail early with a clear message
    except ImportError:
        raise DemoError('rclpy is not importable: pip install -r requirements-ros.txt, or '
                        'source a ROS 2 Jazzy install') from None
    children = _Children(dict(os.environ))
    try:
        metrics = _run(args, setup, children)
    except (RuntimeError, TimeoutError) as exc:
        codes = children.stop()
        raise DemoError(f'{exc} (logs in {children.logdir}; exit statuses {codes})') from None
    except KeyboardInterrupt:
        children.stop()
        raise
    codes = children.stop()
    metrics['loop']['child_exit_status'] = codes
    if args.compare:
        run = simulate(setup.scenario, setup.controller, setup.plant, setup.sensor,
                       args.scenario)
        # The demo's error is measured θ − y_d (it never sees the true state): compare it
        # with simulate's measured error, else sensor noise alone would read as a mismatch.
        reference = result_metrics(dataclasses.replace(run, state=None),
                                   setup.controller.command_limit_v)
        metrics['equals_simulate'] = metrics_agree(metrics, reference, COMPARE_RTOL)
    return DemoResult(metrics, codes, str(children.logdir))


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo verb; return the exit status (0 on success, 1 when the run failed).

    :raises ConfigError: for bad options (the command line prints it, exit status 2).
    """
    try:
        result = run_closed_loop(args)
    except DemoError as exc:
        print(f'hydraulic_arc: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('hydraulic_arc: interrupted', file=sys.stderr)
        return 130
    metrics = result.metrics
    if args.json:
        print(json.dumps(metrics))
    else:
        print(json.dumps(metrics, indent=2))
        loop = metrics['loop']
        print(f"{loop['mode']}: {loop['steps']} steps in {loop['wall_s']:.2f} s wall, "
              f"{loop['steps_per_s']:.0f} steps/s, real-time factor "
              f"{loop['real_time_factor']:.3g}", file=sys.stderr)
    if result.failed:
        print(f'hydraulic_arc: error: children exited with {result.failed} '
              f'(logs in {result.logdir})', file=sys.stderr)
        return 1
    if args.compare and not metrics['equals_simulate']:
        print('hydraulic_arc: error: lock-step metrics differ from simulate', file=sys.stderr)
        return 1
    return 0


def metrics_agree(a: dict[str, Any], b: dict[str, Any], rtol: float) -> bool:
    """Return True when the metrics keys of two objects agree to ``rtol``."""
    def close(x: Any, y: Any) -> bool:
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(close(x[k], y[k]) for k in x)
        if isinstance(x, (int, float)) and isinstance(y, (int, float)):
            if math.isnan(x) or math.isnan(y):
                return math.isnan(x) and math.isnan(y)
            return abs(x - y) <= rtol * max(abs(x), abs(y)) or x == y
        return x == y
    keys = [k for k in b if k in ('scenario', 'controller', 'duration_s', 'steps',
                                  'max_abs_error_rad', 'rms_error_rad',
                                  'max_abs_error_after_1s_rad', 'max_abs_command_v',
                                  'command_saturated_fraction', 'estimates_final',
                                  'estimate_in_bounds_fraction', 'T_estimate_rms_error_nm')]
    return all(close(a.get(k), b[k]) for k in keys)


def _run(args: argparse.Namespace, setup: RunSetup, children: _Children) -> dict[str, Any]:
    """Start the processes, drive the lifecycle, collect controller_state, return metrics."""
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.serialization import deserialize_message
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future
    from sensor_msgs.msg import JointState
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger

    from hydraulic_arc.nodes.common import STATE_QOS, make_executor, period_ns, stamp_to_ns

    config = CONFIG_DIR
    deadline = time.monotonic() + args.timeout
    steps_total = int(round(setup.scenario.duration_s / setup.controller.sample_period_s))
    received: list[bytes] = []
    first_last = [0.0, 0.0]

    all_received = Future()      # done at the lock-step run's last controller_state

    def on_state(data: bytes) -> None:
        now = time.monotonic()
        if not received:
            first_last[0] = now
        first_last[1] = now
        received.append(data)
        if len(received) == steps_total:
            all_received.set_result(True)

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('hydraulic_arc_demo')
        executor = make_executor()     # the nodes' executor: the lightest on the CPUs
        executor.add_node(node)
        sub = node.create_subscription(JointState, 'controller_state', on_state, STATE_QOS,
                                       raw=True)
        recorded: dict[str, int] = {}
        matched: dict[str, int] = {}

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name == RECORDER_STATUS:
                    recorded.update({key[len('count '):]: int(value)
                                     for key, value in values.items()
                                     if key.startswith('count ')})
                elif status.name == CONTROLLER_STATUS:
                    matched.update({key: int(values[key]) for key in
                                    ('controller_state_subscribers', 'valve_command_subscribers')
                                    if key in values})
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 50)
        change = node.create_client(ChangeState, '/controller_node/change_state')
        start = node.create_client(Trigger, '/actuator_sim_node/start')
        for command in node_commands(args, setup, config):
            children.start(command)

        def wait(predicate: Callable[[], bool], what: str, limit_s: float,
                 done: Future | None = None) -> None:
            """Spin until ``predicate()``; with ``done``, in slices that end when it does."""
            until = min(deadline, time.monotonic() + limit_s)
            while not predicate():
                children.check_alive()
                if time.monotonic() > until:
                    raise TimeoutError(f'timed out waiting for {what}')
                if done is None:
                    executor.spin_once(timeout_sec=0.05)
                else:   # many messages per slice, not one Python round per message
                    executor.spin_until_future_complete(done, timeout_sec=0.1)

        def call(client, request, what: str):
            wait(client.service_is_ready, f'the {what} service', 60.0)
            future = client.call_async(request)
            wait(future.done, f'the {what} response', 30.0, future)
            return future.result()

        for transition, label in ((Transition.TRANSITION_CONFIGURE, 'configure'),
                                  (Transition.TRANSITION_ACTIVATE, 'activate')):
            result = call(change, ChangeState.Request(transition=Transition(id=transition)),
                          f'controller {label}')
            if not result.success:
                raise RuntimeError(f'controller_node refused to {label}')
        wait(lambda: sub.get_publisher_count() > 0, 'controller_state', 30.0)
        path = bag_path(args)
        readers = 1 if path is None else 2          # this node, and the recorder
        if path is not None:
            # The recorder must be listening before the first sample is published.
            wait(lambda: node.count_subscribers('/valve_command') >= 2
                 and node.count_subscribers('/controller_state') >= 2, 'the recorder', 30.0)
        # Seeing the controller's publisher is half of the match: its writer must have
        # matched our reader too, or the first (volatile) states are never sent to us and
        # the wait for them runs into its timeout.
        wait(lambda: matched.get('controller_state_subscribers', 0) >= readers,
             'controller_node to match our controller_state subscription (its /diagnostics)',
             30.0, Future())
        started = call(start, Trigger.Request(), 'simulator start')
        until = time.monotonic() + 30.0
        while not started.success:     # endpoints not matched yet: ask again
            if time.monotonic() > until:
                raise RuntimeError(f'actuator_sim_node did not start: {started.message}')
            executor.spin_once(timeout_sec=0.05)
            started = call(start, Trigger.Request(), 'simulator start')
        wall_start = time.monotonic()
        if args.mode == 'lockstep':
            wait(lambda: len(received) >= steps_total, f'{steps_total} controller states',
                 args.timeout, all_received)
        else:
            run_s = setup.scenario.duration_s
            wait(lambda: time.monotonic() - wall_start > run_s + 0.2, 'the real-time run',
                 run_s + 30.0, Future())
        if path is not None and args.mode == 'lockstep':
            # Stop the recorder only once it reports every controller state on disk.
            wait(lambda: recorded.get('/controller_state', 0) >= steps_total,
                 'the recorder to catch up', 120.0, Future())
        stats = call(node.create_client(Trigger, '/controller_node/loop_stats'),
                     Trigger.Request(), 'controller loop_stats')
        call(change, ChangeState.Request(transition=Transition(
            id=Transition.TRANSITION_DEACTIVATE)), 'controller deactivate')
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    if not received:
        raise RuntimeError('no controller_state received')

    msgs = [deserialize_message(data, JointState) for data in received]
    pns = period_ns(setup.controller.sample_period_s)
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in msgs], dtype=np.int64)
    k = np.rint((stamps - stamps[0]) / pns).astype(np.int64)
    values = np.array([np.asarray(m.position) for m in msgs])
    internals = values[:, :len(INTERNALS)]
    ts = setup.controller.sample_period_s
    if args.mode == 'lockstep':
        if not np.array_equal(k, np.arange(k.size)):
            raise RuntimeError('lock-step controller states are not one per sample')
        t = np.arange(k.size) * ts
    else:
        t = k * ts
    if getattr(args, 'save', None):
        np.savez(args.save, t=t, k=k, internals=internals, fault=values[:, len(INTERNALS)],
                 names=np.array(INTERNALS))
    # excite_valve and excite_null run open loop on the node too (Axis): no control law acts,
    # as simulate says.
    controller = ('open_loop' if setup.scenario.reference in OPEN_LOOP_REFERENCES
                  else args.controller)
    metrics = tracking_metrics(args.scenario, controller, t, internals[:, I_E],
                               internals, setup.controller.command_limit_v,
                               disturbance_series(setup.scenario, t))
    wall = max(first_last[1] - first_last[0], 1e-9)
    sim_time = float(t[-1] - t[0]) + ts
    metrics['mode'] = args.mode
    faults = values[:, len(INTERNALS)]
    metrics["faulted_samples"] = int(np.count_nonzero(faults))
    metrics["fault_codes"] = sorted({int(f) for f in faults})
    metrics['loop'] = {'mode': args.mode, 'composed': bool(getattr(args, 'compose', False)),
                       'executor': os.environ.get('HYDRAULIC_ARC_EXECUTOR', 'events'),
                       'steps': int(k.size), 'wall_s': wall,
                       'steps_per_s': k.size / wall, 'real_time_factor': sim_time / wall,
                       'samples_skipped': int(k[-1] + 1 - k.size),
                       **_loop_stats(stats.message if stats.success else '{}')}
    if path is not None:
        metrics['bag'] = str(path)
    return metrics


def _loop_stats(message: str) -> dict[str, Any]:
    """Return the controller's ``~/loop_stats`` figures for the ``loop`` block.

    ``latency_us_p50`` / ``_p99``: sample complete (receipt of its last message) to command
    published, inside controller_node; ``late_fraction``: share of the samples due that were
    answered more than one period after their stamp or never arrived (real time only).
    """
    try:
        stats = json.loads(message)
    except json.JSONDecodeError:
        return {}
    out = {key: stats.get(key) for key in ('latency_us_p50', 'latency_us_p99',
                                           'latency_us_max', 'compute_us_p50',
                                           'compute_us_p99')}
    if stats.get('late_fraction') is not None:
        out['late_fraction'] = stats['late_fraction']
        out['late_samples'] = stats.get('late_samples')
    out['controller_samples'] = stats.get('samples')
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo standalone: ``python -m hydraulic_arc.tools.demo``."""
    parser = argparse.ArgumentParser(prog='hydraulic_arc demo', description=__doc__)
    add_demo_arguments(parser)
    try:
        return run_demo(parser.parse_args(argv))
    except HydraulicArcError as exc:
        print(f'hydraulic_arc: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    raise SystemExit(main())
