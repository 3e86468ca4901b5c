"""The recorder's memory of the last seconds of every topic: a ring buffer bounded in bytes.

The data thread appends what it took in one round (:meth:`RingBuffer.append_batch`, a few
milliseconds of messages) as one entry, so that appending costs one lock and a few
operations per round, and a reader (the trace or snapshot writer, another thread) copies
the list of rounds under the lock, not the messages: the data thread waits at most for that
copy (a few thousand references for 5 s), never for a file. The messages themselves are the
``bytes`` objects the middleware handed over, kept by reference, never copied.

Bounds, both held after every append: the rounds whose newest message is older than
``duration_s`` before the newest one held go first; then, while the bytes held exceed
``max_bytes``, the oldest rounds go, however young. Bytes held count each message's CDR
length plus :data:`MESSAGE_OVERHEAD` (the Python objects that hold it), so that the bound
is on memory, not only on payload. The module never imports rclpy.
"""

from __future__ import annotations

import collections
import threading
from typing import Deque, List, NamedTuple, Optional, Sequence, Tuple

#: Bytes a buffered message costs beyond its CDR bytes (CPython 3.11/3.12, 64-bit): the
#: bytes object's header (33), the record tuple (80) and its two int times (2 × 32), its
#: slot in the round's list (8), rounded up.
MESSAGE_OVERHEAD = 192


class Record(NamedTuple):
    """One buffered message, as the recorder received it."""

    topic: str           #: fully-resolved topic name
    msg_type: str        #: ``pkg/msg/Type``
    data: bytes          #: the CDR bytes as received
    log_ns: int          #: receive (log) time
    publish_ns: int      #: publish time (DDS source timestamp)


class _Round(NamedTuple):
    first_ns: int
    last_ns: int
    nbytes: int
    records: Sequence[Record]


class RingBuffer:
    """
    The last ``duration_s`` of messages, at most ``max_bytes`` of memory.

    :param duration_s: how much log time to keep (s), counted back from the newest message.
    :param max_bytes: the most bytes to hold (CDR bytes + :data:`MESSAGE_OVERHEAD` each).
    """

    def __init__(self, duration_s: float, max_bytes: int) -> None:
        if duration_s <= 0 or max_bytes <= 0:
            raise ValueError(f'ring buffer: duration_s ({duration_s}) and max_bytes '
                             f'({max_bytes}) must be positive')
        self.duration_ns = int(round(duration_s * 1e9))
        self.max_bytes = int(max_bytes)
        self._rounds: Deque[_Round] = collections.deque()
        self._lock = threading.Lock()
        self.nbytes = 0
        self.messages = 0
        self.newest_ns: Optional[int] = None
        #: messages dropped younger than ``duration_s`` because ``max_bytes`` was reached
        self.evicted_for_bytes = 0

    def append_batch(self, records: Sequence[Record]) -> None:
        """Add one round of messages (the data thread's call); evict what the bounds say."""
        if not records:
            return
        times = [r.log_ns for r in records]
        nbytes = sum(len(r.data) for r in records) + MESSAGE_OVERHEAD * len(records)
        entry = _Round(min(times), max(times), nbytes, records)
        with self._lock:
            rounds = self._rounds
            rounds.append(entry)
            self.nbytes += nbytes
            self.messages += len(records)
            if self.newest_ns is None or entry.last_ns > self.newest_ns:
                self.newest_ns = entry.last_ns
            oldest_kept = self.newest_ns - self.duration_ns
            while rounds and rounds[0].last_ns < oldest_kept:
                self._drop_oldest()
            while rounds and self.nbytes > self.max_bytes:
                self.evicted_for_bytes += len(rounds[0].records)
                self._drop_oldest()

    def _drop_oldest(self) -> None:
        gone = self._rounds.popleft()
        self.nbytes -= gone.nbytes
        self.messages -= len(gone.records)

    def span(self) -> Tuple[Optional[int], Optional[int]]:
        """Return (oldest, newest) log time held (ns), (None, None) when empty."""
        with self._lock:
            if not self._rounds:
                return None, None
            return min(r.first_ns for r in self._rounds), self.newest_ns

    def window(self, start_ns: int, end_ns: int) -> List[Record]:
        """
        Return the messages held with ``start_ns <= log time <= end_ns``, in log-time order.

        Only the list of rounds is copied under the lock; the messages are filtered and
        sorted outside it, in the caller's thread.
        """
        with self._lock:
            rounds = [r for r in self._rounds if r.last_ns >= start_ns and r.first_ns <= end_ns]
        out = [rec for r in rounds for rec in r.records if start_ns <= rec.log_ns <= end_ns]
        out.sort(key=lambda rec: rec.log_ns)      # stable: a round's order within one time
        return out
