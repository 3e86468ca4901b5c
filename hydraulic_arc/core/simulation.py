"""Closed-loop simulation: the full-order plant, the sensors and one controller.

One sample k: the sensors read x(t_k) (:func:`measure`), the controller computes u_k from
the measurements and the reference, and the plant is integrated over [t_k, t_k + T_s]
with u_k held (:func:`hydraulic_arc.core.plant.rk4_hold`). The loop is one compiled kernel;
:func:`simulate` prepares its inputs and wraps its outputs in a
:class:`~hydraulic_arc.core.rundata.RunData`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hydraulic_arc.core._jit import njit
from hydraulic_arc.core.controllers import (INTERNALS, KINDS, controller_step,
                                            initial_controller_state)
from hydraulic_arc.core.excitation import OPEN_LOOP_REFERENCES, ValveExcitation
from hydraulic_arc.core.params import ControllerParams, PlantParams, ScenarioParams, SensorParams
from hydraulic_arc.core.plant import initial_state, rk4_hold
from hydraulic_arc.core.rundata import RunData
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.core.trajectories import sample_times, scenario_trajectory

#: RK4 substeps per 0.2 ms sample: 2 agree with solve_ivp (DOP853, rtol 1e-13) to 6e-10 rad
#: and 0.07 Pa over 0.1 s of a sign-changing command (test_plant.py).
DEFAULT_SUBSTEPS = 2


@njit
def measure(sensor, x: np.ndarray, noise: np.ndarray, k: int):
    """Return the measured (θ, θ̇, P_L) of state ``x`` at sample ``k``.

    The encoder rounds θ to whole counts; Gaussian noise, pre-drawn from the seeded
    generator into ``noise[:, k]`` and already scaled, is added to each channel.
    """
    theta = x[0]
    q = sensor.encoder_resolution_rad
    if q > 0.0:
        theta = q * math.floor(theta / q + 0.5)
    return theta + noise[0, k], x[1] + noise[1, k], x[2] + noise[2, k]


@njit
def _sample(kind: int, ctrl, sensor, x: np.ndarray, cstate: np.ndarray, reference: np.ndarray,
            noise: np.ndarray, k: int, log_x: np.ndarray, log_meas: np.ndarray,
            log_internals: np.ndarray) -> float:
    """Sample k of the loop: log the true state, measure, run the law; return u_k."""
    for j in range(4):
        log_x[k, j] = x[j]
    theta, omega, p_l = measure(sensor, x, noise, k)
    log_meas[k, 0], log_meas[k, 1], log_meas[k, 2] = theta, omega, p_l
    return controller_step(kind, ctrl, cstate, theta, omega, p_l, reference[0, k],
                           reference[1, k], reference[2, k], log_internals[k])


@njit
def closed_loop(kind: int, ctrl, plant, scenario, sensor, x: np.ndarray,
                cstate: np.ndarray, reference: np.ndarray, noise: np.ndarray,
                substeps: int, log_x: np.ndarray, log_meas: np.ndarray,
                log_internals: np.ndarray) -> None:
    """Run the sampled loop for ``reference.shape[1]`` samples, logging every sample.

    :param x: plant state, advanced in place.
    :param cstate: controller state, advanced in place.
    :param reference: (3, n) array of y_d, ẏ_d, ÿ_d at the sample instants.
    :param noise: (3, n) scaled sensor noise.
    :param log_x: (n, 4) true state at each sample instant (before the step).
    :param log_meas: (n, 3) measurements.
    :param log_internals: (n, len(INTERNALS)) controller internals, u last.
    """
    ts = ctrl.sample_period_s
    n = reference.shape[1]
    for k in range(n):
        u = _sample(kind, ctrl, sensor, x, cstate, reference, noise, k, log_x, log_meas,
                    log_internals)
        rk4_hold(plant, scenario, k * ts, x, u, ts, substeps)


@njit
def closed_loop_delayed(kind: int, ctrl, plant, scenario, sensor, x: np.ndarray,
                        cstate: np.ndarray, reference: np.ndarray, noise: np.ndarray,
                        substeps: int, apply_s: np.ndarray, log_x: np.ndarray,
                        log_meas: np.ndarray, log_internals: np.ndarray) -> None:
    """:func:`closed_loop` with each command reaching the valve late (a rig's transport).

    u_k, computed at t_k from the measurements of t_k, is held from ``apply_s[k]`` (≥ t_k,
    non-decreasing: the command topic delivers in order) until the next command arrives;
    before the first arrives the valve holds 0 V. Each sample interval is integrated piece
    by piece between arrivals, ``substeps`` RK4 steps per piece. The logged u is the
    command computed, as the node records it.
    """
    ts = ctrl.sample_period_s
    n = reference.shape[1]
    held = 0.0
    nxt = 0
    for k in range(n):
        _sample(kind, ctrl, sensor, x, cstate, reference, noise, k, log_x, log_meas,
                log_internals)
        now = k * ts
        end = (k + 1) * ts
        while nxt <= k and apply_s[nxt] < end:
            at = max(apply_s[nxt], now)
            if at > now:
                rk4_hold(plant, scenario, now, x, held, at - now, substeps)
                now = at
            held = log_internals[nxt, log_internals.shape[1] - 1]
            nxt += 1
        if end > now:
            rk4_hold(plant, scenario, now, x, held, end - now, substeps)


@dataclasses.dataclass(frozen=True)
class CommandDelay:
    """The transport of the command from the controller to the valve on a rig.

    u_k reaches the valve at t_k + ``samples``·T_s + ``latency_s`` + J_k, J_k drawn from an
    exponential distribution of mean ``jitter_s`` (the one-sided tail of a DDS latency),
    seeded; arrivals keep their order. A drive that writes each command at its next cycle
    is ``samples = 1``; ``latency_s`` is the measured DDS latency (``bench``'s lock-step
    latency p50 on the rig computer).

    :param samples: whole samples of delay (0: the command acts within its sample).
    :param latency_s: constant latency added (s).
    :param jitter_s: mean of the exponential jitter (s); 0: none.
    :param seed: seed of the jitter's generator.
    """

    samples: int = 0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.samples < 0 or not (self.latency_s >= 0.0 and self.jitter_s >= 0.0):
            raise ValueError(f'a command delay must not be negative: {self}')

    @property
    def none(self) -> bool:
        """Return True for no delay at all (the undelayed loop, bit for bit)."""
        return self.samples == 0 and self.latency_s == 0.0 and self.jitter_s == 0.0

    def mean_s(self, period_s: float) -> float:
        """Return the mean delay (s) at sample period ``period_s``."""
        return self.samples * period_s + self.latency_s + self.jitter_s

    def apply_times(self, t: np.ndarray, period_s: float) -> np.ndarray:
        """Return when each command reaches the valve: in order, never before its sample."""
        late = t + self.samples * period_s + self.latency_s
        if self.jitter_s > 0.0:
            late = late + np.random.default_rng(self.seed).exponential(self.jitter_s, t.size)
        return np.ascontiguousarray(np.maximum.accumulate(late))


#: The result of :func:`simulate`: the one run-data container (kept as a name for callers).
SimResult = RunData


def disturbance_series(scenario: ScenarioParams, t: np.ndarray) -> np.ndarray:
    """Return T_ed at the times ``t``: the vectorised form of ``disturbance_torque``."""
    return (scenario.disturbance_bias_nm + scenario.disturbance_amplitude_nm
            * np.sin(scenario.disturbance_frequency_rad_s * t + scenario.disturbance_phase_rad))


def scenario_reference(scenario: ScenarioParams, t: np.ndarray, angle_rad: float,
                       velocity_rad_s: float) -> np.ndarray:
    """Return the (3, n) reference table y_d, ẏ_d, ÿ_d of a scenario at the instants ``t``.

    The trajectory starts at ``t[0]`` from the measured state, as (23) asks. The ROS
    controller node uses this same table, so a lock-step run through ROS sees the very
    same reference floats as :func:`simulate`.
    """
    trajectory = scenario_trajectory(scenario, angle_rad, velocity_rad_s, float(t[0]))
    return np.ascontiguousarray(np.vstack(trajectory.sample_many(t)))


class ReferenceTable:
    """The table of :func:`scenario_reference` (started from the measured state, (23)), by sample.

    ``chunk=None`` evaluates the whole table at once, as :func:`scenario_reference` does
    (one vectorised call: cheap for a sine or a multisine).
    With a chunk size, the table is evaluated ``chunk`` samples at a time as k reaches
    them: a point-to-point move samples ruckig point by point, and its whole table (the
    4 s ``p2p`` scenario) costs milliseconds at 1 kHz and tens of them at 5 kHz, in the
    sample callback that starts it: past ``safety.max_sample_age_s`` (20 ms).

    Either way :meth:`at` returns the same floats as ``scenario_reference(scenario,
    sample_times(duration, T_s), θ, θ̇)[:, k]``: a chunk is ``trajectory.sample_many`` at
    the same instants k·T_s (``np.arange(begin, end) * T_s`` equals those elements of
    ``np.arange(n) * T_s``), and the p2p path is a scalar ruckig call per point plus
    elementwise numpy arithmetic (:class:`~hydraulic_arc.core.trajectories.Initialised`),
    which does not depend on where a chunk begins (tested against the whole table).
    """

    #: Rows of a whole table turned into Python floats at a time (``chunk=None``).
    WHOLE_ROWS = 1024

    def __init__(self, trajectory, samples: int, period_s: float,
                 chunk: int | None = None) -> None:
        self.samples = samples
        self._trajectory = trajectory
        self._period_s = period_s
        self._chunk = chunk
        self._whole = (None if chunk is not None else
                       np.vstack(trajectory.sample_many(np.arange(samples) * period_s)))
        self._begin = 0
        self._rows: list[tuple[float, float, float]] = []
        #: Points the trajectory has been sampled at so far (all of them without a chunk).
        self.evaluated = samples if chunk is None else 0

    @property
    def whole(self) -> np.ndarray | None:
        """The whole table, rows y_d, ẏ_d, ÿ_d (``chunk=None``); None for a chunked one."""
        return self._whole

    def at(self, k: int) -> tuple[float, float, float]:
        """Return (y_d, ẏ_d, ÿ_d) at sample ``k`` (0 ≤ k < :attr:`samples`)."""
        i = k - self._begin
        if not 0 <= i < len(self._rows):
            self._load(k)
            i = k - self._begin
        return self._rows[i]

    def _load(self, k: int) -> None:
        size = self._chunk or self.WHOLE_ROWS
        begin = k - k % size
        end = min(begin + size, self.samples)
        if self._whole is not None:
            block = self._whole[:, begin:end]
        else:
            block = np.vstack(self._trajectory.sample_many(np.arange(begin, end)
                                                           * self._period_s))
            self.evaluated += end - begin
        self._rows = list(zip(*block.tolist()))
        self._begin = begin


def measured_start_reference(scenario: ScenarioParams, t: np.ndarray, sensor_kernel,
                             x0: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Return the reference table started, as (23) asks, from the *measured* initial state.

    The controller cannot see the true θ(0), θ̇(0): it initialises the trajectory from the
    first sample's measurements (encoder quantum and noise included), as the ROS controller
    node does, so :func:`simulate` and a lock-step run through ROS see the same reference.

    :param sensor_kernel: ``SensorParams.kernel()``; ``noise`` its (3, n) pre-drawn noise.
    """
    theta0, omega0, _ = measure(sensor_kernel, x0, noise, 0)
    return scenario_reference(scenario, t, theta0, omega0)


def sensor_noise_stds(sensor: SensorParams) -> np.ndarray:
    """Return the standard deviations of the angle, velocity and pressure noise."""
    return np.array([sensor.angle_noise_std_rad, sensor.velocity_noise_std_rad_s,
                     sensor.pressure_noise_std_pa])


def sensor_noise(sensor: SensorParams, n: int, rng: np.random.Generator | None = None,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Return the (3, n) scaled noise of angle, velocity and pressure.

    :param rng: the generator to draw from; a fresh one seeded with ``noise_seed`` if None.
    :param out: a C-contiguous (3, n) float array to draw into (the same numbers).
    """
    stds = sensor_noise_stds(sensor)
    if out is None:
        out = np.empty((3, n))
    if not stds.any():
        out[:] = 0.0
        return out
    if rng is None:
        rng = np.random.default_rng(sensor.noise_seed)
    rng.standard_normal(out=out)
    out *= stds[:, None]
    return out


def simulate(scenario: ScenarioParams, controller: ControllerParams, plant: PlantParams,
             sensor: SensorParams | None = None, scenario_name: str = '',
             substeps: int = DEFAULT_SUBSTEPS, delay: CommandDelay | None = None) -> RunData:
    """Run one closed-loop simulation.

    :param scenario: reference, disturbance and duration.
    :param controller: the controller and its gains (``controller.controller`` picks it);
        a ``valve_prbs`` or ``valve_null`` scenario runs open loop instead
        (:func:`simulate_valve_excitation`).
    :param plant: the true plant.
    :param sensor: the measurement chain (ideal when None).
    :param scenario_name: label carried into the result and its metrics.
    :param substeps: RK4 substeps per sample.
    :param delay: the command's transport to the valve (:func:`closed_loop_delayed`);
        None or no delay: the command acts within its sample (:func:`closed_loop`).
    """
    sensor = sensor or SensorParams()
    if scenario.reference in OPEN_LOOP_REFERENCES:  # no controller acts (docs/commissioning.md)
        return simulate_valve_excitation(scenario, plant, sensor, controller.sample_period_s,
                                         controller.command_limit_v, None, scenario_name,
                                         substeps)
    t = sample_times(scenario.duration_s, controller.sample_period_s)
    x = initial_state(plant)
    noise = sensor_noise(sensor, t.size)
    reference = measured_start_reference(scenario, t, sensor.kernel(), x, noise)
    log_x = np.empty((t.size, 4))
    log_meas = np.empty((t.size, 3))
    log_int = np.empty((t.size, len(INTERNALS)))
    cstate = initial_controller_state(controller)
    scen_k = scenario.kernel()
    if delay is None or delay.none:
        closed_loop(KINDS[controller.controller], controller.kernel(), plant.kernel(), scen_k,
                    sensor.kernel(), x, cstate, reference, noise, substeps, log_x, log_meas,
                    log_int)
    else:
        closed_loop_delayed(KINDS[controller.controller], controller.kernel(), plant.kernel(),
                            scen_k, sensor.kernel(), x, cstate, reference, noise, substeps,
                            delay.apply_times(t, controller.sample_period_s), log_x,
                            log_meas, log_int)
    dist = disturbance_series(scenario, t)
    return RunData(scenario_name, controller.controller, t, log_meas, log_int, state=log_x,
                   disturbance_nm=dist, final_state=x.copy(),
                   command_limit_v=controller.command_limit_v)



def simulate_valve_excitation(scenario: ScenarioParams, plant: PlantParams,
                              sensor: SensorParams, sample_period_s: float,
                              command_limit_v: float, safety: SafetyParams | None = None,
                              scenario_name: str = '', substeps: int = 2):
    """Run the open-loop valve excitation on the simulated plant; return a RunData.

    The excitation itself (PRBS, excursion window, supervisor) is
    :class:`hydraulic_arc.core.excitation.ValveExcitation`; this runs it on
    :class:`ActuatorSim` as :func:`simulate` runs a controller.

    The internals carry y_d = θ_0 (the operating point), ẏ_d = ÿ_d = 0 and u; the
    controller's own internals are NaN (there is none), ``controller`` is ``open_loop``.
    """
    t = sample_times(scenario.duration_s, sample_period_s)
    sim = ActuatorSim(plant, scenario, sensor, sample_period_s, substeps)
    excitation = ValveExcitation(scenario, sample_period_s, safety, plant.supply_pressure_pa,
                                 command_limit_v)
    log_x = np.empty((t.size, 4))
    log_meas = np.empty((t.size, 3))
    log_int = np.full((t.size, len(INTERNALS)), np.nan)
    for k in range(t.size):
        log_x[k] = sim.x
        theta, omega, p_l = sim.measure()
        log_meas[k] = theta, omega, p_l
        bit = excitation.bounced(float(t[k]), theta)
        u = excitation.supervisor.limit_command(bit, theta)
        excitation.internals(log_int[k], theta, omega, bit, u)
        sim.advance(u)
    return RunData(scenario_name, 'open_loop', t, log_meas, log_int, state=log_x,
                   disturbance_nm=disturbance_series(scenario, t), final_state=sim.x.copy())

def chamber_pressures(load_pressure_pa: float, supply_pressure_pa: float) -> tuple[float, float]:
    """Return (P_A, P_B) of a symmetric axis with this load pressure P_L = P_A − P_B.

    The plant model (3)-(4) has one state, P_L. For a critically centred, matched four-way
    valve on a symmetric actuator with return at 0 Pa the chambers move symmetrically about
    P_s/2: P_A = (P_s + P_L)/2, P_B = (P_s − P_L)/2 (both in [0, P_s] since |P_L| < P_s).
    """
    return (0.5 * (supply_pressure_pa + load_pressure_pa),
            0.5 * (supply_pressure_pa - load_pressure_pa))


class ActuatorSim:
    """The simulated actuator, one sample at a time: what ``actuator_sim_node`` wraps.

    :meth:`measure` reads the sensors at sample k, :meth:`advance` integrates the plant
    over one sample with the command held. Stepping it with the commands of a
    :func:`simulate` run reproduces that run exactly: same kernels, same noise.
    """

    def __init__(self, plant: PlantParams, scenario: ScenarioParams,
                 sensor: SensorParams | None = None, period_s: float = 0.0002,
                 substeps: int = DEFAULT_SUBSTEPS) -> None:
        self.plant = plant
        self.scenario = scenario
        self.sensor = sensor or SensorParams()
        self.period_s = period_s
        self.substeps = substeps
        self._plant_k = plant.kernel()
        self._scenario_k = scenario.kernel()
        self._sensor_k = self.sensor.kernel()
        self._block = int(round(scenario.duration_s / period_s))
        self._rng = np.random.default_rng(self.sensor.noise_seed)
        self._noise = sensor_noise(self.sensor, self._block, self._rng)
        self._noise_start = 0
        self.k = 0
        self.x = initial_state(plant)

    def set_plant(self, plant: PlantParams) -> None:
        """Use new true-plant parameters from the next sample on (the state carries over)."""
        self.plant = plant
        self._plant_k = plant.kernel()

    @property
    def t(self) -> float:
        """Return the time of the current sample, k·T_s (s)."""
        return self.k * self.period_s

    def measure(self) -> tuple[float, float, float]:
        """Return the measured (θ rad, θ̇ rad/s, P_L Pa) at the current sample."""
        i = self.k - self._noise_start
        if i >= self._noise.shape[1]:  # past the scenario's length: draw the next block
            self._noise_start = self.k
            self._noise = sensor_noise(self.sensor, self._block, self._rng)
            i = 0
        return measure(self._sensor_k, self.x, self._noise, i)

    def advance(self, command_v: float) -> None:
        """Integrate the plant over one sample with ``command_v`` held, then k += 1."""
        rk4_hold(self._plant_k, self._scenario_k, self.k * self.period_s, self.x,
                 float(command_v), self.period_s, self.substeps)
        self.k += 1
