"""The one owner of the ROS 2 wire format (CDR, XCDR1) in the package; no rclpy.

What lives here, and nowhere else:

* **checks**: :func:`byte_order` (the 4-byte encapsulation header) and :class:`CdrReader`,
  a cursor that checks every length, count and alignment against the buffer and raises
  :class:`~hydraulic_arc.core.errors.WireError` for anything inconsistent. Bytes after the
  last field are allowed: rmw_fastrtps's ``serialize_message`` leaves some (its buffer is
  sized by a bound, not by the content), and DDS pads payloads to a multiple of 4;
* **templates and packing**: :class:`CdrTemplate` lays out a message of fixed layout once
  and packs many (numpy, offline bags); :class:`CdrMessage` packs one at a time (the nodes'
  hot topics). Each template checks its bytes against the generic encoder when built;
* **parsing**: :class:`SensorParser` (and :func:`parse_float64`) read the few numbers a node
  needs from a raw subscription's bytes and return None for bytes that are not a
  well-formed message (the caller drops and counts it); ``decode_*`` turn a topic's
  messages into arrays (vectorised for one layout);
* **the slow path**: :func:`encode` and :func:`decode`, any message type through
  mcap_ros2. Decoding uses its public ``DecoderFactory``; encoding needs its private
  ``_dynamic.serialize_dynamic`` (mcap-ros2-support has no public encoder), imported in
  :func:`_encoder` only, with the dependency's version capped in ``setup.py``.

Both byte orders are read (``00 01`` little endian, ``00 00`` big endian); the writers
emit little endian, as every ROS 2 middleware on x86 and ARM does. Options must be
``00 00`` except for the two low bits of the last byte, which XTypes 1.3 (7.4.3.3) uses
for the count of padding bytes some middlewares append.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from hydraulic_arc.bags import msgdefs
from hydraulic_arc.core.errors import BagError, WireError

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLUID_PRESSURE = 'sensor_msgs/msg/FluidPressure'
FLOAT64 = 'std_msgs/msg/Float64'
CLOCK = 'rosgraph_msgs/msg/Clock'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'

#: The encapsulation header the writers emit: CDR, little endian, no options.
CDR_LE_HEADER = b'\x00\x01\x00\x00'
_NS = 1_000_000_000


# ---------------------------------------------------------------------------------------------
# Checks

def byte_order(data: bytes) -> str:
    """
    Check a message's encapsulation header and return its byte order.

    :param data: A serialized message.
    :return: ``'<'`` for CDR little endian (``00 01``), ``'>'`` for big endian (``00 00``).
    :raises WireError: for fewer than 4 bytes, another representation (PL_CDR, XCDR2, ...)
        or option bits other than the padding count.
    """
    if len(data) < 4:
        raise WireError(f'{len(data)} bytes: shorter than the 4-byte encapsulation header')
    if data[0] != 0 or data[1] > 1:
        raise WireError(f'encapsulation {bytes(data[:2]).hex(" ")} is not plain CDR '
                        '(00 01 little endian or 00 00 big endian)')
    if data[2] != 0 or data[3] & 0xFC:
        raise WireError(f'encapsulation options {bytes(data[2:4]).hex(" ")} are not 00 00')
    return '<' if data[1] == 1 else '>'


class CdrReader:
    """
    Read a CDR (XCDR1) message field by field, checking each read against the buffer.

    Alignment counts from the end of the encapsulation header. Every method raises
    :class:`WireError` when the field does not fit.

    :param data: The serialized message, header included.
    """

    __slots__ = ('data', 'order', 'pos', 'size')

    def __init__(self, data: bytes) -> None:
        self.order = byte_order(data)
        self.data = data
        self.pos = 4
        self.size = len(data)

    def _take(self, size: int, what: str) -> int:
        """Align to ``size``, check that ``size`` bytes follow, return their offset."""
        self.pos += (4 - self.pos) % size
        at = self.pos
        if at + size > self.size:
            raise WireError(f'truncated: {what} at byte {at} needs {size} bytes, '
                            f'message has {self.size}')
        self.pos = at + size
        return at

    def u8(self, what: str = 'byte') -> int:
        """Return an octet."""
        return self.data[self._take(1, what)]

    def u32(self, what: str = 'uint32') -> int:
        """Return an unsigned 32-bit integer."""
        return struct.unpack_from(self.order + 'I', self.data, self._take(4, what))[0]

    def i32(self, what: str = 'int32') -> int:
        """Return a signed 32-bit integer."""
        return struct.unpack_from(self.order + 'i', self.data, self._take(4, what))[0]

    def f64(self, what: str = 'float64') -> float:
        """Return a float64."""
        return struct.unpack_from(self.order + 'd', self.data, self._take(8, what))[0]

    def stamp_ns(self, what: str = 'stamp') -> int:
        """Return a builtin_interfaces/Time as integer ns; nanosec must be below 1e9."""
        sec = self.i32(what + '.sec')
        nanosec = self.u32(what + '.nanosec')
        if nanosec >= _NS:
            raise WireError(f'{what}.nanosec = {nanosec} is not below 1e9')
        return sec * _NS + nanosec

    def string(self, what: str = 'string') -> str:
        """Return a string: its length counts the NUL terminator, which must be there."""
        size = self.u32(what + ' length')
        if size == 0 or size > self.size - self.pos:
            raise WireError(f'{what} length {size} does not fit the {self.size - self.pos} '
                            'bytes left (a CDR string holds at least its NUL)')
        end = self.pos + size - 1
        if self.data[end] != 0:
            raise WireError(f'{what} is not NUL-terminated')
        try:
            text = bytes(self.data[self.pos:end]).decode('utf-8')
        except UnicodeDecodeError as err:
            raise WireError(f'{what} is not UTF-8: {err.reason}') from None
        self.pos = end + 1
        return text

    def count(self, min_element_size: int, what: str) -> int:
        """Return a sequence length, checked against the bytes its elements need at least."""
        count = self.u32(what + ' count')
        if count * min_element_size > self.size - self.pos:
            raise WireError(f'{what} count {count} does not fit the {self.size - self.pos} '
                            'bytes left')
        return count

    def f64_sequence(self, what: str) -> Tuple[int, int]:
        """Return (offset, count) of a float64 sequence, checked, without unpacking it."""
        count = self.count(8, what)
        if count == 0:
            return self.pos, 0
        at = self._take(8, what)
        self.pos = at
        if at + 8 * count > self.size:
            raise WireError(f'truncated: {what} needs {8 * count} bytes at byte {at}')
        self.pos = at + 8 * count
        return at, count

    def f64_array(self, what: str) -> List[float]:
        """Return a float64 sequence."""
        at, count = self.f64_sequence(what)
        return list(struct.unpack_from(f'{self.order}{count}d', self.data, at)) if count else []


# ---------------------------------------------------------------------------------------------
# Whole messages, checked (the slow path of the parsers)

@dataclasses.dataclass
class JointStateFields:
    """A parsed sensor_msgs/JointState; ``arrays`` = (position, velocity, effort)."""

    stamp_ns: int
    frame_id: str
    names: List[str]
    arrays: Tuple[List[float], List[float], List[float]]
    #: (offset, count) of each array in the bytes, for :func:`parse_joint_state`'s cache.
    spans: Tuple[Tuple[int, int], ...] = ()
    end: int = 0  #: offset after the last field


def read_joint_state(data: bytes) -> JointStateFields:
    """
    Parse a sensor_msgs/msg/JointState, checking every field.

    :raises WireError: if the bytes are not a well-formed JointState.
    """
    reader = CdrReader(data)
    stamp = reader.stamp_ns('header.stamp')
    frame_id = reader.string('header.frame_id')
    names = [reader.string(f'name[{i}]') for i in range(reader.count(5, 'name'))]
    spans = tuple(reader.f64_sequence(field) for field in ('position', 'velocity', 'effort'))
    order = reader.order
    arrays = tuple(list(struct.unpack_from(f'{order}{n}d', data, at)) if n else []
                   for at, n in spans)
    return JointStateFields(stamp, frame_id, names, arrays,  # type: ignore[arg-type]
                            spans, reader.pos)


def read_fluid_pressure(data: bytes) -> Tuple[int, str, float, float]:
    """
    Parse a sensor_msgs/msg/FluidPressure: (stamp ns, frame_id, fluid_pressure, variance).

    :raises WireError: if the bytes are not a well-formed FluidPressure.
    """
    return _read_fluid_pressure(data)[:4]


def _read_fluid_pressure(data: bytes) -> Tuple[int, str, float, float, int]:
    """Return :func:`read_fluid_pressure`'s fields and the offset of ``fluid_pressure``."""
    reader = CdrReader(data)
    stamp = reader.stamp_ns('header.stamp')
    frame_id = reader.string('header.frame_id')
    pressure = reader.f64('fluid_pressure')
    at = reader.pos - 8
    variance = reader.f64('variance')
    return stamp, frame_id, pressure, variance, at


