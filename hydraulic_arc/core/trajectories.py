"""Reference trajectories y_d(t) with ẏ_d and ÿ_d: sinusoids, point-to-point moves, excitations.

A trajectory samples ``(y, ẏ, ÿ)`` at a time (:meth:`sample`) or at many
(:meth:`sample_many`). The sinusoids of Section 4 start away from the plant's initial state
(0.5·sin t has ẏ(0) = 0.5 rad/s), so :class:`Initialised` adds the decaying correction that
satisfies (23); the point-to-point move is planned by ruckig (jerk-limited, so velocity and
acceleration are continuous, as Figure 8 requires).
"""

from __future__ import annotations

import atexit
import weakref

import numpy as np
import ruckig

from hydraulic_arc.core.params import ScenarioParams

#: Every :class:`PointToPoint` that still holds its ruckig trajectory (weakly).
_PLANNED: weakref.WeakSet = weakref.WeakSet()


def release_plans() -> None:
    """Drop the ruckig trajectory of every move still alive; each then holds its target.

    Registered with :mod:`atexit`: a ruckig object still referenced when the interpreter
    finalises (the running node's last move) makes ruckig's nanobind bindings report it, and
    every ruckig type, as leaked: some forty lines on stderr at each node's shutdown.
    """
    for move in list(_PLANNED):
        move.release()


atexit.register(release_plans)


