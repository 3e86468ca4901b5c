"""The batch kernel against the single-run path: same runs, same numbers."""

import math
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hydraulic_arc.core.batch import SUMMARY_FIELDS, kernel_records, simulate_batch
from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.params import SensorParams
from hydraulic_arc.core.simulation import simulate

#: Short runs keep the test fast; 1.5 s still has samples after 1 s.
DURATION_S = 1.5


def _runs(setup_for, controller):
    """Return three different runs: plant, disturbance, reference kind and noise differ."""
    base = setup_for('sine_dist', controller)
    p2p = setup_for('p2p_dist', controller).scenario
    plants = [base.plant.replace(inertia_kgm2=21.0, viscous_damping_nms_per_rad=58.0),
              base.plant.replace(supply_pressure_pa=19e6, leakage_m5_per_ns=1.2e-10),
              base.plant.replace(inertia_kgm2=39.0, initial_angle_rad=0.01)]
    scenarios = [base.scenario.replace(duration_s=DURATION_S),
                 base.scenario.replace(duration_s=DURATION_S, disturbance_amplitude_nm=950.0,
                                       disturbance_frequency_rad_s=55.0),
                 p2p.replace(duration_s=DURATION_S, move_start_s=0.2)]
    sensors = [SensorParams(),
               SensorParams(angle_noise_std_rad=5e-6, velocity_noise_std_rad_s=1e-3,
                            pressure_noise_std_pa=2e4, noise_seed=7),
               SensorParams(encoder_resolution_rad=1e-5, velocity_noise_std_rad_s=2e-3,
                            noise_seed=8)]
    return base.controller, plants, scenarios, sensors


@pytest.mark.parametrize('controller', ['arcv', 'dcarc', 'pid'])
def test_batch_equals_single_runs(setup_for, controller):
    design, plants, scenarios, sensors = _runs(setup_for, controller)
    batch = simulate_batch(scenarios, design, plants, sensors)
    for i in range(len(plants)):
        single = simulate(scenarios[i], design, plants[i], sensors[i])
        # Same kernels in the same order: the final state is bit-for-bit the same.
        np.testing.assert_array_equal(batch.final_state[i], single.final_state)
        expected = result_metrics(single, design.command_limit_v)
        got = batch.metrics(i)
        for key in ('max_abs_error_rad', 'max_abs_error_after_1s_rad', 'max_abs_command_v',
                    'command_saturated_fraction', 'estimate_in_bounds_fraction',
                    'estimate_clipped_fraction', 'estimates_final'):
            assert got[key] == expected[key], key  # maxima, counts, last values: exact
        # Sums: numpy's pairwise summation against a running sum (and np.sin against
        # math.sin for the true T_ed) differ in the last bits only.
        assert got['rms_error_rad'] == pytest.approx(expected['rms_error_rad'], rel=1e-12)
        if expected['T_estimate_rms_error_nm'] is None:
            assert got['T_estimate_rms_error_nm'] is None
        else:
            assert got['T_estimate_rms_error_nm'] == pytest.approx(
                expected['T_estimate_rms_error_nm'], rel=1e-9)
        if expected['disturbance_in_band_fraction'] is None:
            assert got['disturbance_in_band_fraction'] is None
        else:  # np.sin against math.sin may move one sample across a band edge
            assert got['disturbance_in_band_fraction'] == pytest.approx(
                expected['disturbance_in_band_fraction'], abs=1.0 / single.t.size)
        # The oscillation figure: scipy's sosfilt of the same high-pass over the tail
        # (the whole of these 1.5 s runs: shorter than the 2 s tail).
        from scipy.signal import sosfilt

        from hydraulic_arc.core.batch import oscillation_filter
        hp = sosfilt(oscillation_filter(design.sample_period_s), single.error)
        assert batch.field('oscillation_rms_last_2s_rad')[i] == pytest.approx(
            math.sqrt(np.mean(hp ** 2)), rel=1e-9)
        after = single.t >= 1.0
        t_peak = single.t[after][np.argmax(np.abs(single.error[after]))]
        assert batch.field('time_of_max_abs_error_after_1s_s')[i] == t_peak


