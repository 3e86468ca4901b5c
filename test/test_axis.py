"""The axis core without ROS: input assembly, stamps, reference schedule, safety, adapters."""

import dataclasses
import math

import numpy as np
import pytest

from hydraulic_arc.core.axis import (ANGLE, I_FAULT, PRESSURE, PRESSURE_A, PRESSURE_B, VELOCITY,
                                     REFERENCE_CHUNK, Axis, AxisOptions, STATE_NAMES)
from hydraulic_arc.core.controllers import INTERNALS
from hydraulic_arc.core.excitation import ValveExcitation
from hydraulic_arc.core.params import ControllerParams
from hydraulic_arc.core.safety import Fault, SafetyParams
from hydraulic_arc.core.setup_config import load_setup

T_NS = 200_000
I_U = INTERNALS.index('u')
I_YD = INTERNALS.index('yd')
I_YD1 = INTERNALS.index('yd_dot')
NOW = 1000.0                                   # steady clock of the tests (s)
REAL = 1_765_000_000 * 10 ** 9                 # a wall-clock stamp (2025)


def make(options=None, safety=None, scenario=None, **control) -> Axis:
    axis = Axis(ControllerParams().replace(**control),
                SafetyParams().replace(**(safety or {'command_ramp_s': 0.0})),
                AxisOptions().replace(**(options or {})), scenario)
    axis.activate()
    return axis


def sample(axis, stamp_ns, theta=0.0, omega=0.0, p_l=0.0, now=None):
    """Feed the three channels of one sample; return whether it was answered."""
    now = NOW + stamp_ns * 1e-9 if now is None else now
    answered = [axis.feed(ANGLE, stamp_ns, theta, now), axis.feed(VELOCITY, stamp_ns, omega, now),
                axis.feed(PRESSURE, stamp_ns, p_l, now)]
    assert not any(answered[:2])                 # only the last channel completes it
    return answered[2]


def fault(axis) -> int:
    return int(axis.state[I_FAULT])


def test_equal_stamps_make_a_sample_and_every_answer_has_its_state():
    axis = make()
    assert sample(axis, REAL)
    assert len(axis.state) == len(STATE_NAMES) and fault(axis) == 0
    assert axis.state[I_YD] == 0.0 and axis.state[I_YD1] == 0.0      # holds the angle
    assert sample(axis, REAL + T_NS, theta=-0.002)
    assert axis.command_v > 0.0 and axis.state[I_U] == axis.command_v
    assert not sample(axis, REAL + T_NS, theta=-0.002)             # a re-sent sample
    assert axis.dropped >= 1


def test_mismatched_stamps_wait_and_diagnostics_name_the_silent_topic():
    axis = make()
    assert not axis.feed(ANGLE, REAL, 0.0, NOW)
    assert not axis.feed(PRESSURE, REAL + 5 * T_NS, 0.0, NOW)
    level, message = axis.status('active')
    assert level == 1 and 'no message yet on velocity' in message
    assert 'stamp skew 0.001 s' in message                            # 5 periods apart


def test_skew_mode_takes_the_newest_within_the_skew():
    axis = make({'max_stamp_skew_s': 0.001})
    assert not axis.feed(ANGLE, REAL, 0.0, NOW)
    assert not axis.feed(VELOCITY, REAL, 0.0, NOW)
    assert axis.feed(PRESSURE, REAL + 300_000, 0.0, NOW)
    assert axis.stamp_ns == REAL + 300_000
    axis.feed(ANGLE, REAL + T_NS, 0.0, NOW)
    axis.feed(VELOCITY, REAL + T_NS, 0.0, NOW)
    assert not axis.feed(PRESSURE, REAL + T_NS + 2_000_000, 0.0, NOW)   # 1.8 ms: too far


def test_one_future_stamp_faults_without_blocking_and_reset_resynchronises():
    axis = make()
    for i in range(3):
        assert sample(axis, REAL + i * T_NS)
    assert sample(axis, REAL + 3600 * 10 ** 9, theta=0.01, now=NOW + 0.0007)   # 1 h ahead
    assert axis.command_v == 0.0 and fault(axis) & Fault.STAMP_IMPLAUSIBLE
    assert 'stamp implausible' in axis.status('active')[1]
    assert sample(axis, REAL + 3 * T_NS, now=NOW + 0.0008)               # still answered
    assert axis.command_v == 0.0
    ok, message = axis.reset_fault(NOW + 0.001)
    assert ok, message
    assert sample(axis, REAL + 4 * T_NS, theta=0.01, now=NOW + 0.0011)
    assert fault(axis) == 0 and axis.state[I_YD] == 0.01                  # holds θ
    assert sample(axis, REAL + 5 * T_NS, theta=0.009, now=NOW + 0.0012)
    assert axis.command_v > 0.0


