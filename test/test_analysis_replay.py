"""Tests for analyze and replay: bags back to metrics, commands replayed exactly."""

import json
import pathlib
import shutil
import sys
import warnings

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from test_recording import short_run  # noqa: E402

from hydraulic_arc.tools import analysis
from hydraulic_arc.bags import recording
from hydraulic_arc.tools import replay  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.tools.cli import main  # noqa: E402
from hydraulic_arc.core.metrics import result_metrics  # noqa: E402

DESIGN_KEYS = ('scenario', 'controller', 'duration_s', 'steps', 'max_abs_error_rad',
               'rms_error_rad', 'max_abs_error_after_1s_rad', 'max_abs_command_v',
               'command_saturated_fraction', 'estimates_final', 'estimate_in_bounds_fraction',
               'T_estimate_rms_error_nm')


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp('bags')
    out = {}
    for controller in ('arcv', 'pid'):
        result, setup = short_run('sine_dist', controller, duration_s=1.4)
        path = folder / f'{controller}.mcap'
        recording.write_simulation_bag(path, result, setup)
        out[controller] = (path, result, setup)
    return out


def _close(a, b):
    # Same floats from the same samples; only t = stamp/1e9 vs k·T_s differs, by ~1e-16 s,
    # which moves the true disturbance by < 1e-12 relative.
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, float) and b is not None:
        return abs(a - b) <= 1e-12 * max(1.0, abs(a))
    return a == b


@pytest.mark.parametrize('controller', ['arcv', 'pid'])
def test_analyze_metrics_equal_simulation_metrics(bags, controller):
    path, result, setup = bags[controller]
    run = analysis.load_run(path)
    got = analysis.run_metrics(run)
    want = result_metrics(result, setup.controller.command_limit_v)
    for key in DESIGN_KEYS:
        assert _close(got[key], want[key]), key
    assert got['samples_dropped'] == {'angle': 0, 'controller_state': 0}
    if controller == 'arcv':
        assert got['T_estimate_rms_error_nm'] is not None


