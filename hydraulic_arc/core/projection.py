"""Discontinuous projection (16)-(18) with fixed bounds Ω_ψ (15) or varying bounds (39).

The adaptation (18), ψ̂̇ = Proj_ψ̂(Γ·τ), is integrated once per sample. The rate is first
projected as in (16) (no motion outward from a bound the estimate sits on), and the
integrated estimate is then clipped to the bounds, which is what keeps (P1) and (P2) of (19)
true in discrete time, also when a varying bound moves past the estimate between samples.
"""

from __future__ import annotations

from hydraulic_arc.core._jit import njit


@njit
def projected_rate(estimate: float, rate: float, low: float, high: float) -> float:
    """Return Proj_ψ̂(•) of (16) for one component: 0 if pushing out of [low, high]."""
    if estimate >= high and rate > 0.0:
        return 0.0
    if estimate <= low and rate < 0.0:
        return 0.0
    return rate


@njit
def clip(value: float, low: float, high: float) -> float:
    """Return value limited to [low, high]."""
    if value < low:
        return low
    if value > high:
        return high
    return value


@njit
def adapt(estimate: float, rate: float, low: float, high: float, period_s: float) -> float:
    """Return one sample of (18): ψ̂ + T_s·Proj(Γτ), kept inside [low, high] (P1)/(P2)."""
    return clip(estimate + period_s * projected_rate(estimate, rate, low, high), low, high)


@njit
def varying_disturbance_bounds(ctrl, inertia_hat: float, damping_hat: float,
                               accel_est: float, omega: float, load_pressure_pa: float):
    """Return (T_meas, low, high): the varying boundary (39) of T_ed, within Ω_ψ.

    T_meas = J_m·θ̈ + B_m·θ̇ − P_L·D_m is the disturbance torque that (1) attributes to the
    measurements, with the current estimates of J_m and B_m and the estimated acceleration.
    (39) scales it by α_up > 1 and 0 < α_down < 1; for T_meas < 0 the two swap, so the band
    is [min, max] of the two. (39) neglects the unmodelled torque f̃, which Assumption 1
    (15) bounds by δ_d, so T_ed lies within δ_d of T_meas even when α·T_meas → 0: the band
    is widened by δ_d on each side (0 gives (39) as printed). It is then intersected with the
    fixed bounds (17); if it lies wholly outside them, it collapses onto the nearer bound.
    """
    t_meas = (inertia_hat * accel_est + damping_hat * omega
              - load_pressure_pa * ctrl.displacement_m3_per_rad)
    a = ctrl.alpha_up * t_meas
    b = ctrl.alpha_down * t_meas
    low = min(a, b) - ctrl.uncertainty_bound_nm
    high = max(a, b) + ctrl.uncertainty_bound_nm
    low = clip(low, ctrl.disturbance_min_nm, ctrl.disturbance_max_nm)
    high = clip(high, ctrl.disturbance_min_nm, ctrl.disturbance_max_nm)
    return t_meas, low, high