def test_a_1970_first_sample_then_real_time_does_not_make_the_reference_jump():
    axis = make()
    assert sample(axis, 10 ** 9, theta=0.1, now=NOW)
    assert sample(axis, REAL, theta=0.1, now=NOW + 0.0002)
    assert fault(axis) & Fault.STAMP_IMPLAUSIBLE and axis.command_v == 0.0
    assert axis.reset_fault(NOW + 0.0003)[0]
    assert sample(axis, REAL + T_NS, theta=0.1, now=NOW + 0.0004)
    assert sample(axis, REAL + 2 * T_NS, theta=0.1, now=NOW + 0.0006)
    assert axis.state[I_YD] == 0.1 and abs(axis.command_v) < 0.5      # no jump, no −10 V


def test_invalid_stamp_and_far_backwards_stamp_fault():
    axis = make()
    sample(axis, REAL)
    assert axis.feed(ANGLE, None, 0.0, NOW)                 # nanosec >= 1e9: answered, 0 V
    assert fault(axis) & Fault.STAMP_IMPLAUSIBLE and axis.command_v == 0.0
    axis = make()
    sample(axis, REAL)
    assert not sample(axis, REAL - T_NS)                    # slightly back: out of order
    assert sample(axis, REAL - 10 ** 9)                     # 1 s back: a clock step
    assert fault(axis) & Fault.STAMP_IMPLAUSIBLE


@pytest.mark.parametrize('step_ns', [1, 200, 2 * T_NS])
def test_stamps_not_advancing_at_the_sample_period_latch_a_mismatch(step_ns):
    axis = make()
    for i in range(70):
        sample(axis, REAL + i * step_ns, now=NOW + i * 0.0002)
    assert fault(axis) & Fault.SAMPLE_PERIOD_MISMATCH
    message = axis.status('active')[1]
    assert 'sample period mismatch' in message and '0.2 ms' in message


def test_slow_stamps_cannot_stall_the_following_error():
    """θ 0.3 rad off, stamps 1 ns apart: the steady clock still runs the axis time."""
    axis = make(safety={'command_ramp_s': 0.0, 'sample_period_tolerance': 10.0})
    sample(axis, REAL, theta=0.0, now=NOW)
    for i in range(1, 60):           # 59 samples, 1 ms of steady time apart, stamps +1 ns
        sample(axis, REAL + i, theta=0.3, now=NOW + i * 0.001)
        if fault(axis):
            break
    assert fault(axis) & Fault.FOLLOWING_ERROR
    assert i * 0.001 == pytest.approx(0.05, abs=0.0015)     # after the 50 ms delay


def test_an_oscillating_axis_trips_the_windowed_following_error():
    """|e| > limit 78 % of the time at 10 Hz: a restarting timer would never trip."""
    axis = make()
    t = np.arange(5000) * 2e-4
    theta = 0.3 * np.sin(2 * np.pi * 10 * t)     # reference holds 0: e = θ
    tripped = None
    for i, (ti, th) in enumerate(zip(t, theta)):
        sample(axis, REAL + i * T_NS, theta=float(th), now=NOW + ti)
        if fault(axis) & Fault.FOLLOWING_ERROR:
            tripped = ti
            break
    above = np.abs(theta) > 0.1
    assert above.mean() == pytest.approx(0.78, abs=0.01)
    assert tripped is not None and tripped < 0.15


def test_command_limit_ramps_after_activation_and_after_a_reset():
    axis = make(safety={'command_ramp_s': 0.5}, ks1=1e6)
    sample(axis, REAL, theta=0.0, now=NOW)
    sample(axis, REAL + 500 * T_NS, theta=-0.05, now=NOW + 0.1)    # 0.1 s: limit 2 V
    assert axis.command_v == pytest.approx(2.0, rel=1e-9)
    sample(axis, REAL + 3000 * T_NS, theta=-0.05, now=NOW + 0.6)
    assert axis.command_v == pytest.approx(10.0)
    sample(axis, REAL + 3001 * T_NS, theta=math.nan, now=NOW + 0.6002)
    sample(axis, REAL + 3002 * T_NS, theta=0.0, now=NOW + 0.6004)
    assert axis.reset_fault(NOW + 0.601)[0]
    sample(axis, REAL + 3003 * T_NS, theta=0.0, now=NOW + 0.602)
    sample(axis, REAL + 3503 * T_NS, theta=-0.05, now=NOW + 0.702)  # 0.1 s after the reset
    assert axis.command_v == pytest.approx(2.0, rel=1e-9)


