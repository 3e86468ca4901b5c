"""The simplified design model (7)-(14) the controllers are built on.

With an ideal valve (7) and negligible pressure dynamics (9)-(10), the load obeys (11):
``J·θ̈ = (D_m/C_sl)·K_u·u − (B_m + D_m²/C_sl)·θ̇ + T_ed``, a relative-degree-one system.
The controllers work with the torque-level command ``u_T = (D_m/C_sl)·K_u·u`` (N·m) and
turn it into the valve voltage with :func:`valve_voltage`, which is the scaling (12)
``u = ū/K_u`` with ``ū = S_c·u_T``, ``S_c = C_sl/D_m``.
"""

from __future__ import annotations

import math

from hydraulic_arc.core._jit import njit


@njit
def pressure_drop(ctrl, load_pressure_pa: float, command_sign: float) -> float:
    """Return the guarded g(P_L, u) = P_s − sgn(u)·P_L of (4) and (11) (Pa).

    g is kept at or above ``min_pressure_margin·P_s``: near |P_L| = P_s the square root in
    K_u would go to zero and the inverse (12) would ask for an unbounded voltage.
    """
    g = ctrl.supply_pressure_pa - command_sign * load_pressure_pa
    return max(g, ctrl.min_pressure_margin * ctrl.supply_pressure_pa)


@njit
def flow_gain(ctrl, load_pressure_pa: float, command_sign: float) -> float:
    """Return the voltage-flow gain K_u = k_to·√g(P_L, u) of (11) (m³/(s·V)).

    The paper prints K_u = K_to·g(P_L, u); k_to's unit (m⁴/(s·V·√N)) and (4) show the
    square root is meant, and that is what this computes, from the measured P_L.
    """
    return ctrl.valve_flow_gain * math.sqrt(pressure_drop(ctrl, load_pressure_pa,
                                                          command_sign))


@njit
def valve_voltage(ctrl, torque_command_nm: float, load_pressure_pa: float):
    """Return (u, K_u): the valve voltage that produces ``torque_command_nm`` in (11).

    u = u_T·C_sl/(D_m·K_u), with sgn(u) = sgn(u_T) since C_sl/(D_m·K_u) > 0, which fixes
    the branch of g(P_L, u) before u is known.
    """
    if torque_command_nm > 0.0:
        s = 1.0
    elif torque_command_nm < 0.0:
        s = -1.0
    else:
        s = 0.0
    k_u = flow_gain(ctrl, load_pressure_pa, s)
    u = torque_command_nm * ctrl.leakage_m5_per_ns / (ctrl.displacement_m3_per_rad * k_u)
    return u, k_u


def scaled_parameters(inertia_kgm2: float, damping_nms_per_rad: float,
                      disturbance_nm: float, displacement_m3_per_rad: float,
                      leakage_m5_per_ns: float) -> tuple[float, float, float]:
    """Return ψ = (J̄_m, B̄_m, T̄_ed) of the paper's scaled coordinates (12)-(13).

    J̄_m = S_c·J_m, B̄_m = D_m + S_c·B_m, T̄_ed = S_c·T_ed with S_c = C_sl/D_m. The
    controllers adapt the unscaled, physical ψ instead (see docs/departures.md);
    this function documents and tests the relation between the two.
    """
    s_c = leakage_m5_per_ns / displacement_m3_per_rad
    return (s_c * inertia_kgm2, displacement_m3_per_rad + s_c * damping_nms_per_rad,
            s_c * disturbance_nm)


def pressure_time_constant_s(plant) -> float:
    """Return V_m/(4·β_e·C_sl) of (9), the lag the simplification (10) neglects (s).

    (9) asks for it to be below a small σ such as 0.01 s; Section 4's values give 2.6 ms.

    :param plant: a :class:`hydraulic_arc.core.params.PlantParams`.
    """
    return 1.0 / (plant.hydraulic_stiffness_n_per_m5 * plant.leakage_m5_per_ns)
