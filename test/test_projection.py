"""Projection (16)-(19) and the varying boundary (39)."""

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from hydraulic_arc.core.params import ControllerParams
from hydraulic_arc.core.projection import adapt, projected_rate, varying_disturbance_bounds

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(deadline=None)  # the first call compiles the kernel
@given(estimate=st.floats(-10, 10), rate=finite, low=st.floats(-5, 0), width=st.floats(0, 5))
def test_p1_p2_estimate_stays_in_bounds(estimate, rate, low, width):
    high = low + width
    assert low <= adapt(estimate, rate, low, high, 2e-4) <= high


@settings(deadline=None)
@given(estimate=st.floats(-1, 1), true=st.floats(-1, 1), tau=finite,
       gamma=st.floats(1e-3, 1e6))
@example(estimate=0.0, true=-1.0, tau=-5e-324, gamma=0.5)
def test_p3_projection_never_adds_energy(estimate, true, tau, gamma):
    # (P3): ψ̃ᵀ(Γ⁻¹·Proj(Γτ) − τ) ≤ 0 for a true ψ inside the bounds [-1, 1]. The tolerance:
    # the rounding of Γτ and of Proj/Γ (relative), and for a subnormal τ the underflow of Γτ
    # to 0 (absolute: at τ = -5e-324, Γ = 0.5, Γτ is -0.0 and the product is 5e-324).
    proj = projected_rate(estimate, gamma * tau, -1.0, 1.0)
    assert (estimate - true) * (proj / gamma - tau) <= 1e-12 * abs(tau) + 1e-300


def test_projection_cases_of_16():
    assert projected_rate(1.0, 5.0, -1.0, 1.0) == 0.0
    assert projected_rate(-1.0, -5.0, -1.0, 1.0) == 0.0
    assert projected_rate(1.0, -5.0, -1.0, 1.0) == -5.0
    assert projected_rate(0.0, 5.0, -1.0, 1.0) == 5.0


@pytest.mark.parametrize('t_meas', [500.0, -500.0])
def test_varying_band_orders_and_scales(t_meas):
    ctrl = ControllerParams().kernel()
    # Choose P_L so that J·a + B·ω − P_L·D_m = t_meas with a = ω = 0.
    p_l = -t_meas / ctrl.displacement_m3_per_rad
    measured, low, high = varying_disturbance_bounds(ctrl, 30.0, 45.0, 0.0, 0.0, p_l)
    assert measured == pytest.approx(t_meas, rel=1e-12)
    # [min, max] of the two scaled values, widened by δ_d = 2 N·m on each side.
    assert low == pytest.approx(min(0.9 * t_meas, 1.1 * t_meas) - 2.0, rel=1e-12)
    assert high == pytest.approx(max(0.9 * t_meas, 1.1 * t_meas) + 2.0, rel=1e-12)


def test_band_without_margin_is_39_as_printed():
    ctrl = ControllerParams(uncertainty_bound_nm=0.0).kernel()
    p_l = -100.0 / ctrl.displacement_m3_per_rad
    _, low, high = varying_disturbance_bounds(ctrl, 30.0, 45.0, 0.0, 0.0, p_l)
    assert (low, high) == (pytest.approx(90.0), pytest.approx(110.0))
    _, low, high = varying_disturbance_bounds(ctrl, 30.0, 45.0, 0.0, 0.0, 0.0)
    assert low == high == 0.0


def test_varying_band_is_intersected_with_fixed_bounds():
    ctrl = ControllerParams().kernel()
    p_l = -1500.0 / ctrl.displacement_m3_per_rad  # T_meas = 1500 N·m > T_max
    _, low, high = varying_disturbance_bounds(ctrl, 30.0, 45.0, 0.0, 0.0, p_l)
    assert low == high == 1000.0
    p_l = -950.0 / ctrl.displacement_m3_per_rad   # band [853, 1047] → [853, 1000]
    _, low, high = varying_disturbance_bounds(ctrl, 30.0, 45.0, 0.0, 0.0, p_l)
    assert (low, high) == (pytest.approx(853.0), 1000.0)


def test_varying_band_uses_acceleration_and_velocity():
    ctrl = ControllerParams().kernel()
    measured, _, _ = varying_disturbance_bounds(ctrl, 30.0, 45.0, 2.0, 1.0, 1e6)
    expected = 30.0 * 2.0 + 45.0 * 1.0 - 1e6 * ctrl.displacement_m3_per_rad
    assert measured == pytest.approx(expected, rel=1e-12)
    assert np.isfinite(measured)