def test_hold_by_default_and_motion_only_on_target_or_scenario():
    setup = load_setup('sine', 'arcv', 'tuned')
    axis = make(scenario=setup.scenario)
    for i in range(100):
        sample(axis, REAL + i * T_NS, theta=0.2)
        assert axis.state[I_YD] == 0.2 and axis.state[I_YD1] == 0.0
    ok, message = axis.set_target(0.3)
    assert ok, message
    for i in range(100, 600):
        sample(axis, REAL + i * T_NS, theta=0.2)
    assert 0.2 < axis.state[I_YD] < 0.3 and axis.state[I_YD1] > 0.0
    assert axis.start_scenario()[0]
    sample(axis, REAL + 2000 * T_NS, theta=0.25, omega=0.0)
    sample(axis, REAL + 2001 * T_NS, theta=0.25, omega=0.0)
    assert axis.state[I_YD] == pytest.approx(0.25, abs=1e-3)     # scenario from θ, (23)
    assert axis.state[I_YD1] != 0.0


def test_scenario_mode_starts_the_scenario_on_activation():
    setup = load_setup('sine', 'arcv', 'tuned')
    axis = make({'reference_mode': 'scenario'}, scenario=setup.scenario)
    for i in range(2500):
        sample(axis, REAL + i * T_NS)
    assert axis.state[I_YD1] > 0.1          # 0.5 sin t, (23) from rest: ẏ_d rises to ~0.5


def test_a_reset_holds_the_measured_angle():
    setup = load_setup('sine', 'arcv', 'tuned')
    axis = make({'reference_mode': 'scenario'}, scenario=setup.scenario)
    sample(axis, REAL)
    sample(axis, REAL + T_NS, theta=math.nan)
    assert fault(axis) & Fault.SENSOR_IMPLAUSIBLE
    sample(axis, REAL + 2 * T_NS, theta=0.3)
    assert axis.reset_fault(NOW + 0.01)[0]
    for i in range(3, 10):
        sample(axis, REAL + i * T_NS, theta=0.3)
        assert axis.state[I_YD] == 0.3 and axis.state[I_YD1] == 0.0


def test_chamber_pressures_form_the_load_pressure_and_are_checked():
    axis = make({'pressure_source': 'chambers'})
    assert axis.topics_needed == ['angle', 'velocity', 'pressure_a', 'pressure_b']
    for c, v in ((ANGLE, 0.0), (VELOCITY, 0.0), (PRESSURE_A, 12e6)):
        assert not axis.feed(c, REAL, v, NOW)
    assert axis.feed(PRESSURE_B, REAL, 9e6, NOW)
    assert fault(axis) == 0
    load = make()
    sample(load, REAL, p_l=3e6)
    i_t = INTERNALS.index('t_meas')
    assert axis.state[i_t] == load.state[i_t] != 0.0          # as P_L = P_A − P_B = 3 MPa
    for c, v in ((ANGLE, 0.0), (VELOCITY, 0.0), (PRESSURE_A, -1e5)):
        axis.feed(c, REAL + T_NS, v, NOW)
    assert axis.feed(PRESSURE_B, REAL + T_NS, 9e6, NOW)
    assert fault(axis) & Fault.SENSOR_IMPLAUSIBLE
    assert 'pressure_a' in axis.status('active')[1]


@pytest.mark.parametrize('kind', ['tracking', 'lowpass'])
def test_velocity_estimate_needs_no_velocity_topic(kind):
    axis = make({'velocity_source': 'estimate', 'velocity_filter': kind,
                 'velocity_filter_hz': 100.0})
    assert axis.topics_needed == ['angle', 'load_pressure']
    for i in range(200):
        axis.feed(ANGLE, REAL + i * T_NS, 0.5 * i * 2e-4, NOW + i * 2e-4)
        axis.feed(PRESSURE, REAL + i * T_NS, 0.0, NOW + i * 2e-4)
    # A 0.5 rad/s ramp: both settle on 0.5 rad/s (the tracking loop is type 2: no lag left).
    assert axis.velocity.omega_rad_s == pytest.approx(0.5, rel=1e-6)


def test_a_missing_joint_latches_and_refuses_the_reset():
    axis = make()
    why = "joint 'vane' not in the JointState names ['axis']"
    axis.feed(ANGLE, REAL, None, NOW, why)
    axis.feed(VELOCITY, REAL, None, NOW, why)
    assert axis.feed(PRESSURE, REAL, 0.0, NOW)
    assert fault(axis) & Fault.JOINT_MISSING and axis.command_v == 0.0
    ok, message = axis.reset_fault(NOW)
    assert not ok