def test_chunks_and_progress_do_not_change_results(setup_for):
    design, plants, scenarios, sensors = _runs(setup_for, 'arcv')
    seen = []
    one = simulate_batch(scenarios, design, plants, sensors, chunk_runs=1,
                         progress=seen.append)
    whole = simulate_batch(scenarios, design, plants, sensors)
    assert seen == [1, 2, 3]
    np.testing.assert_array_equal(one.summary, whole.summary)
    np.testing.assert_array_equal(one.final_state, whole.final_state)


def test_short_runs_have_no_after_1s_metric(setup_for):
    base = setup_for('sine', 'pid')
    scenario = base.scenario.replace(duration_s=0.5)
    batch = simulate_batch([scenario], base.controller, [base.plant])
    expected = result_metrics(simulate(scenario, base.controller, base.plant),
                              base.controller.command_limit_v)
    assert expected['max_abs_error_after_1s_rad'] is None
    assert batch.metrics(0)['max_abs_error_after_1s_rad'] is None
    assert math.isnan(batch.field('max_abs_error_after_1s_rad')[0])
    assert batch.metrics(0)['estimates_final'] is None  # PID estimates nothing
    assert len(batch) == 1 and batch.steps == 2500


def test_rejects_inconsistent_batches(setup_for):
    base = setup_for('sine', 'arcv')
    short = base.scenario.replace(duration_s=1.0)
    with pytest.raises(ValueError, match='one of each per run'):
        simulate_batch([short, short], base.controller, [base.plant])
    with pytest.raises(ValueError, match='same duration'):
        simulate_batch([short, short.replace(duration_s=2.0)], base.controller,
                       [base.plant, base.plant])
    with pytest.raises(ValueError, match='at least one run'):
        simulate_batch([], base.controller, [])


def test_kernel_records_carry_every_kernel_field(plant_params):
    records = kernel_records([plant_params, plant_params.replace(inertia_kgm2=25.0)])
    fields = plant_params.kernel()._fields
    assert records.dtype.names == fields
    assert records['inertia_kgm2'].tolist() == [30.0, 25.0]
    assert len(SUMMARY_FIELDS) == len(set(SUMMARY_FIELDS))


# The bench verb (its figures come from the batch and single-run paths above). No timing
# is asserted: a loaded machine is slower, not wrong.

def test_bench_quick_json_reports_every_key(capsys):
    from hydraulic_arc.tools import cli
    from hydraulic_arc.tools.bench import KEYS

    assert cli.main(['bench', '--json', '--quick', '--no-ros']) == 0
    report = __import__('json').loads(capsys.readouterr().out)
    for key, *_ in KEYS:
        assert key in report, key
        value = report[key]
        if value is None:
            assert report['notes'][key], f'{key} is null without a reason'
        else:
            assert math.isfinite(value) and value > 0, key
    for key in ('offline_steps_per_s', 'offline_realtime_factor', 'paper_suite_s',
                'step_us_p50', 'step_us_p99', 'mcap_raw_msgs_per_s'):
        assert report[key] is not None, key  # measurable on any machine
    assert report['step_us_p50'] <= report['step_us_p99']
    assert set(report['details']['offline_per_controller']) == {'arcv', 'dcarc', 'pid'}
    # Every figure with a floor has it (or a reason) and the ratio figure / floor.
    from hydraulic_arc.tools.bench import FIGURES
    for f in FIGURES:
        if not f.floor:
            assert f.key not in report['ratios']
            continue
        floor = report['floors'][f.key]
        if floor is None:
            assert report['floor_notes'][f.key], f'{f.key}: floor null without a reason'
            assert report['ratios'][f.key] is None
        elif report[f.key] is not None:
            assert report['ratios'][f.key] == pytest.approx(report[f.key] / floor, rel=1e-12)
    for key in ('offline_steps_per_s', 'paper_suite_s', 'step_us_p99',
                'montecarlo_plant_runs_per_s', 'tune_plant_runs_per_s'):
        assert report['floors'][key] > 0, key  # measured beside the figure on any machine
        assert report['targets'][key]['met'] in (True, False), key
    assert report['targets']['ros_lockstep_steps_per_s']['met'] is None  # not measured here


