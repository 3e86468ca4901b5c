"""Batch simulation: many closed-loop runs at once, one compiled parallel kernel.

Each run has its own true plant, scenario (disturbance) and sensor chain; all runs share one
controller design (the nominal model, which is what a robustness study asks for). The runs
are spread over the cores by numba's ``prange``; each run calls the very kernels of
:func:`hydraulic_arc.core.simulation.closed_loop`
(:func:`~hydraulic_arc.core.simulation.measure`,
:func:`~hydraulic_arc.core.controllers.controller_step`,
:func:`~hydraulic_arc.core.plant.rk4_hold`) in the same order, so a run of the batch is bit-for-bit the run :func:`simulate` gives.

Per-run parameters travel as numpy record arrays whose fields are those of the kernel
tuples (``PlantParams.kernel()`` …): the kernels read ``plant.inertia_kgm2`` from a record
exactly as from a named tuple. Nothing is logged per sample; each run reduces to the
summary of :data:`SUMMARY_FIELDS` (the metrics of :mod:`hydraulic_arc.core.metrics`), so 1,000
runs × 50,000 samples need kilobytes, not gigabytes. Full traces of chosen runs (the worst
ones) come from re-running them singly with :func:`hydraulic_arc.core.simulation.simulate`.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
from typing import Any, Callable, Sequence

import numpy as np

from hydraulic_arc.core import _jit
from hydraulic_arc.core._jit import njit, prange
from hydraulic_arc.core.controllers import (I_B, I_J, I_T, I_THIGH, I_TLOW, I_TPHIGH,
                                            I_TPLOW, I_U, INTERNALS,
                                       KINDS, controller_step, initial_controller_state)
from hydraulic_arc.core.params import ControllerParams, PlantParams, ScenarioParams, SensorParams
from hydraulic_arc.core.plant import disturbance_torque, initial_state, rk4_hold
from hydraulic_arc.core.simulation import (DEFAULT_SUBSTEPS, measure, sensor_noise,
                                           sensor_noise_stds)
from hydraulic_arc.core.trajectories import Initialised, Sine, sample_times, scenario_trajectory

#: Per-run summary, in the order of the kernel's output columns. Units: rad, V, N·m.
SUMMARY_FIELDS = (
    'max_abs_error_rad', 'rms_error_rad', 'max_abs_error_after_1s_rad',
    'time_of_max_abs_error_after_1s_s', 'max_abs_command_v', 'command_saturated_fraction',
    'estimate_in_bounds_fraction', 'T_estimate_rms_error_nm', 'estimate_clipped_fraction',
    'disturbance_in_band_fraction', 'oscillation_rms_last_2s_rad', 'J_final', 'B_final',
    'T_final')
(M_MAX_E, M_RMS_E, M_MAX_E_AFTER, M_T_MAX_E, M_MAX_U, M_SAT, M_IN_BAND, M_T_RMS, M_CLIPPED,
 M_DIST_IN_BAND, M_OSC, M_J, M_B, M_T) = range(len(SUMMARY_FIELDS))

#: Corner of the 4th-order Butterworth high-pass that ``oscillation_rms_last_2s_rad``
#: applies to the true error: above the disturbances of the Monte Carlo set (≤ 9.6 Hz,
#: passed at ≤ 5 %), below the 25–30 Hz limit cycle of docs/paper.md, "A robust ARC(v)".
OSCILLATION_HIGHPASS_HZ = 20.0
#: Length of the tail over which the oscillation is measured (s).
OSCILLATION_TAIL_S = 2.0

_N_INTERNALS = len(INTERNALS)

#: Disturbance fields of a scenario; the reference does not depend on them.
_DISTURBANCE_FIELDS = ('disturbance_amplitude_nm', 'disturbance_frequency_rad_s',
                       'disturbance_phase_rad', 'disturbance_bias_nm')


@njit
def run_summary(kind: int, ctrl, plant, scenario, sensor, x: np.ndarray,
                cstate: np.ndarray, reference: np.ndarray, correction: np.ndarray,
                noise: np.ndarray, substeps: int, first_after: int, saturation_v: float,
                osc_sos: np.ndarray, out: np.ndarray) -> None:
    """Run one closed loop as :func:`~hydraulic_arc.core.simulation.closed_loop` does; summarise.

    :param reference: (5, n): y_d, ẏ_d, ÿ_d, then τ and e^(−λτ) of (23)'s start-up
        correction (rows 3 and 4 are read only when ``correction[0]`` is 1).
    :param correction: (7,): a flag, then A, B, C, λ, 2C, 2λ of
        :class:`~hydraulic_arc.core.trajectories.Initialised`. With the flag set, the rows
        0–2 are the shared base trajectory and each sample's reference is the base plus
        the run's own correction δ, computed here with the very operations, in the very
        order, of ``Initialised.sample_many`` (so the floats are those of the table
        :func:`~hydraulic_arc.core.simulation.simulate` builds); with it clear, rows 0–2
        are the run's whole reference table.

    :param first_after: index of the first sample at or after 1 s (``n`` when none).
    :param saturation_v: |u| at or above which a sample counts as saturated.
    :param osc_sos: second-order sections (scipy's layout) of the oscillation high-pass.
    :param out: the (len(SUMMARY_FIELDS),) summary, written in place; fields that do not
        apply (no sample after 1 s, no T_ed estimate for PID) are NaN.
    """
    ts = ctrl.sample_period_s
    n = reference.shape[1]
    first_tail = max(0, n - int(round(OSCILLATION_TAIL_S / ts)))
    sections = osc_sos.shape[0]
    zi = np.zeros((sections, 2))   # direct form II transposed, as scipy.signal.sosfilt
    sum_osc2 = 0.0
    clipped = 0
    dist_in_band = 0
    internals = np.zeros(_N_INTERNALS)
    max_e = 0.0
    sum_e2 = 0.0
    max_e_after = -1.0
    t_max_e_after = math.nan
    max_u = 0.0
    saturated = 0
    in_band = 0
    sum_t2 = 0.0
    corrected = correction[0] == 1.0
    ca, cb, cc, lam = correction[1], correction[2], correction[3], correction[4]
    cc2, lam2, lam_sq = correction[5], correction[6], lam * lam
    for k in range(n):
        t = k * ts
        yd, vd, ad = reference[0, k], reference[1, k], reference[2, k]
        if corrected:  # (23): y_d = y_base + δ, as Initialised.sample_many
            tau, decay = reference[3, k], reference[4, k]
            poly = ca + cb * tau + cc * tau * tau
            dpoly = cb + cc2 * tau
            yd = yd + poly * decay
            vd = vd + (dpoly - lam * poly) * decay
            ad = ad + (cc2 - lam2 * dpoly + lam_sq * poly) * decay
        e_true = x[0] - yd
        theta, omega, p_l = measure(sensor, x, noise, k)
        u = controller_step(kind, ctrl, cstate, theta, omega, p_l, yd, vd, ad, internals)
        # The metrics of the logged run, accumulated instead of logged.
        a = abs(e_true)
        if a > max_e:
            max_e = a
        sum_e2 += e_true * e_true
        if k >= first_after and a > max_e_after:
            max_e_after = a
            t_max_e_after = t
        au = abs(internals[I_U])
        if au > max_u:
            max_u = au
        if au >= saturation_v:
            saturated += 1
        y = e_true
        for j in range(sections):
            b0, b1, b2 = osc_sos[j, 0], osc_sos[j, 1], osc_sos[j, 2]
            a1, a2 = osc_sos[j, 4], osc_sos[j, 5]
            x_in = y
            y = b0 * x_in + zi[j, 0]
            zi[j, 0] = b1 * x_in - a1 * y + zi[j, 1]
            zi[j, 1] = b2 * x_in - a2 * y
        if k >= first_tail:
            sum_osc2 += y * y
        t_hat = internals[I_T]
        if t_hat >= internals[I_TLOW] and t_hat <= internals[I_THIGH]:
            in_band += 1
        if t_hat <= internals[I_TPLOW] or t_hat >= internals[I_TPHIGH]:
            clipped += 1
        t_ed = disturbance_torque(scenario, t)
        if t_ed >= internals[I_TPLOW] and t_ed <= internals[I_TPHIGH]:
            dist_in_band += 1
        dt = t_hat - t_ed
        sum_t2 += dt * dt
        rk4_hold(plant, scenario, t, x, u, ts, substeps)
    out[M_MAX_E] = max_e
    out[M_RMS_E] = math.sqrt(sum_e2 / n)
    out[M_MAX_E_AFTER] = max_e_after if first_after < n else math.nan
    out[M_T_MAX_E] = t_max_e_after
    out[M_MAX_U] = max_u
    out[M_SAT] = saturated / n
    estimates = not math.isnan(internals[I_T])
    out[M_IN_BAND] = in_band / n if estimates else math.nan
    out[M_T_RMS] = math.sqrt(sum_t2 / n) if estimates else math.nan
    out[M_CLIPPED] = clipped / n if estimates else math.nan
    out[M_DIST_IN_BAND] = dist_in_band / n if estimates else math.nan
    out[M_OSC] = math.sqrt(sum_osc2 / (n - first_tail))
    out[M_J] = internals[I_J]
    out[M_B] = internals[I_B]
    out[M_T] = internals[I_T]


@njit(parallel=True)
def batch_closed_loop(kind: int, ctrl, plants: np.ndarray, scenarios: np.ndarray,
                      sensors: np.ndarray, x0: np.ndarray, cstate0: np.ndarray,
                      references: np.ndarray, ref_index: np.ndarray,
                      corrections: np.ndarray, noise: np.ndarray,
                      noise_index: np.ndarray, substeps: int, first_after: int,
                      saturation_v: float, osc_sos: np.ndarray, summary: np.ndarray,
                      final_state: np.ndarray) -> None:
    """Run ``plants.shape[0]`` closed loops in parallel, one summary row each.

    :param kind: ARCV, DCARC or PID; ``ctrl``: a one-record array of its kernel fields,
        shared by every run.
    :param plants: record array of per-run ``PlantParams`` kernel fields; ``scenarios``
        and ``sensors`` likewise.
    :param x0: (runs, 4) initial plant states; ``cstate0``: the initial controller state.
    :param references: (m, 5, n) reference tables; run i uses ``references[ref_index[i]]``
        with its ``corrections[i]`` (see :func:`run_summary`).
    :param noise: (q, 3, n) scaled sensor noise; run i uses ``noise[noise_index[i]]``.
    :param summary: (runs, len(SUMMARY_FIELDS)), written; ``final_state``: (runs, 4).
    """
    for i in prange(plants.shape[0]):
        x = x0[i].copy()
        cstate = cstate0.copy()
        run_summary(kind, ctrl[0], plants[i], scenarios[i], sensors[i], x, cstate,
                    references[ref_index[i]], corrections[i], noise[noise_index[i]],
                    substeps, first_after,
                    saturation_v, osc_sos, summary[i])
        for j in range(4):
            final_state[i, j] = x[j]


def oscillation_filter(period_s: float) -> np.ndarray:
    """Return the second-order sections of the oscillation high-pass at ``period_s``."""
    from scipy.signal import butter

    return np.ascontiguousarray(butter(4, OSCILLATION_HIGHPASS_HZ, 'highpass',
                                       fs=1.0 / period_s, output='sos'))


def kernel_records(params: Sequence[Any]) -> np.ndarray:
    """Return the kernel tuples of ``params`` as one aligned record array.

    :param params: parameter objects of one class (``PlantParams`` …).
    """
    tuples = [p.kernel() for p in params]
    if not tuples:
        raise ValueError('no parameters given')
    dtype = np.dtype([(name, np.float64) for name in tuples[0]._fields], align=True)
    # A recarray: plain Python (no numba, or NUMBA_DISABLE_JIT=1) reads its rows' fields
    # by attribute too; numba types it as the plain record array it is.
    return np.array([tuple(t) for t in tuples], dtype=dtype).view(np.recarray)


@dataclasses.dataclass
class BatchResult:
    """The per-run summaries of one batch, one entry per run (see :data:`SUMMARY_FIELDS`)."""

    controller: str
    summary: np.ndarray       #: (runs, len(SUMMARY_FIELDS))
    final_state: np.ndarray   #: (runs, 4) plant state after the last sample
    duration_s: float
    steps: int                #: samples per run

    def field(self, name: str) -> np.ndarray:
        """Return one summary column by its name in :data:`SUMMARY_FIELDS`."""
        return self.summary[:, SUMMARY_FIELDS.index(name)]

    def __len__(self) -> int:
        return self.summary.shape[0]

    def metrics(self, i: int) -> dict[str, Any]:
        """Return run ``i``'s summary with the key names of the metrics object (docs/cli.md)."""
        row = self.summary[i]

        def num(v: float) -> float | None:
            return None if math.isnan(v) else float(v)
        out: dict[str, Any] = {'controller': self.controller, 'duration_s': self.duration_s,
                               'steps': self.steps}
        for name in SUMMARY_FIELDS[:11]:
            out[name] = num(row[SUMMARY_FIELDS.index(name)])
        out['estimates_final'] = (None if math.isnan(row[M_T]) else
                                  {'J': float(row[M_J]), 'B': float(row[M_B]),
                                   'T': float(row[M_T])})
        return out


def set_threads(jobs: int | None) -> int:
    """Use ``jobs`` numba threads (all cores when None or 0); return the number in use."""
    if _jit.numba is None:
        return 1
    limit = _jit.numba.config.NUMBA_NUM_THREADS
    if jobs is not None and jobs < 0:
        raise ValueError(f'jobs must be positive, got {jobs}')
    _jit.numba.set_num_threads(limit if not jobs else min(int(jobs), limit))
    return _jit.numba.get_num_threads()


def _reference_key(scenario: ScenarioParams, theta0: float, omega0: float) -> tuple:
    base = scenario.replace(**{name: 0.0 for name in _DISTURBANCE_FIELDS})
    return base, theta0, omega0


#: Length of a run's correction row (see :func:`run_summary`).
_CORRECTION_SIZE = 7


class _References:
    """The reference tables of a batch: one shared table where the draws allow, else per run.

    Every run starts its reference from its own first measured sample (23), so with sensor
    noise no two runs have the same table. For a sine the base trajectory does not depend on
    that start, only the correction δ of :class:`~hydraulic_arc.core.trajectories.Initialised`
    does, and δ is three numbers (A, B, C) per run: the batch keeps one base table (with τ
    and e^(−λτ)) for all runs and the kernel adds each run's δ sample by sample. Other
    references (a point-to-point move planned from the measured angle) get a table per
    run, rebuilt chunk by chunk.
    """

    def __init__(self, t: np.ndarray) -> None:
        self.t = t
        self.shared: dict[tuple, np.ndarray] = {}
        self.chunk_keys: dict[tuple, int] = {}
        self.chunk_tables: list[np.ndarray] = []

    def start_chunk(self) -> None:
        """Forget the per-run tables of the last chunk (the shared ones stay)."""
        self.chunk_keys.clear()
        self.chunk_tables.clear()

    def _index(self, key: tuple, build: Callable[[], np.ndarray]) -> int:
        if key not in self.chunk_keys:
            self.chunk_keys[key] = len(self.chunk_tables)
            self.chunk_tables.append(build())
        return self.chunk_keys[key]

    def add(self, scenario: ScenarioParams, theta0: float, omega0: float,
            correction: np.ndarray) -> int:
        """Return the table index of one run; write its correction row in place."""
        t = self.t
        trajectory = scenario_trajectory(scenario, theta0, omega0, float(t[0]))
        if isinstance(trajectory, Initialised) and isinstance(trajectory.base, Sine):
            base = trajectory.base
            key = ('sine', base.amplitude_rad, base.frequency_rad_s, base.bias_rad,
                   trajectory.t0, trajectory.rate)
            if key not in self.shared:
                # τ and e^(−λτ) exactly as Initialised.sample_many computes them.
                tau = np.maximum(np.asarray(t, dtype=float) - trajectory.t0, 0.0)
                self.shared[key] = np.ascontiguousarray(np.vstack(
                    base.sample_many(t) + (tau, np.exp(-trajectory.rate * tau))))
            cc, lam = trajectory.coef_c, trajectory.rate
            correction[:] = (1.0, trajectory.coef_a, trajectory.coef_b, cc, lam, 2.0 * cc,
                             2.0 * lam)
            return self._index(key, lambda: self.shared[key])
        correction[:] = 0.0

        def whole() -> np.ndarray:
            table = np.zeros((5, t.size))
            table[:3] = np.vstack(trajectory.sample_many(t))
            return table
        return self._index(_reference_key(scenario, theta0, omega0), whole)

    def stacked(self) -> np.ndarray:
        """Return this chunk's tables as one (m, 5, n) array."""
        return np.ascontiguousarray(np.stack(self.chunk_tables))


def _draw_noise(sensors: Sequence[SensorParams], n: int,
                pool: concurrent.futures.Executor) -> tuple[np.ndarray, np.ndarray]:
    """Return the chunk's (q, 3, n) scaled noise and each run's index into it.

    Each noisy run draws from its own ``noise_seed`` (:func:`sensor_noise`, the draws of
    :func:`~hydraulic_arc.core.simulation.simulate`) on the pool's threads: numpy's
    generators release the GIL while they fill an array. The ideal sensors share one
    block of zeros.
    """
    noisy = [i for i, s in enumerate(sensors) if sensor_noise_stds(s).any()]
    blocks = len(noisy) + (len(noisy) < len(sensors))
    noise = np.zeros((blocks, 3, n))
    index = np.full(len(sensors), len(noisy), dtype=np.int64)
    index[noisy] = np.arange(len(noisy))
    list(pool.map(lambda j: sensor_noise(sensors[noisy[j]], n, out=noise[j]),
                  range(len(noisy))))
    return noise, index


def simulate_batch(scenarios: Sequence[ScenarioParams], controller: ControllerParams,
                   plants: Sequence[PlantParams],
                   sensors: Sequence[SensorParams] | None = None,
                   substeps: int = DEFAULT_SUBSTEPS, chunk_runs: int = 64,
                   progress: Callable[[int], None] | None = None) -> BatchResult:
    """Run one closed loop per (scenario, plant, sensor) triple with one controller design.

    :param scenarios: per-run scenarios; they may differ in their disturbance, and in their
        reference too, but not in their duration.
    :param controller: the controller and its gains, the same for every run.
    :param plants: per-run true plants, as many as scenarios.
    :param sensors: per-run sensor chains (ideal when None); each run draws its noise from
        its own ``noise_seed``, as :func:`~hydraulic_arc.core.simulation.simulate` does.
    :param substeps: RK4 substeps per sample.
    :param chunk_runs: runs per kernel call: bounds the memory of the pre-drawn noise
        (1.2 MB per noisy run of 10 s) and sets the progress granularity.
    :param progress: called with the number of runs finished after each chunk.
    :raises ValueError: on mismatched lengths or durations.
    """
    runs = len(plants)
    if runs == 0:
        raise ValueError('a batch needs at least one run')
    sensors = list(sensors) if sensors is not None else [SensorParams()] * runs
    if len(scenarios) != runs or len(sensors) != runs:
        raise ValueError(f'{len(scenarios)} scenarios, {runs} plants and {len(sensors)} '
                         'sensors: one of each per run')
    if chunk_runs < 1:
        raise ValueError(f'chunk_runs must be positive, got {chunk_runs}')
    ts = controller.sample_period_s
    t = sample_times(scenarios[0].duration_s, ts)
    n = t.size
    if any(int(round(s.duration_s / ts)) != n for s in scenarios):
        raise ValueError('every scenario of a batch must have the same duration')
    after = (t - t[0]) >= 1.0
    first_after = int(np.argmax(after)) if after.any() else n
    kind = KINDS[controller.controller]
    # A record, not the kernel tuple: numba's disk cache cannot key the dynamically made
    # named-tuple classes, so a tuple argument would recompile this kernel in every process.
    ctrl = kernel_records([controller])
    cstate0 = initial_controller_state(controller)
    saturation_v = controller.command_limit_v * (1 - 1e-12)  # as metrics.tracking_metrics
    osc_sos = oscillation_filter(ts)
    x0_all = np.array([initial_state(p) for p in plants])
    sensor_k = [s.kernel() for s in sensors]
    references = _References(t)
    plant_rec = kernel_records(plants)
    scen_rec = kernel_records(scenarios)
    sensor_rec = kernel_records(sensors)
    summary = np.empty((runs, len(SUMMARY_FIELDS)))
    final_state = np.empty((runs, 4))
    threads = _jit.numba.get_num_threads() if _jit.numba is not None else 1
    with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
        for start in range(0, runs, chunk_runs):
            stop = min(start + chunk_runs, runs)
            noise, noise_index = _draw_noise(sensors[start:stop], n, pool)
            references.start_chunk()
            ref_index = np.empty(stop - start, dtype=np.int64)
            corrections = np.zeros((stop - start, _CORRECTION_SIZE))
            for j in range(stop - start):
                # (23) starts from the first *measured* sample, as the ROS node does.
                theta0, omega0, _ = measure(sensor_k[start + j], x0_all[start + j],
                                            noise[noise_index[j]], 0)
                ref_index[j] = references.add(scenarios[start + j], theta0, omega0,
                                              corrections[j])
            batch_closed_loop(kind, ctrl, plant_rec[start:stop], scen_rec[start:stop],
                              sensor_rec[start:stop], x0_all[start:stop], cstate0,
                              references.stacked(), ref_index, corrections, noise,
                              noise_index, substeps, first_after, saturation_v, osc_sos,
                              summary[start:stop], final_state[start:stop])
            if progress is not None:
                progress(stop)
    return BatchResult(controller.controller, summary, final_state,
                       float(n * ts), int(n))