def test_valve_adapter_offset_sign_scale_slew_and_stop():
    axis = make({'valve_offset': 0.25, 'valve_scale': 2.0, 'valve_invert': True,
                 'valve_slew_v_per_s': 1000.0}, ks1=1e6)
    sample(axis, REAL)
    sample(axis, REAL + T_NS, theta=-0.05)              # the law wants +10 V
    assert axis.command_v == 10.0
    assert axis.valve_value == pytest.approx(0.25 - 2.0 * 0.2)    # slewed: 1000 V/s · 0.2 ms
    sample(axis, REAL + 2 * T_NS, theta=math.nan)        # fault: the offset at once
    assert axis.valve_value == 0.25


def test_foreign_commander_latches_until_it_is_gone():
    axis = make()
    sample(axis, REAL)
    axis.foreign_commanders(['/other_node'])
    assert axis.supervisor.faulted and '/other_node' in axis.status('active')[1]
    sample(axis, REAL + T_NS)
    assert axis.reset_fault(NOW)[0] is False
    axis.foreign_commanders([])
    assert axis.reset_fault(NOW + 0.0002)[0]


def test_a_foreign_commander_named_late_by_discovery_is_named_in_the_status():
    # DDS discovers the endpoint before the participant data that names its node.
    axis = make()
    sample(axis, REAL)
    axis.foreign_commanders(['a node not yet named by discovery'])
    axis.foreign_commanders(['/dup/controller_node'])
    assert '/dup/controller_node' in axis.status('active')[1]
    assert 'not yet named' not in axis.status('active')[1]


def test_timeout_tick_gives_zero():
    axis = make()
    sample(axis, REAL, now=NOW)
    assert not axis.tick(NOW + 0.1)
    assert axis.tick(NOW + 0.3) and axis.command_v == 0.0
    assert axis.supervisor.latched & Fault.SENSOR_TIMEOUT


def excite_valve_axis(controller='pid', **scenario):
    """An axis running excite_valve from activation, and the simulated plant it drives."""
    from hydraulic_arc.core.simulation import ActuatorSim
    setup = load_setup('excite_valve', controller, 'tuned')
    setup = dataclasses.replace(setup, scenario=setup.scenario.replace(**scenario))
    axis = Axis(setup.controller, SafetyParams(),
                AxisOptions(reference_mode='scenario'), setup.scenario)
    axis.activate()
    sim = ActuatorSim(setup.plant, setup.scenario, setup.sensor,
                      setup.controller.sample_period_s)
    return setup, axis, sim


def step_sim(axis, sim, period_ns, k, omega=None):
    """Feed the simulator's sample k to the axis and apply the answer; return the command."""
    theta, w, p_l = sim.measure()
    stamp = REAL + k * period_ns
    assert sample(axis, stamp, theta, w if omega is None else omega, p_l)
    sim.advance(axis.command_v)
    return axis.command_v


def test_excite_valve_sends_the_simulators_prbs_and_stays_in_its_window():
    """The node's axis core runs excite_valve as simulate does: same command, same internals.

    Lock-step on the simulator with the default safety (ramp 0.5 s, soft limits): the ramp is
    above the 0.3 V bits before the PRBS starts at 0.5 s, so the command equals
    simulate_valve_excitation's to 1e-12 V (the same floats, in fact) over the first second.
    """
    from hydraulic_arc.core.simulation import simulate_valve_excitation
    setup, axis, sim = excite_valve_axis('arcv')
    period_s = setup.controller.sample_period_s
    period_ns = int(round(period_s * 1e9))
    n = int(round(1.0 / period_s))
    ref = simulate_valve_excitation(setup.scenario.replace(duration_s=1.0), setup.plant,
                                    setup.sensor, period_s, setup.controller.command_limit_v)
    u = np.empty(n)
    rows = np.empty((n, len(INTERNALS)))
    for k in range(n):
        u[k] = step_sim(axis, sim, period_ns, k)
        rows[k] = axis.state[:I_FAULT]
    assert fault(axis) == 0
    np.testing.assert_allclose(u, ref.internals[:, I_U], rtol=0.0, atol=1e-12)
    assert np.count_nonzero(u) > n // 3             # the PRBS runs (from 0.5 s on)
    np.testing.assert_allclose(rows, ref.internals, rtol=0.0, atol=1e-12)  # NaN where no law
    # After duration_s the law takes over and holds the angle measured at that sample.
    for k in range(n, int(round(setup.scenario.duration_s / period_s))):
        step_sim(axis, sim, period_ns, k)
    assert fault(axis) == 0
    theta_end = sim.measure()[0]
    step_sim(axis, sim, period_ns, k + 1)
    assert axis.state[I_YD] == theta_end != rows[0, I_YD] and axis.state[I_YD1] == 0.0
    assert np.isnan(rows[:, INTERNALS.index('j_hat')]).all()           # no law, no estimate
    assert math.isfinite(axis.state[INTERNALS.index('j_hat')])          # the law runs again


