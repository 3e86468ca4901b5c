"""The full-order plant of the paper, equations (1)-(6), and its fixed-step integrator.

State ``x = (θ, θ̇, P_L, x_v)`` with the spool position expressed in volts of command
(``x_v / (K_v·K_vi)``), so that (5) reads ``τ_v·ẋ_v = −x_v + u`` and the flow law (3)/(4)
reads ``Q_L = k_to·x_v·√(P_s − sgn(x_v)·P_L)``. The valve's imperfections (dead band, zero
offset, unequal gains: :func:`valve_opening`) act where the command enters (5); the end stops
(:func:`end_stop_torque`) add a contact torque to (1). With their defaults (an ideal valve, no
stops) both are exact identities, so a run is bit for bit what it is without them.
The plant parameters are the kernel tuple
of :class:`hydraulic_arc.core.params.PlantParams`; the disturbance is the kernel tuple of
:class:`hydraulic_arc.core.params.ScenarioParams`, evaluated at every integrator stage time.
"""

from __future__ import annotations

import math

import numpy as np

from hydraulic_arc.core._jit import njit


@njit
def sign(value: float) -> float:
    """Return sgn(value) with sgn(0) = 0, as in (3)."""
    if value > 0.0:
        return 1.0
    if value < 0.0:
        return -1.0
    return 0.0


@njit
def load_flow(plant, spool_v: float, load_pressure_pa: float) -> float:
    """Return the load flow Q_L (m³/s) of the square-root orifice law (3)/(4).

    ``g = P_s − sgn(x_v)·P_L`` is the pressure drop across the metering edges. When
    |P_L| reaches P_s, g changes sign and the flow reverses through the same edge:
    ``Q_L = k_to·x_v·sgn(g)·√|g|``, continuous in g, instead of a square root of a
    negative number (a guard the paper does not need, as it never gets there).
    """
    g = plant.supply_pressure_pa - sign(spool_v) * load_pressure_pa
    return plant.valve_flow_gain * spool_v * sign(g) * math.sqrt(abs(g))


@njit
def valve_opening(plant, u: float) -> float:
    """Return the spool opening (V) that the command u (V) asks of the valve dynamics (5).

    The spool is centred at the command ``o = valve_offset_v`` and overlaps the ports by
    ``valve_deadband_pos_v`` (a) and ``valve_deadband_neg_v`` (b) of command on either side:
    a command within (o − b, o + a) opens nothing, one beyond moves the spool by the excess,
    and the negative side's opening is scaled by ``valve_gain_neg_ratio`` (r)::

        u > o + a:  u − o − a;    u < o − b:  r·(u − o + b);    else 0.

    With o = a = b = 0 and r = 1 this returns u itself, bit for bit (u − 0 − 0 = u and
    (u − 0 + 0)·1 = u in IEEE arithmetic; inside the band the zero keeps u's sign, so ±0 and
    NaN also come back unchanged).
    """
    edge_pos = plant.valve_offset_v + plant.valve_deadband_pos_v
    edge_neg = plant.valve_offset_v - plant.valve_deadband_neg_v
    if u > edge_pos:
        return u - plant.valve_offset_v - plant.valve_deadband_pos_v
    if u < edge_neg:
        return (u - plant.valve_offset_v + plant.valve_deadband_neg_v) \
            * plant.valve_gain_neg_ratio
    return 0.0 * u


@njit
def end_stop_torque(plant, theta: float, omega: float) -> float:
    """Return the contact torque (N·m) of the end stops on the rotor, added to (1).

    Beyond a stop the contact is a spring-damper, ``−k_s·(θ − θ_stop) − c_s·θ̇``, that only
    pushes the rotor back out (never pulls it in: a unilateral contact, the torque is
    clipped at 0 when the damper would pull on the way out). 0 inside the travel.
    """
    if theta > plant.end_stop_max_rad:
        push = (plant.end_stop_stiffness_nm_per_rad * (theta - plant.end_stop_max_rad)
                + plant.end_stop_damping_nms_per_rad * omega)
        return -push if push > 0.0 else 0.0
    if theta < plant.end_stop_min_rad:
        push = (plant.end_stop_stiffness_nm_per_rad * (plant.end_stop_min_rad - theta)
                - plant.end_stop_damping_nms_per_rad * omega)
        return push if push > 0.0 else 0.0
    return 0.0


