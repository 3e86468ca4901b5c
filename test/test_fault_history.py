"""The fault history without ROS: order, the sample of each fault, clearing, the capacity."""

import json
import math

import pytest

from hydraulic_arc.core.axis import ANGLE, PRESSURE, VELOCITY, Axis, AxisOptions
from hydraulic_arc.core.fault_history import CAPACITY, FaultHistory
from hydraulic_arc.core.params import ControllerParams
from hydraulic_arc.core.safety import Fault, SafetyParams

T_NS = 200_000
REAL = 1_765_000_000 * 10 ** 9
NOW = 1000.0


class Clock:
    """A clock the test moves by hand."""

    def __init__(self, t: float = 50.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_records_keep_their_order_and_the_oldest_drop_past_the_capacity():
    clock = Clock()
    history = FaultHistory(clock=clock)
    for i in range(CAPACITY + 3):
        clock.t = 100.0 + i
        history.record(1 << (i % 12), f'fault {i}', (i, 0.1 * i, 0.0, 1e5 * i), -i * 0.5)
    assert CAPACITY == 8 and len(history) == 8 and history.total == 11
    kept = history.as_list()
    assert [entry['reason'] for entry in kept] == [f'fault {i}' for i in range(3, 11)]
    assert [entry['time_s'] for entry in kept] == [100.0 + i for i in range(3, 11)]
    assert kept[0]['stamp_ns'] == 3 and kept[0]['theta_rad'] == pytest.approx(0.3, abs=1e-15)
    assert kept[0]['load_pressure_pa'] == 3e5 and kept[0]['command_v'] == -1.5


def test_clearing_marks_only_the_records_still_latched_and_keeps_them():
    clock = Clock(10.0)
    history = FaultHistory(clock=clock)
    history.record(int(Fault.OVERSPEED), 'overspeed', None, 2.0)
    clock.t = 11.0
    assert history.cleared('reset_fault') == 1
    clock.t = 12.0
    history.record(int(Fault.SENSOR_TIMEOUT), 'timeout', None, 0.0)
    clock.t = 13.0
    assert history.cleared('activate') == 1
    first, second = history.as_list()
    assert (first['cleared_by'], first['cleared_s']) == ('reset_fault', 11.0)
    assert (second['cleared_by'], second['cleared_s']) == ('activate', 13.0)
    assert first['names'] == 'overspeed' and second['names'] == 'sensor_timeout'


def test_json_is_strict_without_nan_and_names_the_bits():
    history = FaultHistory(clock=Clock())
    history.record(int(Fault.SENSOR_IMPLAUSIBLE), 'nan angle', (None, math.nan, 0.0, 0.0), 1.0)
    text = history.to_json()
    assert 'NaN' not in text
    answer = json.loads(text)
    assert answer['capacity'] == 8 and answer['total'] == 1
    entry = answer['faults'][0]
    assert entry['theta_rad'] is None and entry['stamp_ns'] is None
    assert entry['bits'] == 2 and entry['names'] == 'sensor_implausible'
    assert entry['cleared_by'] is None and entry['cleared_s'] is None
    assert json.loads(history.compact()) == answer['faults']


def test_a_capacity_below_one_is_refused():
    with pytest.raises(ValueError, match='capacity'):
        FaultHistory(0)


def _sample(axis, i, theta=0.0, omega=0.0, p_l=0.0):
    stamp = REAL + i * T_NS
    now = NOW + i * T_NS * 1e-9
    axis.feed(ANGLE, stamp, theta, now)
    axis.feed(VELOCITY, stamp, omega, now)
    return axis.feed(PRESSURE, stamp, p_l, now)


def test_the_axis_records_each_fault_with_its_sample_and_keeps_them_over_reset_and_activate():
    axis = Axis(ControllerParams(), SafetyParams(command_ramp_s=0.0, overspeed_rad_s=2.0),
                AxisOptions())
    clock = Clock(500.0)
    axis.history.clock = clock
    axis.activate()
    for i in range(3):
        _sample(axis, i, theta=-0.001 * i)
    before = axis.command_v
    assert before > 0.0                                # behind the held angle: drives up
    assert _sample(axis, 3, theta=-0.003, omega=3.0, p_l=2e6)
    assert axis.command_v == 0.0 and axis.supervisor.latched == Fault.OVERSPEED
    _sample(axis, 4, theta=-0.003, omega=0.1)
    clock.t = 501.0
    ok, message = axis.reset_fault(NOW + 5 * T_NS * 1e-9)
    assert ok, message
    _sample(axis, 5, theta=math.nan)                   # sensor implausible
    axis.deactivate()
    clock.t = 502.0
    axis.activate()
    records = axis.history.as_list()
    assert [r['bits'] for r in records] == [int(Fault.OVERSPEED), int(Fault.SENSOR_IMPLAUSIBLE)]
    first, second = records
    assert first['stamp_ns'] == REAL + 3 * T_NS and first['omega_rad_s'] == 3.0
    assert first['load_pressure_pa'] == 2e6 and first['theta_rad'] == -0.003
    assert first['command_v'] == before                # the command before the 0 V
    assert (first['cleared_by'], first['cleared_s']) == ('reset_fault', 501.0)
    assert second['stamp_ns'] == REAL + 5 * T_NS and second['theta_rad'] is None
    assert (second['cleared_by'], second['cleared_s']) == ('activate', 502.0)
    values = axis.values()
    assert values['faults_total'] == 2 and json.loads(values['fault_history']) == records
