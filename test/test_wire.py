"""Tests for hydraulic_arc.bags.wire: every length and header field checked (issue 12, item 5).

The reproductions are those of the issue: a JointState whose position count is 0xffffffff
in a 68-byte message, one truncated right after position[0], an encapsulation byte 0x03
and a first byte 0x7f. A parser returns None for them (the controller drops and counts the
sample); the checked readers raise WireError, and nothing else, for any byte string.
"""

import math
import pathlib
import struct
import sys

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import wire  # noqa: E402
from hydraulic_arc.core.errors import HydraulicArcError, WireError  # noqa: E402

NS = 1_000_000_000
STAMP = 12 * NS + 345


#: The parser under test; it keeps the layouts it has seen, as the controller's does.
PARSER = wire.SensorParser()
_NAMED: dict = {}


def _pv(data):
    """(stamp, position[0], velocity[0]) of the first joint; None for bad bytes."""
    parsed = PARSER.joint_state(data)
    return None if parsed is None else parsed[:3]


def _named(data, joint):
    """The named joint's (stamp, position, velocity, why missing), one parser per joint."""
    return _NAMED.setdefault(joint, wire.SensorParser(joint)).joint_state(data)


def _angle(position=0.25):
    """Return the 68 bytes of the issue: the sensor JointState plus rmw's 8 stale bytes."""
    template = wire.joint_state_template(['axis'], n_position=1)
    return template.pack(np.array([STAMP]), position=np.array([[position]]))[0] + bytes(8)


POSITION_COUNT_AT = 36   # header 4, stamp 8, frame_id 5 + 3 pad, name[] 4 + 9 + 3 pad
POSITION_0_END = 52      # the count, 4 bytes of alignment, one float64


def test_layout_of_the_reproduction():
    data = _angle()
    assert len(data) == 68
    assert struct.unpack_from('<I', data, POSITION_COUNT_AT)[0] == 1
    assert struct.unpack_from('<d', data, POSITION_0_END - 8)[0] == 0.25
    assert PARSER.joint_array(data, 0) == (STAMP, 0.25)


def _with(data, at, raw):
    return data[:at] + raw + data[at + len(raw):]


@pytest.mark.parametrize('name, bad, reason', [
    ('position count 0xffffffff', _with(_angle(), POSITION_COUNT_AT, b'\xff' * 4),
     'position count 4294967295 does not fit'),
    ('truncated after position[0]', _angle()[:POSITION_0_END], 'truncated: velocity count'),
    ('encapsulation byte 0x03', _with(_angle(), 1, b'\x03'), 'not plain CDR'),
    ('first byte 0x7f', _with(_angle(), 0, b'\x7f'), 'not plain CDR'),
    ('options set', _with(_angle(), 2, b'\x01'), 'options'),
    ('nanosec 0xffffffff', _with(_angle(), 8, b'\xff' * 4), 'nanosec'),
    ('frame_id without NUL', _with(_angle(), 16, b'x'), 'NUL'),
    ('frame_id length past the end', _with(_angle(), 12, b'\x00\x01\x00\x00'), 'does not fit'),
    ('name count 2^31', _with(_angle(), 20, b'\x00\x00\x00\x80'), 'name count'),
    ('empty', b'', 'shorter than'),
])
def test_issue_reproductions_are_rejected(name, bad, reason):
    # The parser the controller uses says None, whether or not it has seen the layout.
    assert PARSER.joint_array(_angle(), 0) is not None  # layout now cached
    assert PARSER.joint_array(bad, 0) is None, name
    assert PARSER.joint_array(bad, 1) is None, name
    assert _pv(bad) is None, name
    with pytest.raises(WireError, match=reason):
        wire.read_joint_state(bad)
    with pytest.raises(WireError):
        wire.decode_joint_states([_angle(), bad])