class Trajectory:
    """Base class: subclasses implement :meth:`sample_many`."""

    def sample_many(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (y, ẏ, ÿ) at the times ``t`` (s)."""
        raise NotImplementedError

    def sample(self, t: float) -> tuple[float, float, float]:
        """Return (y, ẏ, ÿ) at one time ``t`` (s)."""
        y, v, a = self.sample_many(np.array([t]))
        return float(y[0]), float(v[0]), float(a[0])


class Sine(Trajectory):
    """y = bias + amplitude·sin(ω·t)."""

    def __init__(self, amplitude_rad: float, frequency_rad_s: float, bias_rad: float = 0.0):
        self.amplitude_rad = amplitude_rad
        self.frequency_rad_s = frequency_rad_s
        self.bias_rad = bias_rad

    def sample_many(self, t):
        a, w = self.amplitude_rad, self.frequency_rad_s
        s, c = np.sin(w * t), np.cos(w * t)
        return self.bias_rad + a * s, a * w * c, -a * w * w * s


class Initialised(Trajectory):
    """A trajectory that starts at the plant's state and converges to ``base``: (23).

    y_d = y_base + δ with δ(t) = (A + B·t + C·t²)·e^(−λ·t), the free response of a
    critically damped third-order filter, chosen so that y_d(t0) = θ(t0),
    ẏ_d(t0) = θ̇(t0) and ÿ_d(t0) = 0 (the load starts at rest in acceleration). y_d, ẏ_d and
    ÿ_d are then continuous, and δ is below 1e-9 of its start after ~25/λ.
    """

    def __init__(self, base: Trajectory, t0: float, angle_rad: float, velocity_rad_s: float,
                 rate_rad_s: float):
        self.base = base
        self.t0 = t0
        self.rate = rate_rad_s
        y0, v0, a0 = base.sample(t0)
        lam = rate_rad_s
        self.coef_a = angle_rad - y0
        self.coef_b = (velocity_rad_s - v0) + lam * self.coef_a
        self.coef_c = 0.5 * (-a0 + 2.0 * lam * self.coef_b - lam * lam * self.coef_a)

    def sample_many(self, t):
        y, v, a = self.base.sample_many(t)
        tau = np.maximum(np.asarray(t, dtype=float) - self.t0, 0.0)
        lam, ca, cb, cc = self.rate, self.coef_a, self.coef_b, self.coef_c
        decay = np.exp(-lam * tau)
        poly = ca + cb * tau + cc * tau * tau
        dpoly = cb + 2.0 * cc * tau
        d = poly * decay
        dd = (dpoly - lam * poly) * decay
        ddd = (2.0 * cc - 2.0 * lam * dpoly + lam * lam * poly) * decay
        return y + d, v + dd, a + ddd


class PointToPoint(Trajectory):
    """A jerk-limited move planned with ruckig from a start state to a target at rest.

    :param start: (position, velocity, acceleration) at ``t_start``.
    :param target_rad: the final angle.
    :param t_start: when the move begins (s); before it the start position is held.
    """

    def __init__(self, start: tuple[float, float, float], target_rad: float, t_start: float,
                 max_velocity: float, max_acceleration: float, max_jerk: float):
        inp = ruckig.InputParameter(1)
        inp.current_position = [start[0]]
        inp.current_velocity = [start[1]]
        inp.current_acceleration = [start[2]]
        inp.target_position = [target_rad]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [max_velocity]
        inp.max_acceleration = [max_acceleration]
        inp.max_jerk = [max_jerk]
        self._trajectory = ruckig.Trajectory(1)
        result = ruckig.Ruckig(1).calculate(inp, self._trajectory)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise ValueError(f'ruckig could not plan the move: {result}')
        self.start = start
        self.target_rad = target_rad
        self.t_start = t_start
        self.duration_s = self._trajectory.duration
        _PLANNED.add(self)

    def release(self) -> None:
        """Drop the ruckig trajectory (at exit); the move then samples as finished."""
        self._trajectory = None
        _PLANNED.discard(self)

    def sample(self, t):
        tau = min(max(t - self.t_start, 0.0), self.duration_s)
        if t < self.t_start:
            return self.start[0], 0.0, 0.0
        trajectory = self._trajectory
        if trajectory is None:           # released at exit: the move has ended at rest
            return self.target_rad, 0.0, 0.0
        pos, vel, acc = trajectory.at_time(tau)
        return pos[0], vel[0], acc[0]

    def sample_many(self, t):
        # ruckig evaluates one instant per call; Python floats (tolist) are the same values
        # as the array's, and sample()'s arithmetic on them is cheaper than on numpy
        # scalars.
        t = np.asarray(t, dtype=float)
        out = np.array([self.sample(ti) for ti in t.ravel().tolist()],
                       dtype=float).reshape(t.size, 3).T
        return out[0], out[1], out[2]


class Multisine(Trajectory):
    """An identification excitation: a Schroeder-phased multisine faded in from rest.

    y = y_0 + w(t)·Σ_k a_k·sin(k·ω_0·t + φ_k), k = 1 … K with K·ω_0 ≤ ω_max, a_k ∝ 1/k
    (a flat velocity spectrum) and Schroeder's phases φ_k = −π·k·(k−1)/K (a low crest
    factor). w is the quintic smoothstep 10s³ − 15s⁴ + 6s⁵, s = t/t_fade, so y, ẏ and ÿ all
    start at rest at the operating point y_0. One common scale makes the peaks of |y − y_0|,
    |ẏ| and |ÿ| (over the whole run, fade included) at most the limits given: those are the
    excursion a rig tolerates around its operating point.

    :param base_frequency_rad_s: ω_0, the lowest line (its period should divide the run).
    :param max_frequency_rad_s: ω_max, the highest line.
    :param amplitude_rad: peak |y − y_0|; ``max_velocity_rad_s``, ``max_acceleration_rad_s2``
        the other two peaks.
    :param duration_s: the run length the peaks are checked over.
    :param fade_s: t_fade, the fade-in time.
    """

    def __init__(self, base_frequency_rad_s: float, max_frequency_rad_s: float,
                 amplitude_rad: float, max_velocity_rad_s: float,
                 max_acceleration_rad_s2: float, duration_s: float, fade_s: float,
                 operating_point_rad: float = 0.0, t0: float = 0.0):
        count = max(int(max_frequency_rad_s / base_frequency_rad_s + 1e-9), 1)
        k = np.arange(1, count + 1, dtype=float)
        self.frequencies_rad_s = k * base_frequency_rad_s
        self.phases_rad = -np.pi * k * (k - 1) / count
        self.fade_s = max(float(fade_s), 1e-6)
        self.operating_point_rad = operating_point_rad
        self.t0 = t0
        self.amplitudes_rad = 1.0 / k
        # The peaks of the unit-scale signal on a grid 20x finer than the top line.
        step = min(2.0 * np.pi / self.frequencies_rad_s[-1] / 20.0, 1e-3)
        grid = t0 + np.arange(0.0, duration_s + step, step)
        y, v, a = self.sample_many(grid)
        peaks = (np.max(np.abs(y - operating_point_rad)), np.max(np.abs(v)), np.max(np.abs(a)))
        limits = (amplitude_rad, max_velocity_rad_s, max_acceleration_rad_s2)
        scale = min(lim / peak for lim, peak in zip(limits, peaks) if peak > 0.0)
        self.amplitudes_rad = self.amplitudes_rad * scale

    def sample_many(self, t):
        tau = np.asarray(t, dtype=float) - self.t0
        arg = np.outer(tau, self.frequencies_rad_s) + self.phases_rad
        s, c = np.sin(arg), np.cos(arg)
        w_k, a_k = self.frequencies_rad_s, self.amplitudes_rad
        m = s @ a_k
        m1 = c @ (a_k * w_k)
        m2 = -(s @ (a_k * w_k * w_k))
        x = np.clip(tau / self.fade_s, 0.0, 1.0)
        inside = (tau > 0.0) & (tau < self.fade_s)
        f = self.fade_s
        w = x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
        w1 = np.where(inside, 30.0 * x * x * (1.0 - x) ** 2 / f, 0.0)
        w2 = np.where(inside, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (f * f), 0.0)
        y = self.operating_point_rad + w * m
        return y, w1 * m + w * m1, w2 * m + 2.0 * w1 * m1 + w * m2


class Hold(Trajectory):
    """y = the operating point, at rest: the reference of the open-loop valve excitation."""

    def __init__(self, angle_rad: float):
        self.angle_rad = angle_rad

    def sample_many(self, t):
        t = np.asarray(t, dtype=float)
        return np.full(t.shape, self.angle_rad), np.zeros(t.shape), np.zeros(t.shape)


def scenario_trajectory(scenario: ScenarioParams, angle_rad: float = 0.0,
                        velocity_rad_s: float = 0.0, t0: float = 0.0) -> Trajectory:
    """Return the reference of a scenario, initialised at the plant's state (23).

    :param scenario: the scenario.
    :param angle_rad: measured θ at ``t0``.
    :param velocity_rad_s: measured θ̇ at ``t0``.
    :param t0: the time the controller starts.
    """
    if scenario.reference == 'sine':
        base = Sine(scenario.amplitude_rad, scenario.frequency_rad_s)
        return Initialised(base, t0, angle_rad, velocity_rad_s, scenario.init_rate_rad_s)
    if scenario.reference == 'p2p':
        move = PointToPoint((angle_rad, 0.0, 0.0), angle_rad + scenario.move_distance_rad,
                            t0 + scenario.move_start_s, scenario.max_velocity_rad_s,
                            scenario.max_acceleration_rad_s2, scenario.max_jerk_rad_s3)
        if velocity_rad_s == 0.0:
            return move
        return Initialised(move, t0, angle_rad, velocity_rad_s, scenario.init_rate_rad_s)
    if scenario.reference == 'multisine':
        # Around the angle where the axis stands (the operating point), from rest; the fade
        # time is move_start_s.
        excite = Multisine(scenario.frequency_rad_s, scenario.max_frequency_rad_s,
                           scenario.amplitude_rad, scenario.max_velocity_rad_s,
                           scenario.max_acceleration_rad_s2, scenario.duration_s,
                           scenario.move_start_s, angle_rad, t0)
        if velocity_rad_s == 0.0:
            return excite
        return Initialised(excite, t0, angle_rad, velocity_rad_s, scenario.init_rate_rad_s)
    if scenario.reference in ('valve_prbs', 'valve_null'):  # the open-loop excitations
        return Hold(angle_rad)
    raise ValueError(f'unknown reference {scenario.reference!r}')


def sample_times(duration_s: float, period_s: float) -> np.ndarray:
    """Return the sample instants k·T_s, k = 0 … round(duration/T_s) − 1."""
    n = int(round(duration_s / period_s))
    return np.arange(n) * period_s


__all__ = ['Trajectory', 'Sine', 'Initialised', 'PointToPoint', 'Multisine', 'Hold',
           'scenario_trajectory',
           'sample_times']