def test_excite_valve_bounces_the_axis_inside_its_window():
    """A window the PRBS walk reaches (±0.02 rad; the default ±0.3 rad is not reached in 10 s
    on the default plant, 0.064 rad): the axis is sent back and stays inside, unfaulted."""
    window = 0.02
    setup, axis, sim = excite_valve_axis(amplitude_rad=window)
    period_s = setup.controller.sample_period_s
    period_ns = int(round(period_s * 1e9))
    free = ValveExcitation(setup.scenario.replace(amplitude_rad=100.0), period_s)  # no window
    excursion, bounced = [], 0
    for k in range(int(round(3.0 / period_s))):
        step_sim(axis, sim, period_ns, k)
        excursion.append(abs(axis.state[INTERNALS.index('e')]))
        bounced += axis.state[I_U] != free.bounced(k * period_s, 0.0)
    assert fault(axis) == 0
    # The window bounces the axis back; it overshoots by the travel during the valve lag and
    # the deceleration at the walk's velocity (3.2 mrad measured at ±0.3 V): 5 mrad allowed.
    assert max(excursion) < window + 0.005, max(excursion)
    assert max(excursion) > 0.9 * window, max(excursion)    # it did reach the edge
    assert bounced > 0                                       # and bits were sent inverted


def test_a_fault_during_excite_valve_gives_zero_volts():
    """An implausible velocity latches a fault: 0 V from that sample on, the offset on the wire."""
    setup, axis, sim = excite_valve_axis()
    period_s = setup.controller.sample_period_s
    period_ns = int(round(period_s * 1e9))
    start = int(round(0.6 / period_s))              # inside the PRBS
    for k in range(start):
        step_sim(axis, sim, period_ns, k)
    assert axis.command_v != 0.0
    step_sim(axis, sim, period_ns, start, omega=1e3)
    assert fault(axis) & Fault.SENSOR_IMPLAUSIBLE
    for k in range(start + 1, start + 200):
        assert step_sim(axis, sim, period_ns, k) == 0.0
        assert axis.valve_value == axis.valve.offset and not axis.enabled


# -- freshest sample only, stale samples, overruns (issue 15.1, 16.5) ------------------------
def deferred(axis, stamp_ns, theta=0.0, now=None, channels=(ANGLE, VELOCITY, PRESSURE)):
    """Feed one sample's channels with defer=True (a backlog being drained)."""
    now = NOW + stamp_ns * 1e-9 if now is None else now
    for channel in channels:
        assert not axis.feed(channel, stamp_ns, theta if channel == ANGLE else 0.0, now,
                             defer=True)


def test_a_backlog_is_answered_once_with_its_newest_sample_and_the_rest_counted():
    axis = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.0})
    assert sample(axis, REAL)
    for i in range(1, 6):
        deferred(axis, REAL + i * T_NS, theta=-0.001 * i)
    # Sample 6 is incomplete (its pressure is still on the way): it must not be answered.
    deferred(axis, REAL + 6 * T_NS, channels=(ANGLE, VELOCITY))
    assert axis.answer_newest(NOW)
    assert axis.stamp_ns == REAL + 5 * T_NS and axis.steps == 2
    assert axis.state[INTERNALS.index('e')] == -0.005          # computed from sample 5
    assert axis.skipped == 4 and axis.overruns == 1 and axis.longest_overrun == 4
    assert not axis.answer_newest(NOW)                          # nothing held: no answer
    # The queue that filled before the first answer is skipped without an overrun fault.
    fresh = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.001})
    for i in range(50):
        deferred(fresh, REAL + i * T_NS)
    assert fresh.answer_newest(NOW) and fresh.skipped == 49 and fault(fresh) == 0
    axis.count_answer(1000, 500, False)
    stats = axis.stats.summary(True)
    assert stats['skipped_samples'] == 4 and stats['missing_samples'] == 0
    assert stats['overruns'] == 1
    # Its pressure completes sample 6, answered at once with nothing skipped.
    assert axis.feed(PRESSURE, REAL + 6 * T_NS, 0.0, NOW)
    assert axis.last_skipped == 0 and fault(axis) == 0


