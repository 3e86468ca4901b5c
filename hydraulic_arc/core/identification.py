"""Grey-box identification of the plant (1)-(6) from recorded θ̇, P_L and u.

Two stages, as a commissioning engineer would run them:

1. **Equation error** (:func:`equation_error`): least squares on the mechanical equation
   (1), ``D_m·P_L = J·θ̈ + B_m·θ̇ − T_0``, and on the pressure equation (2) with the valve
   (3)-(5), ``Ṗ_L = K·(−D_m·θ̇ − C_tm·P_L + k_to·x_v·√g)`` with K = 4β_e/V_m and x_v the
   command through the first-order lag τ_v. Derivatives come from a zero-phase Butterworth
   low-pass (``scipy.signal.filtfilt``) applied to both sides, which keeps each equation
   exact for its linear terms; τ_v, the only parameter the pressure equation is nonlinear
   in, is chosen on a log grid by the simulated fit of each grid point's linear solve.
2. **Output error** (:func:`output_error`): ``scipy.optimize.least_squares`` on the
   simulated full model (the package's own RK4 plant, :func:`hydraulic_arc.core.plant.rk4_hold`)
   driven by the recorded command, matching the measured θ̇ and P_L. Parameters are fitted
   as logarithms of their ratio to the start (so all are of order one); standard errors come
   from the Jacobian at the optimum, cov = s²·(JᵀJ)⁻¹ with each channel weighted by the
   inverse of its own residual rms.

D_m and P_s are not identifiable from these signals with the others (only J/D_m, B_m/D_m,
K·D_m, K·C_tm and K·k_to are): they come from the data sheet (the nominal plant file). The
constant torque T_0 (gravity, a spring preload) is fitted as a nuisance and reported as the
scenario's ``disturbance_bias_nm``. θ is not fitted: nothing in (1)-(6) depends on it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from hydraulic_arc.core._jit import njit
from hydraulic_arc.core.params import ConfigError, PlantParams, ScenarioParams
from hydraulic_arc.core.plant import rk4_hold, valve_openings

#: The identified plant parameters (names of ``PlantParams`` / actuator_sim.yaml), in the
#: order of the parameter vector, then the nuisance torque offset.
IDENTIFIED = ('inertia_kgm2', 'viscous_damping_nms_per_rad', 'hydraulic_stiffness_n_per_m5',
              'leakage_m5_per_ns', 'valve_flow_gain', 'valve_time_constant_s')
TORQUE_OFFSET = 'torque_offset_nm'

#: Zero-phase low-pass of the equation-error stage (Hz, order): above the valve and pressure
#: corners (32 Hz and 61 Hz for Section 4's plant), below where the sensor noise dominates.
EE_FILTER_HZ, EE_FILTER_ORDER = 80.0, 4

#: Samples dropped at each end of the filtered signals (filter edge effects), and at the
#: start of each output-error segment (the initial state is itself a noisy measurement).
EDGE_S = 0.1


class IdentificationError(ConfigError):
    """The data cannot determine the parameters: a one-line message that says which, and why."""


@dataclasses.dataclass
class Record:
    """One recorded run: sampled measurements and the command that was sent."""

    t: np.ndarray              #: (n,) sample times (s), uniform
    theta: np.ndarray          #: (n,) measured θ (rad)
    omega: np.ndarray          #: (n,) measured θ̇ (rad/s)
    p_l: np.ndarray            #: (n,) measured P_L (Pa)
    u: np.ndarray              #: (n,) valve command held over [t_k, t_k+1) (V)
    label: str = ''
    scenario: str = ''         #: the scenario the bag says it ran ('' if it does not say)

    @property
    def period_s(self) -> float:
        """Return the sample period (s)."""
        return float(np.median(np.diff(self.t)))

    def split(self, fraction: float) -> tuple['Record', 'Record']:
        """Return the first ``fraction`` of the record and the rest."""
        k = int(round(fraction * self.t.size))
        a = Record(self.t[:k], self.theta[:k], self.omega[:k], self.p_l[:k], self.u[:k],
                   self.label, self.scenario)
        b = Record(self.t[k:], self.theta[k:], self.omega[k:], self.p_l[k:], self.u[k:],
                   self.label, self.scenario)
        return a, b


@dataclasses.dataclass
class Estimate:
    """Identified parameters with their standard errors."""

    values: dict[str, float]          #: by name of :data:`IDENTIFIED`, plus the offset
    standard_errors: dict[str, float]
    method: str
    cost: float = math.nan
    nfev: int = 0
    condition_number: float = math.nan

    def plant(self, nominal: PlantParams) -> PlantParams:
        """Return ``nominal`` with the identified parameters replaced."""
        return nominal.replace(**{k: float(self.values[k]) for k in IDENTIFIED})

    def relative_errors(self) -> dict[str, float]:
        """Return standard error / |value| of each identified parameter."""
        return {k: self.standard_errors[k] / abs(self.values[k]) for k in IDENTIFIED}


def _lowpass(period_s: float):
    from scipy import signal

    nyquist = 0.5 / period_s
    cut = min(EE_FILTER_HZ / nyquist, 0.9)
    return signal.butter(EE_FILTER_ORDER, cut)


def _flow_regressor(x_v: np.ndarray, p_l: np.ndarray, supply_pa: float) -> np.ndarray:
    """Return x_v·sgn(g)·√|g|, g = P_s − sgn(x_v)·P_L: the flow law (3)/(4) over k_to."""
    g = supply_pa - np.sign(x_v) * p_l
    return x_v * np.sign(g) * np.sqrt(np.abs(g))


def valve_lag(u: np.ndarray, tau_s: float, period_s: float) -> np.ndarray:
    """Return the spool x_v (V) of (5) at the sample instants, u held per sample (exact)."""
    from scipy import signal

    if tau_s <= 0.0:
        return u.copy()
    a = math.exp(-period_s / tau_s)
    x, _ = signal.lfilter([0.0, 1.0 - a], [1.0, -a], u, zi=[a * u[0]])
    return x


def equation_error(records: Sequence[Record], nominal: PlantParams) -> Estimate:
    """Return the equation-error estimate (the start of :func:`output_error`).

    :param records: the training data.
    :param nominal: gives D_m and P_s (known) and the search range of τ_v (1/10 to 10 times).
    :raises IdentificationError: when a regression is rank-deficient (no excitation).
    """
    from scipy import signal

    d_m, p_s = nominal.displacement_m3_per_rad, nominal.supply_pressure_pa
    mech_x, mech_y, filt = [], [], []
    for rec in records:
        ts = rec.period_s
        b, a = _lowpass(ts)
        edge = int(EDGE_S / ts)
        if rec.t.size < 2 * edge + 50:
            raise IdentificationError(f'{rec.label or "record"}: {rec.t.size} samples are too '
                                      'few to identify from')
        keep = slice(edge, rec.t.size - edge)
        w_f = signal.filtfilt(b, a, rec.omega)
        p_f = signal.filtfilt(b, a, rec.p_l)
        dw_f = np.gradient(w_f, ts)
        dp_f = np.gradient(p_f, ts)
        mech_x.append(np.column_stack([dw_f, w_f, -np.ones_like(w_f)])[keep])
        mech_y.append(d_m * p_f[keep])
        filt.append((rec, b, a, keep, w_f, p_f, dp_f, ts))
    xm = np.vstack(mech_x)
    ym = np.concatenate(mech_y)
    _require_excitation(xm[:, :2], ('inertia_kgm2', 'viscous_damping_nms_per_rad'),
                        'the mechanical equation (1)')
    j, b_m, t0 = _lstsq(xm, ym)

    def pressure_fit(tau: float):
        xs, ys = [], []
        for rec, b, a, keep, w_f, p_f, dp_f, ts in filt:
            # The plant file's valve dead band and offset (none by default: x_v is then u).
            x_v = valve_lag(valve_openings(nominal, rec.u), tau, ts)
            q_f = signal.filtfilt(b, a, _flow_regressor(x_v, rec.p_l, p_s))
            xs.append(np.column_stack([-d_m * w_f, -p_f, q_f])[keep])
            ys.append(dp_f[keep])
        x, y = np.vstack(xs), np.concatenate(ys)
        coef = _lstsq(x, y)
        return coef, float(np.sum((y - x @ coef) ** 2)), x

    tau0 = max(nominal.valve_time_constant_s, 1e-3)
    _, _, xp = pressure_fit(tau0)
    _require_excitation(xp, ('hydraulic_stiffness_n_per_m5', 'leakage_m5_per_ns',
                             'valve_flow_gain'), 'the pressure equation (2)')
    # The cost is not unimodal in τ_v: K and τ_v trade against each other at the top of the
    # band, and with sensor noise the equation-error minimum can sit in the wrong basin.
    # So every τ_v of a log grid over two decades gets its linear solve, and the one whose
    # simulated response fits the measurements best (the output-error cost) is the start.
    best, best_cost = None, math.inf
    for tau in np.exp(np.linspace(math.log(tau0 / 10), math.log(tau0 * 10), 33)):
        (k_h, k_c, k_q), _, _ = pressure_fit(tau)
        values = {'inertia_kgm2': j, 'viscous_damping_nms_per_rad': b_m,
                  'hydraulic_stiffness_n_per_m5': k_h, 'leakage_m5_per_ns': k_c / k_h,
                  'valve_flow_gain': k_q / k_h, 'valve_time_constant_s': tau,
                  TORQUE_OFFSET: -t0}
        if not all(math.isfinite(values[k]) and values[k] > 0 for k in IDENTIFIED):
            continue
        cost = simulation_cost(records, nominal, values)
        if cost < best_cost:
            best, best_cost = values, cost
    if best is None:
        (k_h, k_c, k_q), _, _ = pressure_fit(tau0)
        shown = {'hydraulic_stiffness_n_per_m5': k_h, 'leakage_m5_per_ns': k_c,
                 'valve_flow_gain': k_q}
        bad = [k for k, v in shown.items() if not v > 0] or list(shown)
        raise IdentificationError(
            f"cannot determine {', '.join(bad)}: the pressure equation (2) gives non-physical "
            'values for every valve time constant tried (the data do not excite them)')
    values = best
    values = {k: float(v) for k, v in values.items()}
    return Estimate(values, {k: math.nan for k in values}, 'equation_error')


def _lstsq(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Return the least-squares solution of x·c = y with the columns scaled to unit rms.

    The regressors differ by ten orders of magnitude (D_m·θ̇ in m³/s against P_L in Pa):
    unscaled, lstsq's singular-value cut-off silently drops the small column.
    """
    scale = np.sqrt(np.mean(x ** 2, axis=0))
    scale = np.where(scale > 0.0, scale, 1.0)
    coef, *_ = np.linalg.lstsq(x / scale, y, rcond=None)
    return coef / scale


