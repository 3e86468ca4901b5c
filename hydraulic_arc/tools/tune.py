"""Robust gain search over the uncertainty set around a plant, with optuna and Dask.

``python -m hydraulic_arc tune --scenario S [--plant FILE] [--runs N] [--budget K] [--seed K]
[--scheduler ADDRESS] [--out DIR]`` searches k_1, k_s1, Γ (three rates), the acceleration
filter of (39) and its band α_up, α_down (:data:`SEARCH_SPACE`) for the controller that keeps
the most runs of the uncertainty set within the error target, then the lowest p99 error:
the score is ``share_within − min(p99/target, 10)/(10·(N+1))``, so one more run within the
target always outweighs any p99 gain.

- The uncertainty set is :data:`hydraulic_arc.tools.montecarlo.RANGES` around ``--plant``
  (nominal, or ``identify``'s ``identified_plant.yaml``): J and B_m scaled by the set's
  ratio to its mid-point, P_s and C_tm by its factors, disturbances and sensor noise as
  drawn. The same ``--runs`` draws (seed ``--seed``) serve every candidate (common random
  numbers), plus the nominal plant under the nominal scenario as run 0, which gives each
  candidate's nominal error beside its worst case.
- The optimiser is optuna's TPE sampler, seeded; candidates are asked in batches of
  ``--batch``, evaluated, and told back in trial order, so the search depends on the seed
  and the batch only, never on which worker finished first.
- Each candidate runs the draws in :func:`hydraulic_arc.core.batch.simulate_batch` calls
  (one numba kernel each) in stages (a tenth, a quarter, half, all of the set); after each, a
  candidate whose best possible objective (every remaining run within target, p99 no lower
  than the runs so far force) is below the best complete one stops (:func:`evaluate`): it
  cannot be the best, and the best is never cut. The
  candidates of a batch run on Dask: an in-process ``LocalCluster`` by default, an existing
  cluster with ``--scheduler tcp://HOST:8786``, or no Dask at all with ``--scheduler none``.
  Every path runs the same deterministic kernel on the same inputs, so they give identical
  results for a seed (tested with a two-worker cluster).
- The search simulates with one RK4 substep per sample (half the cost of the default two;
  within 1e-6 rad of it, tested); the best candidate is re-checked with the default.

Writes into ``--out``: ``best_params.yaml`` (a ``controller_node`` file with every
``control.*`` value of the best candidate, the ``--params`` design model included:
``simulate --params``, or the node), ``tune_trials.csv`` (one row per candidate),
``tune.json`` and ``tune.png`` (nominal against worst-case error per candidate).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib
import time
from typing import Any, Sequence

import numpy as np
import yaml

from hydraulic_arc.core.params import CONFIG_DIR, ConfigError

#: (low, high, log scale) of each searched ControllerParams field.
SEARCH_SPACE: dict[str, tuple[float, float, bool]] = {
    'k1': (10.0, 100.0, True),
    'ks1': (500.0, 20000.0, True),
    'gamma_j': (1e2, 1e5, True),
    'gamma_b': (1e2, 1e5, True),
    'gamma_t': (1e3, 1e7, True),
    'accel_filter_hz': (50.0, 1000.0, True),
    'alpha_up': (1.02, 1.5, False),
    'alpha_down': (0.5, 0.98, False),
}

#: RK4 substeps per sample during the search.
SEARCH_SUBSTEPS = 1


def draw_set(context: dict[str, Any]):
    """Return the per-run (scenarios, plants, sensors) of the uncertainty set, run 0 nominal.

    :param context: ``plant``, ``sensor``, ``scenario`` (mappings), ``runs``, ``seed``.
    """
    from hydraulic_arc.core.params import PlantParams, ScenarioParams, SensorParams
    from hydraulic_arc.tools.montecarlo import RANGES, sample_uncertainty

    plant = PlantParams(**context['plant'])
    sensor = SensorParams(**context['sensor'])
    scenario = ScenarioParams(**context['scenario'])
    disturbed = scenario.disturbance_amplitude_nm > 0.0
    samples, plants, scenarios, sensors = sample_uncertainty(
        context['runs'], context['seed'], plant, scenario, sensor, disturbed)
    mid_j = 0.5 * sum(RANGES['inertia_kgm2'][:2])
    mid_b = 0.5 * sum(RANGES['viscous_damping_nms_per_rad'][:2])
    plants = [p.replace(inertia_kgm2=plant.inertia_kgm2 * float(j) / mid_j,
                        viscous_damping_nms_per_rad=plant.viscous_damping_nms_per_rad
                        * float(b) / mid_b)
              for p, j, b in zip(plants, samples['inertia_kgm2'],
                                 samples['viscous_damping_nms_per_rad'])]
    return [scenario] + scenarios, [plant] + plants, [sensor] + sensors


#: Shares of the set after which a candidate is checked against the best share so far.
STAGES = (0.1, 0.25, 0.5, 1.0)


def evaluate(gains: dict[str, float], context: dict[str, Any],
             substeps: int = SEARCH_SUBSTEPS, threads: int | None = None,
             best_objective: float = -math.inf) -> dict[str, Any]:
    """Return the scores of one candidate over the set (a Dask task: plain data in/out).

    The runs go in :data:`STAGES`. After each, the candidate's best possible objective is
    bounded: share ≤ (within + remaining)/N (every remaining run within target), and
    p99 ≥ the m-th largest error so far, m = N − ⌊0.99·(N − 1)⌋ (np.percentile's p99 lies at
    or above the m-th largest of all N, which is at least the m-th largest of a subset). If
    that bound is below ``best_objective`` (the best complete candidate already told), the
    candidate stops: it provably cannot win, so the best is never cut. A stopped candidate
    is scored on the runs it made (``runs_simulated`` says how many).

    :param gains: values of :data:`SEARCH_SPACE` fields.
    :param context: as :func:`draw_set`, plus ``controller`` (mapping) and ``target_rad``.
    :param threads: numba threads for this task (None: all).
    :param best_objective: the objective to beat; -inf: every run is made.
    """
    from hydraulic_arc.core.batch import set_threads, simulate_batch
    from hydraulic_arc.core.params import ControllerParams

    if threads is not None:
        set_threads(threads)
    controller = ControllerParams(**{**context['controller'], **gains})
    scenarios, plants, sensors = draw_set(context)
    total = len(plants) - 1
    errors = np.empty(0)
    done = 0  # of the full list, run 0 (nominal) included
    for stage in STAGES:
        stop = 1 + max(int(round(stage * total)), 1)
        if stop <= done:
            continue
        part = simulate_batch(scenarios[done:stop], controller, plants[done:stop],
                              sensors[done:stop], substeps=substeps)
        e = part.field('max_abs_error_after_1s_rad')
        errors = np.concatenate([errors, np.where(np.isfinite(e), e, math.inf)])
        done = stop
        if done < len(plants) and _objective_bound(errors[1:], total, len(plants) - done,
                                                   context['target_rad']) < best_objective:
            break
    result = score(errors[0], errors[1:], context['target_rad'])
    result['runs_simulated'] = int(done)
    return result


def _objective_bound(errors: np.ndarray, total: int, remaining: int,
                     target_rad: float) -> float:
    """Return an upper bound of the objective of ``total`` runs given the first ones."""
    share_ub = (int(np.sum(errors <= target_rad)) + remaining) / total
    m = total - int(math.floor(0.99 * (total - 1)))
    p99_lb = float(np.sort(errors)[-m]) if errors.size >= m else 0.0
    return share_ub - min(p99_lb / target_rad, 10.0) / (10.0 * (total + 1))


def score(nominal: float, errors: np.ndarray, target_rad: float) -> dict[str, Any]:
    """Return share within target, p99, worst and the lexicographic objective."""
    n = errors.size
    share = float(np.mean(errors <= target_rad))
    p99 = float(np.percentile(errors, 99.0)) if np.isfinite(errors).all() else math.inf
    objective = share - min(p99 / target_rad, 10.0) / (10.0 * (n + 1))
    return {'share_within': share, 'p99_error_rad': p99,
            'worst_error_rad': float(np.max(errors)), 'nominal_error_rad': float(nominal),
            'objective': objective}


def _suggest(trial) -> dict[str, float]:
    return {name: float(trial.suggest_float(name, low, high, log=log))
            for name, (low, high, log) in SEARCH_SPACE.items()}


class _Runner:
    """Evaluate a batch of candidates: serially, or on a Dask client."""

    def __init__(self, scheduler: str | None, threads: int | None) -> None:
        from hydraulic_arc.tools.scheduler import DaskClient

        self.dask = DaskClient(scheduler)
        self.client = self.dask.client
        self.threads = threads

    def map(self, gains: Sequence[dict[str, float]], context: dict[str, Any],
            best_objective: float) -> list[dict[str, Any]]:
        if self.client is None:
            return [evaluate(g, context, threads=self.threads, best_objective=best_objective)
                    for g in gains]
        futures = self.client.map(evaluate, list(gains), context=context,
                                  threads=self.threads, best_objective=best_objective,
                                  pure=False)
        return self.client.gather(futures)

    def close(self) -> None:
        self.dask.close()


def tune(context: dict[str, Any], budget: int, seed: int, batch: int = 8,
         scheduler: str | None = None, threads: int | None = None,
         progress: bool = True) -> dict[str, Any]:
    """Run the search; return the trials (in order) and the best candidate.

    :param context: as :func:`evaluate`.
    :param budget: number of candidates.
    :param batch: candidates asked before their results are told (fixed: determinism).
    :param scheduler: None (in-process LocalCluster), ``none`` (no Dask) or an address.
    """
    import optuna

    from hydraulic_arc.tools.montecarlo import _Progress

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, budget))
    study = optuna.create_study(direction='maximize', sampler=sampler)
    runner = _Runner(scheduler, threads)
    bar = _Progress(budget * (context['runs'] + 1), progress)
    trials: list[dict[str, Any]] = []
    simulated = 0
    start = time.perf_counter()
    try:
        while len(trials) < budget:
            asked = [study.ask() for _ in range(min(batch, budget - len(trials)))]
            gains = [_suggest(t) for t in asked]
            # Only complete candidates set the objective to beat (a stopped one's is partial).
            best_objective = max((t['objective'] for t in trials
                                  if t['runs_simulated'] == context['runs'] + 1),
                                 default=-math.inf)
            for trial, g, res in zip(asked, gains, runner.map(gains, context, best_objective)):
                study.tell(trial, res['objective'])
                trials.append({'trial': trial.number, **g, **res})
            simulated += sum(t['runs_simulated'] for t in trials[-len(asked):])
            bar.update(f'tune (best share {max(t["share_within"] for t in trials):.3f})',
                       len(trials) * (context['runs'] + 1))
    finally:
        bar.close()
        runner.close()
    wall = time.perf_counter() - start
    complete = [t for t in trials if t['runs_simulated'] == context['runs'] + 1]
    best = max(complete or trials, key=lambda t: (t['objective'], -t['trial']))
    return {'trials': trials, 'best': best, 'wall_s': wall,
            'plant_runs': simulated, 'plant_runs_per_s': simulated / wall,
            'plant_runs_without_stopping': budget * (context['runs'] + 1),
            'stopped_early': len(trials) - len(complete)}


def build_context(scenario_name: str, controller: str, gains: str, plant_file: pathlib.Path,
                  params_file: pathlib.Path | None, runs: int, seed: int, target_rad: float,
                  duration_s: float | None, config_dir: pathlib.Path = CONFIG_DIR
                  ) -> dict[str, Any]:
    """Return the evaluation context (plain mappings) from the config files."""
    from hydraulic_arc.core.excitation import OPEN_LOOP_REFERENCES
    from hydraulic_arc.core.setup_config import load_controller, load_plant_file, load_scenario

    plant, sensor = load_plant_file(plant_file)
    scenario = load_scenario(scenario_name, config_dir)
    if scenario.reference in OPEN_LOOP_REFERENCES:
        raise ConfigError(f"scenario '{scenario_name}' runs open loop: nothing to tune")
    if duration_s is not None:
        scenario = scenario.replace(duration_s=duration_s)
    ctrl = load_controller(controller, gains, config_dir, params_file=params_file)
    return {'plant': plant.to_mapping(), 'sensor': sensor.to_mapping(),
            'scenario': scenario.to_mapping(), 'controller': ctrl.to_mapping(),
            'runs': runs, 'seed': seed, 'target_rad': target_rad}


def write_outputs(result: dict[str, Any], context: dict[str, Any], check: dict[str, Any],
                  folder: pathlib.Path) -> list[pathlib.Path]:
    """Write best_params.yaml, tune_trials.csv, tune.json and tune.png into ``folder``."""
    from hydraulic_arc.tools.plotting import plt

    folder.mkdir(parents=True, exist_ok=True)
    best = result['best']
    control = {k: v for k, v in context['controller'].items() if k != 'controller'}
    control.update({k: float(best[k]) for k in SEARCH_SPACE})
    text = ('# Tuned gains (python -m hydraulic_arc tune): every control.* value the search ran\n'
            '# with (gain set, --params overlay, tuned fields): this file alone is the design.\n'
            f"# Share within {context['target_rad']:g} rad: "
            f"{best['share_within']:.3f}, p99 {best['p99_error_rad']:.3g} rad over "
            f"{context['runs']} plants (seed {context['seed']}).\n")
    text += yaml.safe_dump({'/**': {'ros__parameters': {'control': control}}},
                           sort_keys=False)
    paths = [folder / 'best_params.yaml', folder / 'tune_trials.csv', folder / 'tune.json',
             folder / 'tune.png']
    paths[0].write_text(text)
    with open(paths[1], 'w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=list(result['trials'][0]))
        writer.writeheader()
        writer.writerows(result['trials'])
    summary = {k: v for k, v in result.items() if k != 'trials'}
    summary.update({'check_default_substeps': check, 'context': context,
                    'search_space': {k: list(v) for k, v in SEARCH_SPACE.items()}})
    paths[2].write_text(json.dumps(summary, indent=1, default=float))
    fig, ax = plt.subplots(figsize=(7, 5))
    trials = result['trials']
    nominal = np.array([t['nominal_error_rad'] for t in trials]) * 1e3
    worst = np.array([t['worst_error_rad'] for t in trials]) * 1e3
    share = np.array([t['share_within'] for t in trials])
    full = np.array([t['runs_simulated'] == context['runs'] + 1 for t in trials])
    sc = ax.scatter(nominal[full], worst[full], c=share[full], cmap='viridis', s=25, vmin=0.0,
                    vmax=1.0, label='candidate (all plants)')
    ax.scatter(nominal[~full], worst[~full], c=share[~full], cmap='viridis', s=25, vmin=0.0,
               vmax=1.0, marker='x', label='stopped early (worst of the plants run)')
    ax.scatter([best['nominal_error_rad'] * 1e3], [best['worst_error_rad'] * 1e3], s=120,
               facecolors='none', edgecolors='tab:red', label=f"best (trial {best['trial']})")
    ax.axhline(context['target_rad'] * 1e3, color='k', ls='--', lw=0.8, label='target')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel('nominal plant: max |e| after 1 s (mrad)')
    ax.set_ylabel(f"worst of {context['runs']} plants: max |e| after 1 s (mrad)")
    ax.set_title('tune: nominal against worst-case error per candidate')
    fig.colorbar(sc, label='share of plants within target')
    ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    fig.savefig(paths[3], dpi=110)
    plt.close(fig)
    return paths


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``tune`` arguments."""
    from hydraulic_arc.tools.montecarlo import DEFAULT_TARGET_RAD

    parser.add_argument('--scenario', default='sine_dist', help='scenario (default %(default)s)')
    parser.add_argument('--controller', default='arcv', choices=('arcv', 'dcarc'),
                        help='control law whose gains are searched (default %(default)s)')
    parser.add_argument('--gains', default='tuned', choices=('tuned', 'paper'),
                        help='gain set the search starts from (fixed fields)')
    parser.add_argument('--params', type=pathlib.Path, default=None,
                        help="controller params file overlaying the gain set (identify's "
                             'identified_controller.yaml: its design model and bounds)')
    parser.add_argument('--plant', type=pathlib.Path, default=CONFIG_DIR / 'actuator_sim.yaml',
                        help='plant file the uncertainty set is drawn around (default: the '
                             "shipped one; identify's identified_plant.yaml)")
    parser.add_argument('--runs', type=int, default=200, help='plants of the set (default 200)')
    parser.add_argument('--budget', type=int, default=64, help='candidates (default 64)')
    parser.add_argument('--batch', type=int, default=8,
                        help='candidates per optimiser round (default 8)')
    parser.add_argument('--seed', type=int, default=0, help='seed of draws and sampler')
    parser.add_argument('--target', type=float, default=DEFAULT_TARGET_RAD,
                        help='max |e| after 1 s target (rad, default %(default)s)')
    parser.add_argument('--duration', type=float, default=None,
                        help="override the scenario's duration (s)")
    parser.add_argument('--scheduler', default=None,
                        help='Dask scheduler address (tcp://HOST:8786); "none": no Dask; '
                             'default: an in-process LocalCluster')
    parser.add_argument('--jobs', type=int, default=None,
                        help='numba threads per candidate (default: all cores)')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/tune'),
                        help='output folder (default %(default)s)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    parser.add_argument('--config-dir', type=pathlib.Path, default=CONFIG_DIR)


