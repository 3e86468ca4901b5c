"""Monte Carlo robustness: each controller against the same random set of true plants.

``python -m hydraulic_arc montecarlo --scenario sine_dist --runs 1000 --seed 0`` draws
``--runs`` true plants, disturbances and sensor chains from :data:`RANGES` (uniform, one
seeded generator), runs every controller on every one of them with its nominal design
model (the gains and bounds of ``config/controller.yaml``: that fixed design against a
varying plant is what robustness means), and writes

- ``montecarlo.json``: per controller, percentiles of the per-run metrics, the share of runs
  whose max |e| after 1 s stays within the error target, how that share falls along each
  sampled parameter, and the worst case with its parameters and full metrics;
- ``montecarlo_runs.csv``: one row per run: the sampled parameters and each controller's
  summary;
- ``montecarlo.png``: the error distributions, the error against the two most influential
  parameters, and the worst case's error trace for each controller.

All controllers see the same draws (common random numbers), so their rows compare run by
run. The simulations run in :func:`hydraulic_arc.core.batch.simulate_batch` on every core, in
tasks of ``--task-runs`` runs on Dask as ``tune`` does (``--scheduler``: an in-process cluster
by default, ``tcp://HOST:8786`` for a cluster, ``none`` for no Dask; the results are the same
for any split and any workers); the worst cases are re-run singly with
:func:`hydraulic_arc.core.simulation.simulate` for their traces (and as a check: their metrics
must equal the batch's).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib
import sys
import time
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from hydraulic_arc.core.errors import CliError
from hydraulic_arc.core.params import CONFIG_DIR, PlantParams, ScenarioParams, SensorParams
from hydraulic_arc.core.setup_config import (CONTROLLERS, GAIN_SETS, SCENARIOS, load_controller,
                                        load_plant, load_scenario)

if TYPE_CHECKING:  # the kernels (numba) load when the study runs, not with the CLI
    from hydraulic_arc.core.batch import BatchResult
    from hydraulic_arc.core.params import ControllerParams
    from hydraulic_arc.core.rundata import RunData

#: The uncertainty set: (low, high) of each uniformly sampled quantity, and its unit.
#: J and B_m span the bounds Ω_ψ of (15) that the controllers are designed for; the
#: disturbance amplitude stays inside its bound |T_ed| ≤ 1000 N·m, its frequency spans
#: a third to twice the paper's 31.4 rad/s. P_s and C_tm are scale factors on the
#: nominal plant (a supply that sags or peaks by 10 %, a worn or tight actuator). The noise
#: standard deviations are sensor grade: a few counts of a 20-bit encoder, a tachometer,
#: a 0.25 %-of-P_s pressure transducer.
RANGES: dict[str, tuple[float, float, str]] = {
    'inertia_kgm2': (20.0, 40.0, 'kg·m²'),
    'viscous_damping_nms_per_rad': (30.0, 60.0, 'N·m·s/rad'),
    'disturbance_amplitude_nm': (0.0, 1000.0, 'N·m'),
    'disturbance_frequency_rad_s': (10.0, 60.0, 'rad/s'),
    'supply_pressure_scale': (0.9, 1.1, '× nominal P_s'),
    'leakage_scale': (0.7, 1.3, '× nominal C_tm'),
    'angle_noise_std_rad': (0.0, 1e-5, 'rad'),
    'velocity_noise_std_rad_s': (0.0, 2e-3, 'rad/s'),
    'pressure_noise_std_pa': (0.0, 5e4, 'Pa'),
}

#: Default error target on max |e| after 1 s (rad): the sine_dist target of ARC(v).
DEFAULT_TARGET_RAD = 2e-3

#: A run oscillates when the rms of its high-passed error over the last 2 s
#: (``oscillation_rms_last_2s_rad`` of the batch summary: a 20 Hz 4th-order Butterworth
#: high-pass, which keeps the 25–30 Hz limit cycle and passes ≤ 5 % of the set's ≤ 9.6 Hz
#: disturbances) exceeds this many times the nominal run's.
OSCILLATION_FACTOR = 10.0

#: Metrics whose percentiles the JSON reports.
REPORTED = ('max_abs_error_after_1s_rad', 'rms_error_rad', 'max_abs_error_rad',
            'max_abs_command_v', 'command_saturated_fraction')

PERCENTILES = (('p50', 50.0), ('p90', 90.0), ('p99', 99.0), ('max', 100.0))


def sample_uncertainty(runs: int, seed: int, plant: PlantParams, scenario: ScenarioParams,
                       sensor: SensorParams, disturbed: bool = True
                       ) -> tuple[dict[str, np.ndarray], list[PlantParams],
                                  list[ScenarioParams], list[SensorParams]]:
    """Draw ``runs`` points of :data:`RANGES` and build the per-run parameters.

    :param plant: the nominal true plant; J, B_m, P_s and C_tm are replaced per run.
    :param scenario: the scenario; its disturbance amplitude and frequency are replaced per
        run when ``disturbed``, else left as they are (an undisturbed scenario stays so).
    :param sensor: the nominal sensor chain; noise levels and seeds are replaced per run.
    :return: the samples by name (one array of ``runs`` each, plus ``noise_seed``), and
        the plants, scenarios and sensors of each run.
    """
    rng = np.random.default_rng(seed)
    samples = {name: rng.uniform(low, high, runs) for name, (low, high, _) in RANGES.items()}
    if not disturbed:
        samples['disturbance_amplitude_nm'][:] = scenario.disturbance_amplitude_nm
        samples['disturbance_frequency_rad_s'][:] = scenario.disturbance_frequency_rad_s
    samples['noise_seed'] = rng.integers(0, 2**62, runs)
    plants, scenarios, sensors = [], [], []
    for i in range(runs):
        plants.append(plant.replace(
            inertia_kgm2=float(samples['inertia_kgm2'][i]),
            viscous_damping_nms_per_rad=float(samples['viscous_damping_nms_per_rad'][i]),
            supply_pressure_pa=plant.supply_pressure_pa * float(
                samples['supply_pressure_scale'][i]),
            leakage_m5_per_ns=plant.leakage_m5_per_ns * float(samples['leakage_scale'][i])))
        scenarios.append(scenario.replace(
            disturbance_amplitude_nm=float(samples['disturbance_amplitude_nm'][i]),
            disturbance_frequency_rad_s=float(samples['disturbance_frequency_rad_s'][i])))
        sensors.append(sensor.replace(
            angle_noise_std_rad=float(samples['angle_noise_std_rad'][i]),
            velocity_noise_std_rad_s=float(samples['velocity_noise_std_rad_s'][i]),
            pressure_noise_std_pa=float(samples['pressure_noise_std_pa'][i]),
            noise_seed=int(samples['noise_seed'][i])))
    return samples, plants, scenarios, sensors


def run_parameters(samples: dict[str, np.ndarray], i: int) -> dict[str, float]:
    """Return the sampled parameters of run ``i`` as plain numbers."""
    out: dict[str, float] = {}
    for name, values in samples.items():
        out[name] = int(values[i]) if name == 'noise_seed' else float(values[i])
    return out


def _ranks(values: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind='stable')
    ranks = np.empty(values.size)
    ranks[order] = np.arange(values.size)
    return ranks


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Return Spearman's rank correlation of x and y (None when either is constant)."""
    if x.size < 3 or np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
        return None
    rx, ry = _ranks(x), _ranks(y)
    return float(np.corrcoef(rx, ry)[0, 1])


