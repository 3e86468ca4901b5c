"""The three controllers of Section 4: ARC(v), DCARC and PID, behind one step interface.

Each control step takes one sample of the measurements (θ, θ̇, P_L) and the reference
(y_d, ẏ_d, ÿ_d), returns the valve voltage u (finite, within ±``command_limit_v``) and
writes its internals (names in :data:`INTERNALS`) into an array. The step is a compiled
kernel (:func:`controller_step`); :class:`Controller` is the convenient Python face that
the ROS node and the replay tool use, and the simulator calls the same kernel.
"""

from __future__ import annotations

import math

import numpy as np

from hydraulic_arc.core._jit import JIT, njit
from hydraulic_arc.core.design_model import valve_voltage
from hydraulic_arc.core.params import ControllerParams
from hydraulic_arc.core.projection import adapt, clip, varying_disturbance_bounds

ARCV, DCARC, PID = 0, 1, 2
KINDS = {'arcv': ARCV, 'dcarc': DCARC, 'pid': PID}

#: Names of the internals each step writes, in order (published on ``controller_state``).
INTERNALS = (
    'yd', 'yd_dot', 'yd_ddot', 'e', 'p',
    'j_hat', 'b_hat', 't_hat',            # estimates, physical units (B is B_m)
    't_meas', 't_low', 't_high',          # varying boundary (39)
    't_proj_low', 't_proj_high',          # the bounds T̂ was projected into (39 or 17)
    'accel_est',
    'u_adaptive', 'u_robust', 'u_torque',  # (24)-(25), N·m
    'flow_gain', 'u_unsaturated', 'u')
I_YD, I_YD1, I_YD2, I_E, I_P, I_J, I_B, I_T, I_TMEAS, I_TLOW, I_THIGH, I_TPLOW, \
    I_TPHIGH, I_ACC, I_UA, I_US, I_UT, I_KU, I_URAW, I_U = range(len(INTERNALS))

#: Layout of the controller state array.
S_J, S_B, S_T, S_PREV_OMEGA, S_ACCEL, S_STARTED, S_INTEGRAL, S_LEAD = range(8)
STATE_SIZE = 8


def initial_controller_state(params: ControllerParams) -> np.ndarray:
    """Return a fresh state array: initial estimates, empty filters and integrator."""
    state = np.zeros(STATE_SIZE)
    state[S_J] = params.inertia_init_kgm2
    state[S_B] = params.damping_init_nms_per_rad + params.leakage_damping_nms_per_rad
    state[S_T] = params.disturbance_init_nm
    return state


@njit
def _all_finite(a: float, b: float, c: float, d: float, e: float, f: float) -> bool:
    return (math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and math.isfinite(d)
            and math.isfinite(e) and math.isfinite(f))


@njit
def _saturate(ctrl, u: float) -> float:
    if not math.isfinite(u):
        return 0.0 if math.isnan(u) else math.copysign(ctrl.command_limit_v, u)
    return clip(u, -ctrl.command_limit_v, ctrl.command_limit_v)


@njit
def _acceleration(ctrl, state: np.ndarray, omega: float) -> float:
    """Estimate θ̈ for (39) from the velocity signal: filtered backward difference.

    â_k = â_{k−1} + β·((θ̇_k − θ̇_{k−1})/T_s − â_{k−1}), β = 1 − exp(−2π·f_c·T_s): a
    first-order low-pass at f_c on the difference quotient. Its lag is T_s/2 + 1/(2π·f_c)
    (0.63 ms at the default 300 Hz); docs/paper.md quantifies what the lag costs ARC(v).
    """
    ts = ctrl.sample_period_s
    if state[S_STARTED] == 0.0:
        state[S_PREV_OMEGA] = omega
        state[S_ACCEL] = 0.0
        return 0.0
    beta = 1.0 - math.exp(-2.0 * math.pi * ctrl.accel_filter_hz * ts)
    raw = (omega - state[S_PREV_OMEGA]) / ts
    state[S_ACCEL] += beta * (raw - state[S_ACCEL])
    state[S_PREV_OMEGA] = omega
    return state[S_ACCEL]


@njit
def _valve_lead(ctrl, state: np.ndarray, u: float) -> float:
    """Return u through the lead (1 + τ_v·s)/(1 + τ_f·s) that cancels the valve lag (5).

    An extension of the paper, whose design model assumes the ideal valve (7): with the
    first-order valve (5) in the loop, its lag and the pressure lag cost ARC(v) its margin
    where the true leakage is below C_sl (docs/paper.md, "A robust ARC(v)"). Written as
    τ_v/τ_f·u + (1 − τ_v/τ_f)·LP(u), LP a first-order low-pass at τ_f (exact discretisation),
    whose state starts at the first command so that the lead does not kick.
    """
    if state[S_STARTED] == 0.0:
        state[S_LEAD] = u
    else:
        beta = 1.0 - math.exp(-ctrl.sample_period_s / ctrl.valve_lead_filter_s)
        state[S_LEAD] += beta * (u - state[S_LEAD])
    ratio = ctrl.valve_lag_compensation_s / ctrl.valve_lead_filter_s
    return ratio * u + (1.0 - ratio) * state[S_LEAD]


