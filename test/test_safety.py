"""Unit tests of the safety supervisor, and a fuzz of the control step's output limits."""

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from hydraulic_arc.core.controllers import Controller
from hydraulic_arc.core.params import ConfigError, ControllerParams
from hydraulic_arc.core.safety import (ERROR, OK, WARN, Fault, SafetyParams, SafetySupervisor,
                                  fault_names, markdown_table, parameter_table)

PS = 21e6


def supervisor(**changes) -> SafetySupervisor:
    return SafetySupervisor(SafetyParams().replace(**changes), PS, 10.0)


@pytest.mark.parametrize('theta, omega, p_l', [
    (math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf),
    (7.0, 0.0, 0.0), (-7.0, 0.0, 0.0), (0.0, 25.0, 0.0), (0.0, 0.0, 1.01 * PS)])
def test_implausible_sample_latches_and_gives_zero(theta, omega, p_l):
    s = supervisor()
    assert not s.check_sample(theta, omega, p_l, now_s=0.0)
    assert s.latched == Fault.SENSOR_IMPLAUSIBLE
    assert s.limit_command(5.0, 0.0) == 0.0
    level, message = s.status()
    assert level == ERROR and 'implausible' in message
    # The fault stays latched when good samples return, until a reset.
    assert not s.check_sample(0.0, 0.0, 0.0, now_s=0.01)
    assert s.reset(now_s=0.02)[0]
    assert s.check_sample(0.0, 0.0, 0.0, now_s=0.03)
    assert s.limit_command(5.0, 0.0) == 5.0


def test_reset_refused_while_the_sample_is_still_implausible():
    s = supervisor()
    s.check_sample(math.nan, 0.0, 0.0, now_s=0.0)
    ok, message = s.reset(now_s=0.01)
    assert not ok and 'implausible' in message
    assert s.faulted


def test_timeout_armed_only_after_the_first_sample():
    s = supervisor(sensor_timeout_s=0.1)
    assert not s.check_timeout(now_s=100.0)       # no sample yet: waiting, not a fault
    s.check_sample(0.0, 0.0, 0.0, now_s=100.0)
    assert not s.check_timeout(now_s=100.05)
    assert s.check_timeout(now_s=100.2)
    assert s.latched == Fault.SENSOR_TIMEOUT
    ok, message = s.reset(now_s=100.3)
    assert not ok and 'no fresh' in message
    s.check_sample(0.0, 0.0, 0.0, now_s=100.4)
    assert s.reset(now_s=100.41) == (True, 'cleared sensor_timeout')


def test_following_error_counts_time_above_the_limit_within_the_window():
    s = supervisor(following_error_limit_rad=0.1, following_error_delay_s=0.05,
                   following_error_window_s=0.2)
    s.check_following_error(0.2, t_s=1.0)
    s.check_following_error(0.2, t_s=1.04)
    assert not s.faulted                            # above the limit for 40 ms < 50 ms
    s.check_following_error(0.05, t_s=1.045)        # a dip below does not restart the count
    s.check_following_error(0.2, t_s=1.05)          # 45 ms above within the window
    assert not s.faulted
    s.check_following_error(-0.2, t_s=1.056)        # 51 ms
    assert s.latched == Fault.FOLLOWING_ERROR
    assert 'of the last 0.2 s' in s.reason
    s.check_following_error(0.0, t_s=1.2)           # error gone: still latched
    assert s.limit_command(3.0, 0.0) == 0.0
    s.check_sample(0.0, 0.0, 0.0, now_s=5.0)
    assert s.reset(now_s=5.0)[0] and not s.faulted


def test_following_error_counts_drop_out_of_the_window():
    s = supervisor(following_error_limit_rad=0.1, following_error_delay_s=0.05,
                   following_error_window_s=0.2)
    t = 0.0
    for _ in range(20):                 # 40 ms above, then 300 ms inside, repeatedly
        for _ in range(40):
            t += 0.001
            s.check_following_error(0.2, t_s=t)
        for _ in range(300):
            t += 0.001
            s.check_following_error(0.0, t_s=t)
    assert not s.faulted                # never 50 ms above within any 200 ms


