"""The control thread of the in-process loop: read → the axis step → write, on deadlines.

:class:`ControlLoop` runs in a thread of its own, as ros2_control's controller manager runs
its update loop. Each cycle:

1. sleep until the deadline (:func:`~hydraulic_arc.hardware.clock.deadline_sleeper`:
   ``clock_nanosleep`` with TIMER_ABSTIME on CLOCK_MONOTONIC), note how late it woke;
2. under the axis lock: ``read(now)``; a new sample is answered by
   :meth:`~hydraulic_arc.core.axis.Axis.step` (every stamp, plausibility, age, following
   error, limit and ramp check of the topic mode); with none, the sensor timeout is judged
   (:meth:`~hydraulic_arc.core.axis.Axis.tick`);
3. ``write`` of the adapter's value: the command, or 0 V (the offset) when inactive or
   faulted;
4. the row goes to the trace ring (:class:`~hydraulic_arc.hardware.trace.TraceRing`);
5. the next deadline is one period on. Work that ends past it is an overrun: the deadlines
   it passed are skipped (the grid is kept, no burst of late cycles), counted, and
   ``safety.max_overrun_s`` of them in a row latch ``overrun``
   (:meth:`~hydraulic_arc.core.axis.Axis.cycle_overrun`).

An exception from the interface latches ``hardware_error`` and 0 V is written. Nothing in
the cycle waits on I/O (the interface must not), and nothing allocates beyond a few floats:
the statistics live in preallocated numpy arrays. Log lines are left to the node (the
``errors`` it polls), which writes them from its own thread.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable, Optional

import numpy as np

from hydraulic_arc.core.safety import Fault
from hydraulic_arc.hardware.clock import aligned_start, deadline_sleeper, monotonic_ns, \
    next_deadline
from hydraulic_arc.hardware.interface import HardwareError, check_sample
from hydraulic_arc.hardware.trace import ANSWERED, CHAMBERS, TraceRing

#: Wake-up lateness histogram: 1 µs bins, the last one for everything beyond.
LATE_BINS = 20_000


class ControlLoop:
    """The control thread over one axis and one hardware interface.

    :param axis: the :class:`~hydraulic_arc.core.axis.Axis` (activated by the caller).
    :param hardware: the interface (``read``, ``write``), activated by the caller.
    :param lock: the axis lock the node's services and parameters take too.
    :param chambers: the interface reads P_A and P_B (``pressure_source: chambers``).
    :param wall_stamps: the stamps are this host's system time: the age is checked.
    :param trace: where each cycle's row goes; None: no trace.
    :param on_start: called first in the thread (its real-time settings).
    :param between_cycles: called after a cycle that left more than half a period before
        the next deadline (the garbage collection that is due).
    """

    def __init__(self, axis, hardware, lock, chambers: bool = False, wall_stamps: bool = True,
                 trace: Optional[TraceRing] = None,
                 on_start: Callable[[], Any] = lambda: None,
                 between_cycles: Callable[[], Any] = lambda: None) -> None:
        self.axis = axis
        self.hardware = hardware
        self.lock = lock
        self.chambers = chambers
        self.wall_stamps = wall_stamps
        self.trace = trace
        self.on_start = on_start
        self.between_cycles = between_cycles
        self.period_ns = axis.period_ns
        self.phase = getattr(hardware, 'cycle_phase', None)
        #: The interface takes the ``valve_enable`` state too (an ``enable`` attribute).
        self._has_enable = hasattr(hardware, 'enable')
        #: The state row's bytes for the trace (the row is written in place, never rebound).
        self._state_bytes = memoryview(axis.state).cast('B')
        self.cycles = 0            # cycles run
        self.answered = 0          # cycles that answered a new sample
        self.no_sample = 0         # cycles whose read brought nothing new
        self.overruns = 0          # cycles whose work ended past the next deadline
        self.missed = 0            # deadlines passed by overruns (cycles not run)
        self.longest_missed = 0    # most deadlines missed in a row
        self.hardware_errors = 0   # exceptions from the interface
        self.late_hist = np.zeros(LATE_BINS, dtype=np.int64)
        self.late_max_ns = 0
        self.work_max_ns = 0
        self.work_total_ns = 0
        #: Lines for the node to log (appended here, taken by the node's thread).
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.started_ns = 0
        self.error: Optional[BaseException] = None

    # -- thread ----------------------------------------------------------------------------
    def start(self) -> None:
        """Start the control thread."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='control-loop', daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the control thread after its current cycle."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        try:
            self.on_start()
            sleep_until = deadline_sleeper()
            period = self.period_ns
            deadline = aligned_start(monotonic_ns(), period, self.phase)
            self.started_ns = deadline
            stop = self._stop
            lock = self.lock
            while not stop.is_set():
                sleep_until(deadline)
                woke = monotonic_ns()
                # The node stops the loop from a lifecycle transition that holds the lock:
                # then this thread ends without another read or write.
                while not lock.acquire(timeout=0.001):
                    if stop.is_set():
                        return
                try:
                    if stop.is_set():
                        return
                    self.cycle(woke, woke - deadline)
                finally:
                    lock.release()
                end = monotonic_ns()
                work = end - woke
                self.work_total_ns += work
                if work > self.work_max_ns:
                    self.work_max_ns = work
                deadline, missed = next_deadline(deadline, end, period)
                if self.axis.reference_started:
                    # A scenario's table was built in this cycle: a deliberate long step,
                    # not a lost cycle (as the topic mode's watchdog takes it).
                    self.axis.reference_started = False
                    deadline, missed = aligned_start(end, period, self.phase), 0
                if missed:
                    with lock:
                        if stop.is_set():
                            return
                        self.overran(missed)
                elif deadline - end > period // 2:
                    self.between_cycles()
        except BaseException as exc:  # noqa: BLE001 - the node reports it and sends 0 V
            self.error = exc
            self.errors.append(f'control loop stopped: {type(exc).__name__}: {exc}')
            with self.lock:
                self.axis.supervisor.latch(Fault.HARDWARE_ERROR,
                                           f'hardware error: control loop stopped: {exc}')
                self._write_zero()

    # -- one cycle -------------------------------------------------------------------------
    def cycle(self, woke_ns: int, late_ns: int) -> None:
        """Run one cycle that woke at ``woke_ns`` (monotonic), ``late_ns`` after its deadline
        (the caller holds the axis lock)."""
        axis = self.axis
        self.cycles += 1
        wall = time.time_ns()
        now_s = woke_ns * 1e-9
        answered = False
        stamp = 0
        theta = omega = p_l = p_a = p_b = math.nan
        try:
            raw = self.hardware.read(wall)
        except Exception as exc:  # noqa: BLE001 - any error of the rig's class
            self._fault('read', exc)
            raw = None
        if raw is not None:
            try:
                stamp, theta, omega, p_l, chambers = check_sample(raw, self.chambers)
            except HardwareError as exc:
                self._fault('read', exc)
            else:
                if chambers is not None:
                    p_a, p_b = chambers
                answered = axis.step(stamp, theta, omega, p_l, now_s, chambers,
                                     wall_ns=wall if self.wall_stamps else None)
        if answered:
            self.answered += 1
        else:
            self.no_sample += 1
            axis.tick(now_s)
        value = axis.valve_value
        if self._has_enable:
            self.hardware.enable = axis.enabled
        try:
            self.hardware.write(value)
        except Exception as exc:  # noqa: BLE001
            self._fault('write', exc)
            value = self._write_zero()
        late = late_ns if late_ns > 0 else 0
        if late > self.late_max_ns:
            self.late_max_ns = late
        self.late_hist[min(late // 1000, LATE_BINS - 1)] += 1
        trace = self.trace
        if trace is not None:
            trace.put(self.cycles, wall, stamp,
                      (ANSWERED if answered else 0) | (CHAMBERS if self.chambers else 0),
                      late * 1e-3, theta, omega, p_l, p_a, p_b, value, self._state_bytes)

    def overran(self, missed: int) -> None:
        """Count an overrun that passed ``missed`` deadlines; latch past max_overrun_s."""
        self.overruns += 1
        self.missed += missed
        self.longest_missed = max(self.longest_missed, missed)
        if self.axis.cycle_overrun(missed):
            self._write_zero()

    def _fault(self, where: str, exc: BaseException) -> None:
        self.hardware_errors += 1
        reason = f'hardware error: {where}(): {type(exc).__name__}: {exc}'
        if self.hardware_errors <= 10:
            self.errors.append(reason)
        self.axis.supervisor.latch(Fault.HARDWARE_ERROR, reason)
        self.axis.stop()

    def _write_zero(self) -> float:
        """Write 0 V (the adapter's offset) through the interface; return it."""
        value = self.axis.stop()
        try:
            self.hardware.write(value)
        except Exception as exc:  # noqa: BLE001 - nothing more can be done here
            self.hardware_errors += 1
            if self.hardware_errors <= 10:
                self.errors.append(f'hardware error: write() of 0 V: {type(exc).__name__}: '
                                   f'{exc}')
        return value

    # -- statistics ------------------------------------------------------------------------
    def late_percentile_us(self, q: float) -> Optional[float]:
        """Return the q-quantile (0..1) of the wake-up lateness in µs (1 µs bins)."""
        total = int(self.late_hist.sum())
        if not total:
            return None
        i = int(np.searchsorted(np.cumsum(self.late_hist), q * total, side='left'))
        return float(min(i, LATE_BINS - 1))

    def summary(self) -> dict:
        """Return the loop's counts and timing (``~/loop_stats`` in hardware mode)."""
        cycles = self.cycles
        return {'mode': 'hardware', 'sample_period_s': self.period_ns * 1e-9,
                'cycles': cycles, 'answered': self.answered, 'no_sample': self.no_sample,
                'overruns': self.overruns, 'missed_deadlines': self.missed,
                'overrun_percent': (100.0 * self.overruns / cycles) if cycles else 0.0,
                'longest_missed': self.longest_missed,
                'hardware_errors': self.hardware_errors,
                'wake_late_us': {'p50': self.late_percentile_us(0.5),
                                 'p99': self.late_percentile_us(0.99),
                                 'max': self.late_max_ns * 1e-3},
                'work_us': {'mean': (self.work_total_ns / cycles * 1e-3) if cycles else None,
                            'max': self.work_max_ns * 1e-3},
                'trace_rows': None if self.trace is None else self.trace.written,
                'trace_lost': None if self.trace is None else self.trace.lost}
