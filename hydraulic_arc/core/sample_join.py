"""The sample join: the sensor messages of one sample, joined by their stamps.

A sample is the angle, the velocity (unless it is estimated from the angle) and the load
pressure, or the two chamber pressures P_A, P_B with P_L = P_A − P_B. They arrive as
messages on separate topics, or several in one message (a JointState with the angle and
the velocity). :class:`SampleJoin` joins them by equal stamps (``max_stamp_skew_s`` = 0),
or takes the newest of each once their stamps lie within the skew, and hands over each
complete :class:`Sample`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

#: Input channels.
ANGLE, VELOCITY, PRESSURE, PRESSURE_A, PRESSURE_B = range(5)
#: The topic (relative name) of each channel.
CHANNEL_TOPICS = ('angle', 'velocity', 'load_pressure', 'pressure_a', 'pressure_b')
#: Incomplete samples kept at most; the oldest goes first.
PENDING_MAX = 64


class Sample(NamedTuple):
    """One complete sensor sample (the join hands over plain tuples of these fields)."""

    stamp_ns: int | None        #: None for an invalid stamp
    theta_rad: float
    omega_rad_s: float          #: NaN where the velocity is estimated (not joined)
    load_pressure_pa: float
    chambers_pa: tuple[float, float] | None   #: (P_A, P_B) where P_L was formed from them
    missing: str                #: why the configured joint is absent ('' when present)


def channels_of(velocity_source: str, pressure_source: str) -> tuple[int, ...]:
    """Return the channels a sample needs for these sources, ascending."""
    channels = [ANGLE]
    if velocity_source != 'estimate':
        channels.append(VELOCITY)
    channels += [PRESSURE] if pressure_source == 'load' else [PRESSURE_A, PRESSURE_B]
    return tuple(channels)


class SampleJoin:
    """Join channel values into samples; count what arrived on each channel.

    :param channels: the channels a sample needs (:func:`channels_of`).
    :param max_stamp_skew_s: 0: a sample is the values with one stamp; > 0: the newest
        value of each channel once their stamps lie within this skew.
    """

    def __init__(self, channels: tuple[int, ...], max_stamp_skew_s: float = 0.0) -> None:
        self.channels = channels
        self._n_channels = len(channels)
        self._wanted = [c in channels for c in range(5)]
        self._load_pressure = PRESSURE in channels
        self.set_skew(max_stamp_skew_s)
        #: Messages per channel, and the latest stamp of each (None: none yet).
        self.received = [0] * 5
        self.latest_stamps: list[int | None] = [None] * 5
        #: Values dropped as re-sends of the sample taken last (:meth:`by_stamp`).
        self.duplicates = 0
        self.clear()

    def set_skew(self, max_stamp_skew_s: float) -> None:
        """Use a new stamp skew from the next value on."""
        self.skew_ns = int(round(max_stamp_skew_s * 1e9))

    def clear(self) -> None:
        """Forget the incomplete samples."""
        self._pending: dict[int, list] = {}
        self._latest: list = [None] * 5
        self._fresh = [False] * 5

    @property
    def pending(self) -> int:
        """The number of incomplete samples held."""
        return len(self._pending)

    def arrived(self, channel: int, stamp_ns: int | None) -> bool:
        """Count a value's arrival; return True when a sample needs its channel."""
        self.received[channel] += 1
        self.latest_stamps[channel] = stamp_ns
        return self._wanted[channel]

    def with_invalid_stamp(self, channel: int, value: float | None, missing: str) -> Sample:
        """Return the sample of a value whose stamp is invalid: NaN on the other channels."""
        values: list = [None] * 5
        for c in self.channels:
            values[c] = (math.nan, '')
        values[channel] = (value, missing)
        return self._sample(None, values)

    def by_skew(self, channel: int, stamp_ns: int, value: float | None,
                missing: str) -> Sample | None:
        """Take the newest value of the channel; a sample once all lie within the skew."""
        self._latest[channel] = (stamp_ns, (value, missing))
        fresh = self._fresh
        fresh[channel] = True
        channels = self.channels
        if not all(fresh[c] for c in channels):
            return None
        latest = self._latest
        stamps = [latest[c][0] for c in channels]
        if max(stamps) - min(stamps) > self.skew_ns:
            return None
        for c in channels:
            fresh[c] = False
        values = [latest[c][1] if c in channels else None for c in range(5)]
        return self._sample(max(stamps), values)

    def by_stamp(self, stamp_ns: int, values: tuple, missing: str,
                 answered_ns: int | None) -> Sample | None:
        """Add one message's values ``((channel, value), ...)`` to the sample of its stamp.

        Counts each value's arrival. Older incomplete samples are dropped when a sample
        completes (they never complete now), and the oldest when more than
        :data:`PENDING_MAX` wait. A value with the stamp of the sample taken last that
        would start a new sample is a re-send: dropped and counted in :attr:`duplicates`.

        :param answered_ns: the stamp of the last sample taken (None: none yet).
        :return: the sample the message completed; None when it completed none.
        """
        received, latest, wanted = self.received, self.latest_stamps, self._wanted
        pending = self._pending
        done = None
        for channel, value in values:
            received[channel] += 1
            latest[channel] = stamp_ns
            if not wanted[channel]:
                continue
            entry = pending.get(stamp_ns)
            if entry is None:
                if stamp_ns == answered_ns:
                    self.duplicates += 1
                    continue
                entry = pending[stamp_ns] = [None, None, None, None, None, 0]
            if entry[channel] is None:
                entry[5] += 1                 # channels present
            entry[channel] = (value, missing)
            if entry[5] < self._n_channels:
                if len(pending) > PENDING_MAX:
                    del pending[min(pending)]
                continue
            del pending[stamp_ns]
            if pending:
                for old in [s for s in pending if s < stamp_ns]:
                    del pending[old]
            done = self._sample(stamp_ns, entry)
            answered_ns = stamp_ns        # its later values are re-sends now
        return done

    def _sample(self, stamp_ns: int | None, values: list) -> Sample:
        missing = ''
        for c in self.channels:           # ascending, as the channel numbers
            entry = values[c]
            if entry is not None and entry[1]:
                missing = entry[1]
                break
        theta = _number(values[ANGLE])
        omega = _number(values[VELOCITY])
        # Plain tuples in the order of Sample's fields: a named tuple's constructor is
        # Python code, and this runs for every sample.
        if self._load_pressure:
            return (stamp_ns, theta, omega, _number(values[PRESSURE]), None, missing)
        chambers = (_number(values[PRESSURE_A]), _number(values[PRESSURE_B]))
        return (stamp_ns, theta, omega, chambers[0] - chambers[1], chambers, missing)

    def waiting_for(self, max_stamp_skew_s: float) -> str:
        """Say which needed topics have not delivered, and the stamp skew seen."""
        silent = [CHANNEL_TOPICS[c] for c in self.channels if not self.received[c]]
        stamps = [self.latest_stamps[c] for c in self.channels
                  if self.latest_stamps[c] is not None]
        parts = []
        if silent:
            parts.append('no message yet on ' + ', '.join(silent))
        if len(stamps) > 1:
            parts.append(f'stamp skew {(max(stamps) - min(stamps)) * 1e-9:.6g} s '
                         f'(max_stamp_skew_s {max_stamp_skew_s:g})')
        return '; '.join(parts) or 'nothing received'


def _number(entry: tuple | None) -> float:
    if entry is None or entry[0] is None:
        return math.nan
    return entry[0]
