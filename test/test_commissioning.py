"""Commissioning: excite → record → identify → tune → simulate, on a plant unlike the default.

The rig is a plant whose six identified parameters all differ from config/actuator_sim.yaml
(10-20 %, leakage below the design value, where the shipped ARC(v) design is weakest), with
sensor noise and a 20-bit encoder on. One 10 s ``excite`` bag (PID in closed loop) is
recorded with ``simulate --out``, read back and identified; the identified files drive a
short ``tune``; the identified plant with the tuned design must then track within target.
"""

import json
import math

import numpy as np
import pytest
import yaml

from hydraulic_arc.core import identification as idf
from hydraulic_arc.core.params import CONFIG_DIR, SensorParams, node_section
from hydraulic_arc.core.setup_config import load_controller, load_plant_file, load_setup
from hydraulic_arc.tools.cli import main

RIG = {'inertia_kgm2': 34.0, 'viscous_damping_nms_per_rad': 52.0,
       'hydraulic_stiffness_n_per_m5': 3.6e12, 'leakage_m5_per_ns': 7.5e-11,
       'valve_flow_gain': 3.4e-8, 'valve_time_constant_s': 0.004}
RIG_SENSOR = {'encoder_resolution_rad': 2 * math.pi / 2 ** 20, 'angle_noise_std_rad': 1e-5,
              'velocity_noise_std_rad_s': 2e-3, 'pressure_noise_std_pa': 5e4,
              'noise_seed': 7}


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    """Write the rig's plant file, record one excite bag on it, identify it."""
    folder = tmp_path_factory.mktemp('commissioning')
    doc = yaml.safe_load((CONFIG_DIR / 'actuator_sim.yaml').read_text())
    params = node_section(doc, 'actuator_sim_node')
    params['plant'].update(RIG)
    params['sensor'].update(RIG_SENSOR)
    plant_file = folder / 'rig.yaml'
    plant_file.write_text(yaml.safe_dump(doc))
    bag = folder / 'excite.mcap'
    assert main(['simulate', '--scenario', 'excite', '--controller', 'pid', '--plant',
                 str(plant_file), '--out', str(bag), '--json']) == 0
    return folder, plant_file, bag


