"""bench measures demo's closed loop by calling it: a dataclass, not subprocess JSON."""

import math
import os
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.core.errors import ConfigError  # noqa: E402
from hydraulic_arc.tools import demo  # noqa: E402
from hydraulic_arc.tools.localhost_dds import KEYS, localhost_dds, localhost_env  # noqa: E402

DOMAIN = 77


def test_localhost_env_and_its_restore(monkeypatch):
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    env = localhost_env(DOMAIN, {'PATH': '/bin'}, PYTHONPATH='x')
    assert env == {'PATH': '/bin', 'PYTHONPATH': 'x', KEYS[0]: 'LOCALHOST', KEYS[1]: '77'}
    with localhost_dds(DOMAIN) as child:
        assert os.environ[KEYS[0]] == 'LOCALHOST' and os.environ[KEYS[1]] == '77'
        assert child[KEYS[1]] == '77'
    assert os.environ[KEYS[0]] == 'SUBNET' and KEYS[1] not in os.environ
    with pytest.raises(ValueError, match='0..232'):
        localhost_env(233)


def test_demo_options_are_the_command_line_defaults():
    args = demo.demo_options(mode='realtime', no_record=True)
    assert (args.mode, args.no_record, args.scenario, args.controller) == (
        'realtime', True, 'sine_dist', 'arcv')
    with pytest.raises(ConfigError, match="no option 'modes'"):
        demo.demo_options(modes='x')
    result = demo.DemoResult({'loop': {'steps_per_s': 10.0, 'latency_us_p99': None}},
                             {'controller_node': 0, 'actuator_sim_node': -2}, '/tmp')
    assert result.steps_per_s == 10.0 and result.figure('latency_us_p99') is None
    assert result.failed == {'actuator_sim_node': -2}


def test_bench_calls_the_demo_loop():
    """A short lock-step run through bench's call: the figures come from the dataclass."""
    pytest.importorskip('rclpy')
    from hydraulic_arc.tools.bench import demo_loop

    result = demo_loop('lockstep', 0.02, DOMAIN, 120.0)
    assert isinstance(result, demo.DemoResult)
    assert result.loop['steps'] == 100           # 0.02 s at 0.2 ms, one answer per sample
    assert math.isfinite(result.steps_per_s) and result.steps_per_s > 0
    assert result.metrics['steps'] == 100 and result.failed == {}
    assert result.figure('latency_us_p50') is not None
    assert KEYS[1] not in os.environ or os.environ[KEYS[1]] != str(DOMAIN)  # restored