def read_float64(data: bytes) -> float:
    """
    Parse a std_msgs/msg/Float64.

    :raises WireError: if the bytes are not a well-formed Float64.
    """
    reader = CdrReader(data)
    value = reader.f64('data')
    return value


def header_stamp_ns(data: bytes) -> Optional[int]:
    """
    Return the ``header.stamp`` (ns) of a message that starts with a std_msgs/Header.

    :return: None when the header is malformed (short, bad encapsulation or nanosec).
    """
    try:
        return CdrReader(data).stamp_ns('header.stamp')
    except WireError:
        return None


# ---------------------------------------------------------------------------------------------
# Hot-path parsers: a layout seen once is recognised by its constant bytes

class _Layouts:
    """Remember the constant bytes of recently seen layouts (a few per parser).

    A layout is the message's length and every byte outside the stamp and the float64
    values. A message that matches one byte for byte has the same lengths, counts and
    strings as a message that passed every check, so its numbers can be read at the
    remembered offsets; anything else goes through the full check.
    """

    def __init__(self, size: int = 8) -> None:
        self._entries: Dict[int, List[Tuple[Tuple[Tuple[int, bytes], ...], Any]]] = {}
        self._size = size

    def match(self, data: bytes) -> Any:
        entry = self.entry(data)
        return None if entry is None else entry[1]

    def entry(self, data: bytes) -> Optional[Tuple[Tuple[Tuple[int, bytes], ...], Any]]:
        """Return the first remembered (constant pieces, payload) that ``data`` matches."""
        for pieces, payload in self._entries.get(len(data), ()):
            for at, const in pieces:
                if data[at:at + len(const)] != const:
                    break
            else:
                return pieces, payload
        return None

    def add(self, data: bytes, end: int, variable: Sequence[Tuple[int, int]],
            payload: Any) -> None:
        """Remember ``data[:end]``'s layout: its bytes outside the (offset, length) ranges.

        Bytes after ``end`` (the last field) are not part of it: rmw leaves stale ones there.
        """
        pieces, start = [], 0
        for at, length in sorted(variable):
            if at > start:
                pieces.append((start, bytes(data[start:at])))
            start = max(start, at + length)
        if start < end:
            pieces.append((start, bytes(data[start:end])))
        entries = self._entries.setdefault(len(data), [])
        if len(entries) < self._size:
            entries.append((tuple(pieces), payload))


