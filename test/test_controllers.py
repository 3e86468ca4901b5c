"""Each control law on known inputs, the design model (11)-(12) and the Ku guard."""

import math

import numpy as np
import pytest

from hydraulic_arc.core.controllers import (ARCV, DCARC, INTERNALS, PID, Controller,
                                       controller_step, initial_controller_state)
from hydraulic_arc.core.design_model import flow_gain, scaled_parameters, valve_voltage
from hydraulic_arc.core.params import ControllerParams

TS = 2e-4
IDX = {n: i for i, n in enumerate(INTERNALS)}


def first_step(params, theta, omega, p_l, yd, yd1, yd2):
    state = initial_controller_state(params)
    out = np.zeros(len(INTERNALS))
    kind = {'arcv': ARCV, 'dcarc': DCARC, 'pid': PID}[params.controller]
    u = controller_step(kind, params.kernel(), state, theta, omega, p_l, yd, yd1, yd2, out)
    return u, out, state


@pytest.mark.parametrize('law', ['arcv', 'dcarc'])
def test_arc_law_first_step_by_hand(law):
    params = ControllerParams(controller=law)
    theta, omega, p_l, yd, yd1, yd2 = 0.001, 0.02, 2e6, 0.0, 0.5, -0.3
    u, out, _ = first_step(params, theta, omega, p_l, yd, yd1, yd2)
    e = theta - yd
    p = (omega - yd1) + params.k1 * e
    leak = params.leakage_damping_nms_per_rad
    j = min(max(20.0 + TS * params.gamma_j * -yd2 * p, 20.0), 40.0)
    b = min(max(30.0 + leak + TS * params.gamma_b * -yd1 * p, 30.0 + leak), 60.0 + leak)
    t = 0.0 + TS * params.gamma_t * p
    t_meas = 20.0 * 0.0 + 30.0 * omega - p_l * params.displacement_m3_per_rad  # a_est = 0
    if law == 'arcv':
        # (39) with the δ_d = 2 N·m margin on each side.
        t = min(max(t, min(0.9 * t_meas, 1.1 * t_meas) - 2.0), max(0.9 * t_meas, 1.1 * t_meas)
                + 2.0)
    else:
        t = min(max(t, -1000.0), 1000.0)
    u_t = j * yd2 + b * yd1 - t - params.ks1 * p
    k_u = params.valve_flow_gain * math.sqrt(params.supply_pressure_pa - math.copysign(1, u_t)
                                             * p_l)
    expected = u_t * params.leakage_m5_per_ns / (params.displacement_m3_per_rad * k_u)
    # Same arithmetic in another order: agreement to rounding (1e-12 relative).
    assert out[IDX['p']] == pytest.approx(p, rel=1e-12)
    assert out[IDX['t_hat']] == pytest.approx(t, rel=1e-12, abs=1e-12)
    assert out[IDX['u_torque']] == pytest.approx(u_t, rel=1e-12)
    assert u == pytest.approx(max(-10.0, min(10.0, expected)), rel=1e-12)


def test_pid_law_first_step_by_hand():
    params = ControllerParams(controller='pid')
    u, out, state = first_step(params, 0.01, 0.2, 0.0, 0.0, 0.1, 0.0)
    e, e_dot = 0.01, 0.1
    assert u == pytest.approx(-(100.0 * e + 10.0 * TS * e + 1.0 * e_dot), rel=1e-14)
    assert math.isnan(out[IDX['t_hat']])


def test_pid_anti_windup_stops_integrating_in_saturation():
    params = ControllerParams(controller='pid')
    ctrl = Controller(params)
    for _ in range(1000):
        assert ctrl.step(1.0, 0.0, 0.0, 0.0, 0.0, 0.0) == -10.0
    integral_saturated = ctrl.state[-1]
    # A big error saturates from the first step: the integral must not have grown.
    assert integral_saturated == 0.0


def test_varying_projection_keeps_t_hat_in_band_dcarc_does_not():
    # A large, steady P_L implies a T_meas of about −383 N·m; a big positive p pushes T̂ up.
    for law, inside in (('arcv', True), ('dcarc', False)):
        ctrl = Controller(ControllerParams(controller=law, gamma_t=1e8))
        for _ in range(50):
            ctrl.step(0.01, 0.5, 2e6, 0.0, 0.0, 0.0)
        d = ctrl.internals_dict()
        assert (d['t_low'] <= d['t_hat'] <= d['t_high']) is inside


