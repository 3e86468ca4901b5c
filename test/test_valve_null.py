"""The valve's null: excite_null on a simulated valve with a dead band, then identify.

The rig valve has a dead band of 5 % of full scale (10 V) on the positive side and 4 % on
the negative one, and an offset of 1 %; the sensor chain is the commissioning rig's (noise
and a 20-bit encoder). The bag is made offline with ``simulate --out`` (no ROS).
"""

import json
import math

import numpy as np
import pytest
import yaml

from hydraulic_arc.core import identification as idf
from hydraulic_arc.core.excitation import ValveExcitation, triangle
from hydraulic_arc.core.params import CONFIG_DIR, node_section
from hydraulic_arc.core.setup_config import load_plant_file, load_setup
from hydraulic_arc.core.simulation import simulate
from hydraulic_arc.tools.cli import main

VALVE = {'valve_offset_v': 0.1, 'valve_deadband_pos_v': 0.5, 'valve_deadband_neg_v': 0.4}
SENSOR = {'encoder_resolution_rad': 2 * math.pi / 2 ** 20, 'angle_noise_std_rad': 1e-5,
          'velocity_noise_std_rad_s': 2e-3, 'pressure_noise_std_pa': 5e4, 'noise_seed': 7}


def _plant_file(folder, **plant):
    doc = yaml.safe_load((CONFIG_DIR / 'actuator_sim.yaml').read_text())
    params = node_section(doc, 'actuator_sim_node')
    params['plant'].update(plant)
    params['sensor'].update(SENSOR)
    path = folder / 'rig.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture(scope='module')
def null_bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp('valve_null')
    bag = folder / 'excite_null.mcap'
    assert main(['simulate', '--scenario', 'excite_null', '--plant',
                 str(_plant_file(folder, **VALVE)), '--out', str(bag), '--json']) == 0
    return folder, bag


def _identify(capsys, *args):
    capsys.readouterr()
    assert main(['identify', *map(str, args), '--json']) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


def test_identify_recovers_the_dead_band_edges_from_excite_null(null_bag, capsys):
    folder, bag = null_bag
    out = folder / 'id'
    result, err = _identify(capsys, bag, '--out', out)
    null = result['valve_null']
    edge_pos, edge_neg = 0.1 + 0.5, 0.1 - 0.4
    # Within 10 % of each side's dead band (0.05 V, 0.04 V), and within the reported 95 %
    # half-width of the truth (the interval is not useless).
    assert abs(null['edge_pos_v'] - edge_pos) < 0.05
    assert abs(null['edge_neg_v'] - edge_neg) < 0.04
    assert abs(null['edge_pos_v'] - edge_pos) < null['ci95']['edge_pos_v']
    assert abs(null['edge_neg_v'] - edge_neg) < null['ci95']['edge_neg_v']
    # The flow residual is the sensor noise: a few % of the flow's rms.
    assert null['residual_rms_relative'] < 0.05
    # Without a known offset, it is the band's centre and the two sides are equal.
    p = result['parameters']
    assert null['offset_source'] == 'band centre'
    assert p['valve_offset_v'] == pytest.approx(0.5 * (edge_pos + edge_neg), abs=0.01)
    assert p['valve_deadband_pos_v'] == pytest.approx(p['valve_deadband_neg_v'], abs=1e-12)
    # No dynamics in the bag: the six are the plant file's, said in a warning line.
    assert 'warning: no bag excites the dynamics' in err
    assert 'valve null not identified' not in err
    # The written plant file carries the null.
    plant, _ = load_plant_file(out / 'identified_plant.yaml')
    for key in idf.VALVE_NULL:
        assert getattr(plant, key) == pytest.approx(p[key], rel=1e-12)
    assert not (out / 'identified_controller.yaml').exists()


def test_with_the_offset_known_identify_recovers_both_dead_bands(null_bag, capsys):
    folder, bag = null_bag
    result, _ = _identify(capsys, '--null', bag, '--valve-offset', '0.1',
                          '--out', folder / 'id_offset')
    p = result['parameters']
    assert result['valve_null']['offset_source'] == 'given'
    assert p['valve_offset_v'] == 0.1
    # Within 10 % of their size: 0.05 V and 0.04 V.
    assert p['valve_deadband_pos_v'] == pytest.approx(0.5, abs=0.05)
    assert p['valve_deadband_neg_v'] == pytest.approx(0.4, abs=0.04)
    assert p['valve_gain_neg_ratio'] == pytest.approx(1.0, abs=0.05)