#: The header stamp (int32 sec, uint32 nanosec) right after the 4-byte CDR encapsulation
#: header of a little-endian message that begins with a std_msgs/Header.
STAMP_AT = 4
_LE_STAMP = struct.Struct('<iI')
_LE_F64 = struct.Struct('<d')


def _le_stamp(data: bytes) -> Optional[int]:
    sec, nanosec = _LE_STAMP.unpack_from(data, STAMP_AT)
    return sec * _NS + nanosec if nanosec < _NS else None


def _f64_at(data: bytes, at: int) -> float:
    return _LE_F64.unpack_from(data, at)[0] if at >= 0 else math.nan


class SensorParser:
    """Read the few numbers a controller needs out of raw sensor messages, fast.

    Each message kind keeps the layouts it has seen (:class:`_Layouts`): a message that
    matches one byte for byte is read at the remembered offsets; any other goes through
    the full check (:func:`read_joint_state`, :func:`read_fluid_pressure`) and teaches its
    layout. One parser per reader: the layouts belong to it.

    :param joint: the joint read from JointState messages; empty: the first entry.
    """

    def __init__(self, joint: str = '') -> None:
        self.joint = joint
        self._joints = _Layouts()
        self._pressures = _Layouts()

    def joint_state(self, data: bytes
                    ) -> Optional[Tuple[int, Optional[float], Optional[float], str]]:
        """Return (stamp ns, position, velocity, '') of the parser's joint in a JointState.

        A value is NaN where its array is shorter than the names (the controller's
        plausibility check then rejects the sample). The joint's index is found once per
        layout (the names are among the layout's constant bytes, so a message that matches
        has the same names and the same index).

        :return: None for bytes that are not a well-formed JointState (an invalid stamp
            included); ``(stamp, None, None, why)`` when no joint has that name.
        """
        known = self._joints.match(data)
        if known is not None:
            stamp = _le_stamp(data)
            if stamp is not None:
                return stamp, _f64_at(data, known[0]), _f64_at(data, known[1]), ''
        try:
            fields = read_joint_state(data)
        except WireError:
            return None
        joint = self.joint
        if joint and joint not in fields.names:
            return (fields.stamp_ns, None, None,
                    f"joint '{joint}' not in the JointState names {fields.names}")
        i = fields.names.index(joint) if joint else 0
        offsets = tuple(at + 8 * i if i < n else -1 for at, n in fields.spans[:2])
        if data[1] == 1:
            variable = [(STAMP_AT, 8)] + [(at, 8 * n) for at, n in fields.spans]
            self._joints.add(data, fields.end, variable, offsets)
        values = [fields.arrays[k][i] if offsets[k] >= 0 else math.nan for k in (0, 1)]
        return fields.stamp_ns, values[0], values[1], ''

    def joint_array(self, data: bytes, array: int) -> Optional[Tuple[int, float]]:
        """Return (stamp ns, the joint's position (``array`` 0) or velocity (1)); None for
        bad bytes or a joint that is not there."""
        parsed = self.joint_state(data)
        if parsed is None or parsed[3]:
            return None
        return parsed[0], parsed[1 + array]

    def fluid_pressure(self, data: bytes) -> Optional[Tuple[int, float]]:
        """Return (stamp ns, fluid_pressure) of a raw FluidPressure; None for bad bytes."""
        known = self._pressures.match(data)
        if known is not None:
            stamp = _le_stamp(data)
            if stamp is not None:
                return stamp, _LE_F64.unpack_from(data, known)[0]
        try:
            stamp, _, pressure, _, at = _read_fluid_pressure(data)
        except WireError:
            return None
        if data[1] == 1:
            self._pressures.add(data, at + 16, [(STAMP_AT, 8), (at, 16)], at)
        return stamp, pressure


