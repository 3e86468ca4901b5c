"""The full-rate trace of the in-process loop: a ring in shared memory, a writer process.

The control thread must not wait on a disk, on a lock, or on the GIL held by a thread that
encodes messages. So it only stores each cycle's row in :class:`TraceRing`, a file-backed
ring in ``/dev/shm`` (a memory-mapped file: plain stores, no allocation), and a process of its own,
``python -m hydraulic_arc.hardware.trace RING BAG META``, at normal priority, copies the
rows out every :data:`POLL_S`, encodes them in blocks (:mod:`hydraulic_arc.bags.wire`'s
templates) and writes the bag. The bag is a rig's: ``joint_states`` (position and velocity,
the recorder's input mapping naming it as ``angle`` and ``velocity``), ``load_pressure`` (or
``pressure_a``/``pressure_b``) and ``controller_state`` for every answered sample at its
stamp, ``valve_command`` for every cycle at the cycle's system time, and the
``hydraulic_arc`` provenance record, so ``analyze``, ``replay`` and ``identify`` read it as
any run. A second record, ``hydraulic_arc_trace``, gives the cycles written and lost.

The ring holds :data:`RING_SECONDS` of cycles. A writer that falls further behind loses the
oldest rows (counted in ``lost``, never silently); the control thread never waits for it.
The writer stays one row behind the producer until the ring is closed, so it never reads
a row being written. When the controller process dies without closing the ring, the
writer sees its parent gone, writes what the ring holds and closes the bag.
"""

from __future__ import annotations

import json
import mmap
import os
import pathlib
import signal
import struct
import sys
import tempfile
import time
from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np

from hydraulic_arc.core.axis import STATE_NAMES

#: Seconds of cycles the ring holds (whatever the rate).
RING_SECONDS = 4.0
#: How often the writer copies the ring out (s).
POLL_S = 0.05
#: Integer columns: cycle index, the cycle's system time, the sample's stamp, flags.
I_CYCLE, I_WALL, I_STAMP, I_FLAGS = range(4)
N_INTS = 4
#: Flag bits of a row.
ANSWERED, CHAMBERS = 1, 2
#: Float columns: wake-up lateness (µs), θ, θ̇, P_L, P_A, P_B, the value written, the state row.
F_LATE, F_THETA, F_OMEGA, F_PL, F_PA, F_PB, F_VALVE = range(7)
F_STATE = 7
N_FLOATS = F_STATE + len(STATE_NAMES)
#: Header words: magic, capacity, rows written, closed, the writer's rows consumed.
H_MAGIC, H_CAPACITY, H_WRITTEN, H_CLOSED, H_CONSUMED = range(5)
N_HEADER = 8
MAGIC = 0x48415452   # 'HATR'
ROW_WORDS = N_INTS + N_FLOATS
ROW_BYTES = 8 * ROW_WORDS
ROW_AT = 8 * N_HEADER
STATE_AT = 8 * (N_INTS + F_STATE)
_ROW_HEAD = struct.Struct(f'<{N_INTS}q{F_STATE}d')
_WORD = struct.Struct('<q')


def ring_folder() -> pathlib.Path:
    """Return ``/dev/shm`` where it exists (memory), else the temporary folder."""
    shm = pathlib.Path('/dev/shm')
    return shm if shm.is_dir() and os.access(shm, os.W_OK) else pathlib.Path(
        tempfile.gettempdir())


