"""Linearised, sampled closed loop of ARC(v)/DCARC on the full-order plant: stability margin.

Why ARC(v) limit-cycles where the true leakage C_tm is below the design C_sl (docs/paper.md,
"A robust ARC(v)"): the loop is linearised about rest (θ̇ = 0, P_L = 0, so that
K_u = k_to·√P_s) with everything the design model (11) leaves out: the valve lag (5), the
pressure dynamics (2) and the sampling (zero-order hold, exact discretisation). The T_ed
estimate enters in one of two ways:

- ``'band'``: T̂ sits on the varying band (39), T̂ = α·T_meas, the band acting as a
  disturbance observer built from the measured pressure and the estimated acceleration
  (what the clip does in 78–83 % of the samples under disturbance);
- ``'adaptation'``: T̂ moves by the adaptation law (18), T̂_k = T̂_{k−1} + T_s·Γ₃₃·p_k
  (DCARC, and ARC(v) while T̂ is inside its band).

The observer path feeds the measured pressure back positively: −T̂ = −α·T_meas contains
+α·D_m·P_L, which through (12) asks the valve for the flow α·C_sl·P_L, the leakage the
design model expects. The plant's only pressure damping is its own leakage C_tm·P_L, so
where C_tm < α·C_sl the pressure loop is undamped by its own and the motion loop must
hold it, which the valve and pressure lags stop it doing at 25–30 Hz.

The margin is the gain margin at the valve input: the largest factor g on the controller's
output (the torque per volt, which C_sl/C_tm scales) for which the sampled closed loop
stays stable (spectral radius < 1), found by bisection.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy.linalg import expm

PATHS = ('band', 'adaptation')


def closed_loop_matrix(ctrl, plant, path: str = 'band', alpha: float = 1.0,
                       gain: float = 1.0, delay_s: float = 0.0) -> np.ndarray:
    """Return the one-sample transition matrix of the linearised closed loop.

    State: θ, θ̇, P_L, x_v (plant, (1), (2), (5)); θ̇_{k−1}, â_{k−1} (acceleration
    estimator of (39)); T̂_{k−1}; the lead's low-pass state (when the valve-lag compensation
    is on). The controller acts within its sample as the kernel does: estimator, T̂, then
    u = g·(C_sl/(D_m·K_u))·(−T̂ − (k_s1 + k_s2)·p) through the optional lead; the reference
    and the J, B estimates (slow) drop out of the perturbation, Ĵ and B̂_m are the initial
    estimates.

    :param ctrl: :class:`~hydraulic_arc.core.params.ControllerParams`.
    :param plant: :class:`~hydraulic_arc.core.params.PlantParams` (τ_v > 0).
    :param path: ``'band'`` (T̂ = α·T_meas) or ``'adaptation'`` (T̂ by (18)).
    :param alpha: the band edge T̂ sits on (α_down … α_up).
    :param gain: the factor g on the controller's output.
    :param delay_s: transport delay τ of the command to the valve (s): u_k acts from
        t_k + τ. With τ = m·T_s + f·T_s (0 ≤ f < 1) the state grows by the m + 1 commands in
        flight, and over [t_k, t_k+1) the plant sees u_{k−m−1} until t_k + f·T_s and u_{k−m}
        after it, each through the exact (zero-order-hold) integral of its piece
        (:func:`hydraulic_arc.core.simulation.closed_loop_delayed` is the simulated loop).
        0: the matrix without delay, as before.
    """
    if path not in PATHS:
        raise ValueError(f"path must be one of {PATHS}, got '{path}'")
    if plant.valve_time_constant_s <= 0.0:
        raise ValueError('the loop analysis needs a valve lag (valve_time_constant_s > 0)')
    j, b, d = plant.inertia_kgm2, plant.viscous_damping_nms_per_rad, plant.displacement_m3_per_rad
    kh, c, tv = plant.hydraulic_stiffness_n_per_m5, plant.leakage_m5_per_ns, \
        plant.valve_time_constant_s
    kq = plant.valve_flow_gain * math.sqrt(plant.supply_pressure_pa)
    a_c = np.array([[0.0, 1.0, 0.0, 0.0],
                    [0.0, -b / j, d / j, 0.0],
                    [0.0, -kh * d, -kh * c, kh * kq],
                    [0.0, 0.0, 0.0, -1.0 / tv]])
    b_c = np.array([0.0, 0.0, 0.0, 1.0 / tv])
    ts = ctrl.sample_period_s
    m = expm(np.block([[a_c, b_c[:, None]], [np.zeros((1, 5))]]) * ts)
    a_d, b_d = m[:4, :4], m[:4, 4]
    n = 8
    unit = np.eye(n)
    # â_k = (1 − β)·â_{k−1} + β·(θ̇_k − θ̇_{k−1})/T_s (controllers._acceleration).
    beta = 1.0 - math.exp(-2.0 * math.pi * ctrl.accel_filter_hz * ts)
    accel = (1.0 - beta) * unit[5] + beta / ts * (unit[1] - unit[4])
    t_meas = ctrl.inertia_init_kgm2 * accel + ctrl.damping_init_nms_per_rad * unit[1] \
        - d * unit[2]
    p = unit[1] + ctrl.k1 * unit[0]
    if path == 'band':
        t_hat = alpha * t_meas
    else:
        t_hat = unit[6] + ts * ctrl.gamma_t * p
    k_u = ctrl.valve_flow_gain * math.sqrt(ctrl.supply_pressure_pa)
    scale = gain * ctrl.leakage_m5_per_ns / (ctrl.displacement_m3_per_rad * k_u)
    u_raw = scale * (-t_hat - (ctrl.ks1 + ctrl.ks2) * p)
    lead = np.zeros(n)
    if ctrl.valve_lag_compensation_s > 0.0:  # controllers._valve_lead
        bf = 1.0 - math.exp(-ts / ctrl.valve_lead_filter_s)
        lead = (1.0 - bf) * unit[7] + bf * u_raw
        ratio = ctrl.valve_lag_compensation_s / ctrl.valve_lead_filter_s
        u = ratio * u_raw + (1.0 - ratio) * lead
    else:
        u = u_raw
    z = np.zeros((n, n))
    z[:4, :4] = a_d
    z[4], z[5], z[6], z[7] = unit[1], accel, t_hat, lead
    if delay_s <= 0.0:
        z[:4, :] += np.outer(b_d, u)
        return z
    steps = delay_s / ts
    m_whole = int(math.floor(steps + 1e-12))
    f = max(steps - m_whole, 0.0)
    late, early = _hold_pieces(a_c, b_c, ts, f)   # u_{k−m} after t_k + f·T_s; u_{k−m−1} before
    size = n + m_whole + 1                        # q_i = u_{k−1−i}, i = 0 … m
    zd = np.zeros((size, size))
    zd[:n, :n] = z
    q = n + np.arange(m_whole + 1)
    newest = np.zeros(size)
    newest[:n] = u
    if m_whole == 0:
        zd[:4, :] += np.outer(late, newest)
    else:
        zd[:4, q[m_whole - 1]] += late
    zd[:4, q[m_whole]] += early
    zd[q[0]] = newest                             # q_0 ← u_k
    for i in range(1, m_whole + 1):
        zd[q[i], q[i - 1]] = 1.0                  # q_i ← q_{i−1}
    return zd


def _hold_pieces(a_c: np.ndarray, b_c: np.ndarray, ts: float,
                 f: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the input vectors of a sample split at f·T_s: (after the switch, before it).

    After: Γ((1 − f)·T_s); before: e^{A(1 − f)T_s}·Γ(f·T_s), Γ(h) = ∫₀ʰ e^{Aσ}dσ·b.
    """
    def phi(h: float) -> tuple[np.ndarray, np.ndarray]:
        m = expm(np.block([[a_c, b_c[:, None]], [np.zeros((1, 5))]]) * h)
        return m[:4, :4], m[:4, 4]
    a_late, g_late = phi((1.0 - f) * ts)
    _, g_early = phi(f * ts)
    return g_late, a_late @ g_early


