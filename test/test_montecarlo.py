"""The Monte Carlo study: sampling inside its documented bounds, and the JSON it writes."""

import json

import numpy as np
import pytest

from hydraulic_arc.tools import cli
from hydraulic_arc.tools.montecarlo import RANGES, sample_uncertainty, spearman
from hydraulic_arc.core.setup_config import load_plant, load_scenario


@pytest.fixture(scope='module')
def nominal():
    plant, sensor = load_plant()
    return plant, load_scenario('sine_dist'), sensor


def test_samples_stay_inside_the_ranges(nominal):
    plant, scenario, sensor = nominal
    samples, plants, scenarios, sensors = sample_uncertainty(500, 3, plant, scenario, sensor)
    for name, (low, high, _) in RANGES.items():
        assert np.all(samples[name] >= low) and np.all(samples[name] <= high), name
        # 500 uniform draws cover most of the range (a failure would mean a wrong range).
        assert np.ptp(samples[name]) > 0.9 * (high - low), name
    i = 17
    assert plants[i].inertia_kgm2 == samples['inertia_kgm2'][i]
    assert plants[i].viscous_damping_nms_per_rad == samples['viscous_damping_nms_per_rad'][i]
    assert plants[i].supply_pressure_pa == pytest.approx(
        plant.supply_pressure_pa * samples['supply_pressure_scale'][i], rel=1e-15)
    assert plants[i].leakage_m5_per_ns == pytest.approx(
        plant.leakage_m5_per_ns * samples['leakage_scale'][i], rel=1e-15)
    assert scenarios[i].disturbance_frequency_rad_s == samples['disturbance_frequency_rad_s'][i]
    assert scenarios[i].amplitude_rad == scenario.amplitude_rad  # the reference is untouched
    assert sensors[i].noise_seed == samples['noise_seed'][i]
    assert len({s.noise_seed for s in sensors}) == 500  # every run has its own noise
    # Unsampled plant parameters keep their nominal values.
    assert plants[i].valve_time_constant_s == plant.valve_time_constant_s


def test_sampling_is_seeded(nominal):
    a = sample_uncertainty(20, 5, *nominal)[0]
    b = sample_uncertainty(20, 5, *nominal)[0]
    c = sample_uncertainty(20, 6, *nominal)[0]
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a['inertia_kgm2'], c['inertia_kgm2'])


def test_undisturbed_scenario_stays_undisturbed(nominal):
    plant, _, sensor = nominal
    sine = load_scenario('sine')
    samples, _, scenarios, _ = sample_uncertainty(10, 0, plant, sine, sensor, disturbed=False)
    assert all(s.disturbance_amplitude_nm == 0.0 for s in scenarios)
    assert np.all(samples['disturbance_amplitude_nm'] == 0.0)


def test_spearman():
    x = np.arange(10.0)
    assert spearman(x, x ** 3) == pytest.approx(1.0)
    assert spearman(x, -x) == pytest.approx(-1.0)
    assert spearman(np.ones(10), x) is None


def test_montecarlo_writes_its_report(tmp_path):
    out = tmp_path / 'mc'
    status = cli.main(['montecarlo', '--runs', '8', '--seed', '1', '--duration', '1.3',
                       '--out', str(out), '--quiet', '--controllers', 'arcv,pid',
                       '--target', '1e-3'])
    assert status == 0
    report = json.loads((out / 'montecarlo.json').read_text())
    assert (out / 'montecarlo.png').stat().st_size > 10_000
    rows = (out / 'montecarlo_runs.csv').read_text().splitlines()
    assert len(rows) == 1 + 8
    assert report['runs'] == 8 and report['scenario'] == 'sine_dist'
    assert report['error_target_rad'] == 1e-3
    assert set(report['controllers']) == {'arcv', 'pid'}
    for name, (low, high, _) in RANGES.items():
        assert report['ranges'][name]['low'] == low and report['ranges'][name]['high'] == high
        assert all(low <= v <= high for v in report['samples'][name])
    for entry in report['controllers'].values():
        err = np.array(entry['per_run']['max_abs_error_after_1s_rad'])
        pct = entry['max_abs_error_after_1s_rad']
        assert pct['p50'] <= pct['p90'] <= pct['p99'] <= pct['max'] == err.max()
        assert entry['within_target_runs'] == int(np.sum(err <= 1e-3))
        assert entry['within_target_fraction'] == pytest.approx(np.mean(err <= 1e-3))
        assert entry['holds_target_everywhere'] == bool(np.all(err <= 1e-3))
        worst = entry['worst_case']
        assert worst['run'] == int(np.argmax(err))
        assert worst['rerun_matches_batch'] is True
        assert worst['metrics']['max_abs_error_after_1s_rad'] == pct['max']
        for name in RANGES:
            assert worst['parameters'][name] == report['samples'][name][worst['run']]
        assert entry['worst_runs'][0]['run'] == worst['run']
    # Common random numbers: a study of one controller sees the same plants.
    status = cli.main(['montecarlo', '--runs', '8', '--seed', '1', '--duration', '1.3',
                       '--out', str(tmp_path / 'one'), '--quiet', '--controllers', 'pid',
                       '--no-plot'])
    assert status == 0
    single = json.loads((tmp_path / 'one' / 'montecarlo.json').read_text())
    assert (single['controllers']['pid']['per_run']
            == report['controllers']['pid']['per_run'])


