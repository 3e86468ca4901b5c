"""The relay floor's CPU accounting (no DDS: the measurement itself is bench's).

The relay, its driver and the side-by-side measurement are ``hydraulic_arc.tools.relay``
(bench runs them from an installed copy); the measurement's own command line and the
Python-path study are ``benchmarks/relay_floor.py`` in the source tree.
"""

import os
import sys
import time

import pytest

from benchmarks import relay_floor as study
from hydraulic_arc.tools import relay as relay_floor
from hydraulic_arc.tools.localhost_dds import lease_domains, release_domains


def test_process_cpu_counts_every_thread_of_the_process():
    # Burn 50 ms of this thread's CPU: the process total (schedstat, all threads) must grow
    # by at least that much, less 20 % for the clocks' different accounting granularity.
    before = relay_floor.process_cpu_ns(os.getpid())
    start = time.thread_time_ns()
    while time.thread_time_ns() - start < 50_000_000:
        pass
    grown = relay_floor.process_cpu_ns(os.getpid()) - before
    assert grown >= 40_000_000


def test_the_entry_point_names_its_commands(capsys):
    assert study.main(['nothing']) == 2
    assert 'python-path' in capsys.readouterr().out
    assert study.main(['measure', '1000', '--rt-priority']) == 2
    assert '--rt-priority needs a priority' in capsys.readouterr().err
    assert study.main(['measure', '1000', '1', '--rt-priority', '99']) == 2
    assert capsys.readouterr().err.strip() == \
        'relay floor: rt_priority must lie in 0..98, not 99'
    # The package's module has only the measurement's child roles.
    assert relay_floor.main(['measure']) == 2
    assert 'relay [--look]' in capsys.readouterr().err


def test_rounds_alternate_the_order_and_the_figures_are_the_medians(monkeypatch):
    # A fake run per call, in call order: the relay costs 100, 110, 120 µs in its rounds,
    # the controller 150, 176, 150; the rounds' ratios are 1.5, 1.6, 1.25 (median 1.5).
    costs = {'relay': iter([100.0, 110.0, 120.0]), 'controller': iter([150.0, 176.0, 150.0])}
    order = []

    def fake_run(target, rate_hz, samples, warmup_s, env, timeout_s, driver_prefix=()):
        name = 'relay' if target[-1] == 'relay' else 'controller'
        order.append(name)
        answered = 0.9 if (name, len(order)) == ('controller', 6) else 1.0
        return {'cpu_us_per_sample': next(costs[name]), 'faulted_states': 0,
                'answered_fraction': answered}

    monkeypatch.setattr(relay_floor, '_measured_run', fake_run)
    result = relay_floor.measure_relay_floor(samples=10, rounds=3)
    assert order == ['relay', 'controller', 'controller', 'relay', 'relay', 'controller']
    assert result['ratios'] == pytest.approx([1.5, 1.6, 1.25], rel=1e-12)
    assert result['ratio'] == pytest.approx(1.5, rel=1e-12)
    assert result['relay_cpu_us_per_sample'] == 110.0
    assert result['controller_cpu_us_per_sample'] == 150.0
    # One run of the three with 90 % of the answers: the figures do not count.
    assert result['valid'] is False
    with pytest.raises(relay_floor.HydraulicArcError, match='rounds must be at least 1'):
        relay_floor.measure_relay_floor(rounds=0)


