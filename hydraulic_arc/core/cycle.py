"""The controller's cycle: the freshest sample only, and the watchdog over its own process.

Two policies, each given a clock so that they are tested without ROS:

- :class:`Backlog`: after a stall of the process (or a burst) a queue of samples waits.
  Answering them one by one would send commands computed from old samples, so the node
  takes what waits, holds only the newest complete sample and answers it; the superseded
  ones are counted as skipped, and an answer after skipped samples is an overrun.
- :class:`Watchdog`: the sensor timeout, and holes in this process's own cycle. The
  watchdog ticks every :data:`WATCHDOG_PERIOD_S` in a thread of its own, so its 0 V does
  not depend on the executor. A hole is a time in which neither the watchdog nor the sample
  path ran: past :data:`WATCHDOG_STALL_S` (and past ``safety.max_overrun_s``) while the
  axis was cycling, the process stalled while the driver kept publishing (SIGSTOP, a
  starved or swapped-out process) and ``OVERRUN`` latches. A late tick defers the sensor
  timeout by one tick: the samples that came meanwhile may still wait behind it.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

#: Watchdog period (s), and the gap between two signs of life that means the process stalled.
WATCHDOG_PERIOD_S = 0.01
WATCHDOG_STALL_S = 0.1


def next_tick(scheduled_s: float, now_s: float,
              period_s: float = WATCHDOG_PERIOD_S) -> tuple[float, float]:
    """Return the watchdog's next tick time and the wait until it (steady clock, s).

    The ticks keep to absolute deadlines, one period apart, so they do not drift with the
    time each tick takes. A tick already late (the process did not run) restarts the
    schedule from now instead of a burst of ticks to catch up.
    """
    scheduled_s += period_s
    delay_s = scheduled_s - now_s
    if delay_s < 0.0:
        return now_s, 0.0
    return scheduled_s, delay_s


class Backlog:
    """Hold the newest complete sample until it is answered; count what it superseded."""

    def __init__(self) -> None:
        self.skipped = 0          # complete samples superseded by a newer one
        self.overruns = 0         # answers that came after skipped samples
        self.longest_overrun = 0  # most samples skipped in a row
        self.last_skipped = 0     # samples skipped before the latest answer
        self.last_overrun = False  # the latest answer came after skipped samples
        self.resync()

    def resync(self) -> None:
        """Forget the held sample; the next answer starts the cycle (no overrun before it)."""
        self.held: tuple | None = None
        self._skipping = 0
        #: Answered since the stream was synchronised (the cycle runs).
        self.cycling = False

    def hold(self, sample: tuple) -> None:
        """Hold ``sample`` as the newest; the one it supersedes is skipped."""
        if self.held is not None:
            self.skipped += 1
            self._skipping += 1
        self.held = sample

    def take(self) -> tuple | None:
        """Return the held sample (None: none) and count the samples it superseded.

        Before the first answer since (re)synchronisation there is no cycle to overrun: the
        queue that filled while the node came up is skipped, not an overrun.
        """
        held = self.held
        if held is None:
            return None
        self.held = None
        skipped, self._skipping = self._skipping, 0
        self.last_skipped = skipped
        cycling, self.cycling = self.cycling, True
        self.last_overrun = bool(skipped and cycling)
        if self.last_overrun:
            self.overruns += 1
            self.longest_overrun = max(self.longest_overrun, skipped)
        return held

    def answered_now(self) -> None:
        """Count an answer to a sample that was not held (nothing skipped before it)."""
        self.last_skipped = 0
        self.last_overrun = False
        self.cycling = True


@dataclasses.dataclass(frozen=True)
class Tick:
    """What one watchdog tick asks of the node."""

    stalled: bool = False     #: a stall of this process latched ``OVERRUN``: 0 V now
    timed_out: bool = False   #: the sensor timeout latched: 0 V now
    late: bool = False        #: the tick came late; the sensor timeout was not judged

    @property
    def send_zero(self) -> bool:
        """0 V must go out now."""
        return self.stalled or self.timed_out


class Watchdog:
    """Judge the sensor timeout and the holes in this process's cycle, given a clock.

    :param axis: the axis (:meth:`~hydraulic_arc.core.axis.Axis.tick`,
        :meth:`~hydraulic_arc.core.axis.Axis.process_stalled`).
    :param wall_stamps: the stamps are this host's wall clock; without them (a lock-step
        simulator that waits for us) a hole is no stall.
    :param clock: the steady clock, seconds (``time.monotonic``; a fake one in tests).
    """

    def __init__(self, axis, wall_stamps: bool, clock: Callable[[], float]) -> None:
        self.axis = axis
        self.wall_stamps = wall_stamps
        self.clock = clock
        self._tick_at: float | None = None    # the last tick
        self._alive_at: float | None = None   # the last tick or sample
        #: Ticks that came late (the process did not run for a while).
        self.stalls = 0

    def judge_hole(self, now: float) -> bool:
        """Note a sign of life at ``now``; return True when a stall latched ``OVERRUN``.

        A hole by either loop callback counts: a tick that comes late while samples were
        answered meanwhile is the executor's or the scheduler's delay of the watchdog, not
        a stall of the process. Judged from :data:`WATCHDOG_STALL_S` on
        (``max_overrun_s`` where longer); a shorter hole is left to the skipped-sample
        count, which sees it where samples queued.
        """
        previous, self._alive_at = self._alive_at, now
        if previous is None or not self.wall_stamps:
            return False
        stall_s = now - previous - WATCHDOG_PERIOD_S
        return stall_s > WATCHDOG_STALL_S and self.axis.process_stalled(stall_s)

    def tick(self) -> Tick:
        """Run one watchdog tick at the clock's time now."""
        now = self.clock()
        # The first tick has no previous one: configure and activate may have run before
        # the executor spun, and a sample may be answered first.
        previous, self._tick_at = self._tick_at, now
        late = previous is not None and now - previous > WATCHDOG_STALL_S
        stalled = self.judge_hole(now)
        if late and self.axis.active:
            # The samples that came while this process did not run may still wait behind
            # this tick: judging the sensor timeout now would blame the sensors for our own
            # stall. It is judged at the next tick.
            self.stalls += 1
            return Tick(stalled=stalled, late=True)
        return Tick(stalled=stalled, timed_out=self.axis.tick(now))

    def restart(self) -> None:
        """Take now as the last sign of life (after a deliberate long step: a table built)."""
        self._tick_at = self._alive_at = self.clock()
