"""The soak's checks: those of one event (a base of the harness) and those of the whole run."""

from __future__ import annotations

import math
import pathlib
import time
from typing import Any, Callable, Sequence

from hydraulic_arc.tools.soak.event import (DETECT_WAIT_S, HOLD_S, INJECTED_KINDS, LOAD_FAULTS,
                                            MAX_LOAD_RESETS, RECOVERY_S, RSS_GROWTH_LIMIT_MIB,
                                            SOFT_LIMIT_BIT, TRACKED_S, TRANSPORT_S, Event)


class EventChecks:
    """The checks of one event, on the observations of :class:`~.harness.Soak`.

    A base of ``Soak``: it reads ``states`` (rows of receive time, stamp, u, e, fault) and
    ``commands`` (receive time, value), and uses ``spin``, ``reset_fault`` and
    ``error_limit`` of the harness.
    """

    def fault_seen(self, since: float, bit: int) -> Callable[[], bool]:
        return lambda: any(row[4] & bit for row in self.states_since(since))

    def answer_to(self, stamp_ns: int) -> tuple[float, int] | None:
        """Return (u, fault) of the controller_state answering this stamp, None if none."""
        for _, stamp, u, _, fault in reversed(self.states):
            if stamp == stamp_ns:
                return u, fault
        return None

    def time_to_zero(self, t0: float, t1: float) -> float | None:
        """Return the delay from t0 to the first command of 0 V after which every command
        received before t1 is 0 V; None when the last command before t1 is not 0 V."""
        window = [(t, v) for t, v in self.commands if t0 <= t < t1]
        if not window or window[-1][1] != 0.0:
            return None
        first = window[-1][0]
        for t, v in reversed(window):
            if v != 0.0:
                break
            first = t
        return first - t0

    def unexpected_fault(self, since: float) -> int:
        """Return the fault bits (soft limit aside) seen in controller_state since then."""
        bits = 0
        for row in self.states_since(since):
            bits |= row[4] & ~SOFT_LIMIT_BIT
        return bits

    def expect_zero(self, event: Event, t0: float, bit: int,
                    restore: Callable[[], tuple[bool, str]] | None = None,
                    stamps: Sequence[int] = (), while_waiting: Callable[[], None] | None = None
                    ) -> None:
        """Check an event that must give 0 V: the fault bit (if any), 0 V in time, then
        restore (default: reset the fault) and check the recovery."""
        seen = self.fault_seen(t0, bit) if bit else (lambda: False)
        # Wait for the fault well past its documented time: a late detection is measured
        # (time to 0 V), and a reset sent before it came would clear nothing.
        end = time.monotonic() + (DETECT_WAIT_S if bit else (event.limit_s or 0.0)
                                  + TRANSPORT_S)
        while time.monotonic() < end and not seen():
            if while_waiting is not None:
                while_waiting()
            self.spin(0.02)
        self.spin(HOLD_S)
        t_restore = time.monotonic()
        if bit:
            event.detected = seen()
            # The faulty samples themselves are answered with 0 V and the bit (each one
            # that was answered; at least one must be).
            answers = {stamp: self.answer_to(stamp) for stamp in stamps}
            answered = {k: a for k, a in answers.items() if a is not None}
            if stamps and not answered:
                event.detected = False
                event.detail += f' none of stamps {list(stamps)} answered;'
            for stamp, (u, fault) in answered.items():
                if u != 0.0 or not fault & bit:
                    event.detected = False
                    event.detail += f' answer to stamp {stamp}: u {u}, fault {fault};'
        delay = self.time_to_zero(t0, t_restore)
        event.time_to_zero_s = delay
        event.zero_in_time = delay is not None and delay <= (event.limit_s or 0.0) + TRANSPORT_S
        ok, message = (restore or self.reset_fault)()
        event.detail += f' restore: {message}'
        self.check_recovery(event, ok)

    def check_recovery(self, event: Event, restored: bool = True) -> None:
        """Wait for tracking (no fault, |e| within the limit) for TRACKED_S without a break.

        A fault of :data:`LOAD_FAULTS` on the way is reset again, at most
        :data:`MAX_LOAD_RESETS` times (counted in ``load_resets``): on a shared machine a
        starved simulator or a late command causes them without any injection.
        """
        t0 = time.monotonic()
        seen = {'bits': 0, 'max_abs_e': 0.0, 'states': 0}
        back = False
        while True:
            back, bits = self._wait_tracking(seen)
            if back or not bits or bits & ~(LOAD_FAULTS | SOFT_LIMIT_BIT) \
                    or event.load_resets >= MAX_LOAD_RESETS:
                break
            event.load_resets += 1
            ok, message = self.reset_fault()
            event.detail += f' load fault {bits} on the way back, reset: {message};'
        event.recovered = restored and back
        event.recovery_s = time.monotonic() - t0 if back else None
        if not back:
            event.detail += (f" not tracking within {RECOVERY_S:g} s ({seen['states']} states, "
                             f"fault bits {seen['bits']}, max |e| {seen['max_abs_e']:.3g} rad)")

    def _wait_tracking(self, seen: dict[str, Any]) -> tuple[bool, int]:
        """Spin until TRACKED_S of tracking (True, 0), a latched fault (False, bits), or
        RECOVERY_S without either (False, 0)."""
        t0 = time.monotonic()
        good_since: list[float | None] = [None]
        scanned = [t0]
        latched = [0]

        def done() -> bool:
            for t, _, u, e, fault in self.states_since(scanned[0]):
                scanned[0] = math.nextafter(t, math.inf)
                seen['states'] += 1
                seen['bits'] |= fault
                if math.isfinite(e):
                    seen['max_abs_e'] = max(seen['max_abs_e'], abs(e))
                if fault & ~SOFT_LIMIT_BIT:
                    latched[0] = fault & ~SOFT_LIMIT_BIT
                    return True
                if not (math.isfinite(e) and abs(e) <= self.error_limit):
                    good_since[0] = None
                elif good_since[0] is None:
                    good_since[0] = t
            return good_since[0] is not None and time.monotonic() - good_since[0] >= TRACKED_S
        finished = self.spin(RECOVERY_S, done)
        return finished and not latched[0], latched[0]

    def expect_no_fault(self, event: Event, t0: float, settle_s: float = 0.5) -> None:
        """Check an event that must not fault the axis: no fault bit, tracking goes on."""
        self.spin(settle_s)
        bits = self.unexpected_fault(t0)
        if bits:
            # A fault of LOAD_FAULTS only is the machine's (counted in load_resets); any
            # other bit means the event faulted the axis.
            if bits & ~LOAD_FAULTS:
                event.detected = False
            else:
                event.load_resets += 1
            event.detail += f' fault bits {bits} appeared;'
            self.reset_fault()
        self.check_recovery(event)