def parse_float64(data: bytes) -> Optional[float]:
    """Return the ``data`` of a raw std_msgs/Float64; None for bad bytes."""
    if len(data) == 12 and data[:4] == CDR_LE_HEADER:
        return _LE_F64.unpack_from(data, 4)[0]
    try:
        return read_float64(data)
    except WireError:
        return None


# ---------------------------------------------------------------------------------------------
# Templates: fixed layouts, packed many at a time (offline bags) or one at a time (nodes)

class CdrLayout:
    """Lay out one little-endian CDR message, recording where its numbers go."""

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE_HEADER)
        self.fields: List[Tuple[str, str, int, int]] = []  # (name, numpy type, offset, count)

    def align(self, size: int) -> None:
        """Pad to a multiple of ``size`` counted from the end of the header."""
        self.buf += b'\x00' * ((4 - len(self.buf)) % size)

    def u32(self, value: int) -> None:
        """Append a constant uint32."""
        self.align(4)
        self.buf += int(value).to_bytes(4, 'little')

    def stamp(self) -> None:
        """Append a builtin_interfaces/Time, filled per message."""
        self.align(4)
        self.fields.append(('sec', '<i4', len(self.buf), 1))
        self.fields.append(('nanosec', '<u4', len(self.buf) + 4, 1))
        self.buf += b'\x00' * 8

    def string(self, text: str) -> None:
        """Append a constant string (length with NUL, bytes, NUL)."""
        data = text.encode('utf-8') + b'\x00'
        self.u32(len(data))
        self.buf += data

    def doubles(self, name: str, count: int, sequence: bool) -> None:
        """Append ``count`` float64 filled per message, as a sequence or a plain field."""
        if sequence:
            self.u32(count)
        if count:
            self.align(8)
            self.fields.append((name, '<f8', len(self.buf), count))
            self.buf += b'\x00' * (8 * count)


