"""Loop statistics of the controller: latency of the answers and late, skipped, missing samples."""

from __future__ import annotations

import array

import numpy as np


class LoopStats:
    """Latency of the answers and the share of late samples, for ``~/loop_stats``.

    The latency of a sample runs from the receipt of the message that completes it (the
    start of its callback) to the return of the command's publish, ``perf_counter_ns``;
    ``compute`` is the part before the publish call (parsing, safety, control law). The
    latest :attr:`WINDOW` samples are kept. A sample is late when its command goes
    out more than one sample period after its stamp (system clock: meaningful where the
    stamps are the system time, as the simulator's in real-time mode; off with
    ``use_sim_time``); skipped when it arrived complete but a newer sample was answered
    instead (the controller was behind: freshest sample only), and missing when no
    complete sample with its index k arrived at all.
    """

    WINDOW = 1 << 17          # 26 s at 5 kHz

    def __init__(self) -> None:
        self._latency_ns = array.array('q', bytes(8 * self.WINDOW))
        self._compute_ns = array.array('q', bytes(8 * self.WINDOW))
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.answered = 0
        self.late = 0
        self.skipped = 0
        self.missing = 0
        self.overruns = 0
        self._counted_k = -1

    def restart_index(self) -> None:
        """Forget the last counted sample index (the reference restarted k at 0)."""
        self._counted_k = -1

    def count(self, k: int, latency_ns: int, compute_ns: int, late: bool, skipped: int,
              overrun: bool) -> None:
        """Count one answer to sample ``k``; the gap in k since the last one is missing.

        :param k: the sample index of the answer (-1 before the reference started).
        :param skipped: the samples this answer superseded; the rest of the gap never
            arrived complete.
        """
        gap = k - self._counted_k - 1 if self._counted_k >= 0 and k >= 0 else 0
        if k >= 0:
            self._counted_k = k
        self.add(latency_ns, compute_ns, late, skipped, max(gap - skipped, 0), overrun)

    def add(self, latency_ns: int, compute_ns: int, late: bool, skipped: int,
            missing: int = 0, overrun: bool = False) -> None:
        """Count one answered sample, and the samples skipped and missing before it."""
        self._latency_ns[self.answered % self.WINDOW] = latency_ns
        self._compute_ns[self.answered % self.WINDOW] = compute_ns
        self.answered += 1
        self.late += late
        self.skipped += skipped
        self.missing += missing
        self.overruns += overrun

    def summary(self, wall_stamps: bool) -> dict:
        """Return the figures (latency in µs), ``late_fraction`` null without wall stamps."""
        n = min(self.answered, self.WINDOW)

        def percentiles(values: array.array) -> list:
            if not n:
                return [None, None, None]
            return np.percentile(np.frombuffer(values, dtype=np.int64)[:n] / 1e3,
                                 [50, 99, 100]).tolist()

        p50, p99, top = percentiles(self._latency_ns)
        c50, c99, _ = percentiles(self._compute_ns)
        due = self.answered + self.skipped + self.missing
        late = ((self.late + self.skipped + self.missing) / due if wall_stamps and due
                else None)
        return {'samples': self.answered, 'latency_us_p50': p50, 'latency_us_p99': p99,
                'latency_us_max': top, 'compute_us_p50': c50, 'compute_us_p99': c99,
                'latency_window': n,
                'late_samples': self.late if wall_stamps else None,
                'skipped_samples': self.skipped, 'missing_samples': self.missing,
                'overruns': self.overruns, 'late_fraction': late}
