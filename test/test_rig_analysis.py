"""analyze on a bag laid out as recorder_node writes a rig run (no ROS needed).

The bag is built from a simulated 1 ms run, written the way the recorder stores a rig:
one driver ``joint_states`` (two joints, ours second) that the controller took both angle
and velocity from, chamber pressures, wall-clock stamps, the controller not yet active for
the first 0.2 s and a latched fault for 0.1 s, and the ``hydraulic_arc`` record with its
``inputs`` mapping and provenance. Independent checks: the values come straight from the
simulation arrays, the provenance back through PyYAML.
"""

import dataclasses
import pathlib

import numpy as np
import pytest
import yaml

from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.core.controllers import INTERNALS
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.core.setup_config import load_setup
from hydraulic_arc.core.simulation import simulate
from hydraulic_arc.tools import analysis

PERIOD_S = 0.001
INACTIVE = 200          # samples before activation
FAULT = slice(600, 700)  # samples with a latched fault (0 V, frozen reference)
P_S = 21e6


def _run():
    setup = load_setup('p2p', 'arcv', sample_period_s=PERIOD_S)
    setup = dataclasses.replace(setup, scenario=setup.scenario.replace(duration_s=1.2))
    return simulate(setup.scenario, setup.controller, setup.plant, setup.sensor, 'p2p'), setup


def write_rig_bag(path: pathlib.Path, start_ns: int, namespace: str = '/axis') -> dict:
    """Write the rig-like bag; return the arrays it holds."""
    result, setup = _run()
    n = result.t.size
    stamps = start_ns + np.arange(n, dtype=np.int64) * int(PERIOD_S * 1e9)
    fault = np.zeros(n)
    fault[FAULT] = 4.0
    joints = recording.joint_state_template(['other', 'vane'], n_position=2, n_velocity=2)
    theta, omega, p_l = result.measured.T
    joint_msgs = joints.pack(stamps, position=np.column_stack([np.full(n, 9.0), theta]),
                             velocity=np.column_stack([np.full(n, -9.0), omega]))
    pressure = recording.fluid_pressure_template()
    # Chamber stamps 0.3 ms after the joint's: a pressure card with its own clock.
    p_stamps = stamps + 300_000
    a_msgs = pressure.pack(p_stamps, fluid_pressure=(P_S + p_l) / 2, variance=np.zeros(n))
    b_msgs = pressure.pack(p_stamps, fluid_pressure=(P_S - p_l) / 2, variance=np.zeros(n))
    names = list(INTERNALS) + ['fault']
    state = recording.joint_state_template(names, n_position=len(names)).pack(
        stamps, position=np.column_stack([result.internals, fault]))
    ns = namespace.rstrip('/')
    inputs = {'angle': f'{ns}/joint_states', 'velocity': f'{ns}/joint_states',
              'pressure_a': f'{ns}/pressure_a', 'pressure_b': f'{ns}/pressure_b',
              'load_pressure': f'{ns}/load_pressure',
              'controller_state': f'{ns}/controller_state'}
    control = setup.controller.to_mapping()
    node_params = {'joint_name': 'vane', 'scenario': '', 'control': control}
    with rb.BagWriter(path) as bag:
        bag.add_metadata(recording.METADATA_NAME, recording.provenance(
            'recorder_node', 'arcv', 'hold', PERIOD_S, control, SafetyParams().to_mapping(),
            namespace=namespace, inputs=yaml.safe_dump(inputs),
            node_params=recording.params_file_yaml(node_params), simulated_plant='unknown'))
        for k in range(n):
            bag.write_raw(inputs['angle'], recording.JOINT_STATE, joint_msgs[k], int(stamps[k]))
            bag.write_raw(inputs['pressure_a'], recording.FLUID_PRESSURE, a_msgs[k],
                          int(p_stamps[k]))
            bag.write_raw(inputs['pressure_b'], recording.FLUID_PRESSURE, b_msgs[k],
                          int(p_stamps[k]))
            if k >= INACTIVE:
                bag.write_raw(inputs['controller_state'], recording.JOINT_STATE, state[k],
                              int(stamps[k]))
    return {'theta': theta, 'omega': omega, 'p_l': p_l, 'result': result, 'n': n}


@pytest.fixture(scope='module')
def rig_bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp('rig')
    first = folder / 'first.mcap'
    second = folder / 'second.mcap'
    data = write_rig_bag(first, 1_700_000_000_000_000_000)
    write_rig_bag(second, 1_700_000_300_000_000_000)     # recorded 300 s later
    return first, second, data


def test_mapping_joint_and_chamber_pressures_are_applied(rig_bags):
    first, _, data = rig_bags
    run = analysis.load_run(first)
    active = slice(INACTIVE, None)
    # The vane column (index 1), not position[0]; velocity from the same message.
    np.testing.assert_array_equal(run.angle_rad, data['theta'][active])
    np.testing.assert_array_equal(run.velocity_rad_s, data['omega'][active])
    # P_A − P_B at the skewed chamber stamps: rounding of (P_s ± P_L)/2 only (~4e-9 Pa).
    np.testing.assert_allclose(run.load_pressure_pa, data['p_l'][active], rtol=0, atol=1e-6)
    assert (run.controller, run.scenario) == ('arcv', 'hold')
    assert run.samples_dropped == {'angle': 0, 'controller_state': 0}


def test_metrics_leave_out_faulted_and_inactive_time_and_say_so(rig_bags):
    first, _, data = rig_bags
    metrics = analysis.run_metrics(analysis.load_run(first))
    faulted = FAULT.stop - FAULT.start
    assert metrics['excluded'] == {
        'faulted_samples': faulted, 'faulted_s': pytest.approx(faulted * PERIOD_S),
        'inactive_samples': INACTIVE, 'inactive_s': pytest.approx(INACTIVE * PERIOD_S),
        'fraction': pytest.approx((faulted + INACTIVE) / data['n'])}
    result = data['result']
    error = result.measured[:, 0] - result.internals[:, INTERNALS.index('yd')]
    keep = np.ones(data['n'], dtype=bool)
    keep[:INACTIVE] = False
    keep[FAULT] = False
    # Exactly the error over the kept samples: the same floats.
    assert metrics['max_abs_error_rad'] == np.max(np.abs(error[keep]))
    assert metrics['steps'] == int(keep.sum())


def test_overlay_aligns_runs_at_their_first_sample_and_plots(rig_bags, tmp_path):
    first, second, _ = rig_bags
    runs = [analysis.load_run(first, label='a'), analysis.load_run(second, label='b')]
    # 300 s apart on the wall clock, the same time axis here: 0.2 s = first controlled sample.
    for run in runs:
        dec = analysis.decorations(run)
        assert dec['t'][0] == pytest.approx(INACTIVE * PERIOD_S, abs=1e-9)
        assert dec['inactive'] == [(0.0, pytest.approx(INACTIVE * PERIOD_S, abs=1e-9))]
        assert int(dec['faulted'].sum()) == FAULT.stop - FAULT.start
        assert dec['bounds'] == {'J': (20.0, 40.0), 'B': (30.0, 60.0), 'T': (-1000.0, 1000.0)}
    files = analysis.plot_runs(runs, tmp_path / 'plots')
    assert [f.name for f in files] == ['overview.png', 'tracking_errors.png', 'signals.png']
    assert all(f.stat().st_size > 20_000 for f in files)