def _report(**figures):
    return {'machine': {}, **figures}


def test_bench_compare_pairs_repeats_and_knows_which_way_is_better():
    from hydraulic_arc.tools.bench import compare, compare_table

    ours = [_report(offline_steps_per_s=200.0, step_us_p99=10.0, montecarlo_plant_runs_per_s=5,
                    recorder_msgs_per_s=5000.0),
            _report(offline_steps_per_s=300.0, step_us_p99=12.0, recorder_msgs_per_s=5002.0)]
    theirs = [_report(offline_steps_per_s=100.0, step_us_p99=20.0, paper_suite_s=3.0,
                      recorder_msgs_per_s=5001.0),
              _report(offline_steps_per_s=200.0, step_us_p99=24.0, paper_suite_s=3.1,
                      recorder_msgs_per_s=5001.0)]
    out = compare(ours, theirs)
    offline = out['figures']['offline_steps_per_s']
    # Paired by repeat: 200/100 and 300/200; the median of two is their mean.
    assert (offline['ratio_min'], offline['ratio_max'], offline['ratio']) == (1.5, 2.0, 1.75)
    assert offline['repeats'] == 2 and offline['ours_better'] is True
    step = out['figures']['step_us_p99']
    assert step['ratio'] == 0.5 and step['ours_better'] is True  # lower µs is better
    assert 'paper_suite_s' not in out['figures'] and out['only_theirs'] == ['paper_suite_s']
    assert out['only_ours'] == ['montecarlo_plant_runs_per_s']
    # One report on their side (a JSON file) pairs with each of ours.
    single = compare(ours, theirs[:1])['figures']['offline_steps_per_s']
    assert (single['ratio_min'], single['ratio_max']) == (2.0, 3.0)
    # Ratios 0.9998 and 1.0002: the spread takes in 1, no verdict either way.
    recorder = out['figures']['recorder_msgs_per_s']
    assert recorder['ratio_min'] < 1.0 < recorder['ratio_max'] and recorder['ours_better'] is None
    text = compare_table(out, 'REF')
    assert 'offline_steps_per_s' in text and 'ours better' in text
    line = next(row for row in text.splitlines() if row.startswith('recorder_msgs_per_s'))
    assert 'no finding' in line and 'better' not in line.split('(')[0]


def test_bench_against_a_json_file(tmp_path, capsys):
    """bench --against FILE --quick --no-ros: ours measured, compared with the file's."""
    from hydraulic_arc.tools import cli

    earlier = tmp_path / 'earlier.json'
    earlier.write_text(__import__('json').dumps(
        _report(offline_steps_per_s=1e5, step_us_p99=20.0, not_a_figure=3.0)))
    assert cli.main(['bench', '--against', str(earlier), '--quick', '--no-ros',
                     '--repeats', '1', '--json']) == 0
    out = __import__('json').loads(capsys.readouterr().out)
    assert out['kind'] == 'file' and len(out['ours']) == 1
    figures = out['comparison']['figures']
    assert set(figures) == {'offline_steps_per_s', 'step_us_p99'}
    ours = out['ours'][0]
    assert figures['offline_steps_per_s']['ratio'] == pytest.approx(
        ours['offline_steps_per_s'] / 1e5, rel=1e-12)
    assert cli.main(['bench', '--against', str(tmp_path / 'missing'), '--repeats', '1']) == 2
    assert 'neither a file nor a commit' in capsys.readouterr().err