def run(args: argparse.Namespace) -> int:
    """Run ``tune``; exit status 0, or 2 with a one-line error."""
    from hydraulic_arc.tools.cli import CliError

    for name in ('runs', 'budget', 'batch'):
        if getattr(args, name) < 1:
            raise CliError(f'--{name} must be a positive integer, got {getattr(args, name)}')
    if not args.target > 0:
        raise CliError(f'--target must be positive, got {args.target}')
    if args.duration is not None and not args.duration > 1.0:
        raise CliError(f'--duration must exceed 1 s (the error is scored after 1 s), '
                       f'got {args.duration}')
    context = build_context(args.scenario, args.controller, args.gains, args.plant,
                            args.params, args.runs, args.seed, args.target, args.duration,
                            args.config_dir)
    args.out.mkdir(parents=True, exist_ok=True)
    result = tune(context, args.budget, args.seed, args.batch, args.scheduler, args.jobs,
                  not args.quiet)
    best = result['best']
    gains = {k: best[k] for k in SEARCH_SPACE}
    check = evaluate(gains, context, substeps=2, threads=args.jobs)
    paths = write_outputs(result, context, check, args.out)
    print(f"{args.budget} candidates x {args.runs + 1} plants in {result['wall_s']:.1f} s: "
          f"{result['plant_runs']} plant-runs simulated ({result['plant_runs_per_s']:.0f}/s), "
          f"{result['stopped_early']} candidates stopped early as provably worse")
    print(f"best trial {best['trial']}: share within {args.target:g} rad "
          f"{best['share_within']:.3f} (re-checked with 2 substeps: "
          f"{check['share_within']:.3f}), p99 {best['p99_error_rad']:.3g} rad, nominal "
          f"{best['nominal_error_rad']:.3g} rad")
    for k in SEARCH_SPACE:
        print(f'  {k:16s} {best[k]:.6g}')
    for path in paths:
        print(f'wrote {path}')
    return 0


__all__ = ['SEARCH_SPACE', 'draw_set', 'evaluate', 'score', 'tune', 'build_context',
           'write_outputs', 'add_arguments', 'run']