def test_window_shorter_than_the_delay_is_rejected():
    with pytest.raises(ConfigError, match='following_error_window_s'):
        SafetyParams().replace(following_error_delay_s=1.0, following_error_window_s=0.5)


def test_nan_following_error_counts_as_exceeded():
    s = supervisor(following_error_delay_s=0.0)
    s.check_following_error(math.nan, t_s=0.0)
    assert s.latched == Fault.FOLLOWING_ERROR


def test_soft_limits_cut_only_commands_that_drive_further_out():
    s = supervisor(soft_angle_min_rad=-1.0, soft_angle_max_rad=1.0)
    assert s.limit_command(2.0, 1.0) == 0.0 and s.active == Fault.SOFT_LIMIT
    assert s.status()[0] == WARN
    assert s.limit_command(-2.0, 1.0) == -2.0 and s.active == Fault.NONE
    assert s.limit_command(-2.0, -1.5) == 0.0
    assert s.limit_command(2.0, -1.5) == 2.0
    assert not s.faulted                             # never latched
    assert s.status() == (OK, 'ok')


@pytest.mark.parametrize('command, expected', [
    (math.nan, 0.0), (math.inf, 0.0), (-math.inf, 0.0), (1e300, 10.0), (-11.0, -10.0),
    (3.5, 3.5)])
def test_command_is_finite_and_limited(command, expected):
    assert supervisor().limit_command(command, 0.0) == expected


def test_arm_clears_everything():
    s = supervisor()
    s.check_sample(math.nan, 0.0, 0.0, now_s=0.0)
    s.arm()
    assert not s.faulted and not s.check_timeout(now_s=1e6)


def test_params_validate_the_limit_order():
    with pytest.raises(ConfigError, match='soft_angle_min_rad'):
        SafetyParams(soft_angle_min_rad=1.0, soft_angle_max_rad=0.5)
    with pytest.raises(ConfigError, match='angle_max_rad'):
        SafetyParams(soft_angle_max_rad=7.0)
    with pytest.raises(ConfigError, match='sensor_timeout_s'):
        SafetyParams.from_mapping({'sensor_timeout_s': -1.0}, require_all=False)


def test_fault_names_and_codes():
    assert fault_names(0) == 'none'
    assert fault_names(int(Fault.SENSOR_TIMEOUT | Fault.FOLLOWING_ERROR)) == \
        'sensor_timeout+following_error'
    s = supervisor()
    s.check_sample(math.nan, 0.0, 0.0, now_s=0.0)
    assert s.fault_code == 2


def test_parameter_table_has_units_defaults_and_ranges():
    rows = {r[0]: r for r in parameter_table(ControllerParams, 'control.')}
    assert rows['control.ks1'][1:4] == ('N·m·s/rad', '400', '[0, 1e+08]')
    assert rows['control.controller'][3] == 'arcv, dcarc, pid'
    assert rows['control.sample_period_s'][4].endswith('Read-only.')
    table = markdown_table(parameter_table(SafetyParams, 'safety.'))
    assert '| `safety.sensor_timeout_s` | s | 0.25 |' in table


# -- fuzz of the control step: whatever comes in, the command is finite and limited ----------
_WILD = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                  st.floats(min_value=-1e3, max_value=1e3),
                  st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, math.nan, math.inf]))


@pytest.mark.parametrize('law', ['arcv', 'dcarc', 'pid'])
@settings(max_examples=150, deadline=None)
@given(samples=st.lists(st.tuples(_WILD, _WILD, _WILD, _WILD, _WILD, _WILD),
                        min_size=1, max_size=8),
       limit=st.floats(min_value=0.0, max_value=10.0))
def test_fuzz_controller_step_output_is_finite_and_within_limit(law, samples, limit):
    controller = Controller(ControllerParams(controller=law, command_limit_v=limit))
    for sample in samples:
        u = controller.step(*sample)
        assert math.isfinite(u) and abs(u) <= limit
        assert controller.internals[-1] == u
    assert np.all(np.isfinite(controller.state))


