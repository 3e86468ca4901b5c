"""Gains for other sample periods: the shipped overlays, measured offline.

Each figure is from :func:`simulate` on the full-order plant (valve lag, pressure
dynamics), the same runs as the README table "Gains for other sample periods".
"""

import numpy as np
import pytest

from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.params import read_params_file
from hydraulic_arc.core.setup_config import (CONFIG_DIR, PERIOD_GAINS, load_controller,
                                             load_setup, period_gains_file)
from hydraulic_arc.core.loop_analysis import delay_margin
from hydraulic_arc.core.simulation import CommandDelay, simulate

#: A rig's command transport: the drive writes the command at its next cycle (one sample),
#: plus a DDS latency of 0.5 ms (of the order of the two-process lock-step latency p50 that
#: ``bench`` reports) and an exponential jitter of mean 0.2 ms (p99 ≈ 1.4 ms, of the order
#: of the lock-step latency p99).
RIG_DELAY = CommandDelay(samples=1, latency_s=5e-4, jitter_s=2e-4, seed=0)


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
    # 4000). Measured max |e|: 0.57 mrad at 1 ms, 1.35 mrad at 2 ms.
    _, m = _run('sine_dist', period)
    assert m['command_saturated_fraction'] == 0.0 and m['max_abs_command_v'] < 5.0
    assert m['max_abs_error_rad'] <= bound


@pytest.mark.parametrize('period, bound', [(0.0002, 0.5e-3), (0.001, 1.0e-3), (0.002, 1.5e-3)])
def test_shipped_gains_track_a_move_with_the_rig_delay_and_settle(period, bound):
    # The 0.3 rad move with one sample + DDS latency + jitter of command delay.
    # Measured max |e|: 0.26, 0.46, 0.94 mrad (0.22, 0.30, 0.54 without the delay). After
    # the move (it ends by 1.3 s) the loop must settle: 2 ms gains with ks1 4500 keep a
    # limit cycle of 0.26 V peak to peak and 0.045 mrad here; the shipped ones
    # settle to below 1e-4 V. Bound 0.01 V: far below that cycle, far above round-off.
    setup = load_setup('p2p', 'arcv', sample_period_s=period)
    run = simulate(setup.scenario.replace(move_distance_rad=0.3, duration_s=6.0),
                   setup.controller, setup.plant, setup.sensor, 'p2p', delay=RIG_DELAY)
    m = result_metrics(run, setup.controller.command_limit_v)
    assert m['max_abs_error_rad'] <= bound
    assert m['command_saturated_fraction'] == 0.0
    after = run.t >= 4.0
    assert np.ptp(run.signal('u')[after]) <= 0.01
    assert np.abs(run.signal('e')[after]).max() <= 1e-5


def test_delay_margin_reports_what_the_rig_delay_costs():
    # loop_analysis with the same delay (one sample + 0.5 ms). On the adaptation path (T̂
    # inside its band: at rest) the shipped gains keep a margin above 1 at every period
    # (measured 2.89, 1.20, 1.19 at 0.2, 1, 2 ms); the delay always costs margin.
    for period in (0.0002, 0.001, 0.002):
        control = load_controller('arcv', sample_period_s=period)
        plant = load_setup('p2p', 'arcv', sample_period_s=period).plant
        row = delay_margin(control, plant, RIG_DELAY.latency_s, 1, 'adaptation')
        assert row['delay_s'] == pytest.approx(period + 5e-4, abs=1e-15)
        assert 1.05 < row['gain_margin'] < row['gain_margin_no_delay']
