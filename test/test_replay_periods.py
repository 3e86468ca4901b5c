"""replay on bags of other sample periods: the gains for the bag's period, the faults a replay
cannot reproduce, a replay that faulted, and bad input.

The bags are made here: closed-loop simulations at 1 ms and 0.5 ms recorded with their
parameters, and a 1 ms bag whose controller_state comes from an axis core fed with a wall
clock (a stalled node: sample_stale, a sensor timeout), as controller_node records it.
"""

import dataclasses
import json
import pathlib
import sys

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.core.axis import I_FAULT, Axis, AxisOptions  # noqa: E402
from hydraulic_arc.core.controllers import INTERNALS  # noqa: E402
from hydraulic_arc.core.params import CONFIG_DIR  # noqa: E402
from hydraulic_arc.core.safety import Fault, SafetyParams  # noqa: E402
from hydraulic_arc.core.setup_config import load_controller, load_setup  # noqa: E402
from hydraulic_arc.core.simulation import simulate  # noqa: E402
from hydraulic_arc.tools import analysis, replay  # noqa: E402
from hydraulic_arc.tools.cli import main  # noqa: E402

I_U = INTERNALS.index('u')


def _simulated(period_s, duration_s=1.0, controller='arcv'):
    setup = load_setup('sine_dist', controller, sample_period_s=period_s)
    setup = dataclasses.replace(setup, scenario=setup.scenario.replace(duration_s=duration_s))
    return simulate(setup.scenario, setup.controller, setup.plant, setup.sensor,
                    'sine_dist'), setup


@pytest.fixture(scope='module')
def bag_1ms(tmp_path_factory):
    """A 1 kHz closed-loop run (ARC(v), the shipped 1 ms gains) with its parameters."""
    result, setup = _simulated(0.001)
    assert setup.controller.sample_period_s == 0.001
    path = tmp_path_factory.mktemp('p1ms') / 'run_1ms.mcap'
    recording.write_simulation_bag(path, result, setup)
    return path, result, setup


def _replay_cli(capsys, *args):
    code = main(['replay', *map(str, args), '--json'])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err.strip().splitlines()


def test_own_parameters_at_1ms_reproduce_the_commands_exactly(bag_1ms, capsys):
    path, result, _ = bag_1ms
    code, report, notes = _replay_cli(capsys, path)
    assert code == 0 and notes == []
    assert report['params_source'] == 'bag metadata' and report['gains_files'] == []
    assert report['sample_period_s'] == 0.001
    assert report['samples'] == result.t.size
    # The same floats through the same axis core: bit for bit.
    assert report['command_max_abs_difference_v'] == 0.0
    assert report['fault_samples_replayed'] == 0 and report['unreproducible_faults'] == {}


def test_controller_at_1ms_uses_the_1ms_gains_and_answers_without_fault(bag_1ms, capsys):
    path, result, _ = bag_1ms
    code, report, notes = _replay_cli(capsys, path, '--controller', 'dcarc')
    assert code == 0 and notes == []
    assert report['controller'] == 'dcarc'
    assert report['gains_files'] == [str(CONFIG_DIR / 'controller.yaml'),
                                     str(CONFIG_DIR / 'controller_1ms.yaml')]
    assert report['sample_period_s'] == 0.001 and report['sample_period_source'] == 'bag params'
    assert report['fault_samples_replayed'] == 0 and report['first_fault'] is None
    assert report['faulted_fraction'] == 0.0
    # Another law on the same states: commands of the same size (the sine's few volts), not
    # the recorded ones, and not the 0 V of a faulted axis.
    assert 1.0 < report['replayed_max_abs_command_v'] <= 10.0
    assert report['command_max_abs_difference_v'] > 1e-3
    # The 1 ms overlay's values are those run: its lead filter, not controller.yaml's.
    run = analysis.load_run(path)
    chosen = replay.replay_setup(run, 'dcarc', None, None)
    assert chosen.control.valve_lead_filter_s == 0.001
    assert chosen.control == load_controller('dcarc', sample_period_s=0.001)


