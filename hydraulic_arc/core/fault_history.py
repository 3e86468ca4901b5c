"""The controller's fault history: the last faults, the sample they came with, their clearing.

A plain class without ROS, fed by :class:`hydraulic_arc.core.axis.Axis` (it records each
latch of new fault bits and each clearing) and read by ``controller_node`` (``/diagnostics``
and the ``~/fault_history`` service). A fault reset and a deactivate/activate keep the
history: it is what a commissioning engineer reads after the valve went to 0 V.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import time
from typing import Callable

from hydraulic_arc.core.safety import fault_names

#: How many faults the history keeps (the oldest drop out).
CAPACITY = 8


def _number(value: float | None) -> float | None:
    """Return ``value`` for JSON: None where it is missing or not finite (strict JSON)."""
    if value is None or not math.isfinite(value):
        return None
    return float(value)


@dataclasses.dataclass
class FaultRecord:
    """One latch of new fault bits, with the sample and command of that moment."""

    time_s: float                   #: when it latched, the history's clock (s)
    bits: int                       #: the bits this latch added
    reason: str                     #: why, as the supervisor said it
    stamp_ns: int | None            #: stamp of the latest sample answered (None: none yet)
    theta_rad: float                #: its angle
    omega_rad_s: float              #: its velocity
    load_pressure_pa: float         #: its load pressure P_L
    command_v: float                #: the command in effect just before the fault (V)
    cleared_by: str = ''            #: 'reset_fault' or 'activate'; '' while latched
    cleared_s: float | None = None  #: when it was cleared, the history's clock (s)

    def as_dict(self) -> dict:
        """Return the record as plain JSON-ready values (non-finite numbers as None)."""
        return {'time_s': self.time_s, 'bits': self.bits, 'names': fault_names(self.bits),
                'reason': self.reason, 'stamp_ns': self.stamp_ns,
                'theta_rad': _number(self.theta_rad), 'omega_rad_s': _number(self.omega_rad_s),
                'load_pressure_pa': _number(self.load_pressure_pa),
                'command_v': _number(self.command_v), 'cleared_by': self.cleared_by or None,
                'cleared_s': self.cleared_s}


class FaultHistory:
    """The last :data:`CAPACITY` faults, oldest first.

    :param capacity: how many records to keep (the oldest drop out past it).
    :param clock: the time of a record in seconds (the node: system time, ``time.time``).
    """

    def __init__(self, capacity: int = CAPACITY,
                 clock: Callable[[], float] = time.time) -> None:
        if capacity < 1:
            raise ValueError(f'capacity must be at least 1, got {capacity}')
        self.capacity = capacity
        self.clock = clock
        self._records: collections.deque[FaultRecord] = collections.deque(maxlen=capacity)
        self.total = 0              #: faults recorded since start, the dropped ones too

    def record(self, bits: int, reason: str, sample: tuple | None,
               command_v: float) -> FaultRecord:
        """Record a latch of new fault bits.

        :param sample: (stamp_ns, θ, θ̇, P_L, ...) of the latest sample answered, or None.
        :param command_v: the command in effect just before the fault.
        """
        if sample is None:
            stamp_ns, theta, omega, p_l = None, math.nan, math.nan, math.nan
        else:
            stamp_ns, theta, omega, p_l = sample[0], sample[1], sample[2], sample[3]
        entry = FaultRecord(self.clock(), int(bits), reason, stamp_ns, theta, omega, p_l,
                            command_v)
        self._records.append(entry)
        self.total += 1
        return entry

    def cleared(self, by: str) -> int:
        """Mark every record not yet cleared as cleared ``by`` now; return how many."""
        now = None
        count = 0
        for entry in self._records:
            if not entry.cleared_by:
                now = self.clock() if now is None else now
                entry.cleared_by, entry.cleared_s = by, now
                count += 1
        return count

    @property
    def records(self) -> list[FaultRecord]:
        """The records kept, oldest first."""
        return list(self._records)

    def __len__(self) -> int:
        return len(self._records)

    def as_list(self) -> list[dict]:
        """Return the records kept as dictionaries, oldest first."""
        return [entry.as_dict() for entry in self._records]

    def to_json(self) -> str:
        """Return ``{"capacity", "total", "faults": [...]}`` as compact JSON (the service)."""
        return json.dumps({'capacity': self.capacity, 'total': self.total,
                           'faults': self.as_list()}, separators=(',', ':'))

    def compact(self) -> str:
        """Return the records as one compact JSON list (the ``/diagnostics`` value)."""
        return json.dumps(self.as_list(), separators=(',', ':'))
