"""One container for the signals of one run, whether simulated or read back from a bag.

:func:`hydraulic_arc.core.simulation.simulate` returns a :class:`RunData` with the true plant
state and disturbance; :func:`hydraulic_arc.tools.analysis.load_run` returns one built from
a bag's topics (with the bag's provenance). Metrics, plots, ``replay`` and the paper report
take either, through the same fields and one :meth:`RunData.signal` (as python-control's
``TimeResponseData`` serves every response function). The module imports neither rclpy nor
matplotlib.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, List, Optional, Tuple

import numpy as np

from hydraulic_arc.core.controllers import INTERNALS

#: Column names of :attr:`RunData.measured`.
MEASURED: Tuple[str, ...] = ('angle_rad', 'velocity_rad_s', 'load_pressure_pa')
#: Column names of :attr:`RunData.state` (the true plant state, simulation only).
STATE: Tuple[str, ...] = ('true_angle_rad', 'true_velocity_rad_s', 'true_load_pressure_pa',
                          'spool_v')


@dataclasses.dataclass(eq=False)
class RunData:
    """
    The logged signals of one closed-loop run, one row per sample.

    A bag that lacks a stream has NaN in its column (``measured``) or its internals; the
    fields after ``final_state`` describe where a recorded run came from and are left at
    their defaults for a simulation.
    """

    scenario: str
    controller: str
    t: np.ndarray                 #: (n,) sample instants (s)
    measured: np.ndarray          #: (n, 3) measured θ (rad), θ̇ (rad/s), P_L (Pa)
    internals: np.ndarray         #: (n, len(INTERNALS)) controller internals, NaN if absent
    state: Optional[np.ndarray] = None           #: (n, 4) true θ, θ̇, P_L, x_v (simulation)
    disturbance_nm: Optional[np.ndarray] = None  #: true T_ed(t_k) (N·m) where it is known
    final_state: Optional[np.ndarray] = None     #: plant state after the last sample
    fault: Optional[np.ndarray] = None           #: (n,) fault code where recorded
    command_limit_v: float = 10.0                #: valve command limit of the run (V)
    label: str = ''                              #: legend label ('' : the controller's)
    path: str = ''                               #: the bag, for a recorded run
    namespace: str = '/'                         #: axis namespace of the bag's topics
    stamps_ns: Optional[np.ndarray] = None       #: (n,) sample stamps; default round(t·1e9)
    log_times_ns: Optional[np.ndarray] = None    #: (n,) log time of each sample's state
    metadata: Dict[str, Dict[str, str]] = dataclasses.field(default_factory=dict)
    counts: Dict[str, int] = dataclasses.field(default_factory=dict)  #: messages per topic
    samples_dropped: Dict[str, int] = dataclasses.field(default_factory=dict)
    # A recorded run's rig context (tools.analysis): what the metrics leave out and the plots
    # shade. The stamp of the first sensor sample (ns), active or not: the plots' time zero.
    first_stamp_ns: Optional[int] = None
    #: Stamps (ns) of sensor samples the controller did not answer (not active).
    inactive_stamps_ns: Optional[np.ndarray] = None
    #: The configured sample period (s) from the bag's metadata, else the stamp spacing.
    sample_period_s: Optional[float] = None
    #: The controller's lifecycle from its /diagnostics: (log time ns, state).
    lifecycle: List[Tuple[int, str]] = dataclasses.field(default_factory=list)
    #: The recorder's input-to-topic mapping ({} without one).
    inputs: Dict[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.stamps_ns is None:
            self.stamps_ns = np.round(np.asarray(self.t, dtype=np.float64) * 1e9).astype(
                np.int64)

    def signal(self, name: str) -> np.ndarray:
        """
        Return one signal by name.

        :param name: a controller internal (:data:`~hydraulic_arc.core.controllers.INTERNALS`:
            ``u``, ``yd``, ``t_hat``, ...), a measurement (:data:`MEASURED`), a true state
            (:data:`STATE`, simulation only), ``error`` or ``disturbance_nm``.
        :return: The (n,) array.
        :raises KeyError: if the run has no signal of that name.
        """
        if name in INTERNALS:
            return self.internals[:, INTERNALS.index(name)]
        if name in MEASURED:
            return self.measured[:, MEASURED.index(name)]
        if name in STATE and self.state is not None:
            return self.state[:, STATE.index(name)]
        if name == 'error':
            return self.error
        if name == 'disturbance_nm' and self.disturbance_nm is not None:
            return self.disturbance_nm
        raise KeyError(f'run has no signal {name!r} (internals, {", ".join(MEASURED)}'
                       f'{", the true state" if self.state is not None else ""}, error)')

    @property
    def error(self) -> np.ndarray:
        """Return the tracking error θ − y_d (rad): the true θ where known, else measured."""
        angle = self.state[:, 0] if self.state is not None else self.measured[:, 0]
        return angle - self.signal('yd')

    @property
    def command(self) -> np.ndarray:
        """Return the valve command u (V)."""
        return self.signal('u')

    @property
    def inactive_samples(self) -> int:
        """Return how many sensor samples the controller did not answer (0 if unknown)."""
        return 0 if self.inactive_stamps_ns is None else int(self.inactive_stamps_ns.size)

    @property
    def faulted(self) -> np.ndarray:
        """Return a mask of the samples with a latched fault (all False without fault data)."""
        if self.fault is None:
            return np.zeros(len(self.t), dtype=bool)
        return np.nan_to_num(self.fault) != 0

    @property
    def t_rel(self) -> np.ndarray:
        """Return the time from the run's first sensor sample (s), what the plots show."""
        zero = self.first_stamp_ns if self.first_stamp_ns is not None else (
            int(self.stamps_ns[0]) if len(self.stamps_ns) else 0)
        return (self.stamps_ns - zero) / 1e9

    @property
    def angle_rad(self) -> np.ndarray:
        """Return the measured θ (rad)."""
        return self.measured[:, 0]

    @property
    def velocity_rad_s(self) -> np.ndarray:
        """Return the measured θ̇ (rad/s); NaN where the bag has no ``velocity``."""
        return self.measured[:, 1]

    @property
    def load_pressure_pa(self) -> np.ndarray:
        """Return the measured P_L (Pa); NaN where the bag has no ``load_pressure``."""
        return self.measured[:, 2]
