"""The full-order plant of the paper, equations (1)-(6), and its fixed-step integrator.

State ``x = (θ, θ̇, P_L, x_v)`` with the spool position expressed in volts of command
(``x_v / (K_v·K_vi)``), so that (5) reads ``τ_v·ẋ_v = −x_v + u`` and the flow law (3)/(4)
reads ``Q_L = k_to·x_v·√(P_s − sgn(x_v)·P_L)``. The plant parameters are the kernel tuple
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
    """Return ẋ of the state-space model (6) at time t with command u held.

    (1): J·θ̈ = P_L·D_m − B_m·θ̇ + T_ed + f̃;  (2): (V_m/4β_e)·Ṗ_L = −D_m·θ̇ − C_tm·P_L + Q_L;
    (5): τ_v·ẋ_v = −x_v + u (an ideal valve, x_v = u, when τ_v = 0).
    """
    torque = (p_l * plant.displacement_m3_per_rad
              - plant.viscous_damping_nms_per_rad * omega
              + disturbance_torque(scenario, t) + friction_torque(plant, omega))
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
    stage's own time, never held per sample. With an ideal valve (τ_v = 0) the spool
    follows the held command, x_v = u, as (7) says.
    """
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