def test_analyze_cli_rosbag2_folder_json_and_plot(bags, tmp_path, capsys):
    # A rosbag2 folder (metadata.yaml + <name>_0.mcap), as `ros2 bag record -s mcap` writes,
    # made here by copying our bag's records through BagWriter in folder mode.
    path, result, setup = bags['arcv']
    folder = tmp_path / 'rig_bag'
    raw = analysis.load_raw(path)
    with rb.BagWriter(folder) as bag:
        entries = sorted(((log, i, t, r.msg_type, d) for i, (t, r) in enumerate(raw.items())
                          for log, d in zip(r.log_times_ns, r.data)), key=lambda e: e[:2])
        for log, _, topic, msg_type, data in entries:
            bag.write_raw(topic, msg_type, data, log)
    assert yaml.safe_load((folder / 'metadata.yaml').read_text())
    assert main(['analyze', str(folder), str(bags['pid'][0]), '--json',
                 '--plot', str(tmp_path / 'fig')]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    first, second = (json.loads(line) for line in lines)
    # No hydraulic_arc metadata in the folder bag: a rig bag, true disturbance unknown.
    assert first['T_estimate_rms_error_nm'] is None and first['controller'] == ''
    want = result_metrics(result, setup.controller.command_limit_v)
    assert abs(first['rms_error_rad'] - want['rms_error_rad']) <= 1e-15
    assert second['controller'] == 'pid' and second['estimates_final'] is None
    for name in ('overview.png', 'tracking_errors.png'):
        assert (tmp_path / 'fig' / name).stat().st_size > 10000


def test_analyze_missing_topics_one_line_error(bags, tmp_path, capsys):
    path = tmp_path / 'sensors_only.mcap'
    with rb.BagWriter(path) as bag:
        bag.write('velocity', 'sensor_msgs/msg/JointState',
                  rb.joint_state(0, ['axis'], (), [1.0]), 0)
    assert main(['analyze', str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert '/angle' in err and '/controller_state' in err and 'missing' in err


def test_analyze_truncated_bag_reads_up_to_damage(bags, tmp_path, capsys):
    path = bags['arcv'][0]
    cut = tmp_path / 'cut.mcap'
    data = path.read_bytes()
    cut.write_bytes(data[:len(data) * 2 // 3])
    with pytest.warns(rb.TruncatedBagWarning):
        run = analysis.load_run(cut)
    assert 0 < run.stamps_ns.size < bags['arcv'][1].t.size
    assert main(['analyze', str(cut), '--json']) == 0
    captured = capsys.readouterr()
    assert 'not closed' in captured.err and json.loads(captured.out)['steps'] > 0


@pytest.mark.parametrize('controller', ['arcv', 'pid'])
def test_replay_reproduces_recording_exactly(bags, controller, tmp_path, capsys):
    path, result, setup = bags[controller]
    out = tmp_path / 'replayed.mcap'
    assert main(['replay', str(path), '--controller', controller, '--out', str(out),
                 '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['command_max_abs_difference_v'] == 0.0
    assert report['samples'] == result.t.size
    topics = rb.bag_topics(out)
    assert topics['/replay/valve_command'][1] == result.t.size
    assert topics['/angle'][1] == result.t.size
    replayed = analysis.decode_joint_states(analysis.load_raw(out)['/replay/controller_state']
                                            .data)
    np.testing.assert_array_equal(replayed.position[:, :-1], result.internals)


def test_replay_other_controller_differs_and_reference_from_metadata(bags):
    path, result, setup = bags['arcv']
    run = analysis.load_run(path)
    other = replay.replay_run(run, setup.controller.replace(controller='dcarc'))
    assert np.max(np.abs(other['command_v'] - result.command)) > 1e-3
    # Without the recorded reference, rebuild it from the scenario metadata: same floats.
    run.internals[:, :3] = np.nan
    again = replay.replay_run(run, setup.controller)
    assert again['reference_source'] == 'scenario metadata'
    np.testing.assert_array_equal(again['command_v'], result.command)


def test_simulate_out_writes_bag(tmp_path, capsys):
    out = tmp_path / 'cli.mcap'
    assert main(['simulate', '--scenario', 'sine', '--duration', '0.2', '--out', str(out),
                 '--json']) == 0
    metrics = json.loads(capsys.readouterr().out)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        run = analysis.load_run(out)
    assert run.stamps_ns.size == metrics['steps'] == 1000
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_replay_uses_the_bags_own_parameters_by_default(bags, capsys):
    """No --controller: the params of the bag's hydraulic_arc metadata, named in the summary."""
    path, result, setup = bags['pid']
    assert main(['replay', str(path), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['params_source'] == 'bag metadata'
    assert report['controller'] == 'pid'
    assert report['command_max_abs_difference_v'] == 0.0
    assert report['fault_samples_recorded'] == report['fault_samples_replayed'] == 0
    # A gain set asked for explicitly is used instead (and says so).
    assert main(['replay', str(path), '--controller', 'arcv', '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['params_source'] == 'shipped tuned gains'
    assert report['command_max_abs_difference_v'] > 1e-3


def test_params_from_metadata_reads_the_layouts():
    flat = yaml.safe_dump({'control.k1': 31.0, 'safety.stamp_window_s': 0.2})
    nested = yaml.safe_dump({'/**': {'ros__parameters': {'control': {'k1': 32.0},
                                                         'safety': {'command_ramp_s': 0.0}}}})
    assert replay.params_from_metadata({'params': flat}) == ({'k1': 31.0},
                                                              {'stamp_window_s': 0.2})
    assert replay.params_from_metadata({'params': nested}) == ({'k1': 32.0},
                                                                {'command_ramp_s': 0.0})
    assert replay.params_from_metadata({}) == (None, None)