def _percentiles(values: np.ndarray) -> dict[str, float | None]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {key: None for key, _ in PERCENTILES}
    return {key: float(np.percentile(values, q)) for key, q in PERCENTILES}


def _target_by_bins(x: np.ndarray, inside: np.ndarray, low: float, high: float,
                    bins: int = 5) -> list[dict[str, float]]:
    edges = np.linspace(low, high, bins + 1)
    rows = []
    for a, b in zip(edges[:-1], edges[1:]):
        mask = (x >= a) & (x <= b if b == edges[-1] else x < b)
        rows.append({'low': float(a), 'high': float(b), 'runs': int(mask.sum()),
                     'within_target_fraction': (float(inside[mask].mean()) if mask.any()
                                                else None)})
    return rows


def nominal_noisy_sensor(sensor: SensorParams) -> SensorParams:
    """Return the nominal sensor chain with the set's largest noise of each channel.

    The nominal run that the oscillation count compares with has the nominal plant and
    scenario but sensor noise as large as any run's: the noise alone must not make a run
    count as oscillating.
    """
    return sensor.replace(angle_noise_std_rad=RANGES['angle_noise_std_rad'][1],
                          velocity_noise_std_rad_s=RANGES['velocity_noise_std_rad_s'][1],
                          pressure_noise_std_pa=RANGES['pressure_noise_std_pa'][1])


