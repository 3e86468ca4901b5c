"""The ``bench`` verb: measure the package's speed against its targets, side by side.

``python -m hydraulic_arc bench [--json] [--quick]`` measures, in one process and one run:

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

A figure that cannot be measured here (no rclpy, or a run that failed) is null, with the
reason in ``notes``; nothing is ever estimated in its place. rclpy is
imported only inside the ROS measurements (and in the ``pong`` child process).
"""

from __future__ import annotations

import argparse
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

from hydraulic_arc.core.errors import HydraulicArcError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.tools.localhost_dds import lease_domains, localhost_dds

#: The reported keys, in table order: (key, unit, target text, test of the value or None).
KEYS: tuple[tuple[str, str, str, Callable[[float], bool] | None], ...] = (
    ('offline_steps_per_s', 'steps/s', '', None),
    ('offline_realtime_factor', '×', '≥ 20', lambda v: v >= 20.0),
    ('paper_suite_s', 's', '≤ 5 (no figures)', lambda v: v <= 5.0),
    ('paper_suite_with_figures_s', 's', '', None),
    ('step_us_p50', 'µs', '', None),
    ('step_us_p99', 'µs', '≤ 20', lambda v: v <= 20.0),
    ('ros_roundtrip_per_s', 'round trips/s', '(floor)', None),
    ('ros_lockstep_steps_per_s', 'steps/s', '', None),
    ('ros_lockstep_ratio', '', '≥ 0.5', lambda v: v >= 0.5),
    ('ros_composed_steps_per_s', 'steps/s', '≥ 5000', lambda v: v >= 5000.0),
    ('ros_realtime_latency_us_p50', 'µs', '', None),
    ('ros_realtime_latency_us_p99', 'µs', '', None),
    ('ros_realtime_late_fraction', '', '', None),
    ('recorder_msgs_per_s', 'msgs/s', '(no loss)', None),
    ('mcap_raw_msgs_per_s', 'msgs/s', '', None),
    ('montecarlo_plant_runs_per_s', 'runs/s', '', None),
    ('tune_plant_runs_per_s', 'runs/s', '', None),
)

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
    """Time one 10 s sine_dist run per controller: median wall after a compiling warm-up."""
    from hydraulic_arc.core.setup_config import CONTROLLERS, load_setup
    from hydraulic_arc.core.simulation import simulate

    per: dict[str, dict[str, float]] = {}
    for name in CONTROLLERS:
        s = load_setup('sine_dist', name, 'tuned', config_dir)
        steps = int(round(s.scenario.duration_s / s.controller.sample_period_s))

        def once(s=s) -> None:
            simulate(s.scenario, s.controller, s.plant, s.sensor, 'sine_dist')
        once()  # warm-up: compiles the kernels, or loads them from numba's cache
        wall = _median_wall(once, repeats)
        per[name] = {'wall_s': wall, 'steps_per_s': steps / wall,
                     'realtime_factor': s.scenario.duration_s / wall}
    slowest = min(per, key=lambda c: per[c]['steps_per_s'])
    return {'offline_steps_per_s': per[slowest]['steps_per_s'],
            'offline_realtime_factor': per[slowest]['realtime_factor'],
            'offline_slowest_controller': slowest, 'offline_per_controller': per,
            'offline_repeats': repeats}