def test_fluid_pressure_and_float64_checks():
    template = wire.fluid_pressure_template('p')
    good = template.pack(np.array([STAMP]), fluid_pressure=np.array([-2.5e6]),
                         variance=np.array([0.0]))[0]
    assert PARSER.fluid_pressure(good) == (STAMP, -2.5e6)
    assert PARSER.fluid_pressure(good[:-9]) is None          # variance cut
    assert PARSER.fluid_pressure(_with(good, 1, b'\x03')) is None
    assert PARSER.fluid_pressure(_with(good, 8, b'\x00\xca\x9a\x3b')) is None  # 1e9 ns
    command = wire.float64_template().pack(data=np.array([3.75]))[0]
    assert wire.parse_float64(command) == 3.75
    assert wire.parse_float64(command[:11]) is None
    assert wire.parse_float64(_with(command, 0, b'\x7f')) is None
    assert wire.header_stamp_ns(good) == STAMP and wire.header_stamp_ns(good[:8]) is None


def test_big_endian_is_read():
    assert wire.parse_float64(b'\x00\x00\x00\x00' + struct.pack('>d', 2.5)) == 2.5
    frame = b'ab\x00'
    data = (b'\x00\x00\x00\x00' + struct.pack('>iI', 7, 9) + struct.pack('>I', 3) + frame
            + b'\x00' + struct.pack('>dd', -1.0e5, 4.0))  # 1 pad byte: 8-align after 4
    assert wire.read_fluid_pressure(data) == (7 * NS + 9, 'ab', -1.0e5, 4.0)
    assert PARSER.fluid_pressure(data) == (7 * NS + 9, -1.0e5)


def test_wire_error_is_a_package_error():
    assert issubclass(WireError, HydraulicArcError) and issubclass(WireError, ValueError)


VALID = [_angle(), wire.fluid_pressure_template().pack(
    np.array([STAMP]), fluid_pressure=np.array([1.0]), variance=np.array([2.0]))[0],
    wire.float64_template().pack(data=np.array([1.0]))[0],
    wire.joint_state_template(['a', 'bb'], 2, 2, 1, 'frame').pack(
        np.array([STAMP]), position=np.array([[1.0, 2.0]]), velocity=np.array([[3.0, 4.0]]),
        effort=np.array([[5.0]]))[0]]


def _check_total(data):
    """Every parser returns or says None; every reader returns or raises WireError."""
    for array in (0, 1):
        got = PARSER.joint_array(data, array)
        assert got is None or (isinstance(got[0], int) and isinstance(got[1], float))
    pair = _pv(data)    # one parse, the same answers as the two
    first, second = PARSER.joint_array(data, 0), PARSER.joint_array(data, 1)
    if first is None:
        assert pair is None
    else:
        assert pair[0] == first[0] and math.isnan(pair[1]) == math.isnan(first[1])
        assert math.isnan(pair[2]) == math.isnan(second[1])
        assert (pair[1] == first[1] or math.isnan(first[1])) and \
            (pair[2] == second[1] or math.isnan(second[1]))
    assert PARSER.fluid_pressure(data) is None or len(PARSER.fluid_pressure(data)) == 2
    assert wire.parse_float64(data) is None or isinstance(wire.parse_float64(data), float)
    assert wire.header_stamp_ns(data) is None or isinstance(wire.header_stamp_ns(data), int)
    for read in (wire.read_joint_state, wire.read_fluid_pressure, wire.read_float64):
        try:
            read(data)
        except WireError:
            pass
    for decode in (wire.decode_joint_states, wire.decode_fluid_pressure, wire.decode_float64):
        try:
            decode([data])
        except WireError:
            pass


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=96))
def test_fuzz_random_bytes(data):
    _check_total(data)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(VALID), st.integers(0, 95), st.binary(min_size=1, max_size=4),
       st.integers(0, 96))
def test_fuzz_mutated_messages(base, at, patch, cut):
    # Overwrite a field of a valid message (counts, lengths, header), then maybe cut it.
    data = base[:at] + patch + base[at + len(patch):]
    _check_total(data)
    _check_total(data[:cut])


# A ROS string is a C string of UTF-8: rclpy cuts it at an embedded NUL and cannot encode
# a lone surrogate (a clean-clone run drew names=['\ud800']: UnicodeEncodeError in rclpy's
# serializer, not ours), so neither is generated.
ROS_TEXT = st.characters(blacklist_characters='\x00').filter(
    lambda c: not '\ud800' <= c <= '\udfff')