@njit
def _arc_step(kind: int, ctrl, state: np.ndarray, omega: float, p_l: float, yd1: float,
              yd2: float, e: float, p: float, out: np.ndarray) -> float:
    """Run DCARC (21)-(30) with the fixed (DCARC) or varying (ARC(v)) projection."""
    ts = ctrl.sample_period_s
    leak_damping = ctrl.displacement_m3_per_rad ** 2 / ctrl.leakage_m5_per_ns
    accel = _acceleration(ctrl, state, omega)
    t_meas, t_low, t_high = varying_disturbance_bounds(
        ctrl, state[S_J], state[S_B] - leak_damping, accel, omega, p_l)
    if kind == ARCV:
        lo_t, hi_t = t_low, t_high
    else:
        lo_t, hi_t = ctrl.disturbance_min_nm, ctrl.disturbance_max_nm
    # Adaptation (18) with τ = φ_d·p, φ_d = [−ÿ_d, −ẏ_d, 1] (Theorem 3).
    state[S_J] = adapt(state[S_J], ctrl.gamma_j * -yd2 * p, ctrl.inertia_min_kgm2,
                       ctrl.inertia_max_kgm2, ts)
    state[S_B] = adapt(state[S_B], ctrl.gamma_b * -yd1 * p,
                       ctrl.damping_min_nms_per_rad + leak_damping,
                       ctrl.damping_max_nms_per_rad + leak_damping, ts)
    state[S_T] = adapt(state[S_T], ctrl.gamma_t * p, lo_t, hi_t, ts)
    # (24): model compensation ū_a = −φ_dᵀψ̂ = Ĵ·ÿ_d + B̂·ẏ_d − T̂.
    u_a = state[S_J] * yd2 + state[S_B] * yd1 - state[S_T]
    # (25), (29)-(30): ū_s = −k_s1·p − k_s2·p − h/(2ε)·p.
    gain = ctrl.ks1 + ctrl.ks2
    if ctrl.robust_epsilon_w > 0.0:
        psi_m2 = ((ctrl.inertia_max_kgm2 - ctrl.inertia_min_kgm2) ** 2
                  + (ctrl.damping_max_nms_per_rad - ctrl.damping_min_nms_per_rad) ** 2
                  + (ctrl.disturbance_max_nm - ctrl.disturbance_min_nm) ** 2)
        h = psi_m2 * (yd2 * yd2 + yd1 * yd1 + 1.0) + ctrl.uncertainty_bound_nm ** 2
        gain += h / (2.0 * ctrl.robust_epsilon_w)
    u_s = -gain * p
    u_t = u_a + u_s
    u_raw, k_u = valve_voltage(ctrl, u_t, p_l)
    if ctrl.valve_lag_compensation_s > 0.0:
        u_raw = _valve_lead(ctrl, state, u_raw)
    out[I_J] = state[S_J]
    out[I_B] = state[S_B] - leak_damping
    out[I_T] = state[S_T]
    out[I_TMEAS] = t_meas
    out[I_TLOW] = t_low
    out[I_THIGH] = t_high
    out[I_TPLOW] = lo_t
    out[I_TPHIGH] = hi_t
    out[I_ACC] = accel
    out[I_UA] = u_a
    out[I_US] = u_s
    out[I_UT] = u_t
    out[I_KU] = k_u
    return u_raw


@njit
def _pid_step(ctrl, state: np.ndarray, e: float, e_dot: float, out: np.ndarray) -> float:
    """Run the PID of Section 4, u = −(k_p·e + k_i·∫e + k_d·ė), in volts.

    The derivative uses the measured velocity (ė = θ̇ − ẏ_d), so no difference quotient
    and no derivative kick. Anti-windup by conditional integration: the integral is not
    advanced when that would drive a saturated command further into saturation.
    """
    integral = state[S_INTEGRAL] + ctrl.sample_period_s * e
    u_new = -(ctrl.kp * e + ctrl.ki * integral + ctrl.kd * e_dot)
    u_old = -(ctrl.kp * e + ctrl.ki * state[S_INTEGRAL] + ctrl.kd * e_dot)
    if abs(u_new) <= ctrl.command_limit_v or abs(u_new) < abs(u_old):
        state[S_INTEGRAL] = integral
        u_raw = u_new
    else:
        u_raw = u_old
    for i in (I_J, I_B, I_T, I_TMEAS, I_TLOW, I_THIGH, I_TPLOW, I_TPHIGH, I_ACC, I_UA, I_US,
              I_UT, I_KU):
        out[i] = math.nan
    return u_raw