class CdrTemplate:
    """
    Encode many messages of one fixed layout at once.

    A layout is fixed when only numbers change from message to message: the header stamp
    and float64 fields or float64 arrays of a fixed length. Construction checks the
    template against the generic encoder (:func:`encode`) with distinct test values in
    every field and raises ``AssertionError`` if a byte differs.

    :param msg_type: the message type.
    :param layout: the laid-out message.
    :param example: ``fill(values) -> dict`` building the same message for the generic
        encoder from ``{field: value}``, used for the self-check.
    """

    def __init__(self, msg_type: str, layout: CdrLayout, example: Any) -> None:
        self.msg_type = msg_type
        self.template = bytes(layout.buf)
        self.size = len(self.template)
        names, formats, offsets = [], [], []
        for name, fmt, offset, count in layout.fields:
            names.append(name)
            formats.append(fmt if name in ('sec', 'nanosec') else (fmt, (count,)))
            offsets.append(offset)
        self.dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                               'itemsize': self.size})
        self._fields = {name: count for name, _, _, count in layout.fields}
        self._check(example)

    def _check(self, example: Any) -> None:
        values: Dict[str, Any] = {'sec': 7, 'nanosec': 123456789}
        for i, (name, count) in enumerate(self._fields.items()):
            if name not in ('sec', 'nanosec'):
                values[name] = [0.5 + i + 0.25 * j for j in range(count)]
        columns = {k: np.asarray([v]) for k, v in values.items() if k not in ('sec', 'nanosec')}
        ours = self.pack(np.array([7 * _NS + 123456789]), **columns)[0]
        theirs = encode(self.msg_type, example(values), use_installed=False)
        assert ours == theirs, f'fast CDR encoder disagrees with mcap_ros2 for {self.msg_type}'

    def pack(self, stamps_ns: Optional[np.ndarray] = None, **columns: np.ndarray) -> List[bytes]:
        """
        Return one CDR message (bytes) per row.

        :param stamps_ns: integer nanosecond stamps (for layouts with a stamp).
        :param columns: per field, an array of shape (n,) or (n, count).
        :return: the messages, each exactly :attr:`size` bytes.
        """
        n = len(stamps_ns) if stamps_ns is not None else len(next(iter(columns.values())))
        rows = np.empty(n, dtype=self.dtype)
        raw = rows.view(np.uint8).reshape(n, self.size)
        raw[:] = np.frombuffer(self.template, dtype=np.uint8)
        if 'sec' in self._fields:
            stamps = np.asarray(stamps_ns, dtype=np.int64)
            rows['sec'] = stamps // _NS
            rows['nanosec'] = stamps % _NS
        for name, values in columns.items():
            count = self._fields[name]
            values = np.asarray(values, dtype=np.float64)
            rows[name] = values.reshape(n, count)
        blob = rows.tobytes()
        size = self.size
        return [blob[i:i + size] for i in range(0, n * size, size)]

    def rows(self, datas: Sequence[bytes]) -> Optional[np.ndarray]:
        """Return the messages as a structured array if every one has this exact layout."""
        if any(len(d) != self.size for d in datas):
            return None
        blob = b''.join(datas)
        raw = np.frombuffer(blob, dtype=np.uint8).reshape(len(datas), self.size)
        fixed = np.ones(self.size, dtype=bool)
        for name in self.dtype.names:
            offset = self.dtype.fields[name][1]
            fixed[offset:offset + self.dtype.fields[name][0].itemsize] = False
        reference = np.frombuffer(self.template, dtype=np.uint8)
        if not np.array_equal(raw[:, fixed], np.broadcast_to(reference[fixed],
                                                             (len(datas), int(fixed.sum())))):
            return None
        rows = np.frombuffer(blob, dtype=self.dtype)
        if 'nanosec' in self._fields and np.any(rows['nanosec'] >= _NS):
            return None  # the slow path names the bad message
        return rows


