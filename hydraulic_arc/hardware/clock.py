"""Absolute deadlines on CLOCK_MONOTONIC: ``clock_nanosleep(TIMER_ABSTIME)``.

A loop that sleeps for "the period minus the work" drifts by every error of that
subtraction; one that sleeps until an absolute deadline and adds the period to the
deadline does not. :func:`sleep_until_ns` is libc's ``clock_nanosleep`` on CLOCK_MONOTONIC
with TIMER_ABSTIME (through ctypes, which releases the GIL for the call), the call
ros2_control's and most real-time loops wait with; where libc has none, ``time.sleep`` of the
time left (Python's own sleep uses an absolute monotonic deadline inside).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time

#: CLOCK_MONOTONIC, the clock :func:`time.monotonic_ns` reads (Linux).
CLOCK_MONOTONIC = getattr(time, 'CLOCK_MONOTONIC', 1)
TIMER_ABSTIME = 1
_EINTR = 4

monotonic_ns = time.monotonic_ns


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


def _libc_sleep():
    """Return libc's clock_nanosleep bound for absolute monotonic deadlines, or None."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        call = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    call.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                     ctypes.POINTER(_Timespec)]
    call.restype = ctypes.c_int
    spec = _Timespec()
    ref = ctypes.byref(spec)

    def sleep_until(deadline_ns: int) -> None:
        spec.tv_sec, spec.tv_nsec = divmod(deadline_ns, 1_000_000_000)
        while call(CLOCK_MONOTONIC, TIMER_ABSTIME, ref, None) == _EINTR:
            pass                    # a signal: sleep on to the same deadline
    return sleep_until


def _portable_sleep(deadline_ns: int) -> None:
    left = deadline_ns - monotonic_ns()
    if left > 0:
        time.sleep(left * 1e-9)


_SLEEP = _libc_sleep() if CLOCK_MONOTONIC == 1 else None

#: Sleep until ``deadline_ns`` of CLOCK_MONOTONIC (returns at once when it has passed).
#: One per thread: the libc form reuses one timespec, so each thread gets its own
#: through :func:`deadline_sleeper`.
sleep_until_ns = _SLEEP or _portable_sleep


def deadline_sleeper():
    """Return a ``sleep_until(deadline_ns)`` of its own (a thread's: no shared timespec)."""
    return _libc_sleep() or _portable_sleep if CLOCK_MONOTONIC == 1 else _portable_sleep


def next_deadline(deadline_ns: int, end_ns: int, period_ns: int) -> tuple[int, int]:
    """Return the next deadline after a cycle that began at ``deadline_ns`` and ended at
    ``end_ns``, and how many deadlines were missed (passed before the work ended).

    The deadlines stay on the grid deadline + n·period: a missed one is skipped, not run
    late in a burst, and the phase is kept.
    """
    missed = max(0, (end_ns - deadline_ns) // period_ns)
    return deadline_ns + (missed + 1) * period_ns, missed


def aligned_start(now_ns: int, period_ns: int, phase: float | None) -> int:
    """Return the first deadline: a period from now, or on the grid n·T + phase·T."""
    if phase is None:
        return now_ns + period_ns
    offset = int(round((phase % 1.0) * period_ns))
    n = (now_ns - offset) // period_ns + 2
    return n * period_ns + offset
