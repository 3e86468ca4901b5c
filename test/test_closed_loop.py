"""Short closed-loop runs that check the paper's Section 4 claims, with tolerances.

The runs are shortened (3 s) to keep CI fast; the full-length figures are in the paper
report. Two kinds of check: the fixed aims, and the figures measured on these very 3 s
runs (:data:`MEASURED`, tuned gains with the robust-ARC(v) extension) with a tolerance of
at most 3× (errors may grow at most 3×, ratios shrink at most 3×): a change that loses
the performance fails here, not only one that loses the claim.
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from hydraulic_arc.core.controllers import Controller
from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.setup_config import load_setup
from hydraulic_arc.core.simulation import ActuatorSim, scenario_reference, simulate
from hydraulic_arc.core.trajectories import sample_times

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHORT_S = 3.0

#: ARC(v)'s max |e| after 1 s (rad) in the 3 s runs, measured with the tuned config.
MEASURED = {'sine': 2.98e-6, 'sine_dist': 4.44e-4, 'fast_sine_dist': 5.81e-4,
            'p2p_dist': 5.70e-4}
#: DCARC/ARC(v) max |e| after 1 s under disturbance, measured in the same runs.
MEASURED_DCARC_RATIO = {'sine_dist': 5.17, 'fast_sine_dist': 3.55, 'p2p_dist': 4.16}
#: Smallest PID/ARC rms ratio per scenario, measured in the same runs.
MEASURED_PID_RATIO = {'sine': 175.0, 'sine_dist': 24.0, 'fast_sine_dist': 51.8,
                      'p2p_dist': 25.2}


def run(scenario, controller, gains='tuned', duration=SHORT_S, **sensor):
    s = load_setup(scenario, controller, gains)
    result = simulate(s.scenario.replace(duration_s=duration), s.controller, s.plant,
                      s.sensor.replace(**sensor) if sensor else s.sensor, scenario)
    return result_metrics(result, s.controller.command_limit_v), result


@pytest.fixture(scope='module')
def metrics():
    return {(sc, c): run(sc, c)[0] for sc in ('sine', 'sine_dist', 'fast_sine_dist', 'p2p_dist')
            for c in ('arcv', 'dcarc', 'pid')}


@pytest.mark.parametrize('scenario', ['sine', 'sine_dist', 'fast_sine_dist', 'p2p_dist'])
def test_arc_rms_error_at_least_10x_smaller_than_pid(metrics, scenario):
    for c in ('arcv', 'dcarc'):
        assert metrics[scenario, 'pid']['rms_error_rad'] >= 10 * metrics[scenario, c][
            'rms_error_rad']


@pytest.mark.parametrize('scenario', ['sine_dist', 'fast_sine_dist', 'p2p_dist'])
def test_arcv_beats_dcarc_under_disturbance(metrics, scenario):
    assert (metrics[scenario, 'arcv']['max_abs_error_after_1s_rad']
            < metrics[scenario, 'dcarc']['max_abs_error_after_1s_rad'])


@pytest.mark.parametrize('scenario', sorted(MEASURED))
def test_arcv_error_within_3x_of_measured(metrics, scenario):
    assert metrics[scenario, 'arcv']['max_abs_error_after_1s_rad'] <= 3.0 * MEASURED[scenario]


@pytest.mark.parametrize('scenario', sorted(MEASURED_DCARC_RATIO))
def test_arcv_lead_over_dcarc_within_3x_of_measured(metrics, scenario):
    ratio = (metrics[scenario, 'dcarc']['max_abs_error_after_1s_rad']
             / metrics[scenario, 'arcv']['max_abs_error_after_1s_rad'])
    assert ratio >= MEASURED_DCARC_RATIO[scenario] / 3.0


@pytest.mark.parametrize('scenario', sorted(MEASURED_PID_RATIO))
def test_arc_lead_over_pid_within_3x_of_measured(metrics, scenario):
    ratio = min(metrics[scenario, 'pid']['rms_error_rad'] / metrics[scenario, c]['rms_error_rad']
                for c in ('arcv', 'dcarc'))
    assert ratio >= MEASURED_PID_RATIO[scenario] / 3.0


@pytest.mark.parametrize('scenario', ['sine_dist', 'fast_sine_dist', 'p2p_dist'])
def test_under_disturbance_the_band_sets_arcv_estimate(metrics, scenario):
    # Measured 78.5-78.7 %: T̂ sits on the band edge, the band is a disturbance observer.
    # DCARC with the tuned Γ₃₃ = 1e5 never reaches its fixed bounds (0 %).
    assert metrics[scenario, 'arcv']['estimate_clipped_fraction'] == pytest.approx(0.785,
                                                                                abs=0.05)
    assert metrics[scenario, 'dcarc']['estimate_clipped_fraction'] == 0.0
    assert metrics[scenario, 'pid']['estimate_clipped_fraction'] is None


def test_true_disturbance_is_often_outside_arcv_band(metrics):
    # (P3) needs T_ed inside the band; measured: 21 % of the samples of sine (T_meas is
    # evaluated with B̂_m ≈ 30 against a true 45), 15 % of fast_sine_dist, 95 % of sine_dist.
    m = metrics
    assert m['sine', 'arcv']['disturbance_in_band_fraction'] == pytest.approx(0.21, abs=0.05)
    assert m['fast_sine_dist', 'arcv']['disturbance_in_band_fraction'] == pytest.approx(
        0.15, abs=0.05)
    assert m['sine_dist', 'arcv']['disturbance_in_band_fraction'] == pytest.approx(0.95,
                                                                                abs=0.03)
    assert m['sine_dist', 'dcarc']['disturbance_in_band_fraction'] == 1.0  # fixed ±1000
    assert m['sine', 'pid']['disturbance_in_band_fraction'] is None


def _projection_run(mode: str) -> dict:
    """Run 0.1 s of sine_dist, ARC(v), paper gains (Γ₃₃ = 1e8, where the clip acts in
    99.8 % of the samples) as plain Python, with the clip of (18) kept or made identity."""
    code = f"""
