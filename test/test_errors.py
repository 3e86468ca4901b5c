"""One error path: package errors share a base, the CLI prints one line and exits 2."""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.core import errors  # noqa: E402
from hydraulic_arc.core.params import ConfigError  # noqa: E402
from hydraulic_arc.tools import analysis, replay  # noqa: E402
from hydraulic_arc.tools.cli import main  # noqa: E402


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('hydraulic_arc: error: '), err
    return err[0]


def test_every_package_error_shares_the_base():
    for cls in (errors.ConfigError, errors.BagError, errors.WireError, errors.CliError,
                analysis.AnalysisError):
        assert issubclass(cls, errors.HydraulicArcError), cls
    # The old names are the same classes, and keep their old builtin bases.
    assert ConfigError is errors.ConfigError and issubclass(ConfigError, ValueError)
    assert rb.BagError is errors.BagError and issubclass(rb.BagError, RuntimeError)


def test_simulate_checks_its_output_before_simulating(monkeypatch, capsys, tmp_path):
    import hydraulic_arc.core.simulation as simulation

    def must_not_run(*args, **kwargs):
        raise AssertionError('simulate ran although its output cannot be written')

    monkeypatch.setattr(simulation, 'simulate', must_not_run)
    assert main(['simulate', '--out', '/no/dir/x.mcap']) == 2
    assert '/no/dir does not exist' in _one_error_line(capsys)
    folder = tmp_path / 'bag'
    folder.mkdir()
    assert main(['simulate', '--out', str(folder)]) == 2
    assert 'already exists' in _one_error_line(capsys)


@pytest.fixture()
def foreign_bag(tmp_path):
    path = tmp_path / 'foreign.mcap'
    with rb.BagWriter(path) as bag:
        bag.write('/topic', 'std_msgs/msg/Float64', rb.float64(1.0), 1)
        bag.write('/other/angle_x', 'std_msgs/msg/Float64', rb.float64(2.0), 2)
    return path


def test_analyze_names_the_topics_a_foreign_bag_has(foreign_bag, capsys):
    assert main(['analyze', str(foreign_bag)]) == 2
    line = _one_error_line(capsys)
    assert 'missing topic(s) /angle, /controller_state' in line
    assert 'bag has: /other/angle_x, /topic' in line


def test_replay_names_the_topics_and_checks_out_first(foreign_bag, capsys, monkeypatch,
                                                      tmp_path):
    assert main(['replay', str(foreign_bag), '--controller', 'arcv']) == 2
    assert 'bag has: /other/angle_x, /topic' in _one_error_line(capsys)

    def must_not_run(*args, **kwargs):
        raise AssertionError('replay ran although its output cannot be written')

    monkeypatch.setattr(replay, 'replay_run', must_not_run)
    assert main(['replay', str(foreign_bag), '--controller', 'arcv', '--out',
                 str(tmp_path / 'no' / 'x.mcap')]) == 2
    assert 'does not exist' in _one_error_line(capsys)


def test_corrupt_message_in_a_bag_is_one_line(tmp_path, capsys):
    path = tmp_path / 'corrupt.mcap'
    good = rb.encode('sensor_msgs/msg/JointState', rb.joint_state(5, ['axis'], [0.1]))
    with rb.BagWriter(path) as bag:
        bag.write_raw('angle', 'sensor_msgs/msg/JointState', good, 5)
        bag.write_raw('angle', 'sensor_msgs/msg/JointState', b'\x7f' + good[1:], 6)
        bag.write('controller_state', 'sensor_msgs/msg/JointState',
                  rb.named_vector(5, {'yd': 0.0}), 5)
    assert main(['analyze', str(path)]) == 2
    assert 'JointState message 1: encapsulation 7f 01 is not plain CDR' in _one_error_line(
        capsys)


def test_missing_bag_is_one_line(tmp_path, capsys):
    assert main(['analyze', str(tmp_path / 'none.mcap')]) == 2
    assert 'no bag at' in _one_error_line(capsys)
