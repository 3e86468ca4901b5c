"""Fault traces: the seconds around each newly latched fault, from the ring buffer to a bag.

:class:`FaultWatch` reads the fault code (the last ``position`` entry of each
``controller_state``) in the data thread and reports the bits that newly latched.
:class:`TraceWriter` is a thread of its own: it gets those reports through a queue (a put
that never blocks the data thread), waits until ``after_s`` of log time has passed since
the latest fault of the trace (or, should the messages stop, ``after_s`` + 1 s on the
steady clock), then copies the window ``[first fault - before_s, last fault + after_s]``
out of the :class:`~hydraulic_arc.bags.ring.RingBuffer` and writes it as one bag with a
write function the recorder gives (its provenance record included). A fault within a
pending trace's window extends that trace instead of starting another, and a trace never
starts before the end of the previous one, so no message is in two traces. A trace that
cannot be written (a full disk, an unwritable folder) is one error line through
``log_error`` and :attr:`TraceWriter.error`; the ring buffer and the thread go on. The
module never imports rclpy.
"""

from __future__ import annotations

import dataclasses
import datetime
import pathlib
import queue
import struct
import threading
import time
from typing import Callable, List, Optional, Sequence, Tuple

from hydraulic_arc.bags.ring import Record, RingBuffer
from hydraulic_arc.bags.wire import STAMP_AT, WireError, read_joint_state
from hydraulic_arc.core.safety import LATCHING, fault_names

_LE_F64 = struct.Struct('<d')


class FaultWatch:
    """
    The fault code of each ``controller_state`` message, and the bits newly latched.

    The code is the message's last ``position`` entry (``fault`` in the axis core's row).
    The first message of a layout is checked in full
    (:func:`hydraulic_arc.bags.wire.read_joint_state`); later ones whose bytes after the
    header stamp and before the ``position`` values (frame, names, the count) are the same
    are read at the known offset, one ``unpack`` per message: this runs in the recorder's
    data thread for every state.
    """

    #: Where the bytes after the header stamp begin (the layout compared).
    _AFTER_STAMP = STAMP_AT + 8

    def __init__(self) -> None:
        self.code = 0
        self._prefix: Optional[bytes] = None
        self._at = 0              # the last position entry
        self._values_at = 0       # the first

    def _fault_code(self, data: bytes) -> Optional[int]:
        at = self._at
        if (self._prefix is not None and len(data) >= at + 8
                and data[self._AFTER_STAMP:self._values_at] == self._prefix):
            value = _LE_F64.unpack_from(data, at)[0]
        else:
            try:
                fields = read_joint_state(data)
            except WireError:
                return None
            position = fields.arrays[0]
            if not position:
                return None
            value = position[-1]
            start, count = fields.spans[0]
            if data[1] == 1:         # little-endian: the fast path's layout
                self._at, self._values_at = start + 8 * (count - 1), start
                self._prefix = bytes(data[self._AFTER_STAMP:start])
        if value != value or not 0 <= value < 2 ** 31:
            return None              # NaN or no fault code
        return int(value)

    def new_faults(self, data: bytes) -> int:
        """Return the latching fault bits set in this message and not in the previous one."""
        code = self._fault_code(data)
        if code is None:
            return 0
        new = code & ~self.code & int(LATCHING)
        self.code = code
        return new


@dataclasses.dataclass
class _Trace:
    first_ns: int            # log time of the first fault
    start_ns: int            # window start
    end_ns: int              # window end (last fault + after)
    wall: datetime.datetime  # wall time of the first fault, for the name
    faults: int              # every bit of the trace
    first_faults: int        # the bits of the first fault, for the name
    events: List[Tuple[int, int]] = dataclasses.field(default_factory=list)
    last_steady: float = 0.0


def trace_name(wall: datetime.datetime, faults: int) -> str:
    """Return ``trace_YYYYmmdd_HHMMSS_<fault names>.mcap`` for a fault at ``wall``."""
    return f'trace_{wall.strftime("%Y%m%d_%H%M%S")}_{fault_names(faults)}.mcap'


def free_path(folder: pathlib.Path, name: str) -> pathlib.Path:
    """Return ``folder/name``, or ``NAME_2.mcap``, ``_3``, … where it exists already."""
    path = folder / name
    k = 2
    while path.exists():
        path = folder / f'{pathlib.Path(name).stem}_{k}{pathlib.Path(name).suffix}'
        k += 1
    return path


#: The recorder's bag writer for a trace: (path, records, trace keys) -> messages written.
WriteBag = Callable[[pathlib.Path, Sequence[Record], dict], int]