def measure_paper_suite(figures: bool, config_dir: pathlib.Path = CONFIG_DIR
                        ) -> dict[str, Any]:
    """Time paper.run_suite for both gain sets (kernels warm); optionally with figures."""
    from hydraulic_arc.tools import paper

    start = time.perf_counter()
    paper.run_suite('tuned', config_dir)
    paper.run_suite('paper', config_dir)
    out: dict[str, Any] = {'paper_suite_s': time.perf_counter() - start}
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
            'step_per_controller': per}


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
    """Return montecarlo's and tune's plant-runs per second on 10 s of ``sine_dist``."""
    from hydraulic_arc.core.batch import simulate_batch
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.tools import tune
    from hydraulic_arc.tools.montecarlo import sample_uncertainty

    runs = 16 if quick else 64
    setup = load_setup('sine_dist', 'arcv', config_dir=config_dir)
    _, plants, scenarios, sensors = sample_uncertainty(runs, 0, setup.plant, setup.scenario,
                                                       setup.sensor)
    simulate_batch(scenarios[:2], setup.controller, plants[:2], sensors[:2])  # compile
    wall = _median_wall(lambda: simulate_batch(scenarios, setup.controller, plants, sensors),
                        1 if quick else 3)
    context = tune.build_context('sine_dist', 'arcv', 'tuned', config_dir / 'actuator_sim.yaml',
                                 None, runs, 0, 2e-3, None, config_dir)
    found = tune.tune(context, budget=4 if quick else 8, seed=0, batch=4, progress=False)
    return {'montecarlo_plant_runs_per_s': runs / wall,
            'tune_plant_runs_per_s': found['plant_runs_per_s'],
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


def measure_roundtrip(duration_s: float, executor_kind: str = 'events') -> float:
    """Return Float64 ping-pong round trips/s between this process and a child (pong).

    Both sides spin ``executor_kind`` (``events``: rclpy's EventsExecutor, which the nodes
    use; ``single``: the default SingleThreadedExecutor) with ``spin_once``; reliable,
    depth-10 QoS: the nodes' machinery without their work.

    :raises RuntimeError: when the child does not answer.
    """
    with localhost_dds(_domain(0 if executor_kind == 'events' else 1)) as env:
        return _roundtrip(duration_s, executor_kind, env)


def _roundtrip(duration_s: float, executor_kind: str, env: dict[str, str]) -> float:
    import rclpy
    from std_msgs.msg import Float64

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
        deadline = time.monotonic() + 30.0
        while not got:  # discovery and the child's start-up
            if time.monotonic() > deadline or child.poll() is not None:
                raise RuntimeError('the pong process did not answer within 30 s')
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
              = None) -> dict[str, Any]:
    """Run every measurement; return one flat object of :data:`KEYS` plus details.

    :param quick: fewer repeats and shorter runs (about 40 s instead of about 2 minutes).
    :param ros: measure the ROS figures (False: null, with the reason in ``notes``).
    :param progress: called with the name of each measurement as it starts.
    """
    say = progress or (lambda text: None)
    notes: dict[str, str] = {}
    result: dict[str, Any] = {}
    start = time.perf_counter()
    say('offline run')
    result.update(measure_offline(3 if quick else 7))
    say('paper suite')
    result.update(measure_paper_suite(figures=not quick))
    if quick:
        notes['paper_suite_with_figures_s'] = 'not measured with --quick'
    say('control step')
    result.update(measure_step(5000 if quick else 20000))
    say('mcap raw writer')
    result.update(measure_mcap_raw(20000 if quick else 100000))
    say('montecarlo and tune throughput')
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
        say('ROS round trip')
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
        say('ROS demos')
        result.update(measure_demos(0.5 if quick else 2.0, 1.0 if quick else 3.0,
                                    30.0 if quick else 120.0, notes))
        say('recorder')
        rates = (5000.0,) if quick else (5000.0, 10000.0, 15000.0, 20000.0, 30000.0)
        result.update(measure_recorder(rates, 1.0 if quick else 2.0, notes))
    else:
        for key in ('ros_roundtrip_per_s', 'recorder_msgs_per_s') + _DEMO_KEYS:
            notes[key] = reason
    if result.get('ros_lockstep_steps_per_s') and result.get('ros_roundtrip_per_s'):
        result['ros_lockstep_ratio'] = (result['ros_lockstep_steps_per_s']
                                        / result['ros_roundtrip_per_s'])
    elif 'ros_lockstep_ratio' not in notes:
        notes['ros_lockstep_ratio'] = 'needs both ros_lockstep_steps_per_s and ' \
                                      'ros_roundtrip_per_s'
    report: dict[str, Any] = {}
    targets: dict[str, Any] = {}
    for key, unit, target, test in KEYS:
        value = result.pop(key, None)
        if isinstance(value, float) and not math.isfinite(value):
            notes[key] = f'not finite: {value}'
            value = None
        report[key] = value
        if test is not None:
            targets[key] = {'target': target, 'met': None if value is None else test(value)}
    report['targets'] = targets
    report['notes'] = {key: notes[key] for key, *_ in KEYS if key in notes}
    report['details'] = result
    report['quick'] = quick
    report['machine'] = machine()
    report['bench_wall_s'] = time.perf_counter() - start
    return report


def _format(value: Any) -> str:
    if value is None:
        return 'null'
    if abs(value) >= 1000:
        return f'{value:,.0f}'
    return f'{value:.3g}'


def table(report: dict[str, Any]) -> str:
    """Return the report as a fixed-width text table."""
    lines = [f"{'key':30s} {'value':>12s} {'unit':14s} {'target':18s} {'met':5s} note",
             '-' * 100]
    for key, unit, target, _ in KEYS:
        met = report['targets'].get(key, {}).get('met')
        lines.append(f"{key:30s} {_format(report[key]):>12s} {unit:14s} {target:18s} "
                     f"{'' if met is None else ('yes' if met else 'NO'):5s} "
                     f"{report['notes'].get(key, '')}")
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
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``bench`` verb's options."""
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--quick', action='store_true',
                        help='fewer repeats, shorter runs (about 40 s)')
    parser.add_argument('--no-ros', action='store_true',
                        help='skip the ROS measurements (their keys are null)')


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print the table or the JSON object."""
    say = (lambda text: print(f'bench: {text} …', file=sys.stderr, flush=True))
    report = run_bench(quick=args.quick, ros=not args.no_ros, progress=say)
    print(json.dumps(report) if args.json else table(report))
    return 0


if __name__ == '__main__':
    # The child role of measure_roundtrip: ``python -m hydraulic_arc.tools.bench pong SECONDS``.
    if len(sys.argv) == 4 and sys.argv[1] == 'pong':
        raise SystemExit(pong(float(sys.argv[2]), sys.argv[3]))
    raise SystemExit('usage: python -m hydraulic_arc bench [--json] [--quick]')