def dominant_pole(z: np.ndarray, period_s: float) -> tuple[float, float]:
    """Return (|λ|, frequency in Hz) of the eigenvalue of largest modulus."""
    ev = np.linalg.eigvals(z)
    i = int(np.argmax(np.abs(ev)))
    return float(abs(ev[i])), float(abs(np.angle(ev[i])) / (2.0 * math.pi * period_s))


def gain_margin(ctrl, plant, path: str = 'band', alpha: float = 1.0,
                upper: float = 50.0, iterations: int = 40, delay_s: float = 0.0) -> float:
    """Return the largest output factor g < ``upper`` that keeps the loop stable (0: none).

    :param delay_s: the command's transport delay (:func:`closed_loop_matrix`).
    """
    def stable(g: float) -> bool:
        return dominant_pole(closed_loop_matrix(ctrl, plant, path, alpha, g, delay_s),
                             ctrl.sample_period_s)[0] < 1.0
    low, high = 0.0, upper
    if stable(high):
        return high
    for _ in range(iterations):
        mid = 0.5 * (low + high)
        if stable(mid):
            low = mid
        else:
            high = mid
    return low


def margin_sweep(ctrl, plant, ratios: Sequence[float], path: str = 'band',
                 alpha: float = 1.0) -> list[dict[str, Any]]:
    """Return, per C_tm/C_sl ratio, the gain margin and where the loop loses stability.

    :param ratios: true leakage C_tm as multiples of the design C_sl.
    :return: rows with ``leakage_ratio``, ``gain_margin``, ``pole_modulus`` (the dominant
        pole at g = 1) and ``critical_hz`` (frequency of the pole that leaves the unit
        circle at g = margin: the frequency the limit cycle starts at).
    """
    rows = []
    for r in ratios:
        true = plant.replace(leakage_m5_per_ns=ctrl.leakage_m5_per_ns * float(r))
        modulus, _ = dominant_pole(closed_loop_matrix(ctrl, true, path, alpha),
                                   ctrl.sample_period_s)
        margin = gain_margin(ctrl, true, path, alpha)
        _, critical = dominant_pole(closed_loop_matrix(ctrl, true, path, alpha,
                                                       margin * 1.001),
                                    ctrl.sample_period_s)
        rows.append({'leakage_ratio': float(r), 'gain_margin': margin,
                     'pole_modulus': modulus, 'critical_hz': critical})
    return rows