@njit
def disturbance_torque(scenario, t: float) -> float:
    """Return the external disturbance T_ed(t) (N·m) of Section 4."""
    return (scenario.disturbance_bias_nm + scenario.disturbance_amplitude_nm
            * math.sin(scenario.disturbance_frequency_rad_s * t
                       + scenario.disturbance_phase_rad))


@njit
def friction_torque(plant, velocity: float) -> float:
    """Return the unmodelled friction f̃(θ̇) of (1) (N·m), a smoothed Coulomb law."""
    if plant.coulomb_friction_nm == 0.0:
        return 0.0
    return -plant.coulomb_friction_nm * math.tanh(velocity / plant.friction_velocity_rad_s)


@njit
def derivative(plant, scenario, t: float, theta: float, omega: float, p_l: float,
               spool_v: float, u: float):
    """Return ẋ of the state-space model (6) at time t with the valve opening u held.

    (1): J·θ̈ = P_L·D_m − B_m·θ̇ + T_ed + f̃ (+ the end stops' contact torque);
    (2): (V_m/4β_e)·Ṗ_L = −D_m·θ̇ − C_tm·P_L + Q_L;  (5): τ_v·ẋ_v = −x_v + u (an ideal
    valve, x_v = u, when τ_v = 0), u being :func:`valve_opening` of the command.
    """
    torque = (p_l * plant.displacement_m3_per_rad
              - plant.viscous_damping_nms_per_rad * omega
              + disturbance_torque(scenario, t) + friction_torque(plant, omega))
    if theta > plant.end_stop_max_rad or theta < plant.end_stop_min_rad:
        # A separate branch so that a run that never reaches a stop adds nothing (not even
        # + 0.0, which would turn a torque of −0.0 into +0.0).
        torque += end_stop_torque(plant, theta, omega)
    flow = load_flow(plant, spool_v, p_l)
    d_p = plant.hydraulic_stiffness_n_per_m5 * (
        -plant.displacement_m3_per_rad * omega - plant.leakage_m5_per_ns * p_l + flow)
    if plant.valve_time_constant_s > 0.0:
        d_spool = (u - spool_v) / plant.valve_time_constant_s
    else:
        d_spool = 0.0
    return omega, torque / plant.inertia_kgm2, d_p, d_spool


@njit
def rk4_hold(plant, scenario, t0: float, x: np.ndarray, u: float, period_s: float,
             substeps: int) -> None:
    """Advance ``x`` in place over one sample with the command held (zero-order hold).

    Classical Runge-Kutta 4 with ``substeps`` equal steps; T_ed and f̃ are evaluated at each
    stage's own time, never held per sample. The held command u becomes the valve opening
    of :func:`valve_opening` (dead band, offset, gains) before it drives (5). With an ideal
    valve (τ_v = 0) the spool follows the held opening, x_v = u, as (7) says.
    """
    u = valve_opening(plant, u)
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


def valve_openings(plant_params, u: np.ndarray) -> np.ndarray:
    """Return :func:`valve_opening` of every command in ``u``, vectorised (for the fits)."""
    u = np.asarray(u, dtype=np.float64)
    o, a, b = (plant_params.valve_offset_v, plant_params.valve_deadband_pos_v,
               plant_params.valve_deadband_neg_v)
    with np.errstate(invalid='ignore'):  # 0·±inf is NaN, as the scalar form gives
        out = 0.0 * u
    pos, neg = u > o + a, u < o - b
    out[pos] = u[pos] - o - a
    out[neg] = (u[neg] - o + b) * plant_params.valve_gain_neg_ratio
    return out


def initial_state(plant_params) -> np.ndarray:
    """Return the initial state vector (θ, θ̇, P_L, x_v) of a PlantParams."""
    return np.array([plant_params.initial_angle_rad, plant_params.initial_velocity_rad_s,
                     plant_params.initial_load_pressure_pa, 0.0])


@njit
def integrate_commands(plant, scenario, x: np.ndarray, commands: np.ndarray, period_s: float,
                       substeps: int, log_x: np.ndarray) -> None:
    """Drive the plant alone with a command sequence: each u_k held over one sample (7).

    The plant's share of a closed-loop run (the same :func:`rk4_hold` steps, the state
    logged as :func:`hydraulic_arc.core.simulation.closed_loop` logs it) with no sensor and
    no controller: ``bench`` measures it as the floor of the offline figures.

    :param x: plant state, advanced in place; ``log_x``: (n, 4), the state before each step.
    """
    for k in range(commands.shape[0]):
        for j in range(4):
            log_x[k, j] = x[j]
        rk4_hold(plant, scenario, k * period_s, x, commands[k], period_s, substeps)