@settings(max_examples=60, deadline=None)
@given(st.lists(st.text(ROS_TEXT, max_size=6), max_size=3),
       *[st.lists(st.floats(allow_nan=False, width=64), max_size=3) for _ in range(3)],
       st.text(ROS_TEXT, max_size=8), st.integers(-2 ** 31, 2 ** 31 - 1),
       st.integers(0, NS - 1))
def test_round_trip_against_rclpy(names, position, velocity, effort, frame, sec, nanosec):
    pytest.importorskip('rclpy.serialization', reason='rclpy absent')
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState(name=names, position=position, velocity=velocity, effort=effort)
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame
    data = bytes(serialize_message(msg))
    fields = wire.read_joint_state(data)
    assert (fields.stamp_ns, fields.frame_id, fields.names) == (sec * NS + nanosec, frame,
                                                                names)
    assert [list(a) for a in fields.arrays] == [position, velocity, effort]
    for array, values in ((0, position), (1, velocity)):
        stamp, value = PARSER.joint_array(data, array)
        assert stamp == sec * NS + nanosec
        assert value == values[0] if values else math.isnan(value)
    plain = {'header': {'stamp': {'sec': sec, 'nanosec': nanosec}, 'frame_id': frame},
             'name': names, 'position': position, 'velocity': velocity, 'effort': effort}
    ours = wire.encode(wire.JOINT_STATE, plain, use_installed=False)
    back = deserialize_message(ours, JointState)
    assert (list(back.name), list(back.position), back.header.frame_id) == (names, position,
                                                                           frame)
    assert wire.decode(wire.JOINT_STATE, ours).name == names


def test_position_and_velocity_in_one_parse():
    # The controller's rig JointState: position and velocity of the first joint; an empty
    # array reads NaN, as parse_joint_state says (the plausibility check rejects it).
    both = wire.joint_state_template(['vane'], 1, 1).pack(
        np.array([STAMP]), position=np.array([[0.5]]), velocity=np.array([[-2.0]]))[0]
    for _ in range(2):                         # first the checked path, then the layout
        assert _pv(both) == (STAMP, 0.5, -2.0)
    stamp, position, velocity = _pv(_angle())
    assert (stamp, position) == (STAMP, 0.25) and math.isnan(velocity)


def test_a_named_joint_in_one_parse_agrees_with_the_checked_reader():
    # A driver's JointState with three joints; the controller's joint is the second. The
    # first call learns the layout, the second reads it; both agree with read_joint_state.
    template = wire.joint_state_template(['base', 'vane', 'tool'], 3, 2)
    data = template.pack(np.array([STAMP]), position=np.array([[0.1, 0.5, 0.9]]),
                         velocity=np.array([[1.0, -2.0]]))[0]
    fields = wire.read_joint_state(data)
    for _ in range(2):
        assert _named(data, 'vane') == (
            STAMP, fields.arrays[0][1], fields.arrays[1][1], '')
        # The third joint has no velocity: NaN, as parse_joint_state_pv reads an empty array.
        stamp, position, velocity, why = _named(data, 'tool')
        assert (stamp, position, why) == (STAMP, 0.9, '') and math.isnan(velocity)
    # Another message of the same layout: new values at the remembered offsets.
    other = template.pack(np.array([STAMP + 1000]), position=np.array([[0.2, 0.6, 1.0]]),
                          velocity=np.array([[3.0, 4.0]]))[0]
    assert _named(other, 'vane') == (STAMP + 1000, 0.6, 4.0, '')
    # Other names (same length, so the same size): the layout does not match, checked again.
    renamed = wire.joint_state_template(['base', 'vanE', 'tool'], 3, 2).pack(
        np.array([STAMP]), position=np.array([[0.1, 0.5, 0.9]]),
        velocity=np.array([[1.0, -2.0]]))[0]
    assert len(renamed) == len(data)
    stamp, position, velocity, why = _named(renamed, 'vane')
    assert (stamp, position, velocity) == (STAMP, None, None)
    assert why == "joint 'vane' not in the JointState names ['base', 'vanE', 'tool']"
    # Bad bytes (an invalid nanosec, a truncated message): None, the controller counts them.
    assert _named(_with(data, 8, b'\xff' * 4), 'vane') is None
    assert _named(data[:40], 'vane') is None