class TraceRing:
    """The ring of cycle rows, shared between the controller and the writer process.

    A row is :data:`N_INTS` int64 then :data:`N_FLOATS` float64, contiguous: the producer
    writes it with one ``struct.pack_into`` and one copy of the state row's bytes into the
    mapped file, a few microseconds, no allocation that grows.

    :param path: the backing file.
    :param capacity: rows (create only).
    :param create: make a new file (the controller); False: open one (the writer).
    """

    def __init__(self, path: pathlib.Path, capacity: int = 0, create: bool = False) -> None:
        self.path = pathlib.Path(path)
        if create:
            with open(self.path, 'wb') as f:
                f.truncate(8 * (N_HEADER + capacity * ROW_WORDS))
        with open(self.path, 'r+b') as f:
            self._map = mmap.mmap(f.fileno(), 0)
        self.header = np.frombuffer(self._map, dtype=np.int64, count=N_HEADER)
        if create:
            self.header[:] = 0
            self.header[H_MAGIC], self.header[H_CAPACITY] = MAGIC, capacity
        elif int(self.header[H_MAGIC]) != MAGIC:
            raise ValueError(f'{self.path}: not a trace ring')
        self.capacity = cap = int(self.header[H_CAPACITY])
        self.rows = np.frombuffer(self._map, dtype=np.int64, offset=8 * N_HEADER,
                                  count=cap * ROW_WORDS).reshape(cap, ROW_WORDS)
        self._buf = memoryview(self._map)
        self.written = int(self.header[H_WRITTEN])

    # -- the producer (the control thread) -------------------------------------------------
    def put(self, cycle: int, wall_ns: int, stamp_ns: int, flags: int, late_us: float,
            theta: float, omega: float, p_l: float, p_a: float, p_b: float, value: float,
            state: memoryview) -> None:
        """Store one cycle's row (plain stores into the shared file).

        :param state: the state row's bytes (``memoryview(row).cast('B')``, made once).
        """
        n = self.written
        at = ROW_AT + (n % self.capacity) * ROW_BYTES
        _ROW_HEAD.pack_into(self._map, at, cycle, wall_ns, stamp_ns, flags, late_us, theta,
                            omega, p_l, p_a, p_b, value)
        self._buf[at + STATE_AT:at + ROW_BYTES] = state
        self.written = n + 1
        _WORD.pack_into(self._map, 8 * H_WRITTEN, n + 1)

    def close(self) -> None:
        """Tell the writer that no more rows come."""
        self.header[H_CLOSED] = 1

    @property
    def lost(self) -> int:
        """Rows overwritten before the writer copied them (as the producer sees it)."""
        return max(0, self.written - int(self.header[H_CONSUMED]) - self.capacity)

    # -- the consumer (the writer process) -------------------------------------------------
    def take(self, start: int, final: bool) -> tuple[int, int, np.ndarray, np.ndarray]:
        """Copy the rows from ``start`` on: (next start, rows lost, ints, floats)."""
        written = int(self.header[H_WRITTEN])
        end = written if final else max(written - 1, start)
        lost = max(0, end - start - self.capacity)
        start += lost
        idx = np.arange(start, end) % self.capacity
        rows = self.rows[idx]                       # a copy
        # A row overwritten while it was copied: the producer passed it meanwhile.
        after = int(self.header[H_WRITTEN])
        overrun = max(0, after - start - self.capacity)
        if overrun:
            rows = rows[overrun:]
            lost += overrun
        self.header[H_CONSUMED] = end
        return end, lost, rows[:, :N_INTS], rows[:, N_INTS:].view(np.float64)

    @property
    def closed(self) -> bool:
        return bool(self.header[H_CLOSED])


# ---------------------------------------------------------------------------------------------
# The writer process

def encode_block(ints: np.ndarray, floats: np.ndarray, joint: str,
                 chambers: bool) -> Dict[str, tuple]:
    """Return ``{stream: (stamps_ns or log times, [CDR bytes])}`` of a block of rows."""
    from hydraulic_arc.bags.wire import (float64_template, fluid_pressure_template,
                                         joint_state_template)

    answered = (ints[:, I_FLAGS] & ANSWERED) != 0
    stamps = ints[answered, I_STAMP]
    f = floats[answered]
    out: Dict[str, tuple] = {}
    n = int(answered.sum())
    if n:
        out['joint_states'] = (stamps, joint_state_template(
            [joint], n_position=1, n_velocity=1).pack(
                stamps, position=f[:, F_THETA:F_THETA + 1], velocity=f[:, F_OMEGA:F_OMEGA + 1]))
        pressure = fluid_pressure_template()
        zeros = np.zeros(n)
        if chambers:
            out['pressure_a'] = (stamps, pressure.pack(stamps, fluid_pressure=f[:, F_PA],
                                                       variance=zeros))
            out['pressure_b'] = (stamps, pressure.pack(stamps, fluid_pressure=f[:, F_PB],
                                                       variance=zeros))
        else:
            out['load_pressure'] = (stamps, pressure.pack(stamps, fluid_pressure=f[:, F_PL],
                                                          variance=zeros))
        out['controller_state'] = (stamps, joint_state_template(
            list(STATE_NAMES), n_position=len(STATE_NAMES)).pack(stamps,
                                                                 position=f[:, F_STATE:]))
    if len(ints):
        out['valve_command'] = (ints[:, I_WALL], float64_template().pack(
            data=floats[:, F_VALVE]))
    return out


