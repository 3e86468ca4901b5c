"""Gains for other sample periods (issue 8, item 3): the shipped overlays, measured offline.

Each figure is from :func:`simulate` on the full-order plant (valve lag, pressure
dynamics), the same runs as the README table "Gains for other sample periods".
"""

import pytest

from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.params import read_params_file
from hydraulic_arc.core.setup_config import (CONFIG_DIR, PERIOD_GAINS, load_controller,
                                             load_setup, period_gains_file)
from hydraulic_arc.core.simulation import simulate


def _run(scenario: str, period: float, **scenario_changes):
    setup = load_setup(scenario, 'arcv', sample_period_s=period)
    run = simulate(setup.scenario.replace(**scenario_changes), setup.controller, setup.plant,
                   setup.sensor, scenario)
    return setup.controller, result_metrics(run, setup.controller.command_limit_v)


def test_overlays_hold_only_what_differs_and_their_own_period():
    base = load_controller('arcv')
    for period, name in PERIOD_GAINS.items():
        (key, values), = read_params_file(CONFIG_DIR / name).items()
        assert key == '/**'
        control = {k.split('.', 1)[1]: v for k, v in values.items()}
        assert control['sample_period_s'] == period
        # Every other entry differs from controller.yaml: the overlay says what T_s changes.
        assert all(getattr(base, k) != v for k, v in control.items()), name
        assert load_controller('arcv', sample_period_s=period).sample_period_s == period
        assert load_controller('arcv', params_file=CONFIG_DIR / name).sample_period_s == period
    assert period_gains_file(0.0002) is None and period_gains_file(0.001) == 'controller_1ms.yaml'


def test_paper_gain_set_is_not_overlaid():
    params = load_controller('arcv', 'paper', sample_period_s=0.002,
                             overrides={'accel_filter_hz': 100.0})
    assert params.ks1 == 400.0 and params.sample_period_s == 0.002


def test_target_move_at_1ms_tracks_within_1_mrad():
    # The target: a 0.3 rad move with the shipped 1 ms gains, max |e| <= 1 mrad.
    # Measured 0.30 mrad; 1 mrad leaves room for the ARC(v) law changing underneath.
    params, m = _run('p2p', 0.001, move_distance_rad=0.3)
    assert params.sample_period_s == 0.001
    assert m['max_abs_error_rad'] <= 1e-3
    assert m['command_saturated_fraction'] == 0.0


@pytest.mark.parametrize('period, bound', [(0.001, 1.5e-3), (0.002, 2.0e-3)])
def test_disturbed_sine_at_slower_periods_has_no_chatter(period, bound):
    # Chatter shows as a saturated valve (measured at 2 ms: from ks1 = 8000; the shipped
    # 4500). Measured max |e|: 0.57 mrad at 1 ms, 1.19 mrad at 2 ms.
    _, m = _run('sine_dist', period)
    assert m['command_saturated_fraction'] == 0.0 and m['max_abs_command_v'] < 5.0
    assert m['max_abs_error_rad'] <= bound