def test_identify_json_and_files(rig, capsys):
    folder, plant_file, bag = rig
    capsys.readouterr()
    out = folder / 'id'
    assert main(['identify', str(bag), '--out', str(out), '--json', '--plot', str(out)]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert set(result['parameters']) == set(idf.IDENTIFIED) | set(idf.VALVE_NULL)
    assert set(result['standard_errors']) == set(idf.IDENTIFIED)
    # No sweep across null: the valve's null is null, with one warning line saying so.
    assert all(result['parameters'][k] is None for k in idf.VALVE_NULL)
    assert result['valve_null'] is None
    assert 'warning: valve null not identified: no sweep' in captured.err
    for key, true in RIG.items():
        # The aim: within 5 % of the truth from one 10 s bag.
        assert result['parameters'][key] == pytest.approx(true, rel=0.05), key
        # The estimate lies within 5 standard errors of the truth (the SE is not useless).
        assert abs(result['parameters'][key] - true) < 5 * result['standard_errors'][key] \
            + 1e-3 * true, key
    q = result['quality'][0]
    # Held-out free-run simulation: the residual is the sensor noise, a few % of the spread.
    assert q['nrmse_heldout_velocity'] < 0.05 and q['nrmse_heldout_load_pressure'] < 0.05
    # The plant file loads as a plant file and carries the estimates.
    plant, sensor = load_plant_file(out / 'identified_plant.yaml')
    for key in RIG:
        assert getattr(plant, key) == pytest.approx(result['parameters'][key], rel=1e-12)
    # The controller file overlays a gain set: design model from the estimates, bounds that
    # contain the truth.
    ctrl = load_controller('arcv', params_file=out / 'identified_controller.yaml')
    assert ctrl.leakage_m5_per_ns == pytest.approx(result['parameters']['leakage_m5_per_ns'])
    assert ctrl.valve_flow_gain == pytest.approx(result['parameters']['valve_flow_gain'])
    assert ctrl.valve_lag_compensation_s == pytest.approx(
        result['parameters']['valve_time_constant_s'])
    assert ctrl.inertia_min_kgm2 < RIG['inertia_kgm2'] < ctrl.inertia_max_kgm2
    assert ctrl.damping_min_nms_per_rad < RIG['viscous_damping_nms_per_rad'] \
        < ctrl.damping_max_nms_per_rad
    for name in ('identify_fit.png', 'identify_residuals.png'):
        assert (out / name).stat().st_size > 20_000


def test_identify_refuses_a_bag_without_excitation(tmp_path, capsys):
    # p2p holds still for its first second: the valve sees only the noise-driven command.
    bag = tmp_path / 'still.mcap'
    assert main(['simulate', '--scenario', 'p2p', '--controller', 'pid', '--duration', '0.9',
                 '--out', str(bag), '--json']) == 0
    capsys.readouterr()
    assert main(['identify', str(bag), '--out', str(tmp_path / 'id')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and err.startswith('hydraulic_arc: error:')
    assert 'cannot determine' in err
    assert any(name in err for name in idf.IDENTIFIED)
    assert not (tmp_path / 'id' / 'identified_plant.yaml').exists()


def test_identify_needs_the_signals(tmp_path, capsys):
    assert main(['identify', str(tmp_path / 'missing.mcap')]) == 2
    assert 'hydraulic_arc: error:' in capsys.readouterr().err


def test_output_error_with_one_substep_is_within_the_noise():
    """The fit simulates with one RK4 substep; two (the simulator's) differ far below noise."""
    setup = load_setup('excite', 'pid')
    from hydraulic_arc.core.simulation import simulate
    result = simulate(setup.scenario.replace(duration_s=3.0), setup.controller, setup.plant,
                      SensorParams(), 'excite')
    rec = idf.Record(result.t, *result.measured.T, result.command)
    one, two = idf.simulate_record(setup.plant, 0.0, rec, 1), idf.simulate_record(
        setup.plant, 0.0, rec, 2)
    assert np.max(np.abs(one[:, 0] - two[:, 0])) < 1e-5    # rad/s, noise 2e-3
    assert np.max(np.abs(one[:, 1] - two[:, 1])) < 500.0   # Pa, noise 5e4
    # And the noise-free record is reproduced by the true plant (the model is the plant).
    assert np.max(np.abs(two[:, 1] - result.state[:, 2])) < 1.0


def test_walkthrough_tune_on_the_identified_plant_then_track(rig, tmp_path, capsys):
    folder, plant_file, bag = rig
    ident = tmp_path / 'id'
    assert main(['identify', str(bag), '--out', str(ident), '--json']) == 0
    tuned = tmp_path / 'tune'
    assert main(['tune', '--scenario', 'sine_dist', '--plant',
                 str(ident / 'identified_plant.yaml'), '--params',
                 str(ident / 'identified_controller.yaml'), '--runs', '8', '--budget', '4',
                 '--batch', '2', '--duration', '3', '--seed', '1', '--scheduler', 'none',
                 '--quiet', '--out', str(tuned)]) == 0
    capsys.readouterr()
    for name in ('best_params.yaml', 'tune_trials.csv', 'tune.json', 'tune.png'):
        assert (tuned / name).is_file()
    best = json.loads((tuned / 'tune.json').read_text())['best']
    for plant in (ident / 'identified_plant.yaml', plant_file):  # the model, then the rig
        assert main(['simulate', '--scenario', 'sine_dist', '--controller', 'arcv',
                     '--plant', str(plant), '--params', str(tuned / 'best_params.yaml'),
                     '--duration', '3', '--json']) == 0
        metrics = json.loads(capsys.readouterr().out)
        # The DESIGN target of sine_dist: max |e| after 1 s within 2 mrad.
        assert metrics['max_abs_error_after_1s_rad'] < 2e-3, plant
    # The tuned design is the identified one plus the searched gains.
    ctrl = load_controller('arcv', params_file=tuned / 'best_params.yaml')
    assert ctrl.ks1 == pytest.approx(best['ks1'])
    assert ctrl.leakage_m5_per_ns == pytest.approx(
        load_controller('arcv', params_file=ident / 'identified_controller.yaml')
        .leakage_m5_per_ns)


def test_identify_a_rosbag2_folder_with_two_chamber_transducers(tmp_path):
    """A rig's bag: a rosbag2 folder, P_A and P_B instead of P_L, no provenance record."""
    from hydraulic_arc.bags import rosbag_mcap as rb
    from hydraulic_arc.bags.recording import (FLUID_PRESSURE, SAMPLE_TOPICS, encode_samples,
                                              fluid_pressure_template, sample_stamps_ns)
    from hydraulic_arc.core.simulation import simulate
    from hydraulic_arc.tools.identify import identify, load_record

    setup = load_setup('excite', 'pid')
    sensor = SensorParams(**RIG_SENSOR)
    result = simulate(setup.scenario, setup.controller, setup.plant, sensor, 'excite')
    stamps = sample_stamps_ns(result.t)
    streams = encode_samples(stamps, result.measured, result.internals)
    p_l = result.measured[:, 2]
    half = 0.5 * setup.plant.supply_pressure_pa
    template = fluid_pressure_template()
    zeros = np.zeros(stamps.size)
    streams['pressure_a'] = template.pack(stamps, fluid_pressure=half + 0.5 * p_l,
                                          variance=zeros)
    streams['pressure_b'] = template.pack(stamps, fluid_pressure=half - 0.5 * p_l,
                                          variance=zeros)
    topics = [t for t in SAMPLE_TOPICS if t[0] != 'load_pressure'] + [
        ('pressure_a', FLUID_PRESSURE), ('pressure_b', FLUID_PRESSURE)]
    folder = tmp_path / 'rig_bag'
    with rb.BagWriter(folder) as bag:
        bag.write_interleaved(topics, [streams[t] for t, _ in topics], stamps)
    assert (folder / 'metadata.yaml').is_file()
    record = load_record(folder)
    # P_A − P_B is P_L up to the rounding of the two halves.
    np.testing.assert_allclose(record.p_l, p_l, atol=1e-6 * half)
    found = identify([record], setup.plant)
    for key in idf.IDENTIFIED:
        assert found['parameters'][key] == pytest.approx(getattr(setup.plant, key),
                                                         rel=0.05), key


def test_identify_names_what_a_slow_sine_leaves_undetermined(rig, tmp_path, capsys):
    # 3 s of 0.16 Hz: enough for the mechanics, too slow for the pressure and valve lags.
    folder, plant_file, _ = rig
    bag = tmp_path / 'sine.mcap'
    assert main(['simulate', '--scenario', 'sine', '--controller', 'pid', '--duration', '3',
                 '--plant', str(plant_file), '--out', str(bag), '--json']) == 0
    capsys.readouterr()
    assert main(['identify', str(bag), '--out', str(tmp_path / 'id')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'relative standard error' in err
    assert 'hydraulic_stiffness_n_per_m5' in err and 'valve_time_constant_s' in err
    assert 'inertia_kgm2' not in err  # determined: not named


def test_identify_refuses_when_the_two_lags_cannot_be_told_apart(rig, tmp_path, capsys):
    # The open-loop valve PRBS alone: valve lag and pressure lag in series fit either way.
    folder, plant_file, _ = rig
    bag = tmp_path / 'valve.mcap'
    assert main(['simulate', '--scenario', 'excite_valve', '--plant', str(plant_file),
                 '--out', str(bag), '--json']) == 0
    capsys.readouterr()
    assert main(['identify', str(bag), '--out', str(tmp_path / 'id')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0
    assert 'hydraulic_stiffness_n_per_m5 and valve_time_constant_s apart' in err