def _require_excitation(columns: np.ndarray, names: Sequence[str], where: str) -> None:
    """Raise IdentificationError when the regressors of ``names`` are (nearly) collinear.

    Each column is scaled to unit rms; a singular value below 1e-6 of the largest (a
    condition number above 1e6) means the data cannot separate them.
    """
    rms = np.sqrt(np.mean(columns ** 2, axis=0))
    dead = [n for n, r in zip(names, rms) if not r > 0.0]
    if dead:
        which = 'its regressor is' if len(dead) == 1 else 'their regressors are'
        raise IdentificationError(f"cannot determine {', '.join(dead)}: {which} zero in "
                                  f'{where} (no excitation)')
    sv = np.linalg.svd(columns / rms, compute_uv=False)
    cond = sv[0] / sv[-1] if sv[-1] > 0 else math.inf
    if cond > 1e6:
        raise IdentificationError(f"cannot determine {', '.join(names)}: the regressors of "
                                  f'{where} are collinear (condition number {cond:.3g})')


@njit
def _simulate_open_loop(plant, scenario, x0: np.ndarray, u: np.ndarray, period_s: float,
                        substeps: int, out: np.ndarray) -> None:
    """Integrate the plant (1)-(6) driven by the recorded command; log θ̇, P_L per sample."""
    x = x0.copy()
    for k in range(u.shape[0]):
        out[k, 0] = x[1]
        out[k, 1] = x[2]
        rk4_hold(plant[0], scenario[0], k * period_s, x, u[k], period_s, substeps)