def test_skipped_samples_still_feed_the_period_check_so_skipping_is_no_period_mismatch():
    # 640 samples at T_s, only every 4th answered: the period measured is the driver's.
    axis = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.0})
    for i in range(640):
        deferred(axis, REAL + i * T_NS)
        if i % 4 == 3:
            assert axis.answer_newest(NOW + i * T_NS * 1e-9)
    assert fault(axis) == 0 and axis.skipped == 480
    assert axis.measured_period_s == pytest.approx(T_NS * 1e-9, rel=1e-9)


def test_the_measured_period_is_the_median_of_64_stamp_differences_as_numpy_gives_it():
    # Jittered stamps (±3 % of T_s, an even count of differences: the mean of the middle
    # two): the measured period is exactly np.median's, the value before statistics.median
    # replaced it on the per-sample path.
    rng = np.random.default_rng(7)
    axis = make(safety={'command_ramp_s': 0.0, 'sample_period_tolerance': 0.5})
    stamps = REAL + np.cumsum(T_NS + rng.integers(-6_000, 6_001, 65))
    for stamp in stamps:
        assert sample(axis, int(stamp), now=NOW + (int(stamp) - REAL) * 1e-9)
    assert fault(axis) == 0
    assert axis.measured_period_s == float(np.median(np.diff(stamps).astype(float))) * 1e-9


def test_skipping_longer_than_max_overrun_latches_overrun_and_zero():
    # 1 kHz; 0.02 s limit: 20 samples skipped are tolerated, 21 are not.
    axis = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.02},
                sample_period_s=0.001)
    ms = 1_000_000
    assert sample(axis, REAL)
    for i in range(1, 22):
        deferred(axis, REAL + i * ms, theta=-0.001)
    assert axis.answer_newest(NOW) and axis.last_skipped == 20 and fault(axis) == 0
    assert axis.command_v > 0.0
    for i in range(22, 44):
        deferred(axis, REAL + i * ms, theta=-0.001)
    assert axis.answer_newest(NOW) and axis.last_skipped == 21
    assert fault(axis) & Fault.OVERRUN and axis.command_v == 0.0
    assert 'overrun: 21 samples' in axis.status('active')[1]


def test_a_stale_sample_latches_sample_stale_and_gets_zero_never_a_command():
    axis = make(safety={'command_ramp_s': 0.0, 'max_sample_age_s': 0.005})
    deferred(axis, REAL)
    assert axis.answer_newest(NOW, wall_ns=REAL + 4_000_000)      # 4 ms old: answered
    deferred(axis, REAL + T_NS, theta=-0.002)
    assert axis.answer_newest(NOW, wall_ns=REAL + 4_900_000)
    assert fault(axis) == 0 and axis.command_v > 0.0
    deferred(axis, REAL + 2 * T_NS, theta=-0.002)
    assert axis.answer_newest(NOW, wall_ns=REAL + 2 * T_NS + 5_100_000)   # 5.1 ms old
    assert fault(axis) & Fault.SAMPLE_STALE and axis.command_v == 0.0
    assert axis.valve_value == 0.0 and math.isnan(axis.state[INTERNALS.index('e')])
    assert 'sample stale: 5.1 ms old' in axis.status('active')[1]
    # The cause persists while the samples stay old; a fresh one lets the reset through.
    deferred(axis, REAL + 3 * T_NS)
    assert axis.answer_newest(NOW, wall_ns=REAL + 3 * T_NS + 9_000_000)
    ok, message = axis.reset_fault(NOW)
    assert not ok and 'sample stale' in message
    deferred(axis, REAL + 4 * T_NS)
    assert axis.answer_newest(NOW, wall_ns=REAL + 4 * T_NS + 1_000_000)
    ok, message = axis.reset_fault(NOW)
    assert ok, message


def test_without_wall_time_there_is_no_age_check_and_zero_turns_it_off():
    # Simulated time (use_sim_time): stamps an hour old are no fault.
    axis = make(safety={'command_ramp_s': 0.0, 'max_sample_age_s': 0.005})
    deferred(axis, REAL)
    assert axis.answer_newest(NOW) and fault(axis) == 0
    off = make(safety={'command_ramp_s': 0.0, 'max_sample_age_s': 0.0})
    deferred(off, REAL)
    assert off.answer_newest(NOW, wall_ns=REAL + 3600 * 10 ** 9) and fault(off) == 0