@pytest.mark.parametrize('argv', [
    ['--controllers', 'arcv,lqr'],
    ['--controllers', 'pid,pid'],
    ['--runs', '0'],
    ['--jobs', '-1'],
    ['--duration', '-1'],
    ['--scenario', 'nope'],
    ['--task-runs', '0'],
    ['--scheduler', 'tcp://127.0.0.1:9'],
])
def test_bad_input_is_a_one_line_error(argv, tmp_path, capsys):
    status = cli.main(['montecarlo', '--out', str(tmp_path), '--quiet'] + argv)
    assert status == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('hydraulic_arc: error:') and '\n' not in err


def test_breaking_parameter_is_the_one_that_moves_the_share():
    from hydraulic_arc.tools.montecarlo import breaking_parameter

    def bins(*shares):
        return [{'low': i, 'high': i + 1, 'runs': 10, 'within_target_fraction': s}
                for i, s in enumerate(shares)]
    entry = {'within_target_by_parameter': {'inertia_kgm2': bins(0.9, 0.8, 0.85),
                                            'leakage_scale': bins(0.3, 1.0, 1.0)}}
    assert breaking_parameter(entry) == 'leakage_scale'
    flat = {'within_target_by_parameter': {'inertia_kgm2': bins(0.0, 0.0),
                                           'leakage_scale': bins(0.0, 0.0)}}
    assert breaking_parameter(flat) is None


def _share_and_oscillating(controller, scenario_name: str, runs: int = 60, seed: int = 3,
                           duration_s: float = 4.0) -> tuple[float, int]:
    from hydraulic_arc.core.batch import simulate_batch
    from hydraulic_arc.core.setup_config import load_plant, load_scenario
    from hydraulic_arc.tools.montecarlo import (DEFAULT_TARGET_RAD, OSCILLATION_FACTOR,
                                                nominal_noisy_sensor, sample_uncertainty)

    plant, sensor = load_plant()
    scenario = load_scenario(scenario_name).replace(duration_s=duration_s)
    _, plants, scenarios, sensors = sample_uncertainty(
        runs, seed, plant, scenario, sensor, scenario.disturbance_amplitude_nm > 0.0)
    batch = simulate_batch(scenarios, controller, plants, sensors)
    nominal = simulate_batch([scenario], controller, [plant], [nominal_noisy_sensor(sensor)])
    limit = OSCILLATION_FACTOR * nominal.field('oscillation_rms_last_2s_rad')[0]
    err = batch.field('max_abs_error_after_1s_rad')
    return (float(np.mean(err <= DEFAULT_TARGET_RAD)),
            int(np.sum(batch.field('oscillation_rms_last_2s_rad') > limit)))


@pytest.mark.parametrize('scenario', ['sine', 'sine_dist'])
def test_robust_arcv_holds_on_a_small_seeded_set(scenario):
    # 60 plants of the montecarlo set, 4 s each (seed 3). The robust ARC(v) (tuned config:
    # valve-lag lead, k_s1 = 8000) holds 2 mrad in all of them without oscillating
    # (measured: 100 %, 0 in both); the paper's law with k_s1 = 6000 does not (measured:
    # 71.7 % and 19 oscillating in sine, 88.3 % and 10 in sine_dist), so the set bites.
    from hydraulic_arc.core.setup_config import load_controller

    robust = load_controller('arcv')
    assert robust.valve_lag_compensation_s > 0.0
    share, oscillating = _share_and_oscillating(robust, scenario)
    assert share == 1.0 and oscillating == 0
    paper_law = robust.replace(valve_lag_compensation_s=0.0, ks1=6000.0)
    share, oscillating = _share_and_oscillating(paper_law, scenario)
    assert share < 0.95 and oscillating >= 5


def test_results_do_not_depend_on_tasks_or_workers(nominal):
    """No Dask, the in-process cluster, two worker processes: the same floats, in order.

    Each run depends only on its own draws (its noise on its own seed), so splitting the
    set into tasks of 7, 3 or 1 runs and spreading them over workers changes nothing: the
    summaries and final states are compared exactly (NaN where a field does not apply).
    """
    from distributed import Client, LocalCluster

    from hydraulic_arc.core.setup_config import load_controller
    from hydraulic_arc.tools.montecarlo import run_batch
    from hydraulic_arc.tools.scheduler import DaskClient

    plant, scenario, sensor = nominal
    _, plants, scenarios, sensors = sample_uncertainty(
        7, 5, plant, scenario.replace(duration_s=1.2), sensor)
    design = load_controller('arcv')
    here = run_batch(design, scenarios, plants, sensors, None, task_runs=7)
    seen = []
    dask = DaskClient(None)
    try:
        local = run_batch(design, scenarios, plants, sensors, dask.client, task_runs=3,
                          progress=seen.append)
    finally:
        dask.close()
    assert sorted(seen) == seen and seen[-1] == 7
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        spread = run_batch(design, scenarios, plants, sensors, client, task_runs=1,
                           threads=1)
        assert len(client.scheduler_info()['workers']) == 2
    for other in (local, spread):
        np.testing.assert_array_equal(other.summary, here.summary)
        np.testing.assert_array_equal(other.final_state, here.final_state)
    assert here.summary.shape == (7, 14) and np.isfinite(here.field('rms_error_rad')).all()
