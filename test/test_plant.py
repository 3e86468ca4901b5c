"""The full-order plant (1)-(6) and its fixed-step integrator."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hydraulic_arc.core.params import ScenarioParams
from hydraulic_arc.core.plant import derivative, load_flow, rk4_hold

QUIET = ScenarioParams(disturbance_amplitude_nm=0.0).kernel()


def test_steady_flow_balances_motion_and_leakage(plant_params):
    # Hold a constant opening until everything settles; then (2) says the valve flow
    # equals displacement flow plus leakage, and (1) says D_m·P_L = B_m·θ̇.
    p = plant_params
    x = np.zeros(4)
    for k in range(20000):  # 4 s, many times the slowest time constant (~0.3 s)
        rk4_hold(p.kernel(), QUIET, k * 2e-4, x, 1.0, 2e-4, 2)
    omega, p_l, xv = x[1], x[2], x[3]
    assert xv == pytest.approx(1.0, abs=1e-12)
    q = load_flow(p.kernel(), xv, p_l)
    # Tolerance: the residual transient after 4 s is below 1e-9 of the flow.
    assert q == pytest.approx(p.displacement_m3_per_rad * omega + p.leakage_m5_per_ns * p_l,
                              rel=1e-8)
    assert p.displacement_m3_per_rad * p_l == pytest.approx(
        p.viscous_damping_nms_per_rad * omega, rel=1e-8)


def test_flow_law_symmetry_and_reverse_flow(plant_params):
    k = plant_params.kernel()
    ps = plant_params.supply_pressure_pa
    assert load_flow(k, 2.0, 5e6) == pytest.approx(-load_flow(k, -2.0, -5e6), rel=1e-15)
    assert load_flow(k, 1.0, 0.0) == pytest.approx(plant_params.valve_flow_gain
                                                   * math.sqrt(ps), rel=1e-15)
    # At |P_L| = P_s no flow, beyond it the flow reverses (continuous in P_L).
    assert load_flow(k, 1.0, ps) == 0.0
    assert load_flow(k, 1.0, 1.01 * ps) < 0.0
    assert load_flow(k, 0.0, 3e6) == 0.0


def test_valve_lag_step_response(plant_params):
    # (5): after one time constant the spool is at 1 − 1/e of the step.
    k = plant_params.kernel()
    x = np.zeros(4)
    tau = plant_params.valve_time_constant_s
    n = int(round(tau / 2e-4))
    for i in range(n):
        rk4_hold(k, QUIET, i * 2e-4, x, 5.0, 2e-4, 2)
    # RK4 on a linear first-order lag is accurate to ~1e-10 here.
    assert x[3] == pytest.approx(5.0 * (1.0 - math.exp(-1.0)), rel=1e-9)


def test_integrator_matches_solve_ivp(plant_params):
    # A command sequence with sign changes and the 800 N·m disturbance, integrated with
    # the held command; solve_ivp (DOP853, rtol 1e-12) integrates each hold interval.
    k = plant_params.kernel()
    scen = ScenarioParams(disturbance_amplitude_nm=800.0, disturbance_frequency_rad_s=31.4)
    sk = scen.kernel()
    ts = 2e-4
    commands = 3.0 * np.sin(np.arange(500) * ts * 40.0) + 0.5
    x = np.zeros(4)
    y = np.zeros(4)
    for i, u in enumerate(commands):
        rk4_hold(k, sk, i * ts, x, float(u), ts, 2)
        sol = solve_ivp(lambda t, s: derivative(k, sk, t, s[0], s[1], s[2], s[3], float(u)),
                        (i * ts, (i + 1) * ts), y, method='DOP853', rtol=1e-12, atol=1e-14)
        y = sol.y[:, -1]
    # Tolerances: 1e-9 rad on θ and 1e-8 of P_s on pressure after 0.1 s. Measured: 6e-10 rad
    # and 0.07 Pa (3e-9 of P_s). The kink of sgn(x_v) where the spool crosses zero inside a
    # step limits RK4's order there, so the error falls only ~4× per halving of h.
    assert abs(x[0] - y[0]) < 1e-9
    assert abs(x[2] - y[2]) < 1e-8 * plant_params.supply_pressure_pa
    assert abs(x[3] - y[3]) < 1e-9


def test_disturbance_is_not_held_per_sample(plant_params):
    # Holding T_ed per sample would shift θ by ~1e-4 rad: evaluating it
    # at stage times must differ clearly from a held version.
    k = plant_params.kernel()
    scen = ScenarioParams(disturbance_amplitude_nm=800.0).kernel()
    x = np.zeros(4)
    for i in range(5000):
        rk4_hold(k, scen, i * 2e-4, x, 0.0, 2e-4, 2)
    held = np.zeros(4)
    for i in range(5000):
        bias = ScenarioParams(disturbance_bias_nm=800.0 * math.sin(31.4 * i * 2e-4)).kernel()
        rk4_hold(k, bias, i * 2e-4, held, 0.0, 2e-4, 2)
    assert abs(x[0] - held[0]) > 1e-6


def test_equations_1_2_5_at_a_state_worked_by_hand(plant_params):
    # The Section 4 plant at θ = 0.1 rad, θ̇ = 0.5 rad/s, P_L = 2 MPa, x_v = 1.5 V, u = 2 V,
    # at the instant where the 800 N·m, 31.4 rad/s disturbance peaks (T_ed = 800 N·m):
    #  (1) J·θ̈ = P_L·D_m − B_m·θ̇ + T_ed = 2e6·1.9167e-4 − 45·0.5 + 800 = 383.34 − 22.5 + 800
    #      = 1160.84 N·m, so θ̈ = 1160.84/30 = 38.69467 rad/s².
    #  (3)/(4) g = P_s − P_L = 19 MPa, √g = 4358.8989, Q_L = 3.765e-8·1.5·4358.8989
    #      = 2.461687e-4 m³/s.
    #  (2) Ṗ_L = (4β_e/V_m)·(−D_m·θ̇ − C_tm·P_L + Q_L)
    #      = 4.05e12·(−9.5835e-5 − 1.9e-4 + 2.461687e-4) = 4.05e12·(−3.96663e-5)
    #      = −1.606485e8 Pa/s.
    #  (5) τ_v·ẋ_v = −x_v + u: ẋ_v = (2 − 1.5)/0.005 = 100 V/s.
    assert plant_params.inertia_kgm2 == 30.0 and plant_params.valve_time_constant_s == 0.005
    scen = ScenarioParams(disturbance_amplitude_nm=800.0, disturbance_frequency_rad_s=31.4)
    t_peak = (math.pi / 2.0) / 31.4
    d_theta, d_omega, d_p, d_xv = derivative(plant_params.kernel(), scen.kernel(), t_peak,
                                             0.1, 0.5, 2e6, 1.5, 2.0)
    # Tolerances: the hand figures are rounded to 7 significant digits.
    assert d_theta == 0.5
    assert d_omega == pytest.approx(38.69467, rel=1e-6)
    assert load_flow(plant_params.kernel(), 1.5, 2e6) == pytest.approx(2.461687e-4, rel=1e-6)
    assert d_p == pytest.approx(-1.606485e8, rel=1e-5)
    assert d_xv == pytest.approx(100.0, rel=1e-12)
    # Negative opening: sgn(x_v) = −1, so g = P_s + P_L = 23 MPa and Q_L < 0.
    assert load_flow(plant_params.kernel(), -1.5, 2e6) == pytest.approx(
        -3.765e-8 * 1.5 * math.sqrt(23e6), rel=1e-12)


def test_state_space_6_decays_pressure_as_derived_by_hand(plant_params):
    # (6) with the valve closed (x_v = u = 0) and the load held still (J = 1e6 kg·m²,
    # θ̇ = ∫D_m·P_L/J stays below 2e-7 rad/s over 1 ms): (2) reduces to Ṗ_L = −(4β_e/V_m)·C_tm·P_L,
    # so P_L(t) = P_0·exp(−384.75·t) with 4.05e12·9.5e-11 = 384.75 1/s:
    # P_L(1 ms) = 1e6·exp(−0.38475) = 680,620.8 Pa.
    plant = plant_params.replace(inertia_kgm2=1e6, initial_load_pressure_pa=1e6)
    x = np.array([0.0, 0.0, 1e6, 0.0])
    for k in range(5):
        rk4_hold(plant.kernel(), QUIET, k * 2e-4, x, 0.0, 2e-4, 2)
    # Tolerance: the motion the pressure drives (D_m·θ̇ < 4e-11 m³/s) shifts P_L by < 0.1 Pa.
    assert x[2] == pytest.approx(680620.8, abs=1.0)
    assert 0.0 < x[1] < 2e-7 and x[3] == 0.0


# The valve's imperfections (dead band, offset, unequal gains) and the end stops.

def _old_rk4_hold(plant, scenario, t0, x, u, period_s, substeps):
    """rk4_hold as it was before the valve map: the held command drives (5) directly."""
    if plant.valve_time_constant_s == 0.0:
        x[3] = u
    h = period_s / substeps
    th, om, pl, xv = x[0], x[1], x[2], x[3]
    for i in range(substeps):
        t = t0 + i * h
        a1, b1, c1, d1 = derivative(plant, scenario, t, th, om, pl, xv, u)
        a2, b2, c2, d2 = derivative(plant, scenario, t + 0.5 * h, th + 0.5 * h * a1,
                                    om + 0.5 * h * b1, pl + 0.5 * h * c1, xv + 0.5 * h * d1, u)
        a3, b3, c3, d3 = derivative(plant, scenario, t + 0.5 * h, th + 0.5 * h * a2,
                                    om + 0.5 * h * b2, pl + 0.5 * h * c2, xv + 0.5 * h * d2, u)
        a4, b4, c4, d4 = derivative(plant, scenario, t + h, th + h * a3, om + h * b3,
                                    pl + h * c3, xv + h * d3, u)
        th += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        om += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        pl += h / 6.0 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
        xv += h / 6.0 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    x[0], x[1], x[2], x[3] = th, om, pl, xv


def _special_commands():
    rng = np.random.default_rng(3)
    return np.concatenate([rng.normal(0.0, 3.0, 20000), rng.normal(0.0, 1e-300, 100),
                           [0.0, -0.0, 5e-324, -5e-324, 10.0, -10.0, np.inf, -np.inf]])


def test_ideal_valve_opening_is_the_command_bit_for_bit(plant_params):
    from hydraulic_arc.core.plant import valve_opening, valve_openings
    k = plant_params.kernel()
    u = _special_commands()
    jitted = np.array([valve_opening(k, float(v)) for v in u])
    # Bit for bit: the same bytes, so ±0 keeps its sign (np.array_equal would not see it).
    assert jitted.tobytes() == u.tobytes()
    assert valve_openings(plant_params, u).tobytes() == u.tobytes()
    assert math.isnan(valve_opening(k, math.nan))


@pytest.mark.parametrize('tau', [0.005, 0.0])
def test_default_plant_runs_as_before_bit_for_bit(plant_params, tau):
    # The old integrator, Python and the same derivative, against the compiled new one, over
    # 0.2 s of a command that crosses zero and sits at exactly 0 V, with the disturbance on.
    from hydraulic_arc.core.plant import integrate_commands
    plant = plant_params.replace(valve_time_constant_s=tau)
    k = plant.kernel()
    scen = ScenarioParams(disturbance_amplitude_nm=800.0).kernel()
    ts = 2e-4
    u = 2.0 * np.sin(np.arange(1000) * ts * 60.0)
    u[100:150] = 0.0
    log = np.empty((u.size, 4))
    x = np.zeros(4)
    integrate_commands(k, scen, x, u, ts, 2, log)
    y = np.zeros(4)
    old = np.empty((u.size, 4))
    for i in range(u.size):
        old[i] = y
        _old_rk4_hold(k, scen, i * ts, y, float(u[i]), ts, 2)
    assert log.tobytes() == old.tobytes() and x.tobytes() == y.tobytes()


def test_valve_dead_band_offset_and_gain_map():
    from hydraulic_arc.core.plant import valve_opening, valve_openings
    from hydraulic_arc.core.params import PlantParams
    p = PlantParams(valve_offset_v=0.1, valve_deadband_pos_v=0.5, valve_deadband_neg_v=0.4,
                    valve_gain_neg_ratio=0.8)
    k = p.kernel()
    # Inside (o − b, o + a) = (−0.3, 0.6): no opening; beyond: the excess (×0.8 below).
    u = np.array([-0.29, 0.0, 0.1, 0.59, 0.6, 1.6, -0.3, -1.3, -10.0])
    want = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -0.8, -7.76])
    got = np.array([valve_opening(k, float(v)) for v in u])
    # Tolerance: the excess is computed as u − o − a, a few ulps from the decimal figure.
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_array_equal(valve_openings(p, u), got)
    # Continuous at both edges: just outside opens by just the excess.
    assert valve_opening(k, 0.6 + 1e-9) == pytest.approx(1e-9, abs=1e-15)
    assert valve_opening(k, -0.3 - 1e-9) == pytest.approx(-0.8e-9, abs=1e-15)


def test_dead_band_gives_no_flow_and_holds_the_pressure(plant_params):
    # A command inside the dead band: the valve stays shut, so from rest nothing moves; a
    # command 1 V beyond the edge opens the spool by 1 V (the lag settles it within 0.1 s).
    plant = plant_params.replace(valve_offset_v=0.1, valve_deadband_pos_v=0.5,
                                 valve_deadband_neg_v=0.4)
    k = plant.kernel()
    x = np.zeros(4)
    for i in range(500):
        rk4_hold(k, QUIET, i * 2e-4, x, 0.55, 2e-4, 2)
    assert x.tolist() == [0.0, 0.0, 0.0, 0.0]
    for i in range(500):
        rk4_hold(k, QUIET, i * 2e-4, x, 1.6, 2e-4, 2)
    # After 20 time constants of (5) the spool is within 2e-9 of the excess (exp(−20)).
    assert x[3] == pytest.approx(1.0, abs=1e-8) and x[1] > 0.0


def _p2p_into_a_stop(plant_params, stop_rad):
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.core.simulation import simulate
    setup = load_setup('p2p', 'pid')
    scenario = setup.scenario.replace(move_distance_rad=0.5, duration_s=3.0)
    plant = plant_params.replace(end_stop_max_rad=stop_rad)
    return simulate(scenario, setup.controller, plant, None, 'p2p')


def test_end_stop_holds_a_move_into_it_and_the_pressure_rises(plant_params):
    # A 0.5 rad move (PID) into a stop at 0.3 rad. At impact the rotor, at most at the move's
    # 2 rad/s, presses in by at most v·√(J/k_s) = 2·√(30/1e7) = 3.5 mrad (all its kinetic
    # energy into the spring; the damper takes some); held there, full P_s·D_m = 4025 N·m
    # presses the contact in by 0.4 mrad. With the error left the command saturates, the
    # flow stops and P_L rises towards P_s.
    free = _p2p_into_a_stop(plant_params, 1e9)
    hit = _p2p_into_a_stop(plant_params, 0.3)
    theta, p_l = hit.state[:, 0], hit.state[:, 2]
    assert free.state[:, 0].max() > 0.49           # the move itself reaches 0.5 rad
    assert theta.max() < 0.3 + 3.5e-3
    end = hit.t > 2.5
    assert np.all(np.abs(theta[end] - 0.3) < 0.5e-3)  # held at the stop, not bounced off
    assert p_l[end].min() > 0.5 * plant_params.supply_pressure_pa
    assert p_l[end].min() > 10 * np.abs(free.state[free.t > 2.5, 2]).max()
    # Free of the stop (before the move reaches it) the two runs are the same run, bit for bit.
    before = hit.t < 1.0
    assert hit.state[before].tobytes() == free.state[before].tobytes()


def test_end_stop_contact_only_pushes(plant_params):
    from hydraulic_arc.core.plant import end_stop_torque
    k = plant_params.replace(end_stop_min_rad=-0.2, end_stop_max_rad=0.3).kernel()
    assert end_stop_torque(k, 0.301, 0.0) == pytest.approx(-1e4, rel=1e-9)   # k_s·1 mrad
    assert end_stop_torque(k, -0.201, 0.0) == pytest.approx(1e4, rel=1e-9)
    assert end_stop_torque(k, 0.2999, 5.0) == 0.0                             # inside
    # Leaving the stop fast: the damper would pull, the contact gives 0 instead.
    assert end_stop_torque(k, 0.3001, -1.0) == 0.0
    assert end_stop_torque(k, -0.2001, 1.0) == 0.0
