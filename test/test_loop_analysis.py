"""The loop analysis that explains ARC(v)'s limit cycle below the design leakage."""

import numpy as np
import pytest

from hydraulic_arc.core.loop_analysis import closed_loop_matrix, margin_sweep
from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.setup_config import load_controller, load_plant, load_scenario
from hydraulic_arc.core.simulation import simulate


@pytest.fixture(scope='module')
def setup():
    plant, sensor = load_plant()
    robust = load_controller('arcv')
    paper_law = robust.replace(valve_lag_compensation_s=0.0, ks1=6000.0)
    return plant, sensor, robust, paper_law


def test_without_feedback_the_loop_has_the_plant_poles(setup):
    # g = 0: no command reaches the valve; the plant's own poles (exp(λ·T_s) of (1), (2),
    # (5)) remain, and the controller's states (delays, filters) add poles inside |z| < 1.
    plant, _, robust, _ = setup
    z = closed_loop_matrix(robust, plant, 'band', gain=0.0)
    ev = np.linalg.eigvals(z)
    assert np.max(np.abs(ev)) == pytest.approx(1.0, abs=1e-12)  # the integrator θ
    tv_pole = np.exp(-robust.sample_period_s / plant.valve_time_constant_s)
    assert np.min(np.abs(ev - tv_pole)) < 1e-9


def test_paper_law_loses_stability_below_the_design_leakage(setup):
    plant, _, _, paper_law = setup
    rows = {r['leakage_ratio']: r for r in margin_sweep(paper_law, plant, (0.7, 0.8, 1.0),
                                                        'band')}
    # Measured: margin 0.73 at C_tm ×0.7, 0.87 at ×0.8, 1.18 at ×1 (27-30 Hz): the
    # band-as-observer path; DCARC's adaptation path keeps 1.08 at ×0.7.
    assert rows[0.7]['gain_margin'] < 0.8 and rows[0.8]['gain_margin'] < 1.0
    assert 1.1 < rows[1.0]['gain_margin'] < 1.3
    assert 20.0 < rows[0.7]['critical_hz'] < 35.0
    adaptation = margin_sweep(paper_law, plant, (0.7,), 'adaptation')[0]
    assert adaptation['gain_margin'] > 1.0


def test_robust_design_keeps_margin_over_the_leakage_range(setup):
    plant, _, robust, _ = setup
    margins = [r['gain_margin'] for r in margin_sweep(robust, plant, np.linspace(0.7, 1.3, 7),
                                                      'band')]
    # Measured: 1.21 at ×0.7 rising to 2.45 at ×1.3.
    assert min(margins) > 1.15


def test_simulated_limit_cycle_is_at_the_predicted_frequency(setup):
    # The nonlinear simulation at C_tm ×0.75 limit-cycles near the frequency at which the
    # linearised loop goes unstable (analysis 26.6 Hz, simulation 29.5 Hz: within 20 %).
    plant, sensor, _, paper_law = setup
    true = plant.replace(leakage_m5_per_ns=plant.leakage_m5_per_ns * 0.75)
    scenario = load_scenario('sine').replace(duration_s=4.0)
    result = simulate(scenario, paper_law, true, sensor, 'sine')
    assert result_metrics(result, 10.0)['max_abs_error_after_1s_rad'] > 1e-3
    tail = result.error[result.t >= 2.0]
    spectrum = np.abs(np.fft.rfft(tail - tail.mean()))
    freq = np.fft.rfftfreq(tail.size, paper_law.sample_period_s)
    f_sim = freq[np.argmax(spectrum)]
    f_lin = margin_sweep(paper_law, plant, (0.75,), 'band')[0]['critical_hz']
    assert f_sim == pytest.approx(f_lin, rel=0.2)


def test_a_vanishing_delay_gives_the_undelayed_margin_and_delay_costs_margin(setup):
    # The delayed matrix is continuous in the delay: 1 ns (f ≈ 5e-6 of a sample) must give
    # the undelayed margin to 1e-5 (bisection resolution 50·2^-40 ≈ 5e-11; the rest is the
    # 1 ns itself). Longer delays only lose margin (phase lag), strictly.
    from hydraulic_arc.core.loop_analysis import gain_margin
    plant, _, robust, _ = setup
    none = gain_margin(robust, plant, 'band')
    assert gain_margin(robust, plant, 'band', delay_s=1e-9) == pytest.approx(none, rel=1e-5)
    margins = [gain_margin(robust, plant, 'band', delay_s=d)
               for d in (1e-4, 2e-4, 7e-4, 1.2e-3)]
    assert none > margins[0] > margins[1] > margins[2] > margins[3] > 0.0
    # The commands in flight are states: one per started sample of delay, plus one.
    n = closed_loop_matrix(robust, plant, 'band').shape[0]
    assert closed_loop_matrix(robust, plant, 'band', delay_s=7e-4).shape[0] == n + 4


def test_the_delayed_simulation_holds_each_command_from_its_arrival():
    # CommandDelay(samples=1): the plant of the delayed loop must follow exactly what
    # ActuatorSim gives for the computed commands shifted by one sample (0 V first): the
    # same RK4 on the same held values. rtol 1e-9: t_k + T_s and (k+1)·T_s may differ in
    # their last bit, which can split off a hold piece of ~1e-19 s.
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.core.simulation import ActuatorSim, CommandDelay
    s = load_setup('p2p', 'arcv')
    scenario = s.scenario.replace(duration_s=0.3, move_start_s=0.05)
    run = simulate(scenario, s.controller, s.plant, s.sensor, 'p2p',
                   delay=CommandDelay(samples=1))
    u = run.signal('u')
    sim = ActuatorSim(s.plant, scenario, s.sensor, s.controller.sample_period_s)
    states = []
    for k in range(len(u)):
        states.append(sim.x.copy())
        sim.advance(u[k - 1] if k else 0.0)
    np.testing.assert_allclose(np.array(states), run.state, rtol=1e-9, atol=1e-12)
    undelayed = simulate(scenario, s.controller, s.plant, s.sensor, 'p2p')
    assert not np.allclose(undelayed.state, run.state)   # the delay did act