def _time_dict(values: Dict[str, Any]) -> Dict[str, int]:
    return {'sec': int(values['sec']), 'nanosec': int(values['nanosec'])}


@functools.lru_cache(maxsize=None)
def float64_template() -> CdrTemplate:
    """Return the template of ``std_msgs/msg/Float64`` (column ``data``)."""
    layout = CdrLayout()
    layout.doubles('data', 1, sequence=False)
    return CdrTemplate(FLOAT64, layout, lambda v: {'data': v['data'][0]})


@functools.lru_cache(maxsize=None)
def clock_template() -> CdrTemplate:
    """Return the template of ``rosgraph_msgs/msg/Clock`` (stamp only)."""
    layout = CdrLayout()
    layout.stamp()
    return CdrTemplate(CLOCK, layout, lambda v: {'clock': _time_dict(v)})


@functools.lru_cache(maxsize=None)
def fluid_pressure_template(frame_id: str = '') -> CdrTemplate:
    """Return the ``sensor_msgs/msg/FluidPressure`` template (``fluid_pressure``, ``variance``)."""
    layout = CdrLayout()
    layout.stamp()
    layout.string(frame_id)
    layout.doubles('fluid_pressure', 1, sequence=False)
    layout.doubles('variance', 1, sequence=False)
    return CdrTemplate(FLUID_PRESSURE, layout, lambda v: {
        'header': {'stamp': _time_dict(v), 'frame_id': frame_id},
        'fluid_pressure': v['fluid_pressure'][0], 'variance': v['variance'][0]})


def joint_state_template(names: Sequence[str], n_position: int = 0, n_velocity: int = 0,
                         n_effort: int = 0, frame_id: str = '') -> CdrTemplate:
    """
    Return the template of a ``sensor_msgs/msg/JointState`` with fixed names and array sizes.

    :param names: ``name[]``.
    :param n_position: length of ``position[]`` (column ``position``); likewise the others.
    :param frame_id: ``header.frame_id``.
    """
    return _joint_state_template(tuple(names), int(n_position), int(n_velocity),
                                 int(n_effort), frame_id)


@functools.lru_cache(maxsize=64)
def _joint_state_template(names: Tuple[str, ...], n_position: int, n_velocity: int,
                          n_effort: int, frame_id: str) -> CdrTemplate:
    layout = CdrLayout()
    layout.stamp()
    layout.string(frame_id)
    layout.u32(len(names))
    for name in names:
        layout.string(name)
    sizes = {'position': n_position, 'velocity': n_velocity, 'effort': n_effort}
    for field, count in sizes.items():
        layout.doubles(field, count, sequence=True)

    def example(v: Dict[str, Any]) -> Dict[str, Any]:
        return {'header': {'stamp': _time_dict(v), 'frame_id': frame_id},
                'name': list(names),
                **{field: list(v.get(field, [])) for field in sizes}}

    return CdrTemplate(JOINT_STATE, layout, example)




