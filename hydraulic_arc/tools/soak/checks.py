"""The soak's checks: those of one event (a base of the harness) and those of the whole run."""

from __future__ import annotations

import math
import os
import pathlib
import time
from typing import Any, Callable, Sequence

from hydraulic_arc.core.safety import Fault, SafetyParams, fault_names
from hydraulic_arc.tools.soak.event import (DETECT_WAIT_S, HOLD_S, INJECTED_KINDS,
                                            LOAD_EVIDENCE, LOAD_FAULTS, LOAD_LOOKBACK_S,
                                            MAX_LOAD_RESETS, RECOVERY_S, RSS_GROWTH_LIMIT_MIB,
                                            SOFT_LIMIT_BIT, TRACKED_S, TRANSPORT_S, WATCHDOG_S,
                                            Event)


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

    def load_evidence(self, since: float, bits: int) -> str:
        """Return why the machine's load caused fault ``bits`` seen since ``since``; '' if not.

        Only faults of :data:`~.event.LOAD_FAULTS` qualify, and each set bit needs its
        evidence (:data:`~.event.LOAD_EVIDENCE`): a gap in the stamps of the samples the
        controller answered, within :data:`~.event.LOAD_LOOKBACK_S` before the first
        faulted state, of at least the bit's share of its limit. A fault on a stream without
        such a gap is the controller's, not the machine's.
        """
        bits &= ~SOFT_LIMIT_BIT
        if not bits or bits & ~LOAD_FAULTS:
            return ''
        rows = self.states_since(since)
        first = next((r for r in rows if r[4] & ~SOFT_LIMIT_BIT), None)
        if first is None:
            return ''
        # The onset: the fault may have latched before ``since`` (latched bits stay set).
        states = list(self.states)
        at = next(i for i in range(len(states) - 1, -1, -1) if states[i] is first)
        while at > 0 and states[at - 1][4] & bits:
            at -= 1
        onset = states[at][0]
        window = [r[1] for r in states if onset - LOAD_LOOKBACK_S <= r[0] <= onset]
        gaps = [(b - a) * 1e-9 for a, b in zip(window, window[1:])]
        gap = max(gaps, default=0.0)
        why = []
        for name, (limit_key, share) in LOAD_EVIDENCE.items():
            bit = int(getattr(Fault, name, 0))
            if not bits & bit:
                continue
            if limit_key is None:
                why.append(f'{name.lower()} (measured by the controller)')
                continue
            limit = self.node_params.get(limit_key)
            if limit is None and limit_key.startswith('safety.'):    # not asked: the default
                limit = getattr(SafetyParams(), limit_key.split('.', 1)[1], None)
            if limit is None:
                return ''
            limit = float(limit)
            if gap < share * limit:
                return ''
            why.append(f'{name.lower()} after a {gap * 1e3:.0f} ms gap in the answered samples '
                       f'(>= {share:g} x {limit_key} {limit * 1e3:g} ms)')
        return '; '.join(why) + f'; load average {os.getloadavg()[0]:.1f}'

    def expect_zero(self, event: Event, t0: float, bit: int,
                    restore: Callable[[], tuple[bool, str]] | None = None,
                    stamps: Sequence[int] = (), while_waiting: Callable[[], None] | None = None,
                    require_answer: bool = True) -> None:
        """Check an event that must give 0 V: the fault bit (if any), 0 V in time, then
        restore (default: reset the fault) and check the recovery.

        :param require_answer: at least one of ``stamps`` must be answered (False for
            injected stamps: the controller latches on their arrival and answers only the
            newest complete sample, so a newer one may supersede them, unanswered).
        """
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
        event.wall_restore_ns = time.time_ns()
        if bit:
            event.detected = seen()
            # The faulty samples themselves are answered with 0 V and the bit (each one
            # that was answered; at least one must be).
            answers = {stamp: self.answer_to(stamp) for stamp in stamps}
            answered = {k: a for k, a in answers.items() if a is not None}
            if stamps and not answered and require_answer:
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
            since = time.monotonic()
            back, bits = self._wait_tracking(seen)
            why = self.load_evidence(since, bits) if bits else ''
            if back or not why or event.load_resets >= MAX_LOAD_RESETS:
                if bits and not why:
                    event.detail += (f' fault {fault_names(bits)} on the way back without '
                                     f'evidence of load;')
                break
            event.load_resets += 1
            ok, message = self.reset_fault()
            event.detail += f' load fault {why} on the way back, reset: {message};'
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
            # A fault of LOAD_FAULTS with the evidence of the load is the machine's
            # (counted in load_resets); any other means the event faulted the axis.
            why = self.load_evidence(t0, bits)
            if why:
                event.load_resets += 1
            else:
                event.detected = False
            event.detail += f' fault {fault_names(bits)} appeared ({why or "no load seen"});'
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