def delay_margin(ctrl, plant, latency_s: float, delay_samples: int = 1, path: str = 'band',
                 alpha: float = 1.0) -> dict[str, Any]:
    """Return the gain margin with a rig's command delay beside the margin without it.

    The delay is ``delay_samples``·T_s (a drive that writes the command at its next cycle:
    1) plus ``latency_s`` (the measured DDS latency, e.g. ``bench``'s lock-step latency p50).

    :return: ``delay_s``, ``gain_margin`` (with the delay), ``gain_margin_no_delay``,
        ``pole_modulus`` (dominant pole at g = 1 with the delay: < 1 is stable) and
        ``critical_hz`` (where the loop loses stability at g = margin).
    """
    delay_s = delay_samples * ctrl.sample_period_s + latency_s
    margin = gain_margin(ctrl, plant, path, alpha, delay_s=delay_s)
    modulus, _ = dominant_pole(closed_loop_matrix(ctrl, plant, path, alpha, 1.0, delay_s),
                               ctrl.sample_period_s)
    _, critical = dominant_pole(closed_loop_matrix(ctrl, plant, path, alpha,
                                                   margin * 1.001, delay_s),
                                ctrl.sample_period_s)
    return {'delay_s': delay_s, 'gain_margin': margin,
            'gain_margin_no_delay': gain_margin(ctrl, plant, path, alpha),
            'pole_modulus': modulus, 'critical_hz': critical}
