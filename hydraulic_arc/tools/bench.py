"""The ``bench`` verb: the package's speed as ratios to floors measured in the same run.

``python -m hydraulic_arc bench [--json] [--quick] [--no-ros]`` measures each figure next to
its floor: the same work with nothing of ours in it (:data:`FIGURES`, :data:`FLOORS`), so
that the ratio figure / floor means the same on a fast and on a slow machine, and the
targets are ratios. ``--json`` prints the figures (top level), ``floors``, ``ratios`` and
``targets``. ``bench --against REF [--repeats N]`` measures this tree and REF (a git ref, in
a temporary worktree, or an earlier ``bench --json`` file) in one session, interleaved, and
prints ours / theirs for each figure both have, with its spread over the repeats.

The figures:

- ``offline_steps_per_s``, ``offline_realtime_factor``: one 10 s ``sine_dist`` run at 5 kHz
  on the full-order plant (:func:`hydraulic_arc.core.simulation.simulate`), per controller; the
  top-level figure is the slowest controller's. Median of repeats after a warm-up run that
  compiles (or loads) the kernels.
- ``paper_suite_s``: wall time of :func:`hydraulic_arc.tools.paper.run_suite` for both gain sets
  (36 runs), figures excluded; ``paper_suite_with_figures_s`` adds the 22 figures
  (:func:`hydraulic_arc.tools.paper.run_paper`; full mode only).
- ``step_us_p50``, ``step_us_p99``: one control step as ``controller_node`` runs it,
  :meth:`hydraulic_arc.core.controllers.Controller.step` called from Python, timed call by call
  over the measured signals of a ``sine_dist`` run.
- ``ros_roundtrip_per_s``: the floor: a Float64 ping-pong between two processes over
  localhost DDS, spun by the executor the nodes use (``nodes.common.make_executor``); the
  rates with rclpy's SingleThreadedExecutor and EventsExecutor are both in ``details``;
  this module's ``pong`` role echoes.
- ``ros_lockstep_steps_per_s`` and ``ros_lockstep_ratio``: the two-process lock-step demo
  (:func:`hydraulic_arc.tools.demo.run_closed_loop`, called here, without the recorder) and
  its rate over the round-trip floor; ``ros_composed_steps_per_s``: the same with both nodes
  in one process (``compose``); ``ros_realtime_*``: the controller's latency and share of
  late samples in real-time mode, from its ``~/loop_stats``.
- ``recorder_msgs_per_s``: the highest JointState rate a ``recorder_node`` child records
  with no message lost (paced trials, rising); ``mcap_raw_msgs_per_s``:
  :meth:`hydraulic_arc.bags.rosbag_mcap.BagWriter.write_raw` in a tight loop (its ceiling).

- ``montecarlo_plant_runs_per_s``: 10 s ``sine_dist`` ARC(v) runs per second of
  :func:`hydraulic_arc.core.batch.simulate_batch` over montecarlo's draws (2 RK4 substeps);
  ``tune_plant_runs_per_s``: the same plant-runs of a short ``tune`` search
  (:func:`hydraulic_arc.tools.tune.tune`, in-process Dask, 1 substep, optuna included).

The floors: the plant alone driven by the run's own commands (offline, and the paper
suite's steps at that rate); a no-op compiled call with ``Controller.step``'s arguments
(the step); the two-process ping-pong (lock-step) and a ping-pong between two nodes of one
process (composed); the raw MCAP writer (recorder); one run alone × cores (Monte Carlo);
the batch kernel alone over tune's set (tune); the controller's CPU per sample at 1 kHz
against a relay node with the same subscriptions and publishers that does no work
(:func:`hydraulic_arc.tools.relay.measure_relay_floor`, ``controller_cpu_us_per_sample``).
The real-time latency figures are absolute: their per-sample work is floored by that relay.

A figure that cannot be measured here (no rclpy, or a run that failed) is null, with the
reason in ``notes``; nothing is ever estimated in its place. rclpy is
imported only inside the ROS measurements (and in the ``pong`` child process).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

import numpy as np

from hydraulic_arc.core._jit import njit
from hydraulic_arc.core.errors import HydraulicArcError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.tools.localhost_dds import lease_domains, localhost_dds
from hydraulic_arc.tools.relay import measure_relay_floor

@dataclasses.dataclass(frozen=True)
class Figure:
    """One reported figure, its floor and its target (on the ratio figure / floor)."""

    key: str
    unit: str
    #: Key of its floor: the same work with nothing of ours in it, measured in the same run
    #: (a key of ``floors`` in the report, or another figure); '' for a figure that is
    #: itself a floor of others.
    floor: str
    #: The target on ``ratio = figure / floor``, as text, and its test (None: no target).
    target: str = ''
    test: Callable[[float], bool] | None = None
    higher_is_better: bool = True
    #: For a figure without a floor: what it is instead.
    role: str = 'a floor of others'


#: The reported figures, in table order. Adding a figure with its floor is one entry here
#: (and the measurement that returns both keys in :data:`MEASUREMENTS`).
FIGURES: tuple[Figure, ...] = (
    Figure('offline_steps_per_s', 'steps/s', 'plant_steps_per_s', '≥ 0.25',
           lambda r: r >= 0.25),
    Figure('offline_realtime_factor', '×', 'plant_realtime_factor'),
    Figure('paper_suite_s', 's', 'paper_plant_s', '≤ 5', lambda r: r <= 5.0, False),
    Figure('paper_suite_with_figures_s', 's', 'paper_suite_s', higher_is_better=False),
    Figure('step_us_p50', 'µs', 'noop_call_us_p50', higher_is_better=False),
    Figure('step_us_p99', 'µs', 'noop_call_us_p99', '≤ 4', lambda r: r <= 4.0, False),
    Figure('ros_roundtrip_per_s', 'round trips/s', ''),
    Figure('ros_lockstep_steps_per_s', 'steps/s', 'ros_roundtrip_per_s', '≥ 0.5',
           lambda r: r >= 0.5),
    Figure('ros_lockstep_ratio', '', '',
           role='= ratios.ros_lockstep_steps_per_s (kept for earlier reports)'),
    Figure('ros_composed_steps_per_s', 'steps/s', 'ros_inprocess_roundtrip_per_s', '≥ 0.5',
           lambda r: r >= 0.5),
    Figure('controller_cpu_us_per_sample', 'µs', 'relay_cpu_us_per_sample', '≤ 1.5',
           lambda r: r <= 1.5, False),
    Figure('ros_realtime_latency_us_p50', 'µs', '', higher_is_better=False,
           role='absolute; the per-sample work has its floor in controller_cpu_us_per_sample'),
    Figure('ros_realtime_latency_us_p99', 'µs', '', higher_is_better=False,
           role='absolute, as ros_realtime_latency_us_p50'),
    Figure('ros_realtime_late_fraction', '', '', higher_is_better=False,
           role='absolute, as ros_realtime_latency_us_p50'),
    Figure('relay_cpu_us_per_sample', 'µs', ''),
    Figure('recorder_msgs_per_s', 'msgs/s', 'mcap_raw_msgs_per_s'),
    Figure('mcap_raw_msgs_per_s', 'msgs/s', ''),
    Figure('montecarlo_plant_runs_per_s', 'runs/s', 'single_run_x_cores_runs_per_s', '≥ 0.8',
           lambda r: r >= 0.8),
    Figure('tune_plant_runs_per_s', 'runs/s', 'tune_batch_runs_per_s', '≥ 0.5',
           lambda r: r >= 0.5),
)

#: What each floor is (the text of the table and of docs/benchmarks.md).
FLOORS: dict[str, str] = {
    'plant_steps_per_s': 'the plant alone (integrate_commands) over the run\'s own commands',
    'plant_realtime_factor': 'the same, as a real-time factor',
    'paper_plant_s': 'the plant alone over the suite\'s steps (at plant_steps_per_s)',
    'paper_suite_s': 'the suite without figures',
    'noop_call_us_p50': 'a no-op compiled call with the same arguments, from Python',
    'noop_call_us_p99': 'the same, p99',
    'ros_roundtrip_per_s': 'a Float64 ping-pong between two processes',
    'ros_inprocess_roundtrip_per_s': 'a Float64 ping-pong between two nodes of one process',
    'relay_cpu_us_per_sample': 'a relay node with the controller\'s subscriptions and '
                               'publishers that does no work (tools/relay.py), CPU '
                               'per sample at 1 kHz',
    'mcap_raw_msgs_per_s': 'the MCAP writer alone in a tight loop',
    'single_run_x_cores_runs_per_s': 'one run alone, times the cores',
    'tune_batch_runs_per_s': 'the batch kernel alone over the same set and substeps',
}

#: The keys of the report, in table order (kept for callers of the old table).
KEYS: tuple[tuple[str, str, str, Callable[[float], bool] | None], ...] = tuple(
    (f.key, f.unit, f.target, f.test) for f in FIGURES)


_DEMO_KEYS = ('ros_lockstep_steps_per_s', 'ros_lockstep_ratio', 'ros_composed_steps_per_s',
              'ros_realtime_latency_us_p50', 'ros_realtime_latency_us_p99',
              'ros_realtime_late_fraction')


def _median_wall(func: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure_offline(repeats: int, config_dir: pathlib.Path = CONFIG_DIR) -> dict[str, Any]:
    """Time one 10 s sine_dist run per controller, and the plant alone over its commands.

    Median wall of each after a compiling warm-up. The floor drives the same plant through
    the same steps with the run's own commands (:func:`~hydraulic_arc.core.plant.
    integrate_commands`): what the closed loop costs with no sensor and no controller.
    """
    from hydraulic_arc.core.plant import initial_state, integrate_commands
    from hydraulic_arc.core.setup_config import CONTROLLERS, load_setup
    from hydraulic_arc.core.simulation import DEFAULT_SUBSTEPS, simulate

    per: dict[str, dict[str, float]] = {}
    for name in CONTROLLERS:
        s = load_setup('sine_dist', name, 'tuned', config_dir)
        steps = int(round(s.scenario.duration_s / s.controller.sample_period_s))

        def once(s=s) -> Any:
            return simulate(s.scenario, s.controller, s.plant, s.sensor, 'sine_dist')
        run = once()  # warm-up: compiles the kernels, or loads them from numba's cache
        wall = _median_wall(once, repeats)
        commands = np.ascontiguousarray(run.signal('u'))
        plant_k, scen_k = s.plant.kernel(), s.scenario.kernel()
        log_x = np.empty((commands.size, 4))
        ts = s.controller.sample_period_s

        def plant_only(s=s) -> None:
            integrate_commands(plant_k, scen_k, initial_state(s.plant), commands, ts,
                               DEFAULT_SUBSTEPS, log_x)
        plant_only()  # compile
        plant_wall = _median_wall(plant_only, repeats)
        per[name] = {'wall_s': wall, 'steps_per_s': steps / wall,
                     'realtime_factor': s.scenario.duration_s / wall,
                     'plant_wall_s': plant_wall, 'plant_steps_per_s': steps / plant_wall}
    slowest = min(per, key=lambda c: per[c]['steps_per_s'])
    plant_rate = per[slowest]['plant_steps_per_s']
    ts = load_setup('sine_dist', slowest, 'tuned', config_dir).controller.sample_period_s
    return {'offline_steps_per_s': per[slowest]['steps_per_s'],
            'offline_realtime_factor': per[slowest]['realtime_factor'],
            'plant_steps_per_s': plant_rate, 'plant_realtime_factor': plant_rate * ts,
            'offline_slowest_controller': slowest, 'offline_per_controller': per,
            'offline_repeats': repeats}


def measure_paper_suite(figures: bool, plant_steps_per_s: float | None,
                        config_dir: pathlib.Path = CONFIG_DIR) -> dict[str, Any]:
    """Time paper.run_suite for both gain sets (kernels warm); optionally with figures.

    Its floor ``paper_plant_s`` is the suite's samples (every run's) at the plant-alone
    rate of :func:`measure_offline`, measured in the same bench run.
    """
    from hydraulic_arc.tools import paper

    start = time.perf_counter()
    steps = 0
    for gains in ('tuned', 'paper'):
        _, results = paper.run_suite(gains, config_dir)
        steps += sum(r.t.size for r in results.values())
    out: dict[str, Any] = {'paper_suite_s': time.perf_counter() - start,
                           'paper_suite_steps': steps}
    if plant_steps_per_s:
        out['paper_plant_s'] = steps / plant_steps_per_s
    if figures:
        with tempfile.TemporaryDirectory(prefix='hydraulic_arc_bench_') as tmp:
            start = time.perf_counter()
            # The figures and the report; the robust-ARC(v) Monte Carlo study is not the
            # paper suite (it is a 3,600-run sweep of its own).
            paper.run_paper(pathlib.Path(tmp), config_dir, figures=True, robust_runs=0)
            out['paper_suite_with_figures_s'] = time.perf_counter() - start
    return out


def measure_step(samples: int, config_dir: pathlib.Path = CONFIG_DIR) -> dict[str, Any]:
    """Time Controller.step call by call on the measured signals of a sine_dist run.

    The inputs are what the node would receive: the measured θ, θ̇, P_L and the reference
    of a closed-loop run of the same controller, so the estimates and the projection
    branches move as they do in service. Each call is timed with ``perf_counter_ns``
    (whose own cost, about 0.1 µs, is included).
    """
    from hydraulic_arc.core.controllers import Controller
    from hydraulic_arc.core.setup_config import CONTROLLERS, load_setup
    from hydraulic_arc.core.simulation import simulate

    per: dict[str, dict[str, float]] = {}
    for name in CONTROLLERS:
        s = load_setup('sine_dist', name, 'tuned', config_dir)
        scenario = s.scenario.replace(duration_s=samples * s.controller.sample_period_s)
        run = simulate(scenario, s.controller, s.plant, s.sensor, 'sine_dist')
        rows = [(float(a), float(b), float(c), float(d), float(e), float(f))
                for a, b, c, d, e, f in zip(
                    run.measured[:, 0], run.measured[:, 1], run.measured[:, 2],
                    run.signal('yd'), run.signal('yd_dot'), run.signal('yd_ddot'))]
        controller = Controller(s.controller)
        for row in rows[:200]:  # warm-up: compile/load the step kernel, fill the caches
            controller.step(*row)
        controller.reset()
        clock = time.perf_counter_ns
        step = controller.step
        times = np.empty(len(rows))
        if name == 'arcv':
            # The floor, call by call between the steps (the same load on both): the same
            # call into a kernel that does nothing.
            noop = _NoopController(controller).step
            for row in rows[:200]:
                noop(*row)
            noop_times = np.empty(len(rows))
            for i, row in enumerate(rows):
                t0 = clock()
                step(*row)
                t1 = clock()
                noop(*row)
                t2 = clock()
                times[i], noop_times[i] = t1 - t0, t2 - t1
            noop_times *= 1e-3
            floor = {'p50_us': float(np.percentile(noop_times, 50)),
                     'p99_us': float(np.percentile(noop_times, 99))}
        else:
            for i, row in enumerate(rows):
                t0 = clock()
                step(*row)
                times[i] = clock() - t0
        times *= 1e-3
        per[name] = {'p50_us': float(np.percentile(times, 50)),
                     'p99_us': float(np.percentile(times, 99)),
                     'max_us': float(times.max()), 'mean_us': float(times.mean()),
                     'samples': len(rows)}
    return {'step_us_p50': per['arcv']['p50_us'], 'step_us_p99': per['arcv']['p99_us'],
            'noop_call_us_p50': floor['p50_us'], 'noop_call_us_p99': floor['p99_us'],
            'step_per_controller': per}


@njit(cache=False)  # its tuple argument would not key numba's disk cache
def _noop_kernel(kind, ctrl, cstate, theta, omega, p_l, yd, yd_dot, yd_ddot, internals):
    return 0.0


class _NoopController:
    """Controller.step's call, arguments and Python layer, into a kernel that does nothing."""

    def __init__(self, controller: Any) -> None:
        self._kind, self._kernel = controller._kind, controller._kernel
        self.state, self.internals = controller.state, controller.internals

    def step(self, theta: float, omega: float, load_pressure_pa: float, yd: float,
             yd_dot: float, yd_ddot: float) -> float:
        return _noop_kernel(self._kind, self._kernel, self.state, theta, omega,
                            load_pressure_pa, yd, yd_dot, yd_ddot, self.internals)


def measure_mcap_raw(messages: int) -> dict[str, Any]:
    """Time BagWriter.write_raw in a tight loop with JointState-sized CDR (zstd, default)."""
    from hydraulic_arc.bags import rosbag_mcap

    cdr = rosbag_mcap.encode('sensor_msgs/msg/JointState',
                             rosbag_mcap.joint_state(0, ['axis'], [0.1], [0.2], []))
    with tempfile.TemporaryDirectory(prefix='hydraulic_arc_bench_') as tmp:
        with rosbag_mcap.BagWriter(pathlib.Path(tmp) / 'bench.mcap') as bag:
            bag.write_raw('angle', 'sensor_msgs/msg/JointState', cdr, 0)  # registers
            start = time.perf_counter()
            for k in range(1, messages + 1):
                bag.write_raw('angle', 'sensor_msgs/msg/JointState', cdr, k * 200_000)
            bag.close()
            wall = time.perf_counter() - start
    return {'mcap_raw_msgs_per_s': messages / wall, 'mcap_raw_message_bytes': len(cdr)}


def measure_tune(quick: bool, config_dir: pathlib.Path = CONFIG_DIR) -> dict[str, Any]:
    """Return montecarlo's and tune's plant-runs per second on 10 s of ``sine_dist``.

    Floors: one run alone (a batch of one, on one core) times the cores, for the Monte
    Carlo rate; the batch kernel alone over tune's own set and substeps, for tune's.
    """
    from hydraulic_arc.core.batch import set_threads, simulate_batch
    from hydraulic_arc.core.params import ControllerParams
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.tools import tune
    from hydraulic_arc.tools.montecarlo import sample_uncertainty

    runs = 16 if quick else 64
    cores = set_threads(None)
    setup = load_setup('sine_dist', 'arcv', config_dir=config_dir)
    _, plants, scenarios, sensors = sample_uncertainty(runs, 0, setup.plant, setup.scenario,
                                                       setup.sensor)
    simulate_batch(scenarios[:2], setup.controller, plants[:2], sensors[:2])  # compile
    repeats = 1 if quick else 3
    wall = _median_wall(lambda: simulate_batch(scenarios, setup.controller, plants, sensors),
                        repeats)
    single = _median_wall(lambda: simulate_batch(scenarios[:1], setup.controller, plants[:1],
                                                 sensors[:1]), 3 if quick else 5)
    context = tune.build_context('sine_dist', 'arcv', 'tuned', config_dir / 'actuator_sim.yaml',
                                 None, runs, 0, 2e-3, None, config_dir)
    found = tune.tune(context, budget=4 if quick else 8, seed=0, batch=4, progress=False)
    t_scen, t_plants, t_sensors = tune.draw_set(context)
    design = ControllerParams(**context['controller'])
    batch_wall = _median_wall(lambda: simulate_batch(t_scen, design, t_plants, t_sensors,
                                                     substeps=tune.SEARCH_SUBSTEPS), repeats)
    return {'montecarlo_plant_runs_per_s': runs / wall,
            'single_run_x_cores_runs_per_s': cores / single,
            'tune_plant_runs_per_s': found['plant_runs_per_s'],
            'tune_batch_runs_per_s': len(t_plants) / batch_wall,
            'details_montecarlo': {'runs': runs, 'wall_s': wall, 'single_run_wall_s': single,
                                   'threads': cores},
            'details_tune': {'plant_runs': found['plant_runs'], 'wall_s': found['wall_s'],
                             'candidates': 4 if quick else 8, 'set_size': runs,
                             'stopped_early': found['stopped_early']}}


def _domain(offset: int) -> int:
    """Return the bench's ``offset``-th ROS_DOMAIN_ID (0-9): the ping-pong and the demos
    get their own, ten claimed (``lease_domains``) on first use for the bench's run."""
    if not _DOMAINS:
        _DOMAINS.extend(lease_domains(10))
    return _DOMAINS[offset % 10]


_DOMAINS: list[int] = []


def _executor(kind: str, context: Any = None) -> Any:
    """Return rclpy's EventsExecutor (``events``, what the nodes use) or the default one."""
    from rclpy.executors import SingleThreadedExecutor

    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def pong(duration_s: float, executor_kind: str) -> int:
    """Echo Float64 from ``bench_ping`` to ``bench_pong`` for ``duration_s`` (child role)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node('hydraulic_arc_bench_pong')
    pub = node.create_publisher(Float64, 'bench_pong', 10)
    node.create_subscription(Float64, 'bench_ping', pub.publish, 10)
    executor = _executor(executor_kind)
    executor.add_node(node)
    end = time.monotonic() + duration_s
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def measure_roundtrip(duration_s: float, executor_kind: str = 'events',
                      in_process: bool = False) -> float:
    """Return Float64 ping-pong round trips/s between this process and a child (pong).

    Both sides spin ``executor_kind`` (``events``: rclpy's EventsExecutor, which the nodes
    use; ``single``: the default SingleThreadedExecutor) with ``spin_once``; reliable,
    depth-10 QoS: the nodes' machinery without their work. ``in_process``: the pong node
    lives in this process, on the same executor (the floor of ``demo --compose``).

    :raises RuntimeError: when the pong side does not answer.
    """
    offset = 2 if in_process else (0 if executor_kind == 'events' else 1)
    with localhost_dds(_domain(offset)) as env:
        return _roundtrip(duration_s, executor_kind, env, in_process)


def _roundtrip(duration_s: float, executor_kind: str, env: dict[str, str],
               in_process: bool = False) -> float:
    import rclpy
    from std_msgs.msg import Float64

    child = None
    if not in_process:
        child = subprocess.Popen([sys.executable, '-m', 'hydraulic_arc.tools.bench', 'pong',
                                  str(duration_s + 30.0), executor_kind], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('hydraulic_arc_bench_ping', context=context)
        got: list[float] = []
        pub = node.create_publisher(Float64, 'bench_ping', 10)
        node.create_subscription(Float64, 'bench_pong', lambda m: got.append(m.data), 10)
        executor = _executor(executor_kind, context)
        executor.add_node(node)
        if in_process:
            echo = rclpy.create_node('hydraulic_arc_bench_pong', context=context)
            back = echo.create_publisher(Float64, 'bench_pong', 10)
            echo.create_subscription(Float64, 'bench_ping', back.publish, 10)
            executor.add_node(echo)
        deadline = time.monotonic() + 30.0
        while not got:  # discovery and the child's start-up
            if time.monotonic() > deadline or (child is not None
                                               and child.poll() is not None):
                raise RuntimeError('the pong side did not answer within 30 s')
            pub.publish(Float64(data=-1.0))
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.2)
        executor.spin_once(timeout_sec=0.05)  # drain the late answers to the warm-up pings
        trips = 0
        start = time.perf_counter()
        end = start + duration_s
        while time.perf_counter() < end:
            pub.publish(Float64(data=float(trips)))
            until = time.monotonic() + 1.0
            while not (got and got[-1] == float(trips)):
                if time.monotonic() > until:
                    raise RuntimeError('a ping went unanswered for 1 s')
                executor.spin_once(timeout_sec=0.1)
            trips += 1
        wall = time.perf_counter() - start
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        if child is not None:
            child.terminate()
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
    return trips / wall


def nodes_executor_kind() -> str:
    """Return ``events`` or ``single``: the executor the nodes spin (nodes.common)."""
    import rclpy

    from hydraulic_arc.nodes.common import make_executor

    own = not rclpy.ok()
    if own:  # make_executor() needs the default context initialised
        rclpy.init()
    try:
        executor = make_executor()
        kind = 'events' if type(executor).__name__ == 'EventsExecutor' else 'single'
        executor.shutdown()
    finally:
        if own:
            rclpy.try_shutdown()
    return kind


def _recorder_trial(rate_hz: float, duration_s: float, domain: int) -> dict[str, Any]:
    """Publish JointState on ``angle`` at ``rate_hz`` into a recorder_node child; count.

    :return: ``published``, ``recorded``, the achieved ``publish_rate_hz``.
    :raises RuntimeError: when the recorder does not start or its bag cannot be read.
    """
    with localhost_dds(domain) as env:
        return _recorder_run(rate_hz, duration_s, env)


def _recorder_run(rate_hz: float, duration_s: float, env: dict[str, str]) -> dict[str, Any]:
    import signal as signals

    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from hydraulic_arc.bags import rosbag_mcap

    with tempfile.TemporaryDirectory(prefix='hydraulic_arc_bench_') as tmp:
        argv = [sys.executable, '-m', 'hydraulic_arc.nodes.recorder_node', '--ros-args',
                '-p', f'output_dir:={tmp}', '-p', 'file_name:=bench.mcap',
                '-p', "topics:=['angle']", '-p', 'queue_depth:=100000',
                '-p', 'min_free_mb:=0']
        child = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            node = rclpy.create_node('hydraulic_arc_bench_publisher', context=context)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE)
            pub = node.create_publisher(JointState, 'angle', qos)
            deadline = time.monotonic() + 30.0
            while pub.get_subscription_count() == 0:
                if time.monotonic() > deadline or child.poll() is not None:
                    raise RuntimeError('recorder_node did not subscribe within 30 s: '
                                       + ' '.join((child.stderr.read() if child.poll()
                                                   is not None else '').split()[-20:]))
                time.sleep(0.05)
            time.sleep(0.5)
            msg = JointState(name=['axis'], position=[0.0])
            period_ns = int(1e9 / rate_hz)
            total = int(rate_hz * duration_s)
            clock = time.perf_counter_ns
            start = clock()
            for k in range(total):
                due = start + k * period_ns
                while clock() < due:
                    pass
                stamp = k * 200_000
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                msg.position[0] = k * 1e-6
                pub.publish(msg)
            wall = (clock() - start) * 1e-9
            time.sleep(1.5)  # let the recorder drain its queue
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
            if child.poll() is None:
                child.send_signal(signals.SIGINT)
            try:
                child.wait(timeout=20)
            except subprocess.TimeoutExpired:
                child.kill()
        try:
            counts = rosbag_mcap.bag_topics(pathlib.Path(tmp) / 'bench.mcap')
        except rosbag_mcap.BagError as exc:
            raise RuntimeError(f'cannot read the recorder bag: {exc}') from None
    recorded = sum(n for _, n in counts.values())
    return {'rate_hz': rate_hz, 'published': total, 'recorded': recorded,
            'publish_rate_hz': total / wall}


def measure_recorder(rates_hz: tuple[float, ...], duration_s: float, notes: dict[str, str]
                     ) -> dict[str, Any]:
    """Find the highest publish rate the recorder node takes with no message lost.

    One trial per rate, rising, each with a fresh ``recorder_node`` child recording the
    ``angle`` topic; the first trial that loses a message ends the search.
    """
    trials = []
    best = None
    for i, rate in enumerate(rates_hz):
        try:
            trial = _recorder_trial(rate, duration_s, _domain(8 + i % 2))
        except RuntimeError as exc:
            notes['recorder_msgs_per_s'] = f'recorder trial at {rate:.0f} Hz failed: {exc}'
            break
        trials.append(trial)
        if trial['recorded'] != trial['published']:
            break
        best = trial['publish_rate_hz']
    out: dict[str, Any] = {'recorder_trials': trials}
    if best is not None:
        out['recorder_msgs_per_s'] = best
    if trials and 'recorder_msgs_per_s' not in notes:
        t = trials[-1]
        if t['recorded'] == t['published']:
            notes['recorder_msgs_per_s'] = ('no loss at the highest rate tried: a lower '
                                            'bound')
        else:
            notes['recorder_msgs_per_s'] = (f"one topic; lost {t['published'] - t['recorded']}"
                                            f" of {t['published']} at {t['rate_hz']:.0f} Hz")
    return out


def demo_loop(mode: str, duration_s: float, domain: int, timeout_s: float,
              compose: bool = False) -> Any:
    """Run ``demo``'s closed loop in this process (sine_dist, arcv, no recorder).

    :return: the :class:`hydraulic_arc.tools.demo.DemoResult`.
    :raises hydraulic_arc.core.errors.HydraulicArcError: (DemoError, ConfigError) when
        the loop does not run.
    """
    from hydraulic_arc.tools import demo

    args = demo.demo_options(scenario='sine_dist', controller='arcv', mode=mode,
                             duration=duration_s, domain_id=domain, timeout=timeout_s,
                             compose=compose, no_record=True)  # the recorder: on its own
    with localhost_dds(domain):
        return demo.run_closed_loop(args)


def measure_demos(duration_s: float, realtime_s: float, timeout: float,
                  notes: dict[str, str]) -> dict[str, Any]:
    """Measure the ROS closed loop through the demo: lock-step, composed, real time.

    :param duration_s: simulated seconds of the lock-step runs.
    :param realtime_s: seconds of the real-time run.
    :param timeout: wall seconds each demo may take.
    """
    out: dict[str, Any] = {}
    try:
        lock = demo_loop('lockstep', duration_s, _domain(3), timeout)
        out['ros_lockstep_steps_per_s'] = lock.steps_per_s
        out['ros_lockstep_detail'] = lock.loop
    except HydraulicArcError as exc:
        notes['ros_lockstep_steps_per_s'] = f'demo failed: {exc}'
        for key in _DEMO_KEYS[2:]:  # the same start-up would fail again: spare the time
            notes[key] = 'not tried: the lock-step demo failed (see ros_lockstep_steps_per_s)'
        return out
    try:
        comp = demo_loop('lockstep', duration_s, _domain(5), timeout, compose=True)
        out['ros_composed_steps_per_s'] = comp.steps_per_s
        out['ros_composed_detail'] = comp.loop
    except HydraulicArcError as exc:
        notes['ros_composed_steps_per_s'] = f'demo --compose failed: {exc}'
    realtime_keys = (('ros_realtime_latency_us_p50', 'latency_us_p50'),
                     ('ros_realtime_latency_us_p99', 'latency_us_p99'),
                     ('ros_realtime_late_fraction', 'late_fraction'))
    try:
        real = demo_loop('realtime', realtime_s, _domain(7), timeout)
    except HydraulicArcError as exc:
        for key, _ in realtime_keys:
            notes[key] = f'demo --mode realtime failed: {exc}'
        return out
    out['ros_realtime_detail'] = real.loop
    for key, loop_key in realtime_keys:
        value = real.figure(loop_key)
        if value is None:
            notes[key] = f'the controller reported no {loop_key} (~/loop_stats failed?)'
        else:
            out[key] = value
    return out


def machine() -> dict[str, Any]:
    """Return the machine and library versions the figures were measured on."""
    import numba

    cpu = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {'cpu': cpu, 'cores': os.cpu_count(), 'python': platform.python_version(),
            'numpy': np.__version__, 'numba': numba.__version__,
            'load_average_1min': os.getloadavg()[0] if hasattr(os, 'getloadavg') else None}


def run_bench(quick: bool = False, ros: bool = True, progress: Callable[[str], None] | None
              = None, rt_priority: int = 0) -> dict[str, Any]:
    """Run every measurement; return one flat object of :data:`FIGURES` plus the rest.

    Besides each figure (top level, as before), the report carries ``floors`` (each
    figure's floor, measured in the same run, null where it was not) and ``ratios``
    (figure / floor); ``targets`` test the ratios.

    :param quick: fewer repeats and shorter runs (about 40 s instead of about 2 minutes).
    :param ros: measure the ROS figures (False: null, with the reason in ``notes``).
    :param progress: called with the name of each measurement as it starts.
    :param rt_priority: > 0: the relay floor's runs are scheduled as a rig runs them
        (:func:`hydraulic_arc.tools.relay.measure_relay_floor`): the driver at
        SCHED_FIFO ``rt_priority``, the relay and the controller at ``rt_priority`` + 1.
    """
    say = progress or (lambda text: None)
    notes: dict[str, str] = {}
    result: dict[str, Any] = {}
    start = time.perf_counter()
    say('offline run and the plant alone')
    result.update(measure_offline(3 if quick else 7))
    say('paper suite')
    result.update(measure_paper_suite(not quick, result.get('plant_steps_per_s')))
    if quick:
        notes['paper_suite_with_figures_s'] = 'not measured with --quick'
    say('control step and a no-op call')
    result.update(measure_step(5000 if quick else 20000))
    say('mcap raw writer')
    result.update(measure_mcap_raw(20000 if quick else 100000))
    say('montecarlo and tune throughput, one run alone')
    result.update(measure_tune(quick))
    ros_ok = ros
    if ros:
        try:
            import rclpy  # noqa: F401
        except ImportError:
            ros_ok = False
            reason = 'rclpy is not importable (pip install -r requirements-ros.txt)'
    else:
        reason = 'ROS measurements switched off'
    if ros_ok:
        say('ROS round trips (two processes, one process)')
        for kind in ('events', 'single'):
            try:
                rate = measure_roundtrip(2.0 if quick else 4.0, kind)
            except RuntimeError as exc:
                notes['ros_roundtrip_per_s'] = f'ping-pong ({kind} executor) failed: {exc}'
                continue
            result[f'ros_roundtrip_{kind}_executor_per_s'] = rate
        kind = nodes_executor_kind()
        result['nodes_executor'] = kind
        if f'ros_roundtrip_{kind}_executor_per_s' in result:
            result['ros_roundtrip_per_s'] = result[f'ros_roundtrip_{kind}_executor_per_s']
        try:
            result['ros_inprocess_roundtrip_per_s'] = measure_roundtrip(
                2.0 if quick else 4.0, kind, in_process=True)
        except RuntimeError as exc:
            notes['ros_composed_steps_per_s'] = f'in-process ping-pong (floor) failed: {exc}'
        say('ROS demos')
        result.update(measure_demos(0.5 if quick else 2.0, 1.0 if quick else 3.0,
                                    30.0 if quick else 120.0, notes))
        say('controller against the relay floor (1 kHz, wall stamps)')
        try:
            relay = measure_relay_floor(rate_hz=1000.0, samples=2000 if quick else 5000,
                                        domain=_domain(8), rt_priority=rt_priority)
        except (HydraulicArcError, RuntimeError) as exc:
            notes['controller_cpu_us_per_sample'] = f'relay floor run failed: {exc}'
            notes['relay_cpu_us_per_sample'] = notes['controller_cpu_us_per_sample']
        else:
            result['relay_floor_detail'] = relay
            if relay['valid']:
                result['controller_cpu_us_per_sample'] = relay['controller_cpu_us_per_sample']
                result['relay_cpu_us_per_sample'] = relay['relay_cpu_us_per_sample']
            else:
                notes['controller_cpu_us_per_sample'] = (
                    'relay floor run not valid (a fault, or the driver got < 95 % of the '
                    'answers: a machine too loaded); see details.relay_floor_detail' +
                    ('' if rt_priority else '; on a small machine try --rt-priority 70'))
                notes['relay_cpu_us_per_sample'] = notes['controller_cpu_us_per_sample']
        say('recorder')
        rates = (5000.0,) if quick else (5000.0, 10000.0, 15000.0, 20000.0, 30000.0)
        result.update(measure_recorder(rates, 1.0 if quick else 2.0, notes))
    else:
        for key in ('ros_roundtrip_per_s', 'recorder_msgs_per_s',
                    'controller_cpu_us_per_sample', 'relay_cpu_us_per_sample') + _DEMO_KEYS:
            notes[key] = reason
    if result.get('ros_lockstep_steps_per_s') and result.get('ros_roundtrip_per_s'):
        result['ros_lockstep_ratio'] = (result['ros_lockstep_steps_per_s']
                                        / result['ros_roundtrip_per_s'])
    elif 'ros_lockstep_ratio' not in notes:
        notes['ros_lockstep_ratio'] = 'needs both ros_lockstep_steps_per_s and ' \
                                      'ros_roundtrip_per_s'
    report = assemble(result, notes)
    report['quick'] = quick
    report['rt_priority'] = rt_priority
    report['machine'] = machine()
    report['bench_wall_s'] = time.perf_counter() - start
    return report


def assemble(result: dict[str, Any], notes: dict[str, str]) -> dict[str, Any]:
    """Return the report: figures on top, then ``floors``, ``ratios``, ``targets``.

    :param result: every measured value by key (figures, floors, details); consumed.
    :param notes: the reasons for null figures, by figure key.
    """
    values: dict[str, Any] = {}
    for key in dict.fromkeys([f.key for f in FIGURES] + list(FLOORS)):
        value = result.pop(key, None)
        if isinstance(value, float) and not math.isfinite(value):
            notes[key] = f'not finite: {value}'
            value = None
        values[key] = value
    report: dict[str, Any] = {}
    floors: dict[str, Any] = {}
    ratios: dict[str, Any] = {}
    targets: dict[str, Any] = {}
    floor_notes: dict[str, str] = {}
    for f in FIGURES:
        value = report[f.key] = values[f.key]
        if not f.floor:
            continue
        floor = values.get(f.floor)
        floors[f.key] = floor
        ratios[f.key] = (value / floor if value is not None and floor else None)
        if floor is None:
            floor_notes[f.key] = (notes.get(f.floor) or 'floor not measured here'
                                  + (' (a ROS figure)' if f.key.startswith('ros_') else ''))
        if f.test is not None:
            ratio = ratios[f.key]
            targets[f.key] = {'target': f'{f.target} × {f.floor}',
                              'met': None if ratio is None else bool(f.test(ratio))}
    report['floors'] = floors
    report['floor_names'] = {f.key: f.floor for f in FIGURES if f.floor}
    report['ratios'] = ratios
    report['targets'] = targets
    report['notes'] = {f.key: notes[f.key] for f in FIGURES if f.key in notes}
    report['floor_notes'] = floor_notes
    report['details'] = result
    return report


def _format(value: Any) -> str:
    if value is None:
        return 'null'
    if abs(value) >= 1000:
        return f'{value:,.0f}'
    return f'{value:.3g}'


def table(report: dict[str, Any]) -> str:
    """Return the report as a fixed-width text table: ratio and target first."""
    lines = [f"{'figure':30s} {'ratio':>8s} {'target':>7s} {'met':4s} {'value':>12s} "
             f"{'floor':>12s} {'unit':14s} floor is / note", '-' * 118]
    for f in FIGURES:
        met = report['targets'].get(f.key, {}).get('met')
        floor = report['floors'].get(f.key)
        text = FLOORS.get(f.floor, f.floor) if f.floor else f'({f.role})'
        note = report['notes'].get(f.key) or report['floor_notes'].get(f.key)
        ratio = report['ratios'].get(f.key)
        lines.append(f"{f.key:30s} {_format(ratio) if f.floor else '':>8s} {f.target:>7s} "
                     f"{'' if met is None else ('yes' if met else 'NO'):4s} "
                     f"{_format(report[f.key]):>12s} "
                     f"{_format(floor) if f.floor else '':>12s} {f.unit:14s} {text}"
                     + (f' [{note}]' if note else ''))
    per = report['details'].get('offline_per_controller', {})
    if per:
        lines.append('')
        lines.append('offline, 10 s sine_dist: ' + ', '.join(
            f"{c} {v['steps_per_s']:,.0f} steps/s ({v['realtime_factor']:.0f}× real time)"
            for c, v in per.items()))
    per = report['details'].get('step_per_controller', {})
    if per:
        lines.append('Controller.step: ' + ', '.join(
            f"{c} p50 {v['p50_us']:.2f} µs p99 {v['p99_us']:.2f} µs" for c, v in per.items()))
    m = report['machine']
    lines.append(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy "
                 f"{m['numpy']}, numba {m['numba']}; load {m['load_average_1min']}; "
                 f"bench {report['bench_wall_s']:.0f} s")
    if report.get('rt_priority'):
        lines.append(f"relay floor: driver at SCHED_FIFO {report['rt_priority']}, relay and "
                     f"controller at {report['rt_priority'] + 1} (--rt-priority)")
    return '\n'.join(lines)


# --- bench --against: an earlier commit or bench --json file, measured beside ---------------

def _figure_values(report: dict[str, Any]) -> dict[str, float]:
    """Return the numeric top-level figures of a bench report (any version's)."""
    known = {f.key for f in FIGURES}
    return {k: float(v) for k, v in report.items()
            if k in known and isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(v)}


def compare(ours: list[dict[str, Any]], theirs: list[dict[str, Any]]) -> dict[str, Any]:
    """Return, per figure both sides have, the ratio ours / theirs and its spread.

    Repeat i of ours is paired with repeat i of theirs (measured next to each other); a
    single report on their side (a JSON file) is paired with every one of ours.

    :return: ``figures``: {key: {ours, theirs (medians), ratio (median of the paired
        ratios), ratio_min, ratio_max, repeats, ours_better (None where the spread takes
        in 1)}}; ``only_ours``, ``only_theirs``.
    """
    ours_v = [_figure_values(r) for r in ours]
    theirs_v = [_figure_values(r) for r in theirs]
    if len(theirs_v) == 1:
        theirs_v = theirs_v * len(ours_v)
    keys_o = set().union(*ours_v) if ours_v else set()
    keys_t = set().union(*theirs_v) if theirs_v else set()
    better = {f.key: f.higher_is_better for f in FIGURES}
    figures: dict[str, Any] = {}
    for f in FIGURES:
        pairs = [(o[f.key], t[f.key]) for o, t in zip(ours_v, theirs_v)
                 if f.key in o and f.key in t and t[f.key] != 0.0]
        if not pairs:
            continue
        ratios = [o / t for o, t in pairs]
        ratio = statistics.median(ratios)
        figures[f.key] = {
            'ours': statistics.median(o for o, _ in pairs),
            'theirs': statistics.median(t for _, t in pairs),
            'ratio': ratio, 'ratio_min': min(ratios), 'ratio_max': max(ratios),
            'repeats': len(pairs),
            # A verdict only where every paired ratio lies on one side of 1: a spread that
            # takes in 1 is no finding (two equal medians must not read "worse").
            'ours_better': (None if min(ratios) <= 1.0 <= max(ratios)
                            else (ratio > 1.0) == better[f.key])}
    return {'figures': figures, 'only_ours': sorted(keys_o - keys_t),
            'only_theirs': sorted(keys_t - keys_o)}


def compare_table(comparison: dict[str, Any], against: str) -> str:
    """Return the comparison as a text table."""
    lines = [f'ours / {against}: median of the paired ratios, spread over repeats',
             f"{'figure':30s} {'ours':>12s} {'theirs':>12s} {'ours/theirs':>11s} "
             f"{'spread':>15s} {'n':>2s}  verdict", '-' * 100]
    by_key = {f.key: f for f in FIGURES}
    for key, v in comparison['figures'].items():
        unit = by_key[key].unit
        sense = 'higher' if by_key[key].higher_is_better else 'lower'
        verdict = {True: 'ours better', False: 'ours worse',
                   None: 'no finding: the spread takes in 1'}[v['ours_better']]
        lines.append(f"{key:30s} {_format(v['ours']):>12s} {_format(v['theirs']):>12s} "
                     f"{v['ratio']:11.3f} {v['ratio_min']:7.3f}–{v['ratio_max']:<7.3f} "
                     f"{v['repeats']:2d}  {verdict} ({unit or 'ratio'}, {sense} is better)")
    if comparison['only_ours']:
        lines.append('only ours: ' + ', '.join(comparison['only_ours']))
    if comparison['only_theirs']:
        lines.append(f'only {against}: ' + ', '.join(comparison['only_theirs']))
    return '\n'.join(lines)


def _bench_child(tree: pathlib.Path, flags: list[str], say: Callable[[str], None]
                 ) -> dict[str, Any]:
    """Run ``bench --json`` of the package in ``tree`` in a child; return its report."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'bench', '--json', *flags],
                          cwd=tree, env=env, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith('{')]
    if proc.returncode != 0 or not lines:
        tail = ' '.join((proc.stderr or proc.stdout).split()[-25:])
        raise HydraulicArcError(f'bench in {tree} failed (exit {proc.returncode}): {tail}')
    say(f'{tree}: done')
    return json.loads(lines[-1])


def _check_checkout(here: pathlib.Path, against: str) -> None:
    """Raise CliError unless ``here`` is the root of a git checkout (an installed copy is not).

    A copy in site-packages may lie inside some other repository (a venv in a clone): only
    a checkout whose root is ``here`` itself has this package's commits.
    """
    from hydraulic_arc.core.errors import CliError

    try:
        top = subprocess.run(['git', '-C', str(here), 'rev-parse', '--show-toplevel'],
                             capture_output=True, text=True)
    except FileNotFoundError:
        top = None
    if top is None or top.returncode != 0 or \
            pathlib.Path(top.stdout.strip()).resolve() != here.resolve():
        raise CliError(f'--against {against}: a git ref needs a git checkout of the package, '
                       f'and {here} is none (an installed copy); run bench from a clone, or '
                       'pass an earlier bench --json file')


def run_against(against: str, repeats: int, flags: list[str],
                say: Callable[[str], None]) -> dict[str, Any]:
    """Measure ours and ``against`` (a git ref or a bench --json file) side by side.

    For a git ref: a temporary ``git worktree add`` of it, whose bench runs in a child
    with ``PYTHONPATH`` there, alternating with ours (ours first, then theirs first, …);
    for a file: ours ``repeats`` times, each against the file's figures.

    :raises hydraulic_arc.core.errors.HydraulicArcError: (CliError) a ref that is neither
        a file nor a commit, a ref where the package is no git checkout (an installed
        copy), or a bench that fails.
    """
    from hydraulic_arc.core.errors import CliError

    here = pathlib.Path(__file__).resolve().parents[2]
    path = pathlib.Path(against)
    if path.is_file():
        try:
            theirs = [json.loads(path.read_text())]
        except (OSError, ValueError) as exc:
            raise CliError(f'cannot read {against} as a bench --json file: {exc}') from None
        if not isinstance(theirs[0], dict) or not _figure_values(theirs[0]):
            raise CliError(f'{against} holds no bench figures')
        ours = []
        for i in range(repeats):
            say(f'ours, repeat {i + 1}/{repeats}')
            ours.append(_bench_child(here, flags, say))
        return {'against': against, 'kind': 'file', 'ours': ours, 'theirs': theirs,
                'comparison': compare(ours, theirs)}
    _check_checkout(here, against)
    git = ['git', '-C', str(here)]
    rev = subprocess.run(git + ['rev-parse', '--verify', '--quiet', f'{against}^{{commit}}'],
                         capture_output=True, text=True)
    if rev.returncode != 0:
        raise CliError(f"--against {against}: neither a file nor a commit of {here}")
    commit = rev.stdout.strip()
    with tempfile.TemporaryDirectory(prefix='hydraulic_arc_against_') as tmp:
        tree = pathlib.Path(tmp) / 'tree'
        subprocess.run(git + ['worktree', 'add', '--detach', str(tree), commit],
                       check=True, capture_output=True)
        try:
            ours, theirs = [], []
            for i in range(repeats):
                order = [('ours', here), ('theirs', tree)]
                for side, where in (order if i % 2 == 0 else order[::-1]):
                    say(f'{side}, repeat {i + 1}/{repeats}')
                    (ours if side == 'ours' else theirs).append(
                        _bench_child(where, flags, say))
        finally:
            subprocess.run(git + ['worktree', 'remove', '--force', str(tree)],
                           capture_output=True)
    return {'against': against, 'commit': commit, 'kind': 'commit', 'ours': ours,
            'theirs': theirs, 'comparison': compare(ours, theirs)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``bench`` verb's options."""
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--quick', action='store_true',
                        help='fewer repeats, shorter runs (about 40 s)')
    parser.add_argument('--no-ros', action='store_true',
                        help='skip the ROS measurements (their keys are null)')
    parser.add_argument('--against', metavar='REF', default=None,
                        help='a git ref or an earlier bench --json file: measure both in '
                             'this session, interleaved, and print ours / theirs per figure')
    parser.add_argument('--repeats', type=int, default=3,
                        help='with --against: bench runs of each side (default 3)')
    parser.add_argument('--rt-priority', type=int, default=0, metavar='PRIO',
                        help='run the relay floor as rigcheck runs a rig: its driver at '
                             'SCHED_FIFO PRIO (chrt -f), the relay and the controller at '
                             'PRIO+1; needs CAP_SYS_NICE (docs/realtime.md); default 0: '
                             'normal scheduling')


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table or the JSON object."""
    from hydraulic_arc.core.errors import CliError
    from hydraulic_arc.tools.rigcheck import fifo_permitted

    say = (lambda text: print(f'bench: {text} …', file=sys.stderr, flush=True))
    if not 0 <= args.rt_priority <= 98:
        raise CliError(f'--rt-priority must lie in 0..98, got {args.rt_priority}')
    if args.rt_priority and args.against is not None:
        raise CliError('--rt-priority is for a plain bench run, not --against (the other '
                       "side's bench may not have it)")
    if args.rt_priority and not fifo_permitted(args.rt_priority + 1):
        raise CliError(f'--rt-priority {args.rt_priority}: SCHED_FIFO is not permitted here '
                       '(needs CAP_SYS_NICE or an rtprio limit: docs/realtime.md)')
    if args.against is not None:
        if args.repeats < 1:
            raise CliError(f'--repeats must be at least 1, got {args.repeats}')
        flags = ['--quick'] * args.quick + ['--no-ros'] * args.no_ros
        out = run_against(args.against, args.repeats, flags, say)
        print(json.dumps(out) if args.json else compare_table(out['comparison'],
                                                               args.against))
        return 0
    report = run_bench(quick=args.quick, ros=not args.no_ros, progress=say,
                       rt_priority=args.rt_priority)
    print(json.dumps(report) if args.json else table(report))
    return 0


if __name__ == '__main__':
    # The child role of measure_roundtrip: ``python -m hydraulic_arc.tools.bench pong SECONDS``.
    if len(sys.argv) == 4 and sys.argv[1] == 'pong':
        raise SystemExit(pong(float(sys.argv[2]), sys.argv[3]))
    raise SystemExit('usage: python -m hydraulic_arc bench [--json] [--quick]')
