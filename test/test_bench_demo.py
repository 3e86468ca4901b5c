"""bench measures demo's closed loop by calling it: a dataclass, not subprocess JSON."""

import math
import os
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.core.errors import ConfigError, HydraulicArcError  # noqa: E402
from hydraulic_arc.tools import demo  # noqa: E402
from hydraulic_arc.tools.localhost_dds import (KEYS, lease_domains, localhost_dds,  # noqa: E402
                                              localhost_env)

DOMAIN = lease_domains(1)[0]            # claimed: no other run on this machine has it


def test_localhost_env_and_its_restore(monkeypatch):
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    env = localhost_env(DOMAIN, {'PATH': '/bin'}, PYTHONPATH='x')
    assert env == {'PATH': '/bin', 'PYTHONPATH': 'x', KEYS[0]: 'LOCALHOST', KEYS[1]: str(DOMAIN)}
    with localhost_dds(DOMAIN) as child:
        assert os.environ[KEYS[0]] == 'LOCALHOST' and os.environ[KEYS[1]] == str(DOMAIN)
        assert child[KEYS[1]] == str(DOMAIN)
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

    before = os.environ.get(KEYS[1])
    assert before != str(DOMAIN)                  # a lease is never the environment's id
    result = demo_loop('lockstep', 0.02, DOMAIN, 120.0)
    assert isinstance(result, demo.DemoResult)
    assert result.loop['steps'] == 100           # 0.02 s at 0.2 ms, one answer per sample
    assert math.isfinite(result.steps_per_s) and result.steps_per_s > 0
    assert result.metrics['steps'] == 100 and result.failed == {}
    assert result.figure('latency_us_p50') is not None
    assert os.environ.get(KEYS[1]) == before                # restored


def test_leased_domains_are_never_shared_between_processes():
    """Two processes asking for domain ids from one pool never get the same one (the
    per-id lock file), and an id comes free when its holder ends, however it ends."""
    import subprocess

    from hydraulic_arc.core.errors import HydraulicArcError
    from hydraulic_arc.tools.localhost_dds import lease_domains, release_domains

    pool = [int(d) for d in lease_domains(2)]     # two ids no other run holds now ...
    release_domains(pool)                         # ... offered again, to the child first
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys; from hydraulic_arc.tools.localhost_dds import '
         f'lease_domains; print(lease_domains(1, {pool!r})[0], flush=True); sys.stdin.read()'],
        cwd=pathlib.Path(__file__).resolve().parent.parent, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, text=True)
    try:
        theirs = int(holder.stdout.readline())
        mine = lease_domains(1, pool)
        assert mine == [d for d in pool if d != theirs]
        with pytest.raises(HydraulicArcError, match='only 0 of 1 ROS_DOMAIN_IDs free'):
            lease_domains(1, pool)                # the child's is taken, and mine is mine
    finally:
        holder.kill()                             # SIGKILL: the kernel drops its lock
        holder.wait(10)
    assert lease_domains(1, pool) == [theirs]
    release_domains(pool)


def test_a_lease_is_never_the_environments_own_domain(monkeypatch):
    from hydraulic_arc.tools.localhost_dds import lease_domains, release_domains

    monkeypatch.setenv('ROS_DOMAIN_ID', '201')
    got = lease_domains(1, pool=[201, 202])
    try:
        assert got == [202]
    finally:
        release_domains(got)
    with pytest.raises(HydraulicArcError, match='ROS_DOMAIN_IDs free'):
        lease_domains(1, pool=[201])