def test_check_age_latches_sample_stale_beyond_the_limit_only():
    s = supervisor(max_sample_age_s=0.005)
    assert s.check_age(0.005) and not s.latched               # at the limit: still fresh
    assert not s.check_age(0.0051)
    assert s.latched == Fault.SAMPLE_STALE and s.limit_command(5.0, 0.0) == 0.0
    assert fault_names(int(s.latched)) == 'sample_stale'
    assert fault_names(int(Fault.OVERRUN | Fault.SAMPLE_STALE)) == 'sample_stale+overrun'
    s = supervisor(max_sample_age_s=0.005)
    s.check_age(1.7e9)                                         # 1970 stamps: another clock
    assert 'PTP' in s.status()[1] and 'max_sample_age_s to 0' in s.status()[1]
    off = supervisor(max_sample_age_s=0.0)
    assert off.check_age(3600.0) and not off.latched          # 0: the check is off


def test_overspeed_latches_zero_and_a_reset_needs_a_sample_below_the_speed():
    s = supervisor(overspeed_rad_s=5.0)
    assert s.check_sample(0.0, -4.99, 0.0, now_s=0.0) and not s.faulted
    assert not s.check_sample(0.0, -5.01, 0.0, now_s=0.01)
    assert s.latched == Fault.OVERSPEED                  # not sensor_implausible: 5 < 20
    assert s.limit_command(3.0, 0.0) == 0.0
    assert 'overspeed' in s.status()[1]
    ok, message = s.reset(now_s=0.02)
    assert not ok and 'overspeed' in message
    assert not s.check_sample(0.0, 6.0, 0.0, now_s=0.03)  # still too fast: still refused
    assert not s.reset(now_s=0.04)[0]
    assert not s.check_sample(0.0, 1.0, 0.0, now_s=0.05)  # latched until the reset
    assert s.reset(now_s=0.06) == (True, 'cleared overspeed')
    assert s.check_sample(0.0, 1.0, 0.0, now_s=0.07)
    assert s.limit_command(3.0, 0.0) == 3.0


def test_overspeed_is_off_by_default_and_distinct_from_the_plausibility_limit():
    s = supervisor()
    assert s.check_sample(0.0, 19.9, 0.0, now_s=0.0) and not s.faulted
    assert not s.check_sample(0.0, 20.1, 0.0, now_s=0.01)
    assert s.latched == Fault.SENSOR_IMPLAUSIBLE
    s = supervisor(overspeed_rad_s=5.0)
    s.check_sample(0.0, 25.0, 0.0, now_s=0.0)            # implausible, not judged a speed
    assert s.latched == Fault.SENSOR_IMPLAUSIBLE
    with pytest.raises(ConfigError, match="'overspeed_rad_s'.*'velocity_limit_rad_s'"):
        SafetyParams(overspeed_rad_s=20.0)


def test_overspeed_is_judged_on_chamber_samples_too():
    s = supervisor(overspeed_rad_s=5.0)
    assert not s.check_sample(0.0, 6.0, 0.0, now_s=0.0, chambers=(1e6, 1e6))
    assert s.latched == Fault.OVERSPEED


def test_new_fault_bits_are_latching_and_named():
    from hydraulic_arc.core.safety import LATCHING
    assert int(Fault.OVERSPEED) == 1024 and int(Fault.PRESSURE_LIMIT) == 2048
    assert LATCHING & Fault.OVERSPEED and LATCHING & Fault.PRESSURE_LIMIT
    assert fault_names(3072) == 'overspeed+pressure_limit'


def test_the_latch_hook_hears_only_bits_that_were_not_latched():
    s = supervisor(overspeed_rad_s=5.0)
    heard = []
    s.on_latch = lambda bits, reason: heard.append((bits, reason))
    s.check_sample(0.0, 6.0, 0.0, now_s=0.0)
    s.check_sample(0.0, 7.0, 0.0, now_s=0.01)            # the same bit again: not new
    s.check_sample(math.nan, 0.0, 0.0, now_s=0.02)
    assert [bits for bits, _ in heard] == [int(Fault.OVERSPEED), int(Fault.SENSOR_IMPLAUSIBLE)]
    assert heard[0][1].startswith('overspeed: |velocity| 6 rad/s')