def test_offset_and_unequal_dead_bands_with_the_same_edges_are_the_same_valve(plant_params):
    # (o, a, b) = (0.1, 0.5, 0.4) and (0.15, 0.45, 0.45) open at the same edges, 0.6 V and
    # −0.3 V: the flow, and so every signal, is the same (to rounding), so no estimator can
    # tell them apart from θ, θ̇, P_L and u; the edges are what the data determine.
    setup = load_setup('excite_null', 'pid')
    scenario = setup.scenario.replace(duration_s=5.0)
    runs = [simulate(scenario, setup.controller, plant_params.replace(
        valve_offset_v=o, valve_deadband_pos_v=a, valve_deadband_neg_v=b), None, 'excite_null')
        for o, a, b in ((0.1, 0.5, 0.4), (0.15, 0.45, 0.45))]
    assert np.abs(runs[0].state[:, 0]).max() > 0.05   # the sweep moves the axis
    # Tolerance: the edges differ by rounding (0.1 + 0.5 against 0.15 + 0.45), 1e-16 V.
    np.testing.assert_allclose(runs[0].state[:, 0], runs[1].state[:, 0], atol=1e-9)
    np.testing.assert_allclose(runs[0].state[:, 2], runs[1].state[:, 2], atol=1e-3)


def test_friction_is_not_taken_for_a_dead_band(tmp_path, capsys):
    # 300 N·m of Coulomb friction and no dead band: near null the rotor sticks, but the flow
    # goes into the chambers (P_L rises until it breaks away), so the flow relation (2) finds
    # the edges at 0 V, not where the rotor starts to move.
    bag = tmp_path / 'friction.mcap'
    assert main(['simulate', '--scenario', 'excite_null', '--duration', '10', '--plant',
                 str(_plant_file(tmp_path, coulomb_friction_nm=300.0)), '--out', str(bag),
                 '--json']) == 0
    result, _ = _identify(capsys, bag, '--out', tmp_path / 'id')
    null = result['valve_null']
    # Within 0.02 V (4 % of the rig's dead band) of no band at all.
    assert abs(null['edge_pos_v']) < 0.02 and abs(null['edge_neg_v']) < 0.02
    assert result['parameters']['valve_deadband_pos_v'] < 0.02


def test_a_sweep_inside_the_dead_band_leaves_the_null_undetermined(tmp_path, capsys):
    # ±0.25 V never leaves the band (−0.3 V, 0.6 V): nothing opens, the measured "flow" is
    # the sensor noise, so nothing is determined.
    from hydraulic_arc.core.params import SensorParams
    setup = load_setup('excite_null', 'pid')
    plant = setup.plant.replace(**VALVE)
    run = simulate(setup.scenario.replace(valve_amplitude_v=0.25, duration_s=6.0),
                   setup.controller, plant, SensorParams(**SENSOR), 'excite_null')
    rec = idf.Record(run.t, *run.measured.T, run.command, 'inside', 'excite_null')
    from hydraulic_arc.tools.identify import identify
    result = identify([rec], setup.plant)
    assert all(result['parameters'][k] is None for k in idf.VALVE_NULL)
    assert any('valve null not identified: cannot determine the valve null: too few '
               'commands beyond' in w for w in result['warnings'])


def test_excite_null_is_a_slow_triangle_across_null_guarded_by_its_window():
    setup = load_setup('excite_null', 'pid')
    s = setup.scenario
    exc = ValveExcitation(s, setup.controller.sample_period_s)
    period = 2 * math.pi / s.frequency_rad_s
    assert exc.bounced(0.0, 0.0) == 0.0                     # at rest before move_start_s
    t_peak = s.move_start_s + period / 4
    assert exc.bounced(t_peak, 0.0) == pytest.approx(s.valve_amplitude_v, rel=1e-12)
    assert exc.bounced(s.move_start_s + 3 * period / 4, 0.0) == pytest.approx(
        -s.valve_amplitude_v, rel=1e-12)
    assert [triangle(x) for x in (0.0, 0.125, 0.5, 0.875)] == [0.0, 0.5, 0.0, -0.5]
    # Out past the window with a command driving further out: mirrored, and it stays
    # mirrored (no chatter) until it drives out past the other edge.
    assert exc.bounced(t_peak, s.amplitude_rad) == pytest.approx(-s.valve_amplitude_v)
    assert exc.bounced(t_peak + 0.01, 0.0) < 0.0
    # Half a period on, at the lower edge: the mirrored trough, −(−A) = +A, drives back in,
    # so it is sent as it is.
    assert exc.bounced(t_peak + period / 2, -s.amplitude_rad) == pytest.approx(
        s.valve_amplitude_v)
    # At the upper edge again, a command driving out flips the sweep back to itself.
    assert exc.bounced(t_peak + period / 2 + 0.01, s.amplitude_rad) < 0.0
