"""Reference trajectories: the initialisation (23), continuity and the move's limits."""

import numpy as np
import pytest

from hydraulic_arc.core.params import ScenarioParams
from hydraulic_arc.core.trajectories import (Initialised, PointToPoint, Sine, sample_times,
                                        scenario_trajectory)

TS = 2e-4


def test_sine_initialisation_satisfies_23():
    tr = scenario_trajectory(ScenarioParams(), angle_rad=0.0, velocity_rad_s=0.0)
    y, v, a = tr.sample(0.0)
    assert (y, v, a) == (pytest.approx(0.0, abs=1e-15), pytest.approx(0.0, abs=1e-15),
                         pytest.approx(0.0, abs=1e-15))
    # After 25/λ the correction is negligible (< 1e-7 rad): the ideal sine remains.
    t = np.linspace(2.0, 10.0, 1000)
    np.testing.assert_allclose(tr.sample_many(t)[0], 0.5 * np.sin(t), atol=1e-7)


def test_initialised_from_a_moving_state():
    tr = Initialised(Sine(0.2, 4 * np.pi), 0.3, angle_rad=0.1, velocity_rad_s=-0.4,
                     rate_rad_s=30.0)
    y, v, a = tr.sample(0.3)
    assert (y, v, a) == (pytest.approx(0.1), pytest.approx(-0.4), pytest.approx(0.0, abs=1e-9))


@pytest.mark.parametrize('scenario', [ScenarioParams(),
                                      ScenarioParams(reference='p2p', move_distance_rad=0.4)])
def test_derivatives_are_consistent_and_continuous(scenario):
    tr = scenario_trajectory(scenario)
    t = sample_times(4.0, TS)
    y, v, a = tr.sample_many(t)
    # Trapezoidal integration of ẏ and ÿ reproduces y and ẏ (tolerance: O(T_s²) terms).
    np.testing.assert_allclose(np.diff(y), 0.5 * TS * (v[1:] + v[:-1]), atol=1e-8)
    np.testing.assert_allclose(np.diff(v), 0.5 * TS * (a[1:] + a[:-1]), atol=1e-6)
    # Continuous acceleration: the jerk stays below 1000 rad/s³ (the sine initialisation
    # peaks near 600, the p2p planner at its 400 limit), so no sample-to-sample jump
    # exceeds 1000·T_s = 0.2 rad/s²; a step in ÿ_d would show as a jump of order 1.
    assert np.max(np.abs(np.diff(a))) <= 1000.0 * TS


def test_point_to_point_limits_and_end():
    s = ScenarioParams(reference='p2p', move_start_s=1.0, move_distance_rad=0.4)
    tr = scenario_trajectory(s)
    t = sample_times(4.0, TS)
    y, v, a = tr.sample_many(t)
    assert np.max(np.abs(v)) <= 2.0 * (1 + 1e-9)
    assert np.max(np.abs(a)) <= 20.0 * (1 + 1e-9)
    assert np.max(np.abs(v)) > 1.99 and np.max(np.abs(a)) > 19.9  # the limits are reached
    assert y[t < 1.0].max() == 0.0
    assert y[-1] == pytest.approx(0.4, abs=1e-12)


def test_move_from_a_moving_reference():
    move = PointToPoint((0.1, 0.5, 2.0), -0.3, 0.0, 2.0, 20.0, 400.0)
    assert move.sample(0.0) == pytest.approx((0.1, 0.5, 2.0))
    assert move.sample(move.duration_s + 1.0) == pytest.approx((-0.3, 0.0, 0.0), abs=1e-12)


def test_release_at_exit_drops_the_ruckig_trajectory_and_holds_the_target():
    """The exit hook releases every live move's ruckig object; a released move has ended."""
    import gc
    import weakref

    from hydraulic_arc.core import trajectories

    move = trajectories.PointToPoint((0.0, 0.0, 0.0), 0.3, 1.0, 2.0, 20.0, 400.0)
    mid = move.sample(1.0 + move.duration_s / 2)
    assert 0.0 < mid[0] < 0.3 and mid[1] > 0.0
    assert move in trajectories._PLANNED
    trajectories.release_plans()
    assert move._trajectory is None and move not in trajectories._PLANNED
    assert move.sample(1.0 + move.duration_s / 2) == (0.3, 0.0, 0.0)
    assert move.sample(0.5) == (0.0, 0.0, 0.0)          # before the move: the start held
    # The registry is weak: a move that is gone is not kept alive by it.
    other = trajectories.PointToPoint((0.0, 0.0, 0.0), -0.1, 0.0, 2.0, 20.0, 400.0)
    assert other in trajectories._PLANNED
    gone = weakref.ref(other)
    del other
    gc.collect()
    assert gone() is None
