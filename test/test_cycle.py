"""The controller's cycle policies with a fake clock: the freshest sample, the watchdog."""

import pytest

from hydraulic_arc.core.axis import ANGLE, PRESSURE, VELOCITY, Axis, AxisOptions
from hydraulic_arc.core.cycle import WATCHDOG_PERIOD_S, WATCHDOG_STALL_S, Backlog, Watchdog, \
    next_tick
from hydraulic_arc.core.params import ControllerParams
from hydraulic_arc.core.safety import Fault, SafetyParams

T_NS = 1_000_000                                # 1 kHz
REAL = 1_765_000_000 * 10 ** 9


class FakeClock:
    """A steady clock that moves only when told."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def make_axis(**safety) -> Axis:
    limits = {'command_ramp_s': 0.0, 'max_overrun_s': 0.05, 'sensor_timeout_s': 0.25,
              **safety}
    axis = Axis(ControllerParams().replace(sample_period_s=0.001),
                SafetyParams().replace(**limits), AxisOptions())
    axis.activate()
    return axis


def feed(axis: Axis, k: int, now: float, theta: float = 0.0) -> None:
    """Feed sample k (wall stamps, 1 kHz) of the three topics, deferred as the node does."""
    stamp = REAL + k * T_NS
    axis.feed_message(stamp, ((ANGLE, theta), (VELOCITY, 0.0)), now, defer=True)
    axis.feed_message(stamp, ((PRESSURE, 0.0),), now, defer=True)


# -- the freshest sample ------------------------------------------------------------------
def test_the_backlog_holds_the_newest_and_counts_what_it_superseded():
    backlog = Backlog()
    assert backlog.take() is None
    for k in range(5):
        backlog.hold(('sample', k))
    assert backlog.take() == ('sample', 4)
    # Before the first answer there is no cycle to overrun: the queue of start-up.
    assert backlog.skipped == 4 and backlog.last_skipped == 4 and not backlog.last_overrun
    backlog.hold(('sample', 5))
    assert backlog.take() == ('sample', 5) and backlog.last_skipped == 0
    for k in range(6, 9):
        backlog.hold(('sample', k))
    assert backlog.take() == ('sample', 8)
    assert backlog.last_skipped == 2 and backlog.last_overrun and backlog.overruns == 1
    assert backlog.longest_overrun == 2 and backlog.skipped == 6
    backlog.resync()
    assert backlog.held is None and not backlog.cycling


def test_a_backlog_is_answered_once_with_its_newest_sample_and_overruns_past_the_limit():
    axis = make_axis()
    now = 100.0
    feed(axis, 0, now)
    assert axis.answer_newest(now, REAL + 100_000)
    # 30 samples queued (30 ms, under max_overrun_s 50 ms): one answer, 29 skipped.
    for k in range(1, 31):
        feed(axis, k, now + 0.03)
    assert axis.answer_newest(now + 0.03, REAL + 30 * T_NS + 100_000)
    assert axis.stamp_ns == REAL + 30 * T_NS and axis.last_skipped == 29
    assert not axis.supervisor.latched
    assert not axis.answer_newest(now + 0.03)          # nothing held any more
    # 60 more (60 ms skipped in a row): OVERRUN, 0 V.
    for k in range(31, 92):
        feed(axis, k, now + 0.1)
    assert axis.answer_newest(now + 0.1, REAL + 91 * T_NS + 100_000)
    assert axis.supervisor.latched & Fault.OVERRUN and axis.command_v == 0.0
    assert '60 samples' in axis.supervisor.reason


# -- the watchdog ---------------------------------------------------------------------------
def test_a_late_tick_among_answered_samples_is_no_stall_but_a_silent_process_is():
    # The last sign of life is the later of the tick and the sample path: a tick 118 ms
    # late while samples were answered every 2 ms is the scheduler's delay of the watchdog
    # thread, not a stall; 150 ms with neither is one.
    axis = make_axis()
    clock = FakeClock()
    watchdog = Watchdog(axis, wall_stamps=True, clock=clock)
    feed(axis, 0, clock.t)
    axis.answer_newest(clock.t)                 # the cycle runs
    assert not watchdog.tick().send_zero        # the first sign of life: nothing to judge
    for k in range(1, 60):                      # samples every 2 ms, no tick
        clock.t += 0.002
        assert not watchdog.judge_hole(clock.t)
    clock.t = 100.118
    tick = watchdog.tick()
    assert tick.late and not tick.stalled and watchdog.stalls == 1
    assert not axis.supervisor.latched
    clock.t += 0.150                            # then 150 ms of nothing
    assert watchdog.judge_hole(clock.t)
    assert axis.supervisor.latched & Fault.OVERRUN and axis.valve_value == 0.0
    assert f'{(0.150 - WATCHDOG_PERIOD_S) * 1e3:.0f} ms' in axis.supervisor.reason


def test_a_stall_shorter_than_the_threshold_or_before_the_cycle_runs_is_no_fault():
    axis = make_axis()
    clock = FakeClock()
    watchdog = Watchdog(axis, wall_stamps=True, clock=clock)
    watchdog.tick()
    clock.t += WATCHDOG_STALL_S + WATCHDOG_PERIOD_S + 0.05     # no answer yet: no cycle
    assert not watchdog.tick().stalled and not axis.supervisor.latched
    feed(axis, 0, clock.t)
    axis.answer_newest(clock.t)
    clock.t += WATCHDOG_STALL_S                 # 90 ms of hole: left to the skip count
    assert not watchdog.tick().stalled and not axis.supervisor.latched


def test_lock_step_has_no_stall():
    # A lock-step simulator waits for the controller: its holes are no stalls.
    axis = make_axis()
    clock = FakeClock()
    watchdog = Watchdog(axis, wall_stamps=False, clock=clock)
    feed(axis, 0, clock.t)
    axis.answer_newest(clock.t)
    watchdog.tick()
    clock.t += 5.0
    assert not watchdog.judge_hole(clock.t) and not axis.supervisor.latched & Fault.OVERRUN


def test_the_sensor_timeout_is_judged_by_the_tick_and_deferred_after_a_late_one():
    axis = make_axis()
    clock = FakeClock()
    watchdog = Watchdog(axis, wall_stamps=False, clock=clock)
    feed(axis, 0, clock.t)
    axis.answer_newest(clock.t)
    for _ in range(24):                         # 240 ms of ticks without a sample
        clock.t += WATCHDOG_PERIOD_S
        assert not watchdog.tick().send_zero
    # A tick 300 ms late: the samples may wait behind it, so no timeout yet.
    clock.t += 0.3
    tick = watchdog.tick()
    assert tick.late and not tick.timed_out and not axis.supervisor.latched
    clock.t += WATCHDOG_PERIOD_S                # the next tick judges it
    tick = watchdog.tick()
    assert tick.timed_out and tick.send_zero
    assert axis.supervisor.latched & Fault.SENSOR_TIMEOUT and axis.command_v == 0.0


def test_restart_takes_a_long_deliberate_step_as_a_sign_of_life():
    axis = make_axis()
    clock = FakeClock()
    watchdog = Watchdog(axis, wall_stamps=True, clock=clock)
    feed(axis, 0, clock.t)
    axis.answer_newest(clock.t)
    watchdog.tick()
    clock.t += 0.3                              # a scenario's table built in one callback
    watchdog.restart()
    assert not watchdog.judge_hole(clock.t + 0.001) and not axis.supervisor.latched


@pytest.mark.parametrize('stall_s, latched', [(0.049, False), (0.2, True)])
def test_process_stalled_respects_max_overrun_s(stall_s, latched):
    axis = make_axis()
    feed(axis, 0, 100.0)
    axis.answer_newest(100.0)
    assert axis.process_stalled(stall_s) == latched
    assert bool(axis.supervisor.latched & Fault.OVERRUN) == latched


def test_the_ticks_keep_absolute_deadlines_and_a_late_one_restarts_them():
    # A tick that took 3 ms waits 7 ms for the next: no drift by the tick's own time.
    at, wait = next_tick(10.0, 10.003)
    assert at == pytest.approx(10.0 + WATCHDOG_PERIOD_S) and wait == pytest.approx(0.007)
    ticks, now = [], 10.0
    scheduled = now
    for _ in range(100):
        scheduled, wait = next_tick(scheduled, now)
        now += wait + 0.002                     # woken on time, 2 ms of work
        ticks.append(scheduled)
    assert ticks[-1] == pytest.approx(10.0 + 100 * WATCHDOG_PERIOD_S)     # no drift
    # 150 ms late (a stall): the next tick is now, not fifteen ticks in a burst.
    at, wait = next_tick(scheduled, scheduled + 0.150)
    assert (at, wait) == (scheduled + 0.150, 0.0)
    at, wait = next_tick(at, at)
    assert wait == pytest.approx(WATCHDOG_PERIOD_S)