def test_the_02ms_gains_on_a_1ms_bag_fault_and_say_why(bag_1ms, capsys, tmp_path):
    """--params can say otherwise: T_s 0.2 ms on 1 ms stamps faults; stderr tells, exit 0."""
    path, result, _ = bag_1ms
    params = tmp_path / 'fast.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'control': {'sample_period_s': 0.0002}}}}))
    code, report, notes = _replay_cli(capsys, path, '--controller', 'dcarc', '--params', params)
    assert code == 0
    assert report['gains_files'][-1] == str(params)
    first = report['first_fault']
    assert first['fault'] == 'sample_period_mismatch'
    # The supervisor's reason names the spacing it measured (1 ms) and the period (0.2 ms).
    assert 'stamps are 1 ms apart' in first['reason'] and 'is 0.2 ms' in first['reason']
    # The stamp monitor needs a window of spacings before it judges; after that, all faulted.
    assert first['sample'] < 100 and report['faulted_fraction'] > 0.9
    assert len(notes) == 1
    assert 'faulted' in notes[0] and 'sample_period_mismatch' in notes[0]
    assert first['reason'] in notes[0]


def test_a_period_without_shipped_gains_needs_params(tmp_path, capsys):
    result, setup = _simulated(0.0005, duration_s=0.4)
    path = tmp_path / 'run_05ms.mcap'
    recording.write_simulation_bag(path, result, setup)
    assert main(['replay', str(path), '--controller', 'dcarc']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('hydraulic_arc: error: ')
    assert 'no shipped tuned gains' in err[0] and '0.5 ms' in err[0] and '--params' in err[0]
    # With a params file the user's gains run at the bag's period, without a fault.
    params = tmp_path / 'gains_05ms.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'control': {'valve_lead_filter_s': 0.0005}}}}))
    code, report, notes = _replay_cli(capsys, path, '--controller', 'dcarc', '--params', params)
    assert code == 0 and notes == []
    assert report['gains_files'] == [str(CONFIG_DIR / 'controller.yaml'), str(params)]
    assert report['sample_period_s'] == 0.0005 and report['fault_samples_replayed'] == 0


def _sensor_bag(path, result, topics, metadata=None):
    stamps = recording.sample_stamps_ns(result.t)
    streams = recording.encode_samples(stamps, result.measured, result.internals)
    chosen = [(t, kind) for t, kind in recording.SAMPLE_TOPICS if t in topics]
    with rb.BagWriter(path) as bag:
        if metadata is not None:
            bag.add_metadata(recording.METADATA_NAME, metadata)
        bag.write_interleaved(chosen, [streams[t] for t, _ in chosen], stamps)


def test_period_from_the_stamps_of_a_bag_without_metadata(bag_1ms, tmp_path, capsys):
    """A driver's bag with no hydraulic_arc record: the period is the stamps' spacing."""
    _, result, _ = bag_1ms
    path = tmp_path / 'plain.mcap'
    _sensor_bag(path, result, ('angle', 'velocity', 'load_pressure', 'controller_state'))
    code, report, notes = _replay_cli(capsys, path, '--controller', 'arcv')
    assert code == 0 and notes == []
    assert report['sample_period_s'] == 0.001
    assert report['sample_period_source'].startswith('stamps')
    assert report['gains_files'][-1].endswith('controller_1ms.yaml')
    assert report['fault_samples_replayed'] == 0
    # Wall stamps jitter: a median spacing within PERIOD_MATCH of 1 ms is taken as 1 ms,
    # one 0.5 ms off is its own (and has no shipped gains).
    run = analysis.load_run(path)
    # A recorder's record without the controller's parameters: its own sample_period_s.
    stamps = run.stamps_ns
    run.metadata = {recording.METADATA_NAME: {'sample_period_s': '0.002'}}
    assert replay.bag_sample_period(run) == (0.002, 'bag metadata')
    run.metadata = {}
    rng = np.random.default_rng(3)
    jitter = rng.integers(-150_000, 150_000, run.stamps_ns.size)
    run.stamps_ns = stamps + jitter - jitter[0]
    assert replay.bag_sample_period(run)[0] == 0.001
    run.stamps_ns = run.stamps_ns[0] + np.arange(run.stamps_ns.size) * 1_500_000
    period, source = replay.bag_sample_period(run)
    assert period == pytest.approx(0.0015, rel=1e-12) and '1.5 ms' in source


@pytest.mark.parametrize('topics, missing', [
    (('controller_state',), '/angle'),
    (('angle', 'controller_state'), '/velocity'),
    (('angle', 'velocity', 'controller_state'), '/load_pressure'),
])
def test_a_bag_without_the_sensor_topics_is_one_line(bag_1ms, tmp_path, capsys, topics,
                                                     missing):
    path, result, setup = bag_1ms
    cut = tmp_path / 'cut.mcap'
    _sensor_bag(cut, result, topics, recording.run_metadata(setup, 'simulate'))
    assert main(['replay', str(cut), '--controller', 'dcarc']) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == '' and len(err) == 1 and err[0].startswith('hydraulic_arc: error: ')
    assert missing in err[0] and 'missing' in err[0]


@pytest.fixture(scope='module')
def stalled_bag(tmp_path_factory, bag_1ms):
    """A 1 ms bag as controller_node records it on a stalled host.

    The axis core answers the simulated samples with a wall clock: the watchdog's tick at
    sample 300 comes 0.3 s late (the node did not run: sensor_timeout), and from sample 600
    on every sample is answered 40 ms after its stamp (sample_stale). Both latch; the
    recorded command is 0 V from sample 300 on. Neither shows in the samples themselves.
    """
    _, result, setup = bag_1ms
    safety = SafetyParams().replace(command_ramp_s=0.0)
    axis = Axis(setup.controller, safety, AxisOptions())
    axis.activate()
    stamps = recording.sample_stamps_ns(result.t)
    rows = np.empty((stamps.size, I_FAULT + 1))
    for k, stamp in enumerate(stamps.tolist()):
        now = stamp * 1e-9
        if k == 300:
            axis.tick(now + 0.3)
        age_ns = 40_000_000 if k >= 600 else 200_000
        theta, omega, p_l = result.measured[k]
        reference = tuple(result.internals[k, :3])
        assert axis.step(stamp, theta, omega, p_l, now, reference=reference,
                         wall_ns=stamp + age_ns)
        rows[k] = axis.state
    path = tmp_path_factory.mktemp('stall') / 'stalled.mcap'
    streams = recording.encode_samples(stamps, result.measured, rows[:, :I_FAULT],
                                       fault_code=rows[:, I_FAULT])
    with rb.BagWriter(path) as bag:
        bag.add_metadata(recording.METADATA_NAME,
                         recording.run_metadata(setup, 'recorder_node', safety))
        bag.write_interleaved(recording.SAMPLE_TOPICS,
                              [streams[t] for t, _ in recording.SAMPLE_TOPICS], stamps)
    return path, rows


def test_wall_clock_faults_are_named_not_replayed(stalled_bag, capsys):
    path, rows = stalled_bag
    recorded = rows[:, I_FAULT].astype(int)
    assert np.all(recorded[:300] == 0) and np.all(recorded[300:] & Fault.SENSOR_TIMEOUT)
    assert np.all(recorded[600:] & Fault.SAMPLE_STALE)
    code, report, notes = _replay_cli(capsys, path)
    assert code == 0
    n = rows.shape[0]
    assert report['unreproducible_faults'] == {'sensor_timeout': n - 300,
                                               'sample_stale': n - 600}
    # Every other bit is what was recorded (none), and before the stall so is every command.
    assert report['fault_samples_replayed'] == 0
    assert report['fault_mismatch_samples'] == n - 300
    assert report['fault_mismatch_samples_reproducible_bits'] == 0
    run = analysis.load_run(path)
    own = replay.replay_setup(run, None, None, None)
    replayed = replay.replay_run(run, own.control, own.safety)
    np.testing.assert_array_equal(replayed['command_v'][:300], rows[:300, I_U])
    assert np.max(np.abs(replayed['command_v'][300:])) > 0.5   # recorded: 0 V
    assert len(notes) == 1
    assert 'cannot reproduce' in notes[0] and 'sensor_timeout (700 samples)' in notes[0] \
        and 'sample_stale (400 samples)' in notes[0]


def test_a_replay_of_a_faulted_recording_says_so(stalled_bag, capsys, tmp_path):
    """Limits that trip on the recorded states: one line with the first fault and its cause."""
    path, rows = stalled_bag
    params = tmp_path / 'tight.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'safety': {'velocity_limit_rad_s': 1e-3, 'command_ramp_s': 0.0}}}}))
    code, report, notes = _replay_cli(capsys, path, '--controller', 'arcv', '--params', params)
    assert code == 0
    first = report['first_fault']
    assert first['fault'] == 'sensor_implausible' and 'velocity' in first['reason']
    assert report['faulted_fraction'] > 0.5 and report['replayed_max_abs_command_v'] < 0.5
    assert [line for line in notes if 'faulted' in line] == [
        line for line in notes if first['reason'] in line and 'sensor_implausible' in line]
    assert len(notes) == 2       # and the line on the recorded wall-clock faults