def test_flow_gain_guard_near_supply_pressure():
    c = ControllerParams().kernel()
    ps = c.supply_pressure_pa
    guarded = c.valve_flow_gain * math.sqrt(c.min_pressure_margin * ps)
    assert flow_gain(c, ps, 1.0) == pytest.approx(guarded, rel=1e-14)
    assert flow_gain(c, 2 * ps, 1.0) == pytest.approx(guarded, rel=1e-14)
    assert flow_gain(c, -ps, -1.0) == pytest.approx(guarded, rel=1e-14)
    # Opposite direction: the pressure helps, g = P_s + |P_L|.
    assert flow_gain(c, ps / 2, -1.0) == pytest.approx(c.valve_flow_gain * math.sqrt(1.5 * ps))


def test_valve_voltage_inverts_design_model():
    c = ControllerParams().kernel()
    for torque in (-300.0, 0.0, 250.0):
        u, k_u = valve_voltage(c, torque, 3e6)
        # (11): J·θ̈ = (D_m/C_sl)·K_u·u − …, so the torque produced is (D_m/C_sl)·K_u·u.
        assert c.displacement_m3_per_rad / c.leakage_m5_per_ns * k_u * u == pytest.approx(
            torque, abs=1e-9)


def test_scaled_parameters_of_12():
    j, b, t = scaled_parameters(30.0, 45.0, 800.0, 1.9167e-4, 9.5e-11)
    s_c = 9.5e-11 / 1.9167e-4
    assert (j, b, t) == pytest.approx((s_c * 30.0, 1.9167e-4 + s_c * 45.0, s_c * 800.0))


@pytest.mark.parametrize('law', ['arcv', 'dcarc', 'pid'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_measurement_gives_zero_and_keeps_state(law, bad):
    ctrl = Controller(ControllerParams(controller=law))
    ctrl.step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    before = ctrl.state.copy()
    assert ctrl.step(bad, 0.0, 0.0, 0.0, 0.0, 0.0) == 0.0
    np.testing.assert_array_equal(ctrl.state, before)


def test_command_limit_is_configurable():
    ctrl = Controller(ControllerParams(controller='arcv', command_limit_v=3.0))
    assert ctrl.step(1.0, 0.0, 0.0, 0.0, 0.0, 0.0) == -3.0


def test_set_params_keeps_estimates_and_refuses_law_change():
    ctrl = Controller(ControllerParams(controller='arcv'))
    for _ in range(100):
        ctrl.step(0.001, 0.1, 1e6, 0.0, 0.0, 1.0)
    before = ctrl.state.copy()
    ctrl.set_params(ControllerParams(controller='arcv', ks1=5000.0))
    np.testing.assert_array_equal(ctrl.state, before)
    with pytest.raises(ValueError):
        ctrl.set_params(ControllerParams(controller='pid'))
    ctrl.reset()
    assert ctrl.state[0] == 20.0


def test_section_4_plant_satisfies_condition_9(plant_params):
    from hydraulic_arc.core.design_model import pressure_time_constant_s

    # (9): V_m/(4·β_e·C_sl) < σ = 0.01 s, which licenses the reduced model (10).
    assert pressure_time_constant_s(plant_params) == pytest.approx(1 / 384.75, rel=1e-9)
    assert pressure_time_constant_s(plant_params) < 0.01


@pytest.mark.parametrize('law', ['arcv', 'dcarc', 'pid'])
def test_record_entry_is_bit_identical_to_the_tuple_kernel(law):
    """Controller.step (one-record parameters, the node's cheap entry) == controller_step.

    Tolerance 0: the same compiled law reads the same float64 values, so every command,
    internal and state value must agree bit for bit over 2,000 steps of varied inputs.
    """
    params = ControllerParams(controller=law)
    ctrl = Controller(params)
    state = initial_controller_state(params)
    out = np.zeros(len(INTERNALS))
    kind = {'arcv': ARCV, 'dcarc': DCARC, 'pid': PID}[law]
    rng = np.random.default_rng(15)
    for k in range(2000):
        t = k * TS
        inputs = (0.3 * math.sin(3 * t) + 1e-3 * rng.standard_normal(),
                  0.9 * math.cos(3 * t) + 1e-2 * rng.standard_normal(),
                  2e6 * math.sin(5 * t), 0.3 * math.sin(3 * t), 0.9 * math.cos(3 * t),
                  -2.7 * math.sin(3 * t))
        u_rec = ctrl.step(*inputs)
        u_tuple = controller_step(kind, params.kernel(), state, *inputs, out)
        assert u_rec == u_tuple
        np.testing.assert_array_equal(ctrl.internals, out)
        np.testing.assert_array_equal(ctrl.state, state)
