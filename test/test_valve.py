"""The valve adapter's characterisation without ROS: dead band, threshold, flow table, limits."""

import json
import math

import numpy as np
import pytest

from hydraulic_arc.core.axis import ANGLE, PRESSURE, VELOCITY, Axis, AxisOptions
from hydraulic_arc.core.params import ConfigError, ControllerParams
from hydraulic_arc.core.safety import Fault, SafetyParams
from hydraulic_arc.core.valve import ValveAdapter, parse_flow_table

LIMIT = 10.0
TABLE = json.dumps([[-10.0, -10.0], [-2.0, -1.0], [0.0, 0.0], [2.0, 1.0], [10.0, 10.0]])


def adapter(**changes) -> ValveAdapter:
    return ValveAdapter(AxisOptions().replace(**changes), LIMIT)


def test_defaults_change_nothing_bit_for_bit():
    plain, default = adapter(), adapter()
    assert not default.characterised
    for u in np.linspace(-LIMIT, LIMIT, 1001):
        assert default.value(u, 2e-4) == u
    shifted = adapter(valve_offset=0.7, valve_scale=2.5, valve_invert=True)
    for u in (-10.0, -0.3, 0.0, 1e-9, 4.2):
        assert shifted.value(u, 2e-4) == 0.7 - 2.5 * u
    assert plain.stop() == 0.0


def test_dead_band_steps_differ_per_side_and_the_threshold_sends_the_offset():
    a = adapter(valve_deadband_pos_v=0.8, valve_deadband_neg_v=0.5,
                valve_deadband_threshold_v=0.05, valve_offset=0.2)
    assert a.characterised
    assert a.value(1.0, 0.0) == pytest.approx(0.2 + 1.8, abs=1e-15)
    assert a.value(-1.0, 0.0) == pytest.approx(0.2 - 1.5, abs=1e-15)
    assert a.value(0.051, 0.0) == pytest.approx(0.2 + 0.851, abs=1e-15)
    for u in (0.05, 0.01, 0.0, -0.02, -0.05):            # within the threshold: the offset
        assert a.value(u, 0.0) == 0.2
    assert a.value(-0.051, 0.0) == pytest.approx(0.2 - 0.551, abs=1e-15)
    # A zero threshold: any positive command gets the step, 0 V stays the offset.
    b = adapter(valve_deadband_pos_v=0.8)
    assert b.value(1e-6, 0.0) == pytest.approx(0.800001, abs=1e-15)
    assert b.value(0.0, 0.0) == 0.0
    assert b.value(-1e-6, 0.0) == -1e-6                   # no negative step set


def test_the_limit_holds_after_compensation_with_scale_and_sign():
    """|value − offset| ≤ scale·command_limit_v for every command in ±limit (and beyond)."""
    a = adapter(valve_deadband_pos_v=1.5, valve_deadband_neg_v=2.0,
                valve_deadband_threshold_v=0.1, valve_flow_table=TABLE,
                valve_offset=-0.4, valve_scale=0.5, valve_invert=True)
    commands = np.linspace(-12.0, 12.0, 4801)
    sent = np.array([a.value(u, 0.0) for u in commands])
    assert np.all(np.abs(sent + 0.4) <= 0.5 * LIMIT + 1e-12)
    assert a.value(10.0, 0.0) == pytest.approx(-0.4 - 0.5 * LIMIT, abs=1e-12)   # clamped
    assert a.value(9.5, 0.0) == pytest.approx(-0.4 - 0.5 * LIMIT, abs=1e-12)


def test_a_stop_sends_the_offset_never_a_step_and_forgets_the_slew():
    a = adapter(valve_deadband_pos_v=0.8, valve_deadband_neg_v=0.8, valve_offset=0.3,
                valve_slew_v_per_s=1000.0)
    assert a.value(5.0, 1.0) == pytest.approx(0.3 + 5.8, abs=1e-12)
    assert a.stop() == 0.3 and a.last_v == 0.0