def test_deferred_answers_equal_immediate_answers_without_a_backlog():
    # The same stream answered sample by sample both ways: identical commands and states.
    setup = load_setup('sine_dist', 'arcv')
    a = Axis(setup.controller, SafetyParams(), AxisOptions(
        reference_mode='scenario'), setup.scenario)
    b = Axis(setup.controller, SafetyParams(), AxisOptions(
        reference_mode='scenario'), setup.scenario)
    a.activate()
    b.activate()
    period = int(round(setup.controller.sample_period_s * 1e9))
    for i in range(200):
        theta = 0.01 * math.sin(0.05 * i)
        now = NOW + i * period * 1e-9
        assert sample(a, REAL + i * period, theta=theta, now=now)
        deferred(b, REAL + i * period, theta=theta, now=now)
        assert b.answer_newest(now)
        assert a.valve_value == b.valve_value
        np.testing.assert_array_equal(a.state, b.state)


def test_repeated_stamps_in_the_past_fault_within_a_few_samples():
    axis = make()
    for i in range(5):
        assert sample(axis, REAL + i * T_NS)
    # Two late messages (stamped before the last sample) are dropped as out of order ...
    assert not sample(axis, REAL + 2 * T_NS)
    assert not sample(axis, REAL + 3 * T_NS)
    assert fault(axis) == 0 and axis.dropped == 2
    # ... a third in a row is a driver whose clock went back: latched, answered with 0 V.
    assert sample(axis, REAL + 1 * T_NS)
    assert fault(axis) & Fault.STAMP_IMPLAUSIBLE and axis.command_v == 0.0
    assert '3 samples in a row stamped before' in axis.status('active')[1]
    # One late message between good ones never adds up.
    axis = make()
    for i in range(20):
        assert sample(axis, REAL + 2 * i * T_NS)
        assert not sample(axis, REAL + (2 * i - 1) * T_NS) or i == 0
    assert fault(axis) == 0


def test_a_stall_between_the_age_check_and_the_publish_turns_the_answer_into_zero():
    axis = make(safety={'command_ramp_s': 0.0, 'max_sample_age_s': 0.005})
    deferred(axis, REAL)
    assert axis.answer_newest(NOW, wall_ns=REAL + 1_000_000)
    deferred(axis, REAL + T_NS, theta=-0.002)
    assert axis.answer_newest(NOW, wall_ns=REAL + T_NS + 1_000_000)
    assert axis.command_v > 0.0
    assert axis.confirm_fresh(REAL + T_NS + 4_000_000)            # 4 ms: goes out as is
    assert axis.command_v > 0.0
    # The process stalled 200 ms before publishing: 0 V and sample_stale, not the command.
    assert not axis.confirm_fresh(REAL + T_NS + 200_000_000)
    assert axis.command_v == 0.0 and axis.valve_value == 0.0
    assert axis.state[I_U] == 0.0 and fault(axis) & Fault.SAMPLE_STALE


def test_a_message_stamped_beyond_the_window_in_the_past_latches_on_arrival():
    # An angle message stamped 1 s back (window 0.1 s, the default) that never completes a
    # sample, because the newer simulator sample completes first: issue 16.5 wants a fault
    # within a few samples, not the sensor timeout.
    axis = make()
    assert sample(axis, REAL, theta=0.001) and fault(axis) == 0
    assert not axis.feed(ANGLE, REAL - 10 ** 9, 0.0, NOW + 1e-4)
    assert sample(axis, REAL + T_NS, theta=0.001)
    assert fault(axis) & Fault.STAMP_IMPLAUSIBLE and axis.command_v == 0.0
    assert 'angle stamped' in axis.status('active')[1]


def test_a_message_late_within_the_window_is_no_fault():
    axis = make()
    assert sample(axis, REAL) and sample(axis, REAL + T_NS)
    assert not axis.feed(ANGLE, REAL - 50_000_000, 0.0, NOW)     # 50 ms back: within 0.1 s
    assert sample(axis, REAL + 2 * T_NS) and fault(axis) == 0


def test_a_stalled_process_latches_overrun_and_zero_past_max_overrun_s():
    # The watchdog saw this process not run for stall_s (SIGSTOP): the newest sample after
    # it may be fresh, so only the stall itself tells.
    axis = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.05})
    assert sample(axis, REAL) and sample(axis, REAL + T_NS, theta=-0.002)
    assert axis.command_v > 0.0
    assert not axis.process_stalled(0.049) and fault(axis) == 0
    assert axis.process_stalled(0.2)
    assert axis.supervisor.fault_code & Fault.OVERRUN and axis.valve_value == 0.0
    assert 'did not run for 200 ms' in axis.status('active')[1]
    assert sample(axis, REAL + 2 * T_NS, theta=-0.002) and axis.command_v == 0.0
    off = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.0})
    assert not off.process_stalled(5.0)
    idle = make(safety={'command_ramp_s': 0.0, 'max_overrun_s': 0.05})
    idle.deactivate()
    assert not idle.process_stalled(5.0)