def summarise(result: 'BatchResult', samples: dict[str, np.ndarray],
              target_rad: float, nominal_oscillation_rad: float | None = None
              ) -> dict[str, Any]:
    """Return one controller's JSON entry (without the worst case's full metrics).

    :param nominal_oscillation_rad: the nominal run's ``oscillation_rms_last_2s_rad``; runs
        above :data:`OSCILLATION_FACTOR` times it are counted as oscillating.
    """
    err = result.field('max_abs_error_after_1s_rad')
    finite = np.isfinite(err)
    inside = finite & (err <= target_rad)
    worst = int(np.nanargmax(np.where(finite, err, np.inf))) if err.size else 0
    entry: dict[str, Any] = {name: _percentiles(result.field(name)) for name in REPORTED}
    entry['within_target_runs'] = int(inside.sum())
    entry['within_target_fraction'] = float(inside.mean())
    entry['holds_target_everywhere'] = bool(inside.all())
    osc = result.field('oscillation_rms_last_2s_rad')
    entry['oscillation_rms_last_2s_rad'] = _percentiles(osc)
    if nominal_oscillation_rad is not None:
        limit = OSCILLATION_FACTOR * nominal_oscillation_rad
        entry['nominal_oscillation_rms_rad'] = nominal_oscillation_rad
        entry['oscillating_runs'] = int(np.sum(osc > limit))
        entry['oscillating_run_indices'] = np.flatnonzero(osc > limit).tolist()[:20]
    entry['sensitivity_spearman'] = {name: spearman(samples[name][finite], err[finite])
                                     for name in RANGES}
    entry['within_target_by_parameter'] = {
        name: _target_by_bins(samples[name], inside, low, high)
        for name, (low, high, _) in RANGES.items() if np.ptp(samples[name]) > 0.0}
    order = np.argsort(np.where(finite, err, np.inf))[::-1]
    entry['breaks_along'] = breaking_parameter(entry)
    entry['worst_runs'] = [{'run': int(i), 'max_abs_error_after_1s_rad': float(err[i]),
                            'parameters': run_parameters(samples, int(i))}
                           for i in order[:5]]
    entry['worst_case'] = {'run': worst, 'parameters': run_parameters(samples, worst),
                           'metrics': result.metrics(worst)}
    return entry


