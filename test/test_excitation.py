"""The identification excitations: the multisine's limits, the valve PRBS and its guards."""

import numpy as np
import pytest

from hydraulic_arc.core.excitation import ValveExcitation, prbs
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.core.setup_config import load_scenario, load_setup
from hydraulic_arc.core.simulation import simulate, simulate_valve_excitation
from hydraulic_arc.core.trajectories import Multisine, scenario_trajectory

TS = 2e-4


@pytest.mark.parametrize('start', [0.0, 0.7])
def test_multisine_starts_at_rest_and_keeps_its_limits(start):
    scenario = load_scenario('excite')
    tr = scenario_trajectory(scenario, angle_rad=start, velocity_rad_s=0.0)
    assert isinstance(tr, Multisine)
    assert tr.sample(0.0) == (pytest.approx(start, abs=1e-15), pytest.approx(0.0, abs=1e-15),
                              pytest.approx(0.0, abs=1e-15))
    t = np.arange(0.0, scenario.duration_s, TS)
    y, v, a = tr.sample_many(t)
    # The scale is set on a grid at least as fine as this one: 0.5 % covers the peaks that
    # fall between its points.
    assert np.max(np.abs(y - start)) <= scenario.amplitude_rad * 1.005
    assert np.max(np.abs(v)) <= scenario.max_velocity_rad_s * 1.005
    assert np.max(np.abs(a)) <= scenario.max_acceleration_rad_s2 * 1.005
    # One limit binds (the scale is as large as the limits allow).
    ratios = (np.max(np.abs(y - start)) / scenario.amplitude_rad,
              np.max(np.abs(v)) / scenario.max_velocity_rad_s,
              np.max(np.abs(a)) / scenario.max_acceleration_rad_s2)
    assert max(ratios) > 0.99
    assert tr.frequencies_rad_s.max() <= scenario.max_frequency_rad_s + 1e-9
    # ẏ and ÿ are the derivatives of y (trapezoid rule, error O(T_s²·y''')).
    np.testing.assert_allclose(np.diff(y) / TS, 0.5 * (v[1:] + v[:-1]), atol=1e-4)
    np.testing.assert_allclose(np.diff(v) / TS, 0.5 * (a[1:] + a[:-1]), atol=2e-3)


def test_excite_runs_closed_loop_with_any_controller_within_its_window():
    for controller in ('pid', 'arcv'):
        setup = load_setup('excite', controller)
        result = simulate(setup.scenario, setup.controller, setup.plant, setup.sensor, 'excite')
        theta = result.state[:, 0]
        # The excursion is the reference's (≤ 0.3 rad) plus the tracking error: PID's is
        # below 0.06 rad on this plant, ARC(v)'s below 3 mrad.
        assert np.max(np.abs(theta)) < setup.scenario.amplitude_rad + 0.06
        assert np.max(np.abs(result.state[:, 1])) < setup.scenario.max_velocity_rad_s
        assert np.max(np.abs(result.command)) < setup.controller.command_limit_v


def test_prbs_is_maximal_length_and_balanced():
    seq = prbs(2 * 2047)
    np.testing.assert_array_equal(seq[:2047], seq[2047:])  # period 2047
    assert np.sum(seq[:2047] > 0) == 1024  # an m-sequence: one more 1 than -1
    # No shorter period.
    assert not any(np.array_equal(seq[:100], seq[p:p + 100]) for p in range(1, 2047))


def test_valve_excitation_stays_in_its_window():
    setup = load_setup('excite_valve', 'pid')
    # The shipped ±0.3 rad window is wider than the PRBS walk of 10 s (64 mrad); a 20 mrad
    # one makes the guard act.
    scenario = setup.scenario.replace(amplitude_rad=0.02)
    result = simulate(scenario, setup.controller, setup.plant, setup.sensor, 'excite_valve')
    assert result.controller == 'open_loop'
    u = result.command
    k_start = int(round(scenario.move_start_s / TS))
    assert np.all(u[:k_start] == 0.0)
    np.testing.assert_array_equal(np.abs(u[k_start:]), scenario.valve_amplitude_v)
    theta = result.state[:, 0]
    # Inverted at the window edge, the axis overshoots it by what one reversal costs: at
    # 0.3 V it moves at v ≤ 0.24 rad/s, and the velocity reverses with the mechanical time
    # constant τ_m = J/(B_m + D_m²/C_tm) = 70 ms, so it travels at most v·τ_m·ln 2 = 12 mrad.
    assert np.max(np.abs(theta)) < scenario.amplitude_rad + 0.012
    assert np.max(np.abs(theta)) > 0.9 * scenario.amplitude_rad  # it reached the edge
    # The guard inverted bits: the sent sequence differs from the plain PRBS.
    ex = ValveExcitation(scenario, TS)
    plain = [ex.sequence[int((t - scenario.move_start_s) / ex.bit_s)]
             for t in result.t[k_start:]]
    assert np.any(u[k_start:] != np.array(plain))


def test_valve_excitation_obeys_the_soft_limits_and_bad_input():
    scenario = load_scenario('excite_valve').replace(amplitude_rad=10.0)
    safety = SafetyParams(soft_angle_min_rad=-0.02, soft_angle_max_rad=0.02)
    ex = ValveExcitation(scenario, TS, safety)
    assert ex.command(0.0, 0.0) == 0.0  # before move_start_s, and sets θ_0 = 0
    t = scenario.move_start_s + np.arange(2000) * ex.bit_s / 4
    ups = [ex.command(ti, 0.03) for ti in t]    # above the soft maximum
    downs = [ex.command(ti, -0.03) for ti in t]  # below the soft minimum
    inside = [ex.command(ti, 0.0) for ti in t]
    assert max(ups) == 0.0 and min(ups) < 0.0      # only commands that drive back down
    assert min(downs) == 0.0 and max(downs) > 0.0
    assert min(inside) < 0.0 < max(inside)
    assert ex.command(t[0], float('nan')) == 0.0
    with pytest.raises(ValueError, match='valve_prbs'):
        ValveExcitation(load_scenario('excite'), TS)


def test_valve_excitation_records_like_any_run(tmp_path):
    from hydraulic_arc.bags.recording import write_simulation_bag
    from hydraulic_arc.tools.analysis import load_run

    setup = load_setup('excite_valve', 'pid')
    scenario = setup.scenario.replace(duration_s=1.0)
    result = simulate_valve_excitation(scenario, setup.plant, setup.sensor, TS, 10.0,
                                       scenario_name='excite_valve')
    write_simulation_bag(tmp_path / 'v.mcap', result, setup)
    run = load_run(tmp_path / 'v.mcap')
    np.testing.assert_array_equal(run.signal('u'), result.command)