def test_rt_priority_schedules_the_driver_and_both_targets_as_rigcheck_does(monkeypatch):
    # --rt-priority 70, as rigcheck runs a rig: the driver under chrt -f 70, the relay under
    # chrt -f 71 (every thread) and the controller with thread_priority 71 (its own
    # setting); where SCHED_FIFO is not permitted, one clear error before any process.
    calls = []

    def fake_run(target, rate_hz, samples, warmup_s, env, timeout_s, driver_prefix=()):
        calls.append((target, driver_prefix))
        return {'cpu_us_per_sample': 100.0, 'faulted_states': 0, 'answered_fraction': 1.0}

    monkeypatch.setattr(relay_floor, '_measured_run', fake_run)
    monkeypatch.setattr(relay_floor, 'fifo_permitted', lambda priority: priority == 71)
    result = relay_floor.measure_relay_floor(samples=10, rounds=1, rt_priority=70)
    assert result['rt_priority'] == 70 and result['valid'] is True
    (relay, relay_driver), (controller, controller_driver) = calls
    assert relay[:4] == ['chrt', '-f', '71', sys.executable]
    assert relay_floor._module(relay) == 'hydraulic_arc.tools.relay'
    assert controller[0] == sys.executable and controller[-2:] == ['-p', 'thread_priority:=71']
    assert relay_driver == controller_driver == ('chrt', '-f', '70')
    calls.clear()
    assert relay_floor.measure_relay_floor(samples=10, rounds=1)['rt_priority'] == 0
    assert [(c[0][0], c[1]) for c in calls] == [(sys.executable, ())] * 2
    assert not any('thread_priority' in word for word in calls[1][0])
    with pytest.raises(relay_floor.HydraulicArcError, match='priority 81 is not permitted'):
        relay_floor.measure_relay_floor(rounds=1, rt_priority=80)
    with pytest.raises(relay_floor.HydraulicArcError, match='must lie in 0..98'):
        relay_floor.measure_relay_floor(rounds=1, rt_priority=99)


def test_bench_rt_priority_is_checked_before_anything_runs(capsys):
    from hydraulic_arc.tools import cli

    assert cli.main(['bench', '--rt-priority', '99']) == 2
    assert '--rt-priority must lie in 0..98' in capsys.readouterr().err
    assert cli.main(['bench', '--rt-priority', '70', '--against', 'HEAD']) == 2
    assert 'not --against' in capsys.readouterr().err


def test_the_python_path_answers_every_fresh_sample_once():
    # The node in a child process, its callbacks fed fresh samples (50 µs old) directly:
    # each is answered once (the look for a backlog finds none). The only faults a
    # run may latch are those of this process being held up by a loaded machine (a sample
    # stale by then, or a hole in its own cycle): they are answered too, with 0 V.
    pytest.importorskip('rclpy')
    domain = lease_domains(1)[0]
    try:
        result = study.measure_python_path(300, domain=domain)
        alone = study.measure_python_path(300, domain=domain, publish=False)
        cold = study.measure_python_path(300, domain=domain, publish=False, sleep=True)
    finally:
        release_domains([domain])
    # With the publish calls, without them, and without them sleeping between the samples
    # (the cold path): the same answers.
    assert (result['sleep'], alone['sleep'], cold['sleep']) == (False, False, True)
    for figures in (result, alone, cold):
        assert figures['answered'] == 300, figures
        assert not figures['faulted'] or figures['reason'].startswith(
            ('sample stale', 'overrun')), figures
        # The figures are of the samples answered, ordered as percentiles are.
        assert 0.0 < figures['python_us_min'] <= figures['python_us_p5'] \
            <= figures['python_us_p50'], figures
        assert figures['python_us_per_sample'] >= figures['python_us_min'], figures


def test_the_relay_with_the_look_answers_each_sample_at_most_once():
    # relay --look (the look for a backlog of controller_node, nothing else) under the 1 kHz
    # driver over real DDS: the completing (FluidPressure) callback takes what waits, so a
    # sample is answered once at most (twice would be an answer per message, not per
    # sample), and most are.
    pytest.importorskip('rclpy')
    from hydraulic_arc.tools.localhost_dds import localhost_env
    domain = lease_domains(1)[0]
    try:
        run = relay_floor._measured_run(
            [sys.executable, '-m', 'hydraulic_arc.tools.relay', 'relay', '--look'],
            1000.0, 1000, 0.5, localhost_env(domain), 60.0)
    finally:
        release_domains([domain])
    # A command and its state travel on two topics: at each edge of the driver's counting
    # window one may be counted and the other not, so the two counts may differ slightly.
    # Answering per message instead would double the counts.
    assert run['published'] == 1000 and abs(run['commands'] - run['states']) <= 2, run
    assert max(run['commands'], run['states']) <= run['published'] + 1, run
    assert run['commands'] > 0 and run['cpu_us_per_sample'] > 0.0, run