class _Progress:
    """A progress bar: tqdm when it is installed, else one self-rewriting stderr line."""

    def __init__(self, total: int, enabled: bool = True) -> None:
        self.total, self.done, self.enabled = total, 0, enabled
        self.start = time.perf_counter()
        self._bar = None
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self._bar = tqdm(total=total, unit='run', file=sys.stderr)

    def update(self, label: str, done: int) -> None:
        """Set the number of runs done in total; ``label`` names the current part."""
        step, self.done = done - self.done, done
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_description(label)
            self._bar.update(step)
            return
        elapsed = time.perf_counter() - self.start
        eta = elapsed / done * (self.total - done) if done else math.nan
        end = '\n' if done == self.total or not sys.stderr.isatty() else ''
        print(f'\rmontecarlo {label}: {done}/{self.total} runs, {elapsed:.1f} s, '
              f'eta {eta:.0f} s ', end=end, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Finish the bar."""
        if self._bar is not None:
            self._bar.close()


def batch_task(design: 'ControllerParams', scenarios: Sequence[ScenarioParams],
               plants: Sequence[PlantParams], sensors: Sequence[SensorParams],
               threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run one task's share of the set (a Dask task: plain data in, arrays out).

    :param threads: numba threads (None or 0: every core of the worker). numba's setting
        is per thread, so the task sets it on the worker thread that runs it.
    :return: the batch's ``summary`` and ``final_state`` rows of these runs.
    """
    from hydraulic_arc.core.batch import set_threads, simulate_batch

    set_threads(threads)
    result = simulate_batch(scenarios, design, plants, sensors, chunk_runs=len(plants))
    return result.summary, result.final_state


def run_batch(design: 'ControllerParams', scenarios: Sequence[ScenarioParams],
              plants: Sequence[PlantParams], sensors: Sequence[SensorParams],
              client: Any = None, task_runs: int = 50, threads: int | None = None,
              progress: Callable[[int], None] | None = None) -> 'BatchResult':
    """Run the set in tasks of ``task_runs`` runs: on a Dask ``client``, or here when None.

    Every run depends on its own draws only (its noise on its own seed), so the result is
    the same, bit for bit, however the runs are split into tasks and whichever worker runs
    which task; the rows come back in run order.

    :param progress: called with the number of runs finished so far.
    """
    from hydraulic_arc.core.batch import BatchResult

    bounds = [(a, min(a + task_runs, len(plants))) for a in range(0, len(plants), task_runs)]
    parts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    done = 0
    if client is None:
        for i, (a, b) in enumerate(bounds):
            parts[i] = batch_task(design, scenarios[a:b], plants[a:b], sensors[a:b], threads)
            done += b - a
            if progress is not None:
                progress(done)
    else:
        from distributed import as_completed

        futures = {client.submit(batch_task, design, scenarios[a:b], plants[a:b],
                                 sensors[a:b], threads, pure=False): i
                   for i, (a, b) in enumerate(bounds)}
        for future in as_completed(futures):
            i = futures[future]
            parts[i] = future.result()
            done += bounds[i][1] - bounds[i][0]
            if progress is not None:
                progress(done)
    summary = np.concatenate([parts[i][0] for i in range(len(bounds))])
    final_state = np.concatenate([parts[i][1] for i in range(len(bounds))])
    ts = design.sample_period_s
    steps = int(round(scenarios[0].duration_s / ts))
    return BatchResult(design.controller, summary, final_state, float(steps * ts), steps)


def run_montecarlo(scenario_name: str, controllers: Sequence[str], runs: int, seed: int,
                   gains: str = 'tuned', config_dir: pathlib.Path = CONFIG_DIR,
                   duration_s: float | None = None, target_rad: float = DEFAULT_TARGET_RAD,
                   jobs: int | None = None, progress: bool = True,
                   chunk_runs: int = 50, scheduler: str | None = None
                   ) -> tuple[dict[str, Any], dict[str, 'RunData']]:
    """Run the study; return the JSON object and the re-run worst case of each controller.

    :param scenario_name: a scenario of ``scenarios.yaml``.
    :param controllers: control laws to compare.
    :param runs: number of sampled plants.
    :param seed: seed of the sampling (and, through it, of every run's sensor noise).
    :param duration_s: override the scenario's duration (s).
    :param target_rad: error target on max |e| after 1 s.
    :param jobs: numba threads (per task); all cores when None or 0.
    :param chunk_runs: runs per task.
    :param scheduler: where the tasks run (:mod:`hydraulic_arc.tools.scheduler`): None
        for an in-process Dask cluster (the CLI's default), an address, or ``none``.
    """
    from hydraulic_arc.core.batch import set_threads, simulate_batch
    from hydraulic_arc.core.metrics import result_metrics
    from hydraulic_arc.core.simulation import simulate
    from hydraulic_arc.tools.scheduler import DaskClient

    start = time.perf_counter()
    threads = set_threads(jobs)
    scenario = load_scenario(scenario_name, config_dir)
    if duration_s is not None:
        scenario = scenario.replace(duration_s=duration_s)
    plant, sensor = load_plant(config_dir)
    disturbed = scenario.disturbance_amplitude_nm > 0.0
    samples, plants, scenarios, sensors = sample_uncertainty(runs, seed, plant, scenario,
                                                             sensor, disturbed)
    bar = _Progress(runs * len(controllers), progress)
    entries: dict[str, Any] = {}
    worst_results: dict[str, 'RunData'] = {}
    sim_times: dict[str, float] = {}
    dask = DaskClient(scheduler)
    try:
        for index, name in enumerate(controllers):
            design = load_controller(name, gains, config_dir)
            t0 = time.perf_counter()
            offset = index * runs
            result = run_batch(design, scenarios, plants, sensors, dask.client, chunk_runs,
                               jobs, progress=lambda done: bar.update(name, offset + done))
            nominal = simulate_batch([scenario], design, [plant], [nominal_noisy_sensor(sensor)])
            sim_times[name] = time.perf_counter() - t0
            entry = summarise(result, samples, target_rad,
                              float(nominal.field('oscillation_rms_last_2s_rad')[0]))
            worst = entry['worst_case']['run']
            rerun = simulate(scenarios[worst], design, plants[worst], sensors[worst],
                             scenario_name)
            metrics = result_metrics(rerun, design.command_limit_v)
            entry['worst_case']['metrics'] = metrics
            batch_value = result.field('max_abs_error_after_1s_rad')[worst]
            entry['worst_case']['rerun_matches_batch'] = bool(
                metrics['max_abs_error_after_1s_rad'] == batch_value)
            entry['batch_wall_s'] = sim_times[name]
            entry['per_run'] = {'max_abs_error_after_1s_rad':
                                result.field('max_abs_error_after_1s_rad').tolist(),
                                'max_abs_command_v': result.field('max_abs_command_v').tolist(),
                                'rms_error_rad': result.field('rms_error_rad').tolist(),
                                'oscillation_rms_last_2s_rad':
                                result.field('oscillation_rms_last_2s_rad').tolist()}
            entries[name] = entry
            worst_results[name] = rerun
    finally:
        bar.close()
        dask.close()
    report = {
        'scenario': scenario_name, 'gains': gains, 'runs': runs, 'seed': seed,
        'duration_s': scenario.duration_s, 'steps_per_run': int(round(
            scenario.duration_s / load_controller(controllers[0], gains,
                                                  config_dir).sample_period_s)),
        'disturbance_sampled': disturbed,
        'error_target_rad': target_rad,
        'error_metric': 'max_abs_error_after_1s_rad',
        'oscillation_factor': OSCILLATION_FACTOR,
        'ranges': {name: {'low': low, 'high': high, 'unit': unit}
                   for name, (low, high, unit) in RANGES.items()},
        'nominal_plant': {'supply_pressure_pa': plant.supply_pressure_pa,
                          'leakage_m5_per_ns': plant.leakage_m5_per_ns},
        'threads': threads,
        'scheduler': 'none' if dask.client is None else (
            'in-process' if scheduler is None else scheduler),
        'task_runs': chunk_runs,
        'simulation_s': sum(sim_times.values()),
        'wall_s': time.perf_counter() - start,
        'controllers': entries,
        'better_fraction': better_fraction(entries),
        'samples': {name: values.tolist() for name, values in samples.items()},
    }
    return report, worst_results


def better_fraction(entries: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Return, for each pair of controllers, the share of plants where the first has the
    smaller max |e| after 1 s (every controller saw the same draws)."""
    errors = {c: np.asarray(e['per_run']['max_abs_error_after_1s_rad'])
              for c, e in entries.items()}
    return {a: {b: float(np.mean(errors[a] < errors[b])) for b in errors if b != a}
            for a in errors}


def write_csv(path: pathlib.Path, report: dict[str, Any]) -> None:
    """Write one row per run: sampled parameters, then each controller's summary."""
    names = list(report['samples'])
    controllers = list(report['controllers'])
    metrics = ('max_abs_error_after_1s_rad', 'rms_error_rad', 'max_abs_command_v')
    with path.open('w', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(['run'] + names + [f'{c}.{m}' for c in controllers for m in metrics])
        for i in range(report['runs']):
            row = [i] + [report['samples'][n][i] for n in names]
            for c in controllers:
                row += [report['controllers'][c]['per_run'][m][i] for m in metrics]
            writer.writerow(row)


def _most_influential(report: dict[str, Any], count: int = 2) -> list[str]:
    score: dict[str, float] = {}
    for entry in report['controllers'].values():
        for name, rho in entry['sensitivity_spearman'].items():
            if rho is not None:
                score[name] = max(score.get(name, 0.0), abs(rho))
    ranked = sorted(score, key=score.get, reverse=True)
    return (ranked + list(RANGES))[:count]


def breaking_parameter(entry: dict[str, Any]) -> str | None:
    """Return the parameter along which one controller's within-target share varies most.

    The share is taken per bin of each sampled parameter; the parameter with the largest
    spread (best bin minus worst bin) is where the controller breaks. None when no
    parameter moves the share (a controller that meets, or misses, the target everywhere).
    """
    spread, name = 0.0, None
    for param, bins in entry['within_target_by_parameter'].items():
        shares = [b['within_target_fraction'] for b in bins
                  if b['within_target_fraction'] is not None]
        if shares and max(shares) - min(shares) > spread:
            spread, name = max(shares) - min(shares), param
    return name


def plot(report: dict[str, Any], worst: dict[str, 'RunData'], path: pathlib.Path) -> None:
    """Write the figure: distributions, error against the two leading parameters, worst cases.

    matplotlib comes through :mod:`hydraulic_arc.tools.plotting` (file-only Agg backend), imported
    here only, so the study itself runs without it.
    """
    from hydraulic_arc.tools.plotting import COLOURS, LABELS, plt

    controllers = list(report['controllers'])
    target = report['error_target_rad']
    metric = report['error_metric']
    cols = max(4, len(controllers) + 1)
    fig = plt.figure(figsize=(5.0 * cols, 9.0), layout='constrained')
    grid = fig.add_gridspec(2, cols)
    ax = fig.add_subplot(grid[0, 0])
    for c in controllers:
        err = np.sort(np.asarray(report['controllers'][c]['per_run'][metric]))
        share = 100.0 * report['controllers'][c]['within_target_fraction']
        ax.step(err * 1e3, np.arange(1, err.size + 1) / err.size, where='post',
                color=COLOURS.get(c), label=f'{LABELS.get(c, c)} ({share:.1f} % ≤ target)')
    ax.axvline(target * 1e3, color='k', ls='--', lw=1, label=f'target {target * 1e3:g} mrad')
    ax.set_xscale('log')
    ax.set_xlabel('max |e| after 1 s (mrad)')
    ax.set_ylabel('share of runs')
    ax.set_title(f"Distribution over {report['runs']} sampled plants")
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    units = {name: unit for name, (_, _, unit) in RANGES.items()}
    leading = _most_influential(report, 3)
    for col, name in enumerate(leading, start=1):
        ax = fig.add_subplot(grid[0, col])
        x = np.asarray(report['samples'][name])
        for c in controllers:
            err = np.asarray(report['controllers'][c]['per_run'][metric])
            ax.scatter(x, err * 1e3, s=4, alpha=0.5, color=COLOURS.get(c),
                       label=LABELS.get(c, c))
        ax.axhline(target * 1e3, color='k', ls='--', lw=1)
        ax.set_yscale('log')
        ax.ticklabel_format(axis='x', style='sci', scilimits=(-2, 4))  # noise σ: 1e-5 rad
        ax.set_xlabel(f'{name} ({units[name]})')
        ax.set_ylabel('max |e| after 1 s (mrad)')
        ax.set_title(f'Error against {name}')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8, markerscale=3)
    for col, c in enumerate(controllers):
        ax = fig.add_subplot(grid[1, col])
        result = worst[c]
        ax.plot(result.t, result.error * 1e3, color=COLOURS.get(c), lw=0.7)
        ax.axhline(target * 1e3, color='k', ls='--', lw=1)
        ax.axhline(-target * 1e3, color='k', ls='--', lw=1)
        ax.axvline(1.0, color='grey', ls=':', lw=1)
        wc = report['controllers'][c]['worst_case']
        p = wc['parameters']
        ax.set_title(f"{LABELS.get(c, c)} worst case (run {wc['run']}): "
                     f"{wc['metrics'][metric] * 1e3:.2f} mrad\n"
                     f"J={p['inertia_kgm2']:.1f}, B={p['viscous_damping_nms_per_rad']:.1f}, "
                     f"T={p['disturbance_amplitude_nm']:.0f} N·m @ "
                     f"{p['disturbance_frequency_rad_s']:.1f} rad/s, "
                     f"Ps×{p['supply_pressure_scale']:.2f}, Ctm×{p['leakage_scale']:.2f}",
                     fontsize=9)
        ax.set_xlabel('t (s)')
        ax.set_ylabel('e = θ − y_d (mrad)')
        ax.grid(True, alpha=0.3)
        after = result.t >= 1.0
        if after.any():  # scale to the steady part; the start-up transient is clipped
            peak = max(float(np.max(np.abs(result.error[after]))), target) * 1e3
            ax.set_ylim(-1.3 * peak, 1.3 * peak)
    ax = fig.add_subplot(grid[1, len(controllers)])
    best = max(controllers, key=lambda c: report['controllers'][c]['within_target_fraction'])
    name = breaking_parameter(report['controllers'][best]) or leading[0]
    for c in controllers:
        bins = report['controllers'][c]['within_target_by_parameter'].get(name, [])
        mid = [0.5 * (b['low'] + b['high']) for b in bins]
        share = [np.nan if b['within_target_fraction'] is None
                 else 100.0 * b['within_target_fraction'] for b in bins]
        ax.plot(mid, share, 'o-', color=COLOURS.get(c), label=LABELS.get(c, c))
    ax.set_ylim(-5, 105)
    ax.ticklabel_format(axis='x', style='sci', scilimits=(-2, 4))
    ax.set_xlabel(f'{name} ({units[name]}), bin centre')
    ax.set_ylabel(f'runs within {target * 1e3:g} mrad (%)')
    ax.set_title(f'Where {LABELS.get(best, best)} loses the target:\nshare within target '
                 f'by {name}', fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"Monte Carlo, scenario {report['scenario']}, {report['gains']} gains, "
                 f"seed {report['seed']}", fontsize=12)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``montecarlo`` verb's options."""
    parser.add_argument('--scenario', default='sine_dist', help=f"one of {', '.join(SCENARIOS)}")
    parser.add_argument('--controllers', default=','.join(CONTROLLERS),
                        help='comma-separated control laws (default arcv,dcarc,pid)')
    parser.add_argument('--runs', type=int, default=1000, help='sampled plants (default 1000)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the sampling')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/montecarlo'),
                        help='output folder (default out/montecarlo)')
    parser.add_argument('--jobs', type=int, default=0,
                        help='numba threads per task (default 0: every core of the worker)')
    parser.add_argument('--scheduler', default=None,
                        help='Dask scheduler address (tcp://HOST:8786); "none": no Dask; '
                             'default: an in-process LocalCluster')
    parser.add_argument('--task-runs', type=int, default=50,
                        help='runs per task (default 50)')
    parser.add_argument('--gains', default='tuned', choices=sorted(GAIN_SETS))
    parser.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR)
    parser.add_argument('--duration', type=float, default=None,
                        help="override the scenario's duration (s)")
    parser.add_argument('--target', type=float, default=DEFAULT_TARGET_RAD,
                        help='error target on max |e| after 1 s (rad, default 2e-3)')
    parser.add_argument('--no-plot', action='store_true', help='skip montecarlo.png')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def _parse_controllers(text: str) -> list[str]:
    names = [c.strip() for c in text.split(',') if c.strip()]
    if not names:
        raise CliError('--controllers needs at least one controller')
    for c in names:
        if c not in CONTROLLERS:
            raise CliError(f"unknown controller '{c}' (known: {', '.join(CONTROLLERS)})")
    if len(set(names)) != len(names):
        raise CliError(f'--controllers lists a controller twice: {text}')
    return names