def test_bench_against_a_ref_from_an_installed_copy_is_one_error_line(tmp_path):
    """An installed copy (no git checkout around it) cannot check out REF: exit 2, one line."""
    root = pathlib.Path(__file__).resolve().parents[1]
    site = tmp_path / 'site-packages'
    shutil.copytree(root / 'hydraulic_arc', site / 'hydraulic_arc',
                    ignore=shutil.ignore_patterns('__pycache__'))
    out = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'bench', '--against', 'HEAD',
                          '--repeats', '1', '--no-ros', '--quick'],
                         cwd=site, capture_output=True, text=True, timeout=120,
                         env={**os.environ, 'PYTHONPATH': str(site)})
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('hydraulic_arc: error: --against HEAD'), lines
    assert 'no' in lines[0] and 'git checkout' in lines[0]
    # The same copy inside a checkout that is not the package's: still none of its own.
    subprocess.run(['git', 'init', '-q', str(tmp_path)], check=True)
    again = subprocess.run(out.args, cwd=site, capture_output=True, text=True, timeout=120,
                           env={**os.environ, 'PYTHONPATH': str(site)})
    assert again.returncode == 2 and 'git checkout' in again.stderr, again.stderr[-2000:]


def test_bench_ros_roundtrip_floor():
    pytest.importorskip('rclpy')
    from hydraulic_arc.tools.bench import measure_roundtrip

    rate = measure_roundtrip(0.5, 'events')
    assert math.isfinite(rate) and rate > 10.0  # round trips did complete


def test_shared_sine_table_with_in_kernel_correction_equals_per_run_tables(setup_for):
    """The kernel's (23) correction on one shared table gives the per-run tables' floats.

    A noisy run may have its own numpy table (scenario_reference from its measured first
    sample), or a sine may share one base table to which the kernel adds each run's δ. Both
    are run here through the same kernel on the same noisy runs: summaries and final states
    must be identical, bit for bit (the kernel repeats Initialised.sample_many's operations
    in its order; no tolerance).
    """
    from hydraulic_arc.core.batch import (_References, batch_closed_loop,
                                          initial_controller_state, oscillation_filter)
    from hydraulic_arc.core.controllers import KINDS
    from hydraulic_arc.core.plant import initial_state
    from hydraulic_arc.core.simulation import measure, scenario_reference, sensor_noise
    from hydraulic_arc.core.trajectories import sample_times
    from hydraulic_arc.tools.montecarlo import sample_uncertainty

    base = setup_for('sine_dist', 'arcv')
    scenario = base.scenario.replace(duration_s=DURATION_S)
    _, plants, scenarios, sensors = sample_uncertainty(4, 11, base.plant, scenario, base.sensor)
    design = base.controller
    t = sample_times(DURATION_S, design.sample_period_s)
    x0 = np.array([initial_state(p) for p in plants])
    noise = np.stack([sensor_noise(s, t.size) for s in sensors])
    starts = [measure(s.kernel(), x0[i], noise[i], 0) for i, s in enumerate(sensors)]
    per_run = np.zeros((4, 5, t.size))
    for i, (theta0, omega0, _) in enumerate(starts):
        per_run[i, :3] = scenario_reference(scenarios[i], t, theta0, omega0)
    refs = _References(t)
    shared_corr = np.zeros((4, 7))
    shared_index = np.array([refs.add(scenarios[i], starts[i][0], starts[i][1], shared_corr[i])
                             for i in range(4)], dtype=np.int64)
    assert len(refs.chunk_tables) == 1 and (shared_corr[:, 0] == 1.0).all()
    outputs = []
    for tables, index, corr in ((per_run, np.arange(4), np.zeros((4, 7))),
                                (refs.stacked(), shared_index, shared_corr)):
        summary, final = np.empty((4, len(SUMMARY_FIELDS))), np.empty((4, 4))
        batch_closed_loop(KINDS['arcv'], kernel_records([design]), kernel_records(plants),
                          kernel_records(scenarios), kernel_records(sensors), x0,
                          initial_controller_state(design), np.ascontiguousarray(tables),
                          np.ascontiguousarray(index, dtype=np.int64), corr, noise,
                          np.arange(4, dtype=np.int64), 2, int(round(1.0 / t[1])),
                          design.command_limit_v * (1 - 1e-12),
                          oscillation_filter(design.sample_period_s), summary, final)
        outputs.append((summary, final))
    np.testing.assert_array_equal(outputs[0][0], outputs[1][0])
    np.testing.assert_array_equal(outputs[0][1], outputs[1][1])