def test_the_slew_limit_bounds_the_command_before_the_characterisation():
    a = adapter(valve_deadband_pos_v=0.8, valve_slew_v_per_s=1000.0)     # 0.2 V per 0.2 ms
    sent = [a.value(5.0, 2e-4) for _ in range(4)]
    np.testing.assert_allclose(sent, [1.0, 1.2, 1.4, 1.6], atol=1e-12)


def test_the_flow_table_interpolates_and_extends_along_its_end_segments():
    a = adapter(valve_flow_table=json.dumps([[-4.0, -8.0], [0.0, 0.0], [1.0, 1.0],
                                             [4.0, 7.0]]))
    assert a.value(0.5, 0.0) == pytest.approx(0.5, abs=1e-15)
    assert a.value(2.5, 0.0) == pytest.approx(4.0, abs=1e-15)
    assert a.value(-1.0, 0.0) == pytest.approx(-2.0, abs=1e-15)
    assert a.value(4.5, 0.0) == 8.0                      # beyond the end: along its segment
    assert a.value(9.0, 0.0) == LIMIT                    # and clamped
    assert a.value(-6.0, 0.0) == -LIMIT
    commands = np.linspace(-LIMIT, LIMIT, 2001)
    sent = np.array([a.value(u, 0.0) for u in commands])
    assert np.all(np.diff(sent) >= 0.0)                  # monotone through the table


@pytest.mark.parametrize('text, match', [
    ('[[0, 0], [1, 2], [0.5, 3]]', 'not monotone at point 2'),
    ('[[0, 0], [1, 2], [2, 2]]', 'not monotone at point 2'),
    ('[[-1, -1], [1, 2], [2, 1]]', 'not monotone'),
    ('[[-1, 0.5], [1, 2]]', 'maps 0 V to 1.25 V'),
    ('[[0, 0]]', 'at least two'),
    ('[[0, 0], [1]]', 'at least two'),
    ('[[0, 0], [1, NaN]]', 'finite'),
    ('[[0, 0], [1, true]]', 'pairs of finite numbers'),
    ('0 0, 1 1', 'not a JSON list'),
])
def test_a_bad_flow_table_is_one_config_error_line(text, match):
    with pytest.raises(ConfigError, match=match) as info:
        AxisOptions(valve_flow_table=text)
    assert "'valve_flow_table'" in str(info.value) and '\n' not in str(info.value)


def test_an_empty_table_is_none():
    assert parse_flow_table('') == ((), ()) and parse_flow_table('  ') == ((), ())


def _feed(axis, i, theta=0.0, omega=0.0):
    stamp, now = 1_765_000_000 * 10 ** 9 + i * 200_000, 1000.0 + i * 2e-4
    axis.feed(ANGLE, stamp, theta, now)
    axis.feed(VELOCITY, stamp, omega, now)
    return axis.feed(PRESSURE, stamp, 0.0, now)


def test_the_axis_compensates_within_the_limit_and_a_fault_sends_the_offset():
    options = AxisOptions(valve_offset=0.1, valve_deadband_pos_v=0.7,
                          valve_deadband_neg_v=0.6, valve_deadband_threshold_v=0.01)
    axis = Axis(ControllerParams(command_limit_v=2.0),
                SafetyParams(command_ramp_s=0.0, overspeed_rad_s=3.0), options)
    axis.activate()
    assert _feed(axis, 0)
    assert axis.command_v == 0.0 and axis.valve_value == 0.1        # holds: within T
    assert _feed(axis, 1, theta=-0.002)
    u = axis.command_v
    assert 0.01 < u and axis.valve_value == pytest.approx(0.1 + min(u + 0.7, 2.0), abs=1e-12)
    assert _feed(axis, 2, theta=-0.5)                               # far behind: the limit
    assert axis.command_v == 2.0 and axis.valve_value == pytest.approx(2.1, abs=1e-12)
    assert _feed(axis, 3, theta=-0.5, omega=3.5)                    # overspeed
    assert axis.supervisor.latched == Fault.OVERSPEED and axis.valve_value == 0.1
    # A new command limit reaches the clamp after the compensation.
    axis.set_params(control=ControllerParams(command_limit_v=1.0))
    assert axis.valve.command_limit_v == 1.0 and not math.isinf(axis.valve.command_limit_v)
