"""tune: the objective, the uncertainty set around a plant, and Dask giving the local results."""

import numpy as np
import pytest

from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.tools import tune
from hydraulic_arc.tools.cli import main


def _context(runs=6, duration=1.5, seed=3):
    return tune.build_context('sine_dist', 'arcv', 'tuned', CONFIG_DIR / 'actuator_sim.yaml',
                              None, runs, seed, 2e-3, duration)


def test_score_prefers_one_more_run_within_target_over_any_p99():
    target = 1e-3
    worse_p99 = tune.score(0.0, np.array([0.5e-3] * 9 + [1e9]), target)  # 9 of 10 within
    better_p99 = tune.score(0.0, np.array([0.9e-3] * 8 + [1.1e-3] * 2), target)  # 8 of 10
    assert worse_p99['share_within'] == pytest.approx(0.9)
    assert worse_p99['objective'] > better_p99['objective']
    # Equal shares: the lower p99 wins.
    a = tune.score(0.0, np.array([0.5e-3] * 9 + [2e-3]), target)
    b = tune.score(0.0, np.array([0.5e-3] * 9 + [3e-3]), target)
    assert a['objective'] > b['objective']


def test_the_set_is_drawn_around_the_given_plant():
    context = _context(runs=50)
    context['plant'] = {**context['plant'], 'inertia_kgm2': 60.0}
    scenarios, plants, sensors = tune.draw_set(context)
    assert len(plants) == 51
    assert plants[0].inertia_kgm2 == 60.0  # run 0: the nominal plant, nominal scenario
    assert scenarios[0].disturbance_amplitude_nm == 800.0
    j = np.array([p.inertia_kgm2 for p in plants[1:]])
    # montecarlo's J range 20-40 around its mid-point 30 is ×(2/3 … 4/3) of the plant's.
    assert j.min() >= 40.0 and j.max() <= 80.0 and j.max() - j.min() > 20.0
    # Same seed, same set (common random numbers for every candidate).
    again = tune.draw_set(context)[1]
    assert [p.inertia_kgm2 for p in again] == [p.inertia_kgm2 for p in plants]


def test_one_substep_scores_as_two():
    context = _context(runs=4, duration=2.0)
    gains = {k: float(v) for k, v in zip(tune.SEARCH_SPACE, (
        30.0, 6000.0, 1e3, 1e3, 1e5, 300.0, 1.1, 0.9))}
    one = tune.evaluate(gains, context, substeps=1)
    two = tune.evaluate(gains, context, substeps=2)
    # max |e| after 1 s of the worst run: RK4's error at 0.2 ms is far below a µrad.
    assert one['worst_error_rad'] == pytest.approx(two['worst_error_rad'], abs=1e-6)
    assert one['share_within'] == two['share_within']


def test_dask_two_worker_cluster_gives_the_local_results():
    distributed = pytest.importorskip('distributed')
    context = _context()
    local = tune.tune(context, budget=4, seed=5, batch=2, scheduler='none', threads=1,
                      progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host='127.0.0.1', dashboard_address=None) as cluster:
        remote = tune.tune(context, budget=4, seed=5, batch=2,
                           scheduler=cluster.scheduler_address, threads=1, progress=False)
    assert remote['trials'] == local['trials']  # bit for bit: same floats, same order
    assert remote['best'] == local['best']
    assert len({t['ks1'] for t in local['trials']}) == 4  # four distinct candidates


def test_tune_cli_bad_input_is_one_line(tmp_path, capsys):
    assert main(['tune', '--runs', '0', '--out', str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().startswith('hydraulic_arc: error: --runs')
    assert main(['tune', '--scenario', 'excite_valve', '--out', str(tmp_path)]) == 2
    assert 'open loop' in capsys.readouterr().err
    assert main(['tune', '--scenario', 'nope', '--out', str(tmp_path)]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err


def test_a_candidate_stops_only_when_it_cannot_reach_the_best_share():
    context = _context(runs=8)
    gains = {k: float(v) for k, v in zip(tune.SEARCH_SPACE, (
        30.0, 6000.0, 1e3, 1e3, 1e5, 300.0, 1.1, 0.9))}
    full = tune.evaluate(gains, context)
    assert full['runs_simulated'] == 9
    # A share above 1 cannot be reached: it stops after the first tenth (1 of 8 runs).
    cut = tune.evaluate(gains, context, best_share=1.01)
    assert cut["runs_simulated"] == 2
    assert cut['nominal_error_rad'] == full['nominal_error_rad']
    # A share it can still reach: all runs, the same scores as without the check.
    same = tune.evaluate(gains, context, best_share=full['share_within'])
    assert same == full