@njit
def controller_step(kind: int, ctrl, state: np.ndarray, theta: float, omega: float,
                    p_l: float, yd: float, yd1: float, yd2: float,
                    out: np.ndarray) -> float:
    """Run one control step and return the valve voltage (V).

    :param kind: ARCV, DCARC or PID.
    :param ctrl: ``ControllerParams.kernel()``.
    :param state: the controller state array, updated in place.
    :param theta: measured angle θ (rad).
    :param omega: measured velocity θ̇ (rad/s).
    :param p_l: measured load pressure P_L (Pa).
    :param yd: reference y_d (rad); ``yd1``, ``yd2`` its first two derivatives.
    :param out: internals array (:data:`INTERNALS`), written in place.
    :return: u, finite and within ±command_limit_v; 0 V when an input is not finite (the
        state is then left untouched).
    """
    out[I_YD], out[I_YD1], out[I_YD2] = yd, yd1, yd2
    if not _all_finite(theta, omega, p_l, yd, yd1, yd2):
        for i in range(I_E, I_U + 1):
            out[i] = math.nan
        out[I_U] = 0.0
        return 0.0
    # (21): e = x_1 − x_1d, p = ė + k_1·e.
    e = theta - yd
    e_dot = omega - yd1
    p = e_dot + ctrl.k1 * e
    out[I_E] = e
    out[I_P] = p
    # The previous state, kept in registers rather than a copied array (this is the
    # per-sample path), to fall back on if absurd inputs overflow it below.
    saved = (state[0], state[1], state[2], state[3], state[4], state[5], state[6], state[7])
    if kind == PID:
        u_raw = _pid_step(ctrl, state, e, e_dot, out)
    else:
        u_raw = _arc_step(kind, ctrl, state, omega, p_l, yd1, yd2, e, p, out)
    state[S_STARTED] = 1.0
    for i in range(STATE_SIZE):
        if not math.isfinite(state[i]):  # overflow on absurd inputs: keep the last state
            for j in range(STATE_SIZE):
                state[j] = saved[j]
            break
    u = _saturate(ctrl, u_raw)
    out[I_URAW] = u_raw
    out[I_U] = u
    return u


@njit
def controller_step_record(kind: int, ctrl: np.ndarray, state: np.ndarray, theta: float,
                           omega: float, p_l: float, yd: float, yd1: float, yd2: float,
                           out: np.ndarray) -> float:
    """Run :func:`controller_step` with the parameters as a one-record array.

    The per-sample entry of the node (:class:`Controller`): numba types a call's arguments
    on every call, and a named tuple of 32 floats costs it many times what a record array
    costs. The law is the same compiled code, reading the
    same float64 fields, so the result is bit for bit that of :func:`controller_step`.

    :param ctrl: :func:`kernel_record` of the parameters.
    """
    return controller_step(kind, ctrl[0], state, theta, omega, p_l, yd, yd1, yd2, out)


def kernel_record(params: ControllerParams) -> np.ndarray:
    """Return ``params.kernel()`` as a one-record array.

    A plain structured array for numba (a recarray would cost a Python attribute look-up
    in every call's typing); a recarray where the kernels run as Python, whose rows are
    read by attribute.
    """
    values = params.kernel()
    dtype = np.dtype([(name, np.float64) for name in values._fields], align=True)
    record = np.array([tuple(values)], dtype=dtype)
    return record if JIT else record.view(np.recarray)


class Controller:
    """One controller instance: parameters, state and the last internals.

    :param params: validated gains and design model; ``params.controller`` picks the law.
    :param internals: the array the internals are written to (length ``len(INTERNALS)``,
        float64, contiguous), e.g. a view into the caller's state row; None: its own.
    """

    def __init__(self, params: ControllerParams, internals: np.ndarray | None = None) -> None:
        self._params = params
        self._kind = KINDS[params.controller]
        self._kernel = kernel_record(params)
        self.state = initial_controller_state(params)
        self.internals = np.zeros(len(INTERNALS)) if internals is None else internals

    @property
    def params(self) -> ControllerParams:
        """Return the parameters in use."""
        return self._params

    def step(self, theta: float, omega: float, load_pressure_pa: float, yd: float,
             yd_dot: float, yd_ddot: float) -> float:
        """Run one control step; see :func:`controller_step`."""
        return controller_step_record(self._kind, self._kernel, self.state, theta, omega,
                               load_pressure_pa, yd, yd_dot, yd_ddot, self.internals)

    def set_params(self, params: ControllerParams) -> None:
        """Use new gains from the next step on, keeping estimates and filters.

        The estimates are clipped into the new bounds so that (P1) keeps holding.
        """
        if params.controller != self._params.controller:
            raise ValueError('the control law cannot change at run time')
        self._params = params
        self._kernel = kernel_record(params)
        leak = params.leakage_damping_nms_per_rad
        self.state[S_J] = min(max(self.state[S_J], params.inertia_min_kgm2),
                              params.inertia_max_kgm2)
        self.state[S_B] = min(max(self.state[S_B], params.damping_min_nms_per_rad + leak),
                              params.damping_max_nms_per_rad + leak)
        self.state[S_T] = min(max(self.state[S_T], params.disturbance_min_nm),
                              params.disturbance_max_nm)

    def reset(self) -> None:
        """Return estimates, filters and the integrator to their initial values."""
        self.state = initial_controller_state(self._params)

    def internals_dict(self) -> dict[str, float]:
        """Return the last step's internals by name."""
        return dict(zip(INTERNALS, self.internals.tolist()))