class CdrMessage:
    """One pre-serialised message of a fixed layout: constant bytes once, numbers per call.

    Built from a :class:`CdrTemplate` (whose bytes are checked against the generic encoder
    at construction). ``pack`` writes the stamp and the values of one float64 field into
    the template and returns the CDR bytes for ``Publisher.publish`` (rclpy sends
    ``bytes`` with ``publish_raw``, unchanged).

    :param template: the message layout, e.g. ``joint_state_template(['axis'], 1)``.
    :param field: the float64 field (or fixed-length array) that ``pack`` fills; None for a
        message of a stamp only (rosgraph_msgs/Clock).
    """

    def __init__(self, template: CdrTemplate, field: Optional[str] = None) -> None:
        fields = template.dtype.fields
        self._buf = bytearray(template.template)
        self._stamp_at = fields['sec'][1] if 'sec' in fields else -1
        dtype, self._at = fields[field][:2] if field else (None, 0)
        self.count = (dtype.shape[0] if dtype.shape else 1) if field else 0
        self._values = struct.Struct(f'<{self.count}d')

    def pack(self, stamp_ns: int, *values: float) -> bytes:
        """Return the message with this stamp (ignored without a header) and values."""
        if self._stamp_at >= 0:
            _LE_STAMP.pack_into(self._buf, self._stamp_at, *divmod(stamp_ns, _NS))
        self._values.pack_into(self._buf, self._at, *values)
        return bytes(self._buf)

    def pack_doubles(self, stamp_ns: int, doubles: bytes) -> bytes:
        """Return the message with this stamp and the field's values as raw float64 bytes.

        :raises ValueError: when ``doubles`` does not hold exactly the field's count.
        """
        if len(doubles) != 8 * self.count:
            raise ValueError(f'{len(doubles)} bytes for {self.count} float64 values')
        if self._stamp_at >= 0:
            _LE_STAMP.pack_into(self._buf, self._stamp_at, *divmod(stamp_ns, _NS))
        self._buf[self._at:self._at + 8 * self.count] = doubles
        return bytes(self._buf)

class JointStateWire:
    """A pre-serialised JointState with one joint's position and velocity (a driver's message,
    joint_state_broadcaster's for one joint)."""

    def __init__(self, joint: str) -> None:
        template = joint_state_template([joint], n_position=1, n_velocity=1)
        fields = template.dtype.fields
        self._buf = bytearray(template.template)
        self._stamp_at = fields['sec'][1]
        self._position_at = fields['position'][1]
        self._velocity_at = fields['velocity'][1]

    def pack(self, stamp_ns: int, position: float, velocity: float) -> bytes:
        """Return the message with this stamp, position[0] and velocity[0]."""
        _LE_STAMP.pack_into(self._buf, self._stamp_at, *divmod(stamp_ns, _NS))
        _LE_F64.pack_into(self._buf, self._position_at, position)
        _LE_F64.pack_into(self._buf, self._velocity_at, velocity)
        return bytes(self._buf)



# ---------------------------------------------------------------------------------------------
# Many messages of one topic → arrays (analysis, replay)

def _stamps(rows: np.ndarray) -> np.ndarray:
    return rows['sec'].astype(np.int64) * _NS + rows['nanosec'].astype(np.int64)


@dataclasses.dataclass
class JointStates:
    """Decoded JointState messages: stamps and, per field, an (n, m) array (NaN-padded)."""

    stamps_ns: np.ndarray
    names: List[str]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _each(datas: Sequence[bytes], read: Callable[[bytes], Any], what: str) -> List[Any]:
    out = []
    for i, data in enumerate(datas):
        try:
            out.append(read(data))
        except WireError as err:
            raise WireError(f'{what} message {i}: {err}') from None
    return out


def decode_joint_states(datas: Sequence[bytes]) -> JointStates:
    """
    Decode JointState CDR messages; vectorised when names and array sizes never change.

    :param datas: the messages.
    :return: the arrays; with changing layouts, names are those of the first message and
        the arrays are padded with NaN to the longest.
    :raises WireError: naming the first malformed message.
    """
    if not datas:
        empty = np.empty((0, 0))
        return JointStates(np.empty(0, dtype=np.int64), [], empty, empty, empty)
    first = _each(datas[:1], read_joint_state, 'JointState')[0]
    if datas[0][1] == 1:
        template = joint_state_template(first.names, *(len(a) for a in first.arrays),
                                        frame_id=first.frame_id)
        rows = template.rows(datas)
        if rows is not None:
            out = []
            for field, values in zip(('position', 'velocity', 'effort'), first.arrays):
                out.append(rows[field].reshape(len(datas), len(values)).astype(np.float64)
                           if values else np.empty((len(datas), 0)))
            return JointStates(_stamps(rows), first.names, *out)
    parsed = _each(datas, read_joint_state, 'JointState')
    stamps = np.array([p.stamp_ns for p in parsed], dtype=np.int64)
    out = []
    for i in range(3):
        width = max(len(p.arrays[i]) for p in parsed)
        array = np.full((len(parsed), width), np.nan)
        for row, p in enumerate(parsed):
            array[row, :len(p.arrays[i])] = p.arrays[i]
        out.append(array)
    return JointStates(stamps, first.names, *out)