def simulate_record(plant: PlantParams, torque_offset_nm: float, record: Record,
                    substeps: int = 1) -> np.ndarray:
    """Return the (n, 2) simulated θ̇, P_L of ``plant`` driven by ``record.u``.

    The state starts at the record's first measurements, the spool at the opening of the first
    command (:func:`~hydraulic_arc.core.plant.valve_opening`).
    """
    from hydraulic_arc.core.batch import kernel_records

    scenario = ScenarioParams(disturbance_amplitude_nm=0.0, disturbance_bias_nm=0.0).replace(
        disturbance_bias_nm=float(torque_offset_nm))
    x0 = np.array([record.theta[0], record.omega[0], record.p_l[0],
                   float(valve_openings(plant, record.u[:1])[0])])
    out = np.empty((record.u.size, 2))
    _simulate_open_loop(kernel_records([plant]), kernel_records([scenario]), x0,
                        np.ascontiguousarray(record.u, dtype=np.float64), record.period_s,
                        substeps, out)
    return out


def _weights(records: Sequence[Record]) -> np.ndarray:
    """Return the residual weights of θ̇ and P_L: the inverse of each signal's spread."""
    omega = np.concatenate([r.omega for r in records])
    p_l = np.concatenate([r.p_l for r in records])
    return np.array([1.0 / max(float(np.std(omega)), 1e-12),
                     1.0 / max(float(np.std(p_l)), 1e-12)])