class TraceWriter:
    """
    Write a trace bag around each newly latched fault, in a thread of its own.

    :param ring: the buffer the traces are cut from (it must hold before_s + after_s + 1 s).
    :param folder: where the traces go.
    :param before_s: log time before the first fault of a trace (s).
    :param after_s: log time after the last fault of a trace (s).
    :param write_bag: writes one bag (see :data:`WriteBag`); raises OSError or
        :class:`~hydraulic_arc.core.errors.BagError` when it cannot.
    :param log_info: one line for a trace written.
    :param log_error: one line for a trace that could not be written.
    """

    def __init__(self, ring: RingBuffer, folder: pathlib.Path, before_s: float,
                 after_s: float, write_bag: WriteBag, log_info: Callable[[str], None],
                 log_error: Callable[[str], None]) -> None:
        self.ring = ring
        self.folder = pathlib.Path(folder)
        self.before_ns = int(round(before_s * 1e9))
        self.after_ns = int(round(after_s * 1e9))
        self.after_s = after_s
        self._write_bag = write_bag
        self._log_info = log_info
        self._log_error = log_error
        self._events: 'queue.SimpleQueue[Tuple[int, int, float]]' = queue.SimpleQueue()
        self._pending: Optional[_Trace] = None
        self._written_until_ns = -1
        self._stop = threading.Event()
        self.written: List[pathlib.Path] = []
        self.error = ''
        self._thread = threading.Thread(target=self._run, name='recorder-trace', daemon=True)

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def fault(self, faults: int, log_ns: int) -> None:
        """Report newly latched ``faults`` at log time ``log_ns`` (never blocks)."""
        self._events.put((int(faults), int(log_ns), time.time()))

    def _take_event(self, faults: int, log_ns: int, wall_s: float) -> None:
        pending = self._pending
        if pending is not None and log_ns <= pending.end_ns:
            pending.end_ns = max(pending.end_ns, log_ns + self.after_ns)
            pending.faults |= faults
        else:
            if pending is not None:
                self._write(pending)
            start = max(log_ns - self.before_ns, self._written_until_ns + 1)
            pending = self._pending = _Trace(
                log_ns, start, log_ns + self.after_ns,
                datetime.datetime.fromtimestamp(wall_s), faults, faults)
        pending.events.append((faults, log_ns))
        pending.last_steady = time.monotonic()

    def _due(self, pending: _Trace) -> bool:
        newest = self.ring.newest_ns
        if newest is not None and newest >= pending.end_ns:
            return True
        return time.monotonic() >= pending.last_steady + self.after_s + 1.0

    def _write(self, trace: _Trace) -> None:
        self._pending = None if self._pending is trace else self._pending
        self._written_until_ns = trace.end_ns
        records = self.ring.window(trace.start_ns, trace.end_ns)
        path = free_path(self.folder, trace_name(trace.wall, trace.first_faults))
        keys = {'trace_fault': fault_names(trace.faults),
                'trace_fault_time_ns': str(trace.first_ns),
                'trace_faults': ' '.join(f'{ns}:{fault_names(bits)}' for bits, ns in
                                         trace.events),
                'trace_before_s': repr(self.before_ns / 1e9),
                'trace_after_s': repr(self.after_ns / 1e9),
                'trace_start_ns': str(trace.start_ns), 'trace_end_ns': str(trace.end_ns)}
        held_from = records[0].log_ns if records else trace.first_ns
        try:
            count = self._write_bag(path, records, keys)
        except Exception as err:  # noqa: BLE001 - any failure is one line; the ring goes on
            self.error = (f'trace of {fault_names(trace.faults)} not written to {path}: '
                          f'{getattr(err, "strerror", None) or err}')
            self._log_error(self.error)
            return
        self.error = ''
        self.written.append(path)
        self._log_info(f'trace {path}: {fault_names(trace.faults)}, {count} messages, '
                       f'{(trace.first_ns - held_from) / 1e9:.2f} s before and '
                       f'{(trace.end_ns - trace.first_ns) / 1e9:.2f} s after the first fault')

    def _run(self) -> None:
        while True:
            try:
                self._take_event(*self._events.get(timeout=0.05))
                continue                     # take every queued event before writing
            except queue.Empty:
                pass
            pending = self._pending
            if pending is not None and (self._due(pending) or self._stop.is_set()):
                self._write(pending)
            if self._stop.is_set() and self._events.empty() and self._pending is None:
                return

    def stop(self) -> None:
        """Write a pending trace with what the buffer holds now, then end the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30.0)
