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