def simulation_cost(records: Sequence[Record], nominal: PlantParams,
                    values: dict[str, float], substeps: int = 1) -> float:
    """Return the weighted output-error sum of squares of a parameter set (inf if invalid)."""
    try:
        plant = nominal.replace(**{k: float(values[k]) for k in IDENTIFIED})
    except ConfigError:
        return math.inf
    w = _weights(records)
    total = 0.0
    for rec in records:
        e = int(EDGE_S / rec.period_s)
        sim = simulate_record(plant, values[TORQUE_OFFSET], rec, substeps)[e:]
        r = (sim - np.column_stack([rec.omega, rec.p_l])[e:]) * w
        total += float(np.sum(r ** 2))
    return total if math.isfinite(total) else math.inf


def _offset_scale(records: Sequence[Record], nominal: PlantParams) -> float:
    """Return a torque scale (N·m) for the offset parameter: D_m times the rms of P_L."""
    p = np.concatenate([r.p_l for r in records])
    return max(nominal.displacement_m3_per_rad * float(np.sqrt(np.mean(p ** 2))), 1.0)


def output_error(records: Sequence[Record], nominal: PlantParams, start: Estimate,
                 substeps: int = 1) -> Estimate:
    """Refine ``start`` by output error on the full model; return it with standard errors.

    :param records: the training data.
    :param nominal: gives the parameters not identified (D_m, P_s, friction …).
    :param start: the equation-error estimate.
    :param substeps: RK4 substeps per sample of the fitting simulation (1 is within the
        noise at 0.2 ms; the check against 2 is in the tests).
    """
    from scipy import optimize

    p0 = np.array([start.values[k] for k in IDENTIFIED])
    t_scale = _offset_scale(records, nominal)
    edge = [int(EDGE_S / r.period_s) for r in records]
    meas = [np.column_stack([r.omega, r.p_l])[e:] for r, e in zip(records, edge)]
    weights = _weights(records)

    def model(x: np.ndarray) -> tuple[PlantParams, float]:
        values = p0 * np.exp(x[:-1])
        plant = nominal.replace(**{k: float(v) for k, v in zip(IDENTIFIED, values)})
        return plant, float(x[-1] * t_scale)

    def residuals(x: np.ndarray, w: np.ndarray) -> np.ndarray:
        try:
            plant, offset = model(x)
        except ConfigError:  # a trial step outside the parameters' ranges
            return np.full(sum(m.size for m in meas), 1e3)
        parts = []
        for rec, e, m in zip(records, edge, meas):
            sim = simulate_record(plant, offset, rec, substeps)[e:]
            r = (sim - m) * w
            parts.append(np.where(np.isfinite(r), r, 1e3).ravel())
        return np.concatenate(parts)

    x0 = np.zeros(len(IDENTIFIED) + 1)
    x0[-1] = start.values[TORQUE_OFFSET] / t_scale
    fit = optimize.least_squares(residuals, x0, args=(weights,), method='trf',
                                 x_scale=1.0, diff_step=1e-6, xtol=1e-10, ftol=1e-10)
    # Re-weight each channel by its own residual rms, so that s² = 1 per channel, then the
    # covariance from the Jacobian at the optimum.
    r = fit.fun.reshape(-1, 2)
    rms = np.sqrt(np.mean(r ** 2, axis=0))
    jac = (fit.jac.reshape(-1, 2, fit.x.size) / rms[None, :, None]).reshape(-1, fit.x.size)
    jtj = jac.T @ jac
    sv = np.linalg.svd(jac / np.maximum(np.linalg.norm(jac, axis=0), 1e-300),
                       compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    try:
        cov = np.linalg.inv(jtj)
        se_x = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se_x = np.full(fit.x.size, math.inf)
    plant, offset = model(fit.x)
    values = {k: float(getattr(plant, k)) for k in IDENTIFIED}
    values[TORQUE_OFFSET] = offset
    errors = {k: float(values[k] * se) for k, se in zip(IDENTIFIED, se_x[:-1])}
    errors[TORQUE_OFFSET] = float(se_x[-1] * t_scale)
    return Estimate(values, errors, 'output_error', float(fit.cost), int(fit.nfev), cond)


#: Δχ² below which the fit with the two lags swapped counts as equally good (5σ).
SWAP_DCHI2 = 25.0


def check_lag_swap(records: Sequence[Record], nominal: PlantParams, estimate: Estimate,
                   substeps: int = 1) -> tuple[Estimate, dict[str, float]]:
    """Refit from the estimate with τ_v and V_m/(4β_e·C_tm) swapped; keep the better fit.

    The valve (5) and the pressure equation (2) are two first-order lags in series, and a
    series of two lags is the same transfer function whichever comes first: swapping
    τ_v ↔ 1/(K·C_tm), K = 4β_e/V_m (so K' = 1/(C_tm·τ_v)), leaves the linear response
    unchanged. Only the velocity coupling −D_m·θ̇ and the flow law's √g tell them apart.
    An excitation that does (``excite`` does, measured) brings the swapped start back to
    the same optimum; one that does not (the open-loop valve PRBS alone, measured) leaves
    two optima whose costs differ by a few units of χ².

    :return: the better estimate, and ``{'swapped_delta_chi2', 'swapped_stiffness',
        'swapped_time_constant_s'}`` (Δχ² of the swapped optimum over the kept one).
    :raises IdentificationError: when the two optima differ and neither is better by
        :data:`SWAP_DCHI2`.
    """
    values = dict(estimate.values)
    k, c, tau = (values['hydraulic_stiffness_n_per_m5'], values['leakage_m5_per_ns'],
                 values['valve_time_constant_s'])
    values['valve_time_constant_s'] = 1.0 / (k * c)
    values['hydraulic_stiffness_n_per_m5'] = 1.0 / (c * tau)
    other = output_error(records, nominal, Estimate(values, {}, 'swapped start'), substeps)
    m = sum(2 * (r.t.size - int(EDGE_S / r.period_s)) for r in records)
    best, alt = (estimate, other) if estimate.cost <= other.cost else (other, estimate)
    dchi2 = m * (alt.cost - best.cost) / max(best.cost, 1e-300)
    same = abs(alt.values['hydraulic_stiffness_n_per_m5']
               / best.values['hydraulic_stiffness_n_per_m5'] - 1.0) < 0.01
    info = {'swapped_delta_chi2': 0.0 if same else float(dchi2),
            'swapped_stiffness_n_per_m5': alt.values['hydraulic_stiffness_n_per_m5'],
            'swapped_time_constant_s': alt.values['valve_time_constant_s']}
    if not same and dchi2 < SWAP_DCHI2:
        raise IdentificationError(
            'cannot determine hydraulic_stiffness_n_per_m5 and valve_time_constant_s apart: '
            f"the fit with the two lags swapped ({best.values['valve_time_constant_s']:.3g} s "
            f"/ {alt.values['valve_time_constant_s']:.3g} s) is as good (Δχ² = {dchi2:.2g} "
            f'< {SWAP_DCHI2:g}); excite with the closed-loop multisine (scenario excite)')
    return best, info


def nrmse(measured: np.ndarray, predicted: np.ndarray) -> float:
    """Return rms(measured − predicted) / std(measured): 0 is a perfect fit, 1 the mean."""
    spread = float(np.std(measured))
    if spread == 0.0:
        return math.inf
    return float(np.sqrt(np.mean((measured - predicted) ** 2)) / spread)


def check_determined(estimate: Estimate, max_relative_se: float) -> None:
    """Raise IdentificationError naming every parameter whose relative standard error is
    above ``max_relative_se`` (or not finite): the data do not determine it."""
    rel = estimate.relative_errors()
    bad = [k for k in IDENTIFIED if not rel[k] <= max_relative_se]
    if bad:
        detail = ', '.join(f'{k} (relative standard error {rel[k]:.3g})' for k in bad)
        raise IdentificationError(
            f'too little excitation: cannot determine {detail} above the limit '
            f'{max_relative_se:g}; condition number {estimate.condition_number:.3g}')


#: Margin of the controller bounds Ω_ψ around an estimate p̂ with standard error σ:
#: [p̂ − m, p̂ + m], m = CI_SIGMAS·σ + DRIFT_FRACTION·p̂. The 3σ part covers the statistical
#: error; the 20 % part what the record cannot see: temperature and wear (leakage, damping),
#: a payload change, and the model error of the simplification (7)-(11).
CI_SIGMAS, DRIFT_FRACTION = 3.0, 0.2


def bounds(value: float, standard_error: float) -> tuple[float, float]:
    """Return (low, high) of Ω_ψ for one parameter (see :data:`CI_SIGMAS`)."""
    m = CI_SIGMAS * standard_error + DRIFT_FRACTION * abs(value)
    return value - m, value + m


#: The valve's null (:func:`valve_null`): names of ``PlantParams`` / actuator_sim.yaml.
VALVE_NULL = ('valve_offset_v', 'valve_deadband_pos_v', 'valve_deadband_neg_v',
              'valve_gain_neg_ratio')
#: Zero-phase low-pass of the null fit (Hz, order): the sweep is slow (1 V/s); 20 Hz keeps
#: the spool lag's and the pressure's transients in and most of the sensor noise out.
NULL_FILTER_HZ, NULL_FILTER_ORDER = 20.0, 4
#: Least share of the fitted samples that must lie beyond each edge for the null to count as
#: excited.
NULL_MIN_SHARE = 0.02
#: Least flow gain, over the plant file's k_to, of an opening the fit calls open (below it
#: the "opening" is the sensor noise: the sweep stayed inside the band).
NULL_MIN_FLOW_GAIN = 0.2
#: Largest 95 % half-width (V) of an edge for the null to count as determined.
NULL_MAX_CI_V = 0.05


@dataclasses.dataclass
class ValveNull:
    """The valve's null from a sweep across it (:func:`valve_null`).

    What the flow sees is the two edges of the dead band, e₊ = o + a and e₋ = o − b (where
    the opening starts on either side), the negative side's gain ratio r, and a flow-gain
    correction s (the measured flow gain over the plant file's k_to); the offset o and the two
    overlaps a, b are three numbers for two edges and are split by ``offset_v``: given (a
    data sheet's null, a spool-position measurement), or else the centre of the band.
    """

    edge_pos_v: float
    edge_neg_v: float
    gain_neg_ratio: float
    flow_gain_ratio: float
    ci95: dict[str, float]            #: 95 % half-widths of the four, by the names above
    residual_rms: float               #: rms of the flow residual over rms of the flow
    samples: int
    offset_v: float
    offset_source: str                #: 'given' or 'band centre'

    def parameters(self) -> dict[str, float]:
        """Return the plant's valve parameters (names of :data:`VALVE_NULL`)."""
        return {'valve_offset_v': self.offset_v,
                'valve_deadband_pos_v': max(self.edge_pos_v - self.offset_v, 0.0),
                'valve_deadband_neg_v': max(self.offset_v - self.edge_neg_v, 0.0),
                'valve_gain_neg_ratio': self.gain_neg_ratio}


def measured_flow(rec: Record, plant: PlantParams, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Return the load flow Q_L (m³/s) that (2) gives from the measured θ̇ and P_L, filtered.

    ``Q_L = Ṗ_L/K + D_m·θ̇ + C_tm·P_L`` with K = 4β_e/V_m: the flow that moved the rotor,
    compressed the oil or leaked across, whatever moved or did not move. This is what tells a
    dead band (no flow: P_L does not rise) from friction (flow into the chambers: P_L rises
    until the rotor breaks away).
    """
    from scipy import signal

    ts = rec.period_s
    w_f = signal.filtfilt(b, a, rec.omega)
    p_f = signal.filtfilt(b, a, rec.p_l)
    return (np.gradient(p_f, ts) / plant.hydraulic_stiffness_n_per_m5
            + plant.displacement_m3_per_rad * w_f + plant.leakage_m5_per_ns * p_f)


def valve_null(records: Sequence[Record], plant: PlantParams,
               offset_v: float | None = None) -> ValveNull:
    """Estimate the valve's dead band edges (and offset) from sweeps across null.

    The flow of (2), :func:`measured_flow`, against the flow law (3)/(4) driven by the
    command through the dead band and the lag (5),
    ``Q_L = s·k_to·x_v·sgn(g)·√|g|``, x_v = lag(opening(u; e₊, e₋, r)), both sides through
    the same zero-phase low-pass; least squares on (e₊, e₋, r, s) with K, C_tm, D_m, k_to
    and τ_v from ``plant`` (identified, or the data sheet's). The standard errors come from
    the Jacobian with the residual variance, counted over the independent samples of the
    filtered residual (2·f_c per second, not every sample: the residual is correlated).

    :param offset_v: the known offset that splits the edges into (o, a, b); None: the
        band's centre.
    :raises IdentificationError: when the sweeps do not reach beyond both edges, or the
        edges are not determined to :data:`NULL_MAX_CI_V`.
    """
    from scipy import optimize, signal

    if not records:
        raise IdentificationError('no sweep across the valve null (scenario excite_null)')
    parts = []
    for rec in records:
        ts = rec.period_s
        nyquist = 0.5 / ts
        b, a = signal.butter(NULL_FILTER_ORDER, min(NULL_FILTER_HZ / nyquist, 0.9))
        edge = int(EDGE_S / ts)
        if rec.t.size < 2 * edge + 50:
            raise IdentificationError(f'{rec.label or "record"}: too few samples for the '
                                      'valve null')
        parts.append((rec, b, a, slice(edge, rec.t.size - edge), measured_flow(rec, plant, b, a)))
    q_all = np.concatenate([q[keep] for _, _, _, keep, q in parts])
    q_scale = float(np.sqrt(np.mean(q_all ** 2)))
    if not q_scale > 0.0:
        raise IdentificationError('cannot determine the valve null: no flow at all (the sweep '
                                  'never opens the valve: widen valve_amplitude_v)')
    amplitude = max(float(max(np.max(np.abs(r.u)) for r, *_ in parts)), 1e-6)

    def model(x: np.ndarray) -> list[np.ndarray]:
        e_pos, e_neg, r, sg = x
        trial = plant.replace(valve_offset_v=0.0, valve_deadband_pos_v=0.0,
                              valve_deadband_neg_v=0.0, valve_gain_neg_ratio=1.0)
        out = []
        for rec, b, a, keep, _ in parts:
            u = rec.u
            opening = np.where(u > e_pos, u - e_pos, np.where(u < e_neg, r * (u - e_neg), 0.0))
            x_v = valve_lag(opening, plant.valve_time_constant_s, rec.period_s)
            q = sg * trial.valve_flow_gain * _flow_regressor(x_v, rec.p_l,
                                                             plant.supply_pressure_pa)
            out.append(signal.filtfilt(b, a, q))
        return out

    def residuals(x: np.ndarray) -> np.ndarray:
        return np.concatenate([(m[keep] - q[keep]) / q_scale
                               for m, (_, _, _, keep, q) in zip(model(x), parts)])

    # Start: a band of a quarter of the sweep on either side of 0, equal gains.
    x0 = np.array([0.25 * amplitude, -0.25 * amplitude, 1.0, 1.0])
    fit = optimize.least_squares(residuals, x0, method='trf', x_scale=np.array(
        [0.1 * amplitude, 0.1 * amplitude, 0.1, 0.1]), xtol=1e-12, ftol=1e-12)
    e_pos, e_neg, r, sg = (float(v) for v in fit.x)
    u_all = np.concatenate([rec.u[keep] for rec, _, _, keep, _ in parts])
    # A band of zero width (no dead band: friction alone, say) is an answer; a side the
    # sweep never opens is not.
    shares = {'beyond the positive edge': float(np.mean(u_all > e_pos)),
              'beyond the negative edge': float(np.mean(u_all < e_neg))}
    short = [k for k, v in shares.items() if not v >= NULL_MIN_SHARE]
    if not sg > NULL_MIN_FLOW_GAIN:  # the opening the fit found carries (almost) no flow
        short = list(shares)
    if short:
        raise IdentificationError(
            'cannot determine the valve null: too few commands '
            f"{', '.join(short) or 'on both sides'} (a sweep across null wider than the dead "
            'band is needed: scenario excite_null, valve_amplitude_v)')
    n = fit.fun.size
    duration = sum((keep.stop - keep.start) * rec.period_s for rec, _, _, keep, _ in parts)
    n_eff = max(min(n, 2.0 * NULL_FILTER_HZ * duration), 5.0)
    s2 = float(np.sum(fit.fun ** 2)) / max(n_eff - fit.x.size, 1.0)
    jac = fit.jac * math.sqrt(n_eff / n)
    try:
        with np.errstate(all='ignore'):  # a singular fit gives inf or NaN: undetermined
            cov = s2 * np.linalg.inv(jac.T @ jac)
            se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(4, math.inf)
    names = ('edge_pos_v', 'edge_neg_v', 'gain_neg_ratio', 'flow_gain_ratio')
    ci = {k: float(1.96 * v) for k, v in zip(names, se)}
    if not (ci['edge_pos_v'] <= NULL_MAX_CI_V and ci['edge_neg_v'] <= NULL_MAX_CI_V):
        raise IdentificationError(
            'cannot determine the valve null: the dead band edges are uncertain by '
            f"±{ci['edge_pos_v']:.3g} V / ±{ci['edge_neg_v']:.3g} V (95 %), above "
            f'{NULL_MAX_CI_V:g} V')
    if e_pos < e_neg:  # overlapping edges within their error: no band, at their mean
        e_pos = e_neg = 0.5 * (e_pos + e_neg)
    if offset_v is None:
        offset, source = 0.5 * (e_pos + e_neg), 'band centre'
    else:
        offset, source = float(offset_v), 'given'
    return ValveNull(e_pos, e_neg, r, sg, ci,
                     float(np.sqrt(np.mean(fit.fun ** 2))), int(n), offset, source)


__all__ = ['IDENTIFIED', 'TORQUE_OFFSET', 'IdentificationError', 'Record', 'Estimate',
           'equation_error', 'output_error', 'simulate_record', 'valve_lag', 'nrmse',
           'check_determined', 'check_lag_swap', 'bounds', 'CI_SIGMAS', 'DRIFT_FRACTION',
           'SWAP_DCHI2', 'VALVE_NULL', 'ValveNull', 'valve_null', 'measured_flow']