def read_bag_counts(path: pathlib.Path, windows: dict[str, tuple[int, int]]) -> dict[str, int]:
    """Count per topic the bag's messages whose publish time lies in [first, last]."""
    from mcap.reader import make_reader

    counts = dict.fromkeys(windows, 0)
    with open(path, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(windows)):
            first, last = windows[channel.topic]
            if first <= message.publish_time <= last:
                counts[channel.topic] += 1
    return counts


def run_checks(report: dict[str, Any], events: list[Event]) -> dict[str, dict[str, Any]]:
    """Return each check: ok and the figures behind it."""
    injected = [e for e in events if e.kind in INJECTED_KINDS]
    by_kind = report['by_kind']
    outputs = report['outputs']
    bag = report.get('bag_topics', {})
    rss = report['rss_mib']
    missing = [k for k in INJECTED_KINDS if not by_kind[k]['events']]
    zero = [e for e in injected if e.limit_s is not None]
    # The soak's own subscription may drop under load (keep-last history); the bag must
    # not: it holds at least every message the soak received in the same window.
    lost = {t: c for t, c in bag.items() if c['in_bag'] < c['received']}
    unexpected = [e for e in events if e.kind == 'unexpected']
    codes = report.get('child_exit_status', {})
    return {
        'every_kind_injected': {'ok': not missing, 'missing': missing},
        'no_bad_output': {'ok': outputs['bad'] == 0, 'bad': outputs['bad'],
                          'examples': outputs['bad_examples']},
        'detected': {'ok': all(e.detected for e in injected),
                     'failed': [f'{e.kind}:{e.variant}' for e in injected if not e.detected]},
        'zero_v_held': {'ok': all(e.time_to_zero_s is not None for e in zero),
                        'failed': [f'{e.kind}:{e.variant}' for e in zero
                                   if e.time_to_zero_s is None]},
        'zero_v_in_time': {'ok': all(e.zero_in_time for e in zero),
                           'failed': [f'{e.kind}:{e.variant} {e.time_to_zero_s}'
                                      for e in zero if not e.zero_in_time]},
        'recovered': {'ok': all(e.recovered for e in events),
                      'failed': [f'{e.kind}:{e.variant}' for e in events if not e.recovered]},
        'no_unexpected_fault': {'ok': not unexpected,
                                'faults': [e.variant for e in unexpected],
                                'load_faults_only': all(e.unexpected_bits & ~LOAD_FAULTS == 0
                                                        for e in unexpected)},
        'bag_complete': {'ok': bool(bag) and not lost and report.get('recorder_caught_up',
                                                                     False),
                         'lost': lost},
        'memory_flat': {'ok': rss['warm'] is not None
                        and rss['growth_after_warm_mib'] <= RSS_GROWTH_LIMIT_MIB,
                        'growth_mib': rss.get('growth_after_warm_mib'),
                        'limit_mib': RSS_GROWTH_LIMIT_MIB},
        'clean_exit': {'ok': bool(codes) and all(c == 0 for c in codes.values()),
                       'exit_status': codes},
    }