@pytest.mark.parametrize('name, period', [('p2p', 0.0002), ('p2p', 0.001), ('sine_dist', 0.001),
                                          ('excite', 0.001)])
def test_the_reference_table_equals_scenario_reference_float_for_float(name, period):
    # Chunked (p2p) or whole, read in order and with the jumps a skipped backlog makes: the
    # very floats of scenario_reference, which simulate uses (lock-step demo == simulate).
    from hydraulic_arc.core.simulation import ReferenceTable, scenario_reference
    from hydraulic_arc.core.trajectories import sample_times, scenario_trajectory
    scenario = load_setup(name, 'arcv', sample_period_s=period).scenario
    theta, omega = 0.0123, -0.0456          # a moving start: Initialised (23) wraps the move
    t = sample_times(scenario.duration_s, period)
    whole = scenario_reference(scenario, t, theta, omega)
    chunk = REFERENCE_CHUNK if scenario.reference == 'p2p' else None
    table = ReferenceTable(scenario_trajectory(scenario, theta, omega, 0.0), t.size, period,
                           chunk)
    ks = list(range(0, 300)) + list(range(301, t.size, 7)) + [t.size - 1, 5, 0]
    got = np.array([table.at(k) for k in ks]).T
    np.testing.assert_array_equal(got, whole[:, ks])


def test_a_p2p_start_at_5_khz_evaluates_one_chunk_of_its_reference_not_the_whole_move():
    # The whole 4 s table took 34-68 ms at 5 kHz in the start sample's callback (past
    # safety.max_sample_age_s, 20 ms: sample_stale); the reference is now evaluated a chunk
    # at a time, and the answers carry the same reference as scenario_reference.
    from hydraulic_arc.core.simulation import scenario_reference
    from hydraulic_arc.core.trajectories import sample_times
    setup = load_setup('p2p', 'arcv', sample_period_s=0.0002)
    axis = Axis(setup.controller, SafetyParams().replace(command_ramp_s=0.0),
                AxisOptions(reference_mode='scenario'), setup.scenario)
    axis.activate()
    period_ns = 200_000
    n = int(round(setup.scenario.duration_s / 0.0002))
    assert n == 20_000
    sample(axis, REAL, theta=0.01)
    assert axis.reference_started and axis.reference.table.evaluated == REFERENCE_CHUNK
    whole = scenario_reference(setup.scenario, sample_times(setup.scenario.duration_s, 0.0002),
                               0.01, 0.0)
    for k in range(1, 3 * REFERENCE_CHUNK + 5):
        sample(axis, REAL + k * period_ns, theta=0.01)
        assert (axis.state[I_YD], axis.state[I_YD1]) == (whole[0, k], whole[1, k])
    assert axis.reference.table.evaluated == 4 * REFERENCE_CHUNK and fault(axis) == 0


def test_overspeed_in_the_axis_sends_the_offset_and_drops_valve_enable():
    axis = make({'valve_offset': 0.3}, {'command_ramp_s': 0.0, 'overspeed_rad_s': 3.0})
    assert sample(axis, REAL)
    assert sample(axis, REAL + T_NS, theta=-0.002)
    assert axis.command_v > 0.0 and axis.enabled
    assert sample(axis, REAL + 2 * T_NS, theta=-0.002, omega=3.5)
    assert fault(axis) == Fault.OVERSPEED and axis.command_v == 0.0
    assert axis.valve_value == 0.3 and not axis.enabled
    assert axis.history.records[-1].omega_rad_s == 3.5


def test_the_axis_limits_the_command_near_a_pressure_limit_and_latches_past_the_hard_one():
    safety = {'command_ramp_s': 0.0, 'pressure_limit_pos_pa': 15e6,
              'pressure_limit_band_pa': 2e6, 'pressure_fault_pa': 18e6,
              'pressure_fault_delay_s': 0.0}
    free, limited = make(), make(None, safety)
    for axis, p_l in ((free, 14e6), (limited, 14e6)):
        assert sample(axis, REAL, p_l=p_l)
        assert sample(axis, REAL + T_NS, theta=-0.002, p_l=p_l)
    assert free.command_v > 0.0                           # drives up, into the pressure
    # Half-way into the band: half the command (the law is the same: same state, same gains).
    assert limited.command_v == pytest.approx(0.5 * free.command_v, rel=1e-12)
    assert limited.state[I_U] == limited.command_v
    assert sample(limited, REAL + 2 * T_NS, theta=-0.002, p_l=18.5e6)
    assert fault(limited) == Fault.PRESSURE_LIMIT and limited.valve_value == 0.0
