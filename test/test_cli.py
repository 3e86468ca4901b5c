"""The offline verbs: simulate's metrics object and the paper suite's outputs."""

import json

import pytest

from hydraulic_arc.tools.cli import main

DESIGN_KEYS = {'scenario', 'controller', 'duration_s', 'steps', 'max_abs_error_rad',
               'rms_error_rad', 'max_abs_error_after_1s_rad', 'max_abs_command_v',
               'command_saturated_fraction', 'estimates_final', 'estimate_in_bounds_fraction',
               'T_estimate_rms_error_nm'}


@pytest.mark.parametrize('controller', ['arcv', 'dcarc', 'pid'])
def test_simulate_json_has_the_design_keys(capsys, controller):
    assert main(['simulate', '--scenario', 'sine_dist', '--controller', controller,
                 '--duration', '1.5', '--json']) == 0
    m = json.loads(capsys.readouterr().out)
    assert DESIGN_KEYS <= set(m)
    assert m['steps'] == 7500 and m['duration_s'] == pytest.approx(1.5)
    assert m['scenario'] == 'sine_dist' and m['controller'] == controller
    if controller == 'pid':
        assert m['estimates_final'] is None and m['estimate_in_bounds_fraction'] is None
    else:
        assert set(m['estimates_final']) == {'J', 'B', 'T'}
        assert m['T_estimate_rms_error_nm'] > 0.0


def test_paper_writes_metrics_figures_and_report(tmp_path, capsys):
    # A tiny robust-ARC(v) study keeps this test short; the report's table runs 200.
    assert main(['paper', '--out', str(tmp_path), '--robust-runs', '4']) == 0
    for folder, gains in ((tmp_path, 'tuned'), (tmp_path / 'paper_gains', 'paper')):
        metrics = json.loads((folder / 'metrics.json').read_text())
        assert len(metrics) == 18
        assert {(m['scenario'], m['controller']) for m in metrics} == {
            (s, c) for s in ('sine', 'sine_dist', 'fast_sine', 'fast_sine_dist', 'p2p',
                             'p2p_dist') for c in ('arcv', 'dcarc', 'pid')}
        assert all(m['gains'] == gains for m in metrics)
        pngs = sorted(folder.glob('fig*.png'))
        assert len(pngs) == 11  # Figures 2-12
        for png in pngs:
            data = png.read_bytes()
            assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000
    report = (tmp_path / 'report.md').read_text()
    assert report.count('| yes |') + report.count('| **no** |') >= 5
    assert '| by construction |' in report  # (P1) of Fig. 4 is not offered as evidence
    assert 'every variant tried (4 Monte Carlo runs' in report
    assert (tmp_path / 'loop_margin.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'paper gains' in report and 'acceleration filter' in report


def test_metrics_leave_out_refused_samples():
    import numpy as np

    from hydraulic_arc.core.controllers import INTERNALS
    from hydraulic_arc.core.metrics import tracking_metrics

    t = np.arange(10) * 0.5
    error = np.full(10, 1e-3)
    error[4] = np.nan                      # a sample the live controller refused
    internals = np.zeros((10, len(INTERNALS)))
    internals[4, :] = np.nan
    m = tracking_metrics('sine', 'arcv', t, error, internals, 10.0, np.zeros(10))
    assert m['max_abs_error_rad'] == 1e-3 and m['rms_error_rad'] == pytest.approx(1e-3)
    assert m['samples_without_error'] == 1
    assert m['estimate_in_bounds_fraction'] == 1.0 and m['T_estimate_rms_error_nm'] == 0.0


def test_demo_names_one_bag_per_run():
    # The recorder and the metrics must name the same default file, even across a second.
    import argparse
    import time

    from hydraulic_arc.tools.demo import bag_path

    args = argparse.Namespace(scenario='sine', controller='pid', record=None, no_record=False)
    first = bag_path(args)
    time.sleep(1.1)
    assert bag_path(args) == first and first.name.startswith('sine_pid_')
    assert bag_path(argparse.Namespace(no_record=True)) is None