def stall_times_from_bag(path: pathlib.Path, events: list[Event], timeout_s: float) -> None:
    """Time each stall's 0 V by the bag's publish times; set its ``time_to_zero_s``.

    A stall of the simulator is a stall of the sensor stream: the delay runs from the
    publication of the last complete sample before the SIGSTOP (the last stamp on all three
    sensor topics; the latest of its three publish times) to the first ``valve_command`` of
    0 V after which every command until the restore is 0 V. It must be within
    ``safety.sensor_timeout_s`` + :data:`~.event.WATCHDOG_S` (``limit_s`` of the event),
    with no allowance for the soak's own transport: both ends are the publishers' clocks.
    The soak's live figure stays in ``live_time_to_zero_s``.
    """
    from mcap.reader import make_reader

    from hydraulic_arc.bags.wire import SensorParser, parse_float64

    stalls = [e for e in events if e.kind == 'stall' and e.wall_stop_ns and e.wall_restore_ns]
    if not stalls or not path.exists():
        return
    parser = SensorParser()
    sensors = {'/angle': lambda d: parser.joint_array(d, 0),
               '/velocity': lambda d: parser.joint_array(d, 1),
               '/load_pressure': parser.fluid_pressure}
    lookback = 2 * 10 ** 9
    published: dict[str, dict[int, int]] = {t: {} for t in sensors}     # stamp -> publish
    commands: list[tuple[int, float]] = []
    with open(path, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(
                topics=[*sensors, '/valve_command']):
            t = message.publish_time
            if not any(e.wall_stop_ns - lookback <= t <= e.wall_restore_ns for e in stalls):
                continue
            if channel.topic == '/valve_command':
                value = parse_float64(message.data)
                if value is not None and not (value == 0.0 and math.copysign(1.0, value) < 0):
                    commands.append((t, value))          # -0.0: the soak's foreign commander
            else:
                parsed = sensors[channel.topic](message.data)
                if parsed is not None:
                    published[channel.topic][parsed[0]] = t
    for event in stalls:
        complete = [max(published[t][stamp] for t in sensors)
                    for stamp in set.intersection(*(set(published[t]) for t in sensors))
                    if all(published[t][stamp] <= event.wall_stop_ns for t in sensors)]
        event.live_time_to_zero_s = event.time_to_zero_s
        if not complete:
            event.time_to_zero_s, event.zero_in_time = None, False
            event.detail += ' no complete sample before the stall in the bag;'
            continue
        last = max(complete)
        window = [(t, v) for t, v in commands if last < t < event.wall_restore_ns]
        first_zero = None
        for t, v in reversed(window):
            if v != 0.0:
                break
            first_zero = t
        event.time_to_zero_s = None if first_zero is None else (first_zero - last) * 1e-9
        event.zero_in_time = (event.time_to_zero_s is not None
                              and event.time_to_zero_s <= timeout_s + WATCHDOG_S)
        event.detail += (f' by the bag: last complete sample published {last}, 0 V after '
                         f'{event.time_to_zero_s} s (live {event.live_time_to_zero_s} s);')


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
        # A load fault the supervisor caught is no failure (counted, with its evidence); a
        # fault without an injection and without evidence of load is.
        'no_unexpected_fault': {'ok': all(e.load_evidence for e in unexpected),
                                'faults': [f'{e.t_s:.1f} s {e.variant}' for e in unexpected
                                           if not e.load_evidence],
                                'load_faults': [f'{e.t_s:.1f} s {e.variant}: {e.load_evidence}'
                                                for e in unexpected if e.load_evidence],
                                'load_resets': sum(e.load_resets for e in events),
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
