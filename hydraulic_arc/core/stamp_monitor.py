"""The stamp monitor: plausibility and spacing of the sample stamps, and the axis time.

A sample's stamp must advance, by no more than max(steady time elapsed, T_s) +
``safety.stamp_window_s`` beyond the last stamp. A stamp further ahead, or more than the
window back (a driver clock step, a bad stamp, ``nanosec`` ≥ 1e9), latches
``STAMP_IMPLAUSIBLE`` and is not taken as the last stamp, so one bad stamp cannot block the
stream. A stamp back by less than the window is an out-of-order message: dropped, and
``safety.max_stamps_behind`` of them in a row latch ``STAMP_IMPLAUSIBLE``. The spacing of
the stamps (the median of 64 differences) is checked against T_s
(``SAMPLE_PERIOD_MISMATCH``, which also catches stamps that do not advance).

The *axis time* is max(stamp time, steady time) since the stream was synchronised: the
following-error window and the command ramp run on it, so a stalled stamp clock cannot stop
them, nor can a lock-step simulation running faster than real time.
"""

from __future__ import annotations

import statistics

from hydraulic_arc.core.safety import Fault, SafetyParams, SafetySupervisor

#: Stamp differences per sample-period measurement.
PERIOD_BLOCK = 64


class StampMonitor:
    """Judge each sample's stamp; measure the stamps' spacing; keep the axis time.

    :param supervisor: where the stamp faults latch.
    :param sample_period_s: T_s, the spacing the stamps must have.
    """

    def __init__(self, supervisor: SafetySupervisor, sample_period_s: float) -> None:
        self.supervisor = supervisor
        self.configure(sample_period_s, supervisor.params)
        self.resync()

    def configure(self, sample_period_s: float, safety: SafetyParams) -> None:
        """Use a new sample period and new limits from the next stamp on."""
        self.sample_period_s = sample_period_s
        self.period_ns = int(round(sample_period_s * 1e9))
        self.window_ns = int(safety.stamp_window_s * 1e9)

    def resync(self) -> None:
        """Forget the stream: the next stamp is taken as it comes."""
        #: The last stamp taken (ns), and the steady time it came at; None: none yet.
        self.last_ns: int | None = None
        self._last_now_s = 0.0
        self._anchor: tuple[int, float] | None = None
        #: max(stamp time, steady time) since the first stamp taken (s).
        self.axis_time_s = 0.0
        self._diffs = [0] * PERIOD_BLOCK   # stamp differences (ns), ints
        self._n_diffs = 0
        #: Consecutive samples stamped before the last one.
        self.behind = 0
        #: The median stamp spacing of the last full block (s); None: not measured yet.
        self.measured_period_s: float | None = None

    def check_arrival(self, topic: str, stamp_ns: int) -> None:
        """Latch ``STAMP_IMPLAUSIBLE`` for a message stamped further back than the window.

        Judged on arrival, because such a message may never complete a sample (a newer
        sample completes first and the join drops the older incomplete one), and waiting
        for it would leave the fault to the sensor timeout. Where it does complete a
        sample, :meth:`check` answers that sample with the fault as well.
        """
        last = self.last_ns
        sup = self.supervisor
        if (last is not None and last - stamp_ns > self.window_ns
                and not sup.fault_code & Fault.STAMP_IMPLAUSIBLE):
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      f'stamp implausible: {topic} stamped {ns_text(stamp_ns)}, '
                      f'{(last - stamp_ns) * 1e-9:.6g} s before the last sample '
                      f'{ns_text(last)} (window {sup.params.stamp_window_s:g} s)')

    def check(self, stamp_ns: int | None, now_s: float, started: bool) -> bool | None:
        """Judge a complete sample's stamp: True plausible, False implausible, None to drop.

        A plausible stamp becomes the last stamp, advances the axis time and adds to the
        spacing measurement.

        :param now_s: steady clock.
        :param started: a sample was answered since the stream was synchronised; before
            that, a first sample far ahead of the last is the stream starting late (a
            driver or simulator coming up, a first delivery held back), not a clock step.
        """
        sup = self.supervisor
        window_ns = self.window_ns
        if stamp_ns is None or stamp_ns < 0:
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      'stamp implausible: invalid header stamp (nanosec >= 1e9 or negative)')
            return False
        last = self.last_ns
        if last is None:
            self._take_first(stamp_ns, now_s)
            return True
        diff = stamp_ns - last
        if diff == 0:
            return None
        if diff < 0:
            if -diff <= window_ns:
                self.behind += 1
                if self.behind < sup.params.max_stamps_behind:
                    return None
                sup.latch(Fault.STAMP_IMPLAUSIBLE,
                          f'stamp implausible: {self.behind} samples in a row stamped before '
                          f'the last sample {ns_text(last)} (latest {-diff * 1e-9:.6g} s '
                          'before it)')
                return False
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      f'stamp implausible: {ns_text(stamp_ns)} is {-diff * 1e-9:.6g} s before '
                      f'the last sample {ns_text(last)} (window {sup.params.stamp_window_s:g} s)')
            return False
        steady_ns = int((now_s - self._last_now_s) * 1e9)
        if diff > max(steady_ns, self.period_ns) + window_ns:
            if not started:
                self._take_first(stamp_ns, now_s)
                return True
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      f'stamp implausible: {ns_text(stamp_ns)} is {diff * 1e-9:.6g} s after the '
                      f'last sample {ns_text(last)}, {steady_ns * 1e-9:.3g} s of steady time '
                      f'later (window {sup.params.stamp_window_s:g} s)')
            return False
        self.last_ns, self._last_now_s = stamp_ns, now_s
        self.behind = 0
        anchor_ns, anchor_s = self._anchor
        self.axis_time_s = max((stamp_ns - anchor_ns) * 1e-9, now_s - anchor_s)
        self._diffs[self._n_diffs] = diff
        self._n_diffs += 1
        if self._n_diffs == PERIOD_BLOCK:
            self._n_diffs = 0
            self._judge_period()
        return True

    def _take_first(self, stamp_ns: int, now_s: float) -> None:
        self.last_ns, self._last_now_s = stamp_ns, now_s
        self._anchor = (stamp_ns, now_s)

    def _judge_period(self) -> None:
        # statistics.median of the int list: the mean of the middle two, exact for ns
        # differences below 2**53, and far cheaper than numpy on 64 Python ints.
        measured = statistics.median(self._diffs) * 1e-9
        self.measured_period_s = measured
        expected = self.sample_period_s
        sup = self.supervisor
        if abs(measured - expected) > sup.params.sample_period_tolerance * expected:
            sup.latch(Fault.SAMPLE_PERIOD_MISMATCH,
                      f'sample period mismatch: the stamps are {measured * 1e3:.6g} ms '
                      f'apart (median of {PERIOD_BLOCK}), control.sample_period_s is '
                      f'{expected * 1e3:.6g} ms')


def ns_text(ns: int) -> str:
    """Return a stamp in ns as 'seconds.nanoseconds s'."""
    return f'{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} s'