def run(args: argparse.Namespace, echo: Callable[[str], None] = print) -> int:
    """Run the Monte Carlo study and write its JSON, CSV and figure."""
    controllers = _parse_controllers(args.controllers)
    if args.runs < 1:
        raise CliError(f'--runs must be at least 1, got {args.runs}')
    if args.seed < 0:
        raise CliError(f'--seed must be non-negative, got {args.seed}')
    if args.jobs < 0:
        raise CliError(f'--jobs must be non-negative, got {args.jobs}')
    if args.task_runs < 1:
        raise CliError(f'--task-runs must be at least 1, got {args.task_runs}')
    if args.duration is not None and not args.duration > 0:
        raise CliError(f'--duration must be positive, got {args.duration}')
    if not args.target > 0:
        raise CliError(f'--target must be positive, got {args.target}')
    if args.scenario not in SCENARIOS:
        load_scenario(args.scenario, args.config_dir)  # a user scenario, or ConfigError
    args.out.mkdir(parents=True, exist_ok=True)
    report, worst = run_montecarlo(args.scenario, controllers, args.runs, args.seed,
                                   args.gains, args.config_dir, args.duration, args.target,
                                   args.jobs, progress=not args.quiet,
                                   chunk_runs=args.task_runs, scheduler=args.scheduler)
    (args.out / 'montecarlo.json').write_text(json.dumps(report, indent=1))
    write_csv(args.out / 'montecarlo_runs.csv', report)
    if not args.no_plot:
        plot(report, worst, args.out / 'montecarlo.png')
    echo(f"{report['runs']} runs × {len(controllers)} controllers of {report['scenario']} "
         f"({report['duration_s']:g} s each) in {report['simulation_s']:.1f} s simulation, "
         f"{report['wall_s']:.1f} s in all, {report['threads']} threads, Dask "
         f"{report['scheduler']}; "
         f"target max |e| after 1 s ≤ {report['error_target_rad']:g} rad")
    echo(f"{'controller':10s} {'p50':>10s} {'p90':>10s} {'p99':>10s} {'max':>10s} "
         f"{'in target':>10s} {'oscillating':>11s}  worst case")
    for c, entry in report['controllers'].items():
        pct = entry['max_abs_error_after_1s_rad']
        p = entry['worst_case']['parameters']
        echo(f"{c:10s} {pct['p50']:10.3e} {pct['p90']:10.3e} {pct['p99']:10.3e} "
             f"{pct['max']:10.3e} {100 * entry['within_target_fraction']:9.1f}% "
             f"{entry['oscillating_runs']:11d}  "
             f"run {entry['worst_case']['run']}: J={p['inertia_kgm2']:.1f} "
             f"B={p['viscous_damping_nms_per_rad']:.1f} "
             f"T={p['disturbance_amplitude_nm']:.0f}@{p['disturbance_frequency_rad_s']:.1f} "
             f"Ps×{p['supply_pressure_scale']:.2f} Ctm×{p['leakage_scale']:.2f}")
    for a, others in report['better_fraction'].items():
        echo(f'{a} has the smaller error than ' + ', '.join(
            f'{b} in {100 * v:.1f} %' for b, v in others.items()) + ' of the runs')
    echo(f'wrote {args.out}/montecarlo.json, montecarlo_runs.csv'
         + ('' if args.no_plot else ', montecarlo.png'))
    return 0
