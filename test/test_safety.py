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


def test_pressure_limits_are_off_by_default():
    s = supervisor()
    for p_l in (-PS, -0.99 * PS, 0.0, 0.99 * PS, PS):
        assert s.limit_command(7.0, 0.0, None, p_l) == 7.0
        assert s.limit_command(-7.0, 0.0, None, p_l) == -7.0


def test_pressure_limit_ramps_down_only_the_part_that_raises_the_pressure():
    s = supervisor(pressure_limit_pos_pa=15e6, pressure_limit_neg_pa=12e6,
                   pressure_limit_band_pa=2e6)
    # Below the band: the full command; in it: the linear ramp; at and past the limit: 0 V.
    assert s.limit_command(8.0, 0.0, None, 13e6) == 8.0
    assert s.limit_command(8.0, 0.0, None, 14e6) == pytest.approx(4.0, abs=1e-12)
    assert s.limit_command(8.0, 0.0, None, 15e6) == 0.0
    assert s.limit_command(8.0, 0.0, None, 16e6) == 0.0
    # A command that lowers P_L passes at any pressure, and the negative side is its own.
    assert s.limit_command(-8.0, 0.0, None, 16e6) == -8.0
    assert s.limit_command(-8.0, 0.0, None, -10e6) == -8.0
    assert s.limit_command(-8.0, 0.0, None, -11.5e6) == pytest.approx(-2.0, abs=1e-12)
    assert s.limit_command(-8.0, 0.0, None, -12e6) == 0.0
    assert s.limit_command(8.0, 0.0, None, -13e6) == 8.0
    # The ramp scales the limited command: never beyond the limit.
    assert s.limit_command(1e3, 0.0, None, 14.5e6) == pytest.approx(2.5, abs=1e-12)
    assert not s.faulted                                  # limiting is no fault


def test_pressure_limit_never_jumps_the_command_changes_by_at_most_limit_dp_over_band():
    """Swept through the band and beyond at 5 kPa per sample, with a command that changes
    too: the bound of limit_command's docstring, |Δu_out| ≤ |Δu_in| + 10 V·|ΔP_L|/band,
    holds at every sample (1e-12 V for rounding) and the output stays within ±10 V."""
    band = 1e6
    s = supervisor(pressure_limit_pos_pa=15e6, pressure_limit_neg_pa=15e6,
                   pressure_limit_band_pa=band)
    pressures = np.concatenate([np.linspace(13e6, 16e6, 601), np.linspace(16e6, -16e6, 6401)])
    commands = 12.0 * np.sin(np.arange(pressures.size) * 0.003)
    out = [s.limit_command(u, 0.0, None, p) for u, p in zip(commands, pressures)]
    out, clipped = np.array(out), np.clip(commands, -10.0, 10.0)
    bound = np.abs(np.diff(clipped)) + 10.0 * np.abs(np.diff(pressures)) / band
    assert np.all(np.abs(np.diff(out)) <= bound + 1e-12)
    assert np.all(np.abs(out) <= 10.0)
    assert np.all(np.abs(out) <= np.abs(clipped))          # only ever reduced
    # A constant command swept through the band: the largest step is 10 V·5 kPa/1 MPa.
    steps = np.abs(np.diff([s.limit_command(10.0, 0.0, None, p)
                            for p in np.linspace(13e6, 16e6, 601)]))
    assert steps.max() == pytest.approx(0.05, rel=1e-6)


def test_a_pressure_limit_below_its_band_is_rejected():
    with pytest.raises(ConfigError, match="'pressure_limit_neg_pa'.*'pressure_limit_band_pa'"):
        SafetyParams(pressure_limit_neg_pa=5e5, pressure_limit_band_pa=1e6)


def test_pressure_fault_latches_after_the_pressure_was_held_above_for_the_delay():
    s = supervisor(pressure_fault_pa=18e6, pressure_fault_delay_s=0.01)
    t = 0.0
    for _ in range(40):                                   # 8 ms above, then a dip: restart
        assert s.check_sample(0.0, 0.0, -19e6, now_s=0.0, t_s=t)
        t += 2e-4
    assert s.check_sample(0.0, 0.0, 17e6, now_s=0.0, t_s=t)
    t += 2e-4
    for i in range(51):                                   # 10 ms above: the fault at the last
        ok = s.check_sample(0.0, 0.0, 19e6, now_s=0.0, t_s=t)
        assert ok == (i < 50), i
        t += 2e-4
    assert s.latched == Fault.PRESSURE_LIMIT and s.limit_command(5.0, 0.0) == 0.0
    assert 'pressure limit' in s.status()[1]
    ok, message = s.reset(now_s=0.0)
    assert not ok and 'pressure_fault_pa' in message
    s.check_sample(0.0, 0.0, 17.9e6, now_s=0.0, t_s=t)
    assert s.reset(now_s=0.0) == (True, 'cleared pressure_limit')


def test_pressure_fault_with_no_delay_latches_at_once_and_is_off_by_default():
    s = supervisor(pressure_fault_pa=18e6, pressure_fault_delay_s=0.0)
    assert not s.check_sample(0.0, 0.0, 18.1e6, now_s=0.0)
    assert s.latched == Fault.PRESSURE_LIMIT
    s = supervisor()
    for i in range(1000):
        assert s.check_sample(0.0, 0.0, PS, now_s=0.0, t_s=i * 1e-3)