import json
import numpy as np
if {mode!r} == 'removed':
    import hydraulic_arc.core.projection as projection
    projection.clip = lambda value, low, high: value
from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.setup_config import load_setup
from hydraulic_arc.core.simulation import simulate
s = load_setup('sine_dist', 'arcv', 'paper')
r = simulate(s.scenario.replace(duration_s=0.1), s.controller, s.plant, s.sensor, 'sine_dist')
t = r.signal('t_hat')
inside = (t >= r.signal('t_proj_low')) & (t <= r.signal('t_proj_high'))
print(json.dumps({{'in_bounds': result_metrics(r, 10.0)['estimate_in_bounds_fraction'],
                  'inside_projection_bounds': float(np.mean(inside))}}))
"""
    env = dict(os.environ, NUMBA_DISABLE_JIT='1', PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=env, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


def _assert_projection_holds(figures: dict) -> None:
    # (P1)/(P2) of (19): the estimate never leaves the bounds it is projected into.
    assert figures['inside_projection_bounds'] == 1.0
    assert figures['in_bounds'] == 1.0


def test_projection_keeps_estimate_in_band_and_the_test_bites():
    _assert_projection_holds(_projection_run('kept'))
    # Without the clip, (16) alone lets T̂ overshoot the moving band: measured 2.2 % inside.
    removed = _projection_run('removed')
    with pytest.raises(AssertionError):
        _assert_projection_holds(removed)
    assert removed['inside_projection_bounds'] < 0.5


def test_error_targets(metrics):
    assert metrics['sine', 'arcv']['max_abs_error_after_1s_rad'] <= 1e-4
    assert metrics['sine_dist', 'arcv']['max_abs_error_after_1s_rad'] <= 2e-3


@pytest.mark.parametrize('scenario', ['sine', 'sine_dist', 'fast_sine_dist', 'p2p_dist'])
def test_arcv_estimate_always_inside_varying_band(metrics, scenario):
    # By construction (the clip of (18)): an implementation check, not evidence; see
    # test_projection_keeps_estimate_in_band_and_the_test_bites for the check that bites.
    assert metrics[scenario, 'arcv']['estimate_in_bounds_fraction'] == 1.0
    assert metrics[scenario, 'pid']['estimate_in_bounds_fraction'] is None


def test_dcarc_with_paper_gains_pins_t_hat_at_its_fixed_bound():
    m, result = run('sine_dist', 'dcarc', gains='paper')
    t_hat = result.signal('t_hat')
    assert np.mean(np.abs(np.abs(t_hat) - 1000.0) < 1e-9) > 0.2  # a fifth of the time at ±1000
    assert m['estimate_in_bounds_fraction'] < 0.2


def test_command_always_within_limit(metrics):
    for m in metrics.values():
        assert m['max_abs_command_v'] <= 10.0


def test_sample_by_sample_stepping_reproduces_simulate():
    # What the ROS lock-step path does: the sim object and the controller object, stepped
    # one sample at a time, with sensor noise on: bit-identical to the compiled loop.
    s = load_setup('sine_dist', 'arcv')
    sensor = s.sensor.replace(velocity_noise_std_rad_s=1e-3, pressure_noise_std_pa=2e3,
                              encoder_resolution_rad=1e-5, noise_seed=7)
    scenario = s.scenario.replace(duration_s=0.3)
    result = simulate(scenario, s.controller, s.plant, sensor)
    sim, ctrl = ActuatorSim(s.plant, scenario, sensor), Controller(s.controller)
    t = sample_times(0.3, s.controller.sample_period_s)
    commands = []
    for k in range(t.size):
        measured = sim.measure()
        if k == 0:  # (23) from the first measured sample, as the controller node does
            ref = scenario_reference(scenario, t, measured[0], measured[1])
            assert measured[1] != 0.0 and abs(ref[1, 0] - measured[1]) < 1e-12  # noise in (23)
        u = ctrl.step(*measured, *ref[:, k])
        commands.append(u)
        sim.advance(u)
    np.testing.assert_array_equal(np.array(commands), result.command)
    np.testing.assert_array_equal(sim.x, result.final_state)


def test_noise_is_seeded_and_changes_the_run():
    a = run('sine', 'arcv', duration=0.5, velocity_noise_std_rad_s=1e-3, noise_seed=1)[0]
    b = run('sine', 'arcv', duration=0.5, velocity_noise_std_rad_s=1e-3, noise_seed=1)[0]
    c = run('sine', 'arcv', duration=0.5, velocity_noise_std_rad_s=1e-3, noise_seed=2)[0]
    assert a == b and a != c


def test_pure_python_fallback_computes_the_same_run():
    # NUMBA_DISABLE_JIT=1 runs the very same kernels as Python: same result to rounding.
    code = ('import json, sys; from hydraulic_arc.tools.cli import main; '
            "sys.exit(main(['simulate', '--scenario', 'sine_dist', '--duration', '0.02', "
            "'--json']))")
    outs = []
    for jit in ('0', '1'):
        env = dict(os.environ, NUMBA_DISABLE_JIT=jit)
        proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=300, check=True)
        outs.append(json.loads(proc.stdout))
    for key in ('max_abs_error_rad', 'rms_error_rad', 'max_abs_command_v'):
        assert outs[0][key] == pytest.approx(outs[1][key], rel=1e-12)