def decode_fluid_pressure(datas: Sequence[bytes]) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (stamps_ns, fluid_pressure) of FluidPressure CDR messages.

    :raises WireError: naming the first malformed message.
    """
    if not datas:
        return np.empty(0, dtype=np.int64), np.empty(0)
    _, frame_id, _, _ = _each(datas[:1], read_fluid_pressure, 'FluidPressure')[0]
    if datas[0][1] == 1:
        rows = fluid_pressure_template(frame_id).rows(datas)
        if rows is not None:
            return _stamps(rows), rows['fluid_pressure'][:, 0].astype(np.float64)
    parsed = _each(datas, read_fluid_pressure, 'FluidPressure')
    return (np.array([p[0] for p in parsed], dtype=np.int64),
            np.array([p[2] for p in parsed], dtype=np.float64))


def decode_float64(datas: Sequence[bytes]) -> np.ndarray:
    """
    Return the values of Float64 CDR messages.

    :raises WireError: naming the first malformed message.
    """
    return np.array(_each(datas, read_float64, 'Float64'), dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# The slow path: any type, through mcap_ros2

@functools.lru_cache(maxsize=None)
def _encoder(full_type: str, schema_text: str) -> Callable[[Any], bytes]:
    """Return mcap_ros2's CDR encoder for a type: the package's one private mcap_ros2 use."""
    # mcap-ros2-support has no public encoder; setup.py caps its version for this import.
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(full_type, schema_text)[full_type]


def encode(msg_type: str, msg: Any, use_installed: bool = True) -> bytes:
    """
    Encode a message to CDR (the bytes rclpy's ``serialize_message`` gives).

    :param msg_type: ``pkg/msg/Type``.
    :param msg: A dict (see :mod:`hydraulic_arc.bags.rosbag_mcap`'s helpers) or an rclpy
        message object.
    :param use_installed: read the ``.msg`` files of an installed ROS where there are some.
    :return: The CDR bytes, with the 4-byte encapsulation header.
    :raises BagError: if the message does not fit the type.
    """
    full_type = msgdefs.normalize_type(msg_type)
    encoder = _encoder(full_type, msgdefs.message_definition(full_type, use_installed))
    try:
        return encoder(msgdefs.to_plain(msg))
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError) as err:
        raise BagError(f'cannot encode {full_type}: {err}') from None


@functools.lru_cache(maxsize=None)
def _decoder(full_type: str, use_installed: bool) -> Callable[[bytes], Any]:
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    schema = Schema(id=1, name=full_type, encoding=msgdefs.SCHEMA_ENCODING,
                    data=msgdefs.message_definition(full_type, use_installed).encode('utf-8'))
    return DecoderFactory().decoder_for(msgdefs.MESSAGE_ENCODING, schema)


def decode(msg_type: str, data: bytes, use_installed: bool = True) -> Any:
    """
    Decode any message through mcap_ros2's public decoder (the slow, general path).

    :param msg_type: ``pkg/msg/Type``.
    :param data: The CDR bytes.
    :return: An object with the ROS field names as attributes.
    :raises WireError: if the header is not plain CDR or the bytes do not decode.
    """
    byte_order(data)
    decoder = _decoder(msgdefs.normalize_type(msg_type), use_installed)
    try:
        return decoder(bytes(data))
    except Exception as err:  # noqa: BLE001 - mcap_ros2 raises struct/Index/Unicode errors
        raise WireError(f'cannot decode {msg_type}: {type(err).__name__}: {err}') from None