def write_trace(ring: TraceRing, bag_path: pathlib.Path, metadata: Mapping[str, str],
                namespace: str, joint: str, parent_pid: Optional[int],
                poll_s: float = POLL_S) -> Dict[str, Any]:
    """Copy the ring into a bag until it is closed (or the parent is gone); return counts."""
    from hydraulic_arc.bags import recording
    from hydraulic_arc.bags import rosbag_mcap as rb
    from hydraulic_arc.bags.wire import FLOAT64, FLUID_PRESSURE, JOINT_STATE

    types = {'joint_states': JOINT_STATE, 'load_pressure': FLUID_PRESSURE,
             'pressure_a': FLUID_PRESSURE, 'pressure_b': FLUID_PRESSURE,
             'controller_state': JOINT_STATE, 'valve_command': FLOAT64}
    ns = namespace.rstrip('/') + '/'
    counts = {'cycles': 0, 'answered': 0, 'lost': 0, 'first_cycle': None, 'last_cycle': None}
    start = 0
    with rb.BagWriter(bag_path, namespace=namespace) as bag:
        bag.add_metadata(recording.METADATA_NAME, dict(metadata))
        while True:
            final = ring.closed or (parent_pid is not None and os.getppid() != parent_pid)
            start, lost, ints, floats = ring.take(start, final)
            counts['lost'] += lost
            if len(ints):
                chambers = bool(ints[0, I_FLAGS] & CHAMBERS)
                for name, (times, messages) in encode_block(ints, floats, joint,
                                                            chambers).items():
                    bag.write_interleaved([(ns + name, types[name])], [messages], times)
                counts['cycles'] += len(ints)
                counts['answered'] += int(((ints[:, I_FLAGS] & ANSWERED) != 0).sum())
                if counts['first_cycle'] is None:
                    counts['first_cycle'] = int(ints[0, I_CYCLE])
                counts['last_cycle'] = int(ints[-1, I_CYCLE])
            if final:
                break
            time.sleep(poll_s)
        bag.add_metadata('hydraulic_arc_trace', {k: str(v) for k, v in counts.items()})
    return counts


def trace_inputs(namespace: str, chambers: bool) -> Dict[str, str]:
    """Return the trace's input-to-topic mapping (the recorder's ``inputs`` record key)."""
    ns = namespace.rstrip('/') + '/'
    inputs = {'angle': ns + 'joint_states', 'velocity': ns + 'joint_states'}
    if chambers:
        inputs.update(pressure_a=ns + 'pressure_a', pressure_b=ns + 'pressure_b')
    else:
        inputs['load_pressure'] = ns + 'load_pressure'
    return inputs


def writer_command(ring_path: pathlib.Path, bag_path: pathlib.Path,
                   meta_path: pathlib.Path, namespace: str, joint: str) -> list[str]:
    """Return the argv of the writer process."""
    return [sys.executable, '-m', 'hydraulic_arc.hardware.trace', str(ring_path),
            str(bag_path), str(meta_path), namespace, joint, str(os.getpid())]


def main(argv: Optional[Sequence[str]] = None) -> int:
    """The writer process: ``RING BAG META NAMESPACE JOINT PARENT_PID``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 6:
        print('usage: python -m hydraulic_arc.hardware.trace RING BAG META NAMESPACE JOINT '
              'PARENT_PID', file=sys.stderr)
        return 2
    ring_path, bag_path, meta_path, namespace, joint, parent = args
    # Ctrl-C goes to the whole process group: the writer finishes what the ring holds
    # once the controller closes it (or is gone), never in the middle of a block.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ring = TraceRing(pathlib.Path(ring_path))
        metadata = json.loads(pathlib.Path(meta_path).read_text())
        counts = write_trace(ring, pathlib.Path(bag_path), metadata, namespace, joint,
                             int(parent))
    except Exception as exc:  # noqa: BLE001 - one line, then the exit status
        print(f'hydraulic_arc: error: trace writer: {type(exc).__name__}: {exc}',
              file=sys.stderr)
        return 1
    finally:
        for path in (ring_path, meta_path):
            try:
                os.unlink(path)
            except OSError:
                pass
    print(json.dumps({'trace': str(bag_path), **counts}), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
