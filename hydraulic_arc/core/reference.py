"""The reference schedule of an axis: hold, jerk-limited moves, scenarios.

On activation and after a fault reset the reference holds the measured angle
(ẏ_d = ÿ_d = 0); it moves only on :meth:`ReferenceSchedule.set_target` (a jerk-limited move
with the axis's limits) or :meth:`ReferenceSchedule.start_scenario`. With
``reference_mode = scenario`` activation starts the scenario from the measured state, (23),
as the simulator runs do. The open-loop scenario ``excite_valve`` (reference ``valve_prbs``)
starts the same way but sends :class:`hydraulic_arc.core.excitation.ValveExcitation`'s
guarded PRBS instead of the law's command; after ``duration_s`` the law holds the measured
angle.
"""

from __future__ import annotations

import math

import numpy as np

from hydraulic_arc.core.excitation import OPEN_LOOP_REFERENCES, ValveExcitation
from hydraulic_arc.core.params import ControllerParams, ScenarioParams
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.core.simulation import ReferenceTable
from hydraulic_arc.core.trajectories import PointToPoint, Trajectory, sample_times, \
    scenario_trajectory

#: Samples of a point-to-point scenario's reference evaluated at a time
#: (:class:`ReferenceTable`): a whole table in the sample that starts it would make that
#: sample stale at 5 kHz, where a chunk costs about a tenth of a millisecond.
REFERENCE_CHUNK = 64


class Hold(Trajectory):
    """y_d = a constant angle, ẏ_d = ÿ_d = 0."""

    def __init__(self, angle_rad: float) -> None:
        self.angle_rad = float(angle_rad)

    def sample(self, t: float) -> tuple[float, float, float]:
        return self.angle_rad, 0.0, 0.0

    def sample_many(self, t):
        t = np.asarray(t, dtype=float)
        return np.full(t.shape, self.angle_rad), np.zeros(t.shape), np.zeros(t.shape)


class ReferenceSchedule:
    """(y_d, ẏ_d, ÿ_d) per sample index k, started from a measured sample.

    :param control: the sample period T_s (and P_s and the command limit, for the
        excitation's guard).
    :param safety: the soft angle limits (targets must lie inside them).
    :param options: the target move's limits (``target_max_velocity_rad_s``,
        ``target_max_acceleration_rad_s2``, ``target_max_jerk_rad_s3``).
    :param scenario: the scenario of :meth:`start_scenario`; None: none available.
    """

    def __init__(self, control: ControllerParams, safety: SafetyParams, options,
                 scenario: ScenarioParams | None = None) -> None:
        self.scenario = scenario
        self.configure(control, safety, options)
        self.restart()

    def configure(self, control: ControllerParams, safety: SafetyParams, options) -> None:
        """Use new parameters from the next sample on."""
        self.control = control
        self.safety = safety
        self.options = options

    def restart(self, hold: bool = True) -> None:
        """Forget the reference: the next usable sample starts it again.

        :param hold: True: it then holds that sample's angle; False: it starts the
            scenario (``reference_mode: scenario``).
        """
        #: The stamp the reference started at (k = 0); None: not started.
        self.start_ns: int | None = None
        #: The axis time the command ramp starts from.
        self.ramp_from_s = 0.0
        self._table: ReferenceTable | None = None
        self.trajectory: Trajectory | None = None
        self._scenario_pending = False
        #: The open-loop excitation while it runs; None otherwise.
        self.excitation: ValveExcitation | None = None
        self.hold = hold
        #: The sample index of the last answer; -1 before the first.
        self.k = -1

    @property
    def waiting(self) -> bool:
        """True when the next usable sample starts the reference (or the scenario)."""
        return self.start_ns is None or self._scenario_pending

    @property
    def table(self) -> ReferenceTable | None:
        """The scenario's table while it runs; None for a hold or a move."""
        return self._table

    def start(self, stamp_ns: int, theta: float, omega: float, axis_time_s: float) -> bool:
        """Start the reference at this sample from the measured state: hold, or scenario (23).

        :return: True when a scenario's table was built (the calling cycle spent that time
            on it: the samples skipped meanwhile are that start, not a lost cycle).
        """
        if self.start_ns is None:
            self.ramp_from_s = axis_time_s
        self.start_ns = stamp_ns
        self.k = -1
        self.excitation = None
        if self.hold and not self._scenario_pending:
            self._table = None
            self.trajectory = Hold(theta)
            return False
        self._scenario_pending = False
        self.hold = False
        scenario, period_s = self.scenario, self.control.sample_period_s
        self.trajectory = scenario_trajectory(scenario, theta, omega, 0.0)
        # The table of scenario_reference(scenario, sample_times(duration, T_s), θ, θ̇),
        # float for float; a p2p move's (ruckig, point by point) in chunks as k reaches them.
        self._table = ReferenceTable(
            self.trajectory, len(sample_times(scenario.duration_s, period_s)), period_s,
            REFERENCE_CHUNK if scenario.reference == 'p2p' else None)
        if scenario.reference in OPEN_LOOP_REFERENCES:
            self.excitation = ValveExcitation(
                scenario, period_s, self.safety, self.control.supply_pressure_pa,
                self.control.command_limit_v)
        return True

    def advance(self, stamp_ns: int, theta: float) -> tuple[int, float]:
        """Move to the sample stamped ``stamp_ns``; return its index k and the time since
        the last answer (s). An excitation that is over gives way to a hold of ``theta``.
        """
        period_s = self.control.sample_period_s
        k = int(round((stamp_ns - self.start_ns) / (period_s * 1e9)))
        dt_s = (k - self.k) * period_s if self.k >= 0 else period_s
        self.k = k
        excitation = self.excitation
        if excitation is not None and k >= excitation.samples:
            # The excitation is over: the law holds where the axis stands, as on activation.
            self.excitation = None
            self._table, self.trajectory = None, Hold(theta)
        return k, dt_s

    def at(self, k: int) -> tuple[float, float, float]:
        """Return (y_d, ẏ_d, ÿ_d) at sample k: the table, else the trajectory itself."""
        table = self._table
        if table is not None and 0 <= k < table.samples:
            return table.at(k)
        return self.trajectory.sample(k * self.control.sample_period_s)

    def set_target(self, target_rad: float) -> tuple[bool, str]:
        """Plan a jerk-limited move from the reference state at the next sample."""
        limits = self.safety
        if self.start_ns is None:
            return False, 'target_angle ignored: not active and unfaulted with a sample yet'
        if not (math.isfinite(target_rad)
                and limits.soft_angle_min_rad < target_rad < limits.soft_angle_max_rad):
            return False, (f'target_angle {target_rad} rad ignored: outside the soft angle '
                           'limits')
        k = self.k + 1
        o = self.options
        try:
            move = PointToPoint(self.at(k), target_rad, k * self.control.sample_period_s,
                                o.target_max_velocity_rad_s, o.target_max_acceleration_rad_s2,
                                o.target_max_jerk_rad_s3)
        except ValueError as exc:
            return False, f'target_angle {target_rad} rad: {exc}'
        self._table = None
        self.trajectory = move
        self.excitation = None
        return True, f'moving to {target_rad:.4g} rad in {move.duration_s:.3g} s'

    def start_scenario(self) -> tuple[bool, str]:
        """Start the scenario at the next usable sample from the measured state (23)."""
        if self.scenario is None:
            return False, 'no scenario configured'
        self._scenario_pending = True
        return True, 'scenario starts at the next sample'
