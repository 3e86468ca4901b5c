"""The soak verb: its pure parts, and a 30 s real run.

The real run starts the simulator, the controller and the recorder as processes on
localhost DDS (a domain of this module) and lets the seeded injector abuse the controller;
it asserts the report's checks that do not depend on the machine's speed. The delays to 0 V
are measured figures of the report (docs/soak.md), not asserted here: the
machine is shared.
"""

import json
import os
import sys

import numpy as np
import pytest

from hydraulic_arc.bags import wire
from hydraulic_arc.tools import soak
from hydraulic_arc.tools.localhost_dds import lease_domains

DOMAIN = lease_domains(1)[0]            # claimed: no other run on this machine has it
#: A seed whose first round (every kind once) fits in 30 s.
SEED = 1


def test_schedule_gives_every_kind_in_the_first_round_and_repeats_with_the_seed():
    kinds = list(soak.INJECTORS)
    first = [next(soak.schedule(np.random.default_rng(seed), kinds)) for seed in range(3)]
    draws = soak.schedule(np.random.default_rng(SEED), kinds)
    round_one = [next(draws) for _ in kinds]
    assert sorted(kind for _, kind in round_one) == sorted(kinds)
    assert all(soak.GAP_S[0] <= gap <= soak.GAP_S[1] for gap, _ in round_one)
    again = soak.schedule(np.random.default_rng(SEED), kinds)
    assert [next(again) for _ in kinds] == round_one
    assert len({kind for _, kind in first}) > 1 or len({g for g, _ in first}) == 3


def test_corrupt_messages_are_rejected_by_the_wire_parsers_and_the_originals_are_not():
    cdr = soak.sensor_messages()
    # The untouched messages parse: the corruption, not the template, makes them invalid.
    assert wire.SensorParser().joint_array(cdr['angle'].pack(123, 0.5), 0) == (123, 0.5)
    assert wire.SensorParser().fluid_pressure(cdr['load_pressure'].pack(123, 1e5)) == (123, 1e5)
    rng = np.random.default_rng(7)
    variants = set()
    for _ in range(40):
        for topic, variant, data in soak.corrupt_messages(rng, cdr):
            variants.add(variant)
            parse = (wire.SensorParser().joint_array(data, 0) if topic == 'angle'
                     else wire.SensorParser().fluid_pressure(data))
            assert parse is None, (topic, variant, data.hex())
            # Padded to a multiple of 4 by a transport, it must still be invalid.
            padded = data + bytes(-len(data) % 4)
            parse = (wire.SensorParser().joint_array(padded, 0) if topic == 'angle'
                     else wire.SensorParser().fluid_pressure(padded))
            assert parse is None, (topic, variant, padded.hex())
    assert variants == {'truncated', 'huge_count', 'encapsulation_0x03', 'first_byte_0x7f'}


def test_soak_30_s_every_abuse_checked(tmp_path):
    pytest.importorskip('rclpy')
    sys.path.insert(0, os.path.dirname(__file__))
    from ros_helpers import Processes

    report_path = tmp_path / 'report.json'
    procs = Processes(tmp_path, DOMAIN)
    try:
        proc = procs.start('soak', ['-m', 'hydraulic_arc', 'soak', '--minutes', '0.5',
                                    '--seed', str(SEED), '--domain-id', str(DOMAIN),
                                    '--out', str(tmp_path / 'bag'),
                                    '--json', str(report_path)])
        code, output = procs.wait(proc, 400.0)
    finally:
        procs.close()
    assert report_path.exists(), output[-3000:]
    report = json.loads(report_path.read_text())
    checks = report['checks']
    failed = {name: c for name, c in checks.items() if not c['ok']}
    # Every kind of abuse was injected at least once with this seed.
    assert checks['every_kind_injected']['ok'], checks['every_kind_injected']
    for name in ('no_bad_output', 'detected', 'zero_v_held', 'recovered', 'bag_complete',
                 'memory_flat', 'clean_exit'):
        assert checks[name]['ok'], (name, checks[name], output[-3000:])
    # Faults no injection caused may only be those a starved machine causes by itself.
    assert checks['no_unexpected_fault']['load_faults_only'], checks['no_unexpected_fault']
    # The exit status says whether every check passed (the timed ones included).
    assert code == (0 if not failed else 1), (code, failed)
    bag = report['bag_topics']
    assert set(bag) >= {'/valve_command', '/controller_state', '/angle'}
    assert all(c['received'] > 1000 for c in bag.values()), bag


def _stall_bag(path, stop_ns, zero_after_ns, sample_period_ns=2_000_000):
    """A bag as the soak's recorder writes one around a stall: sensor samples every 2 ms up
    to ``stop_ns`` (then none), commands answering each, 0 V from ``stop_ns + zero_after_ns``."""
    from hydraulic_arc.bags import rosbag_mcap as rb

    cdr = soak.sensor_messages()
    with rb.BagWriter(path) as bag:
        t = stop_ns - 200 * sample_period_ns
        while t <= stop_ns + 800_000_000:
            if t <= stop_ns:                      # the simulator publishes until SIGSTOP
                for i, (topic, msg_type) in enumerate((
                        ('/angle', 'sensor_msgs/msg/JointState'),
                        ('/velocity', 'sensor_msgs/msg/JointState'),
                        ('/load_pressure', 'sensor_msgs/msg/FluidPressure'))):
                    bag.write_raw(topic, msg_type, cdr[topic[1:]].pack(t, 0.1),
                                  t + 10_000 * i, t + 10_000 * i)
            value = 0.0 if t >= stop_ns + zero_after_ns else 1.5
            bag.write_raw('/valve_command', 'std_msgs/msg/Float64',
                          wire.float64_template().pack(data=[value])[0],
                          t + 50_000, t + 50_000)
            t += sample_period_ns


@pytest.mark.parametrize('zero_after_ms, in_time', [(200, True), (300, False)])
def test_a_stall_is_timed_by_the_bags_publish_times(tmp_path, zero_after_ms, in_time):
    """The stall's 0 V runs from the last complete sample the simulator published to the
    first command of 0 V after which all are 0 V, by the bag's publish times; within
    sensor_timeout_s (0.25 s here) + 20 ms passes, a later one fails."""
    from hydraulic_arc.tools.soak.checks import stall_times_from_bag

    stop_ns = 1_700_000_000 * 10 ** 9
    bag = tmp_path / 'stall.mcap'
    _stall_bag(bag, stop_ns, zero_after_ms * 1_000_000)
    # SIGSTOP 1 us after the angle of the tick at stop_ns: that sample never completed, so
    # the last complete one is the tick before, complete with its load_pressure (+20 us).
    last = stop_ns - 2_000_000 + 20_000
    event = soak.Event('stall', '0.6 s', 1.0, 'sensor_timeout', limit_s=0.27,
                       time_to_zero_s=0.123, zero_in_time=True,
                       wall_stop_ns=stop_ns + 1_000, wall_restore_ns=stop_ns + 10 ** 9)
    stall_times_from_bag(bag, [event], 0.25)
    # The first 0 V is published 50 us after a tick: the delay is exact to 1 ns.
    zero_at = stop_ns + zero_after_ms * 1_000_000 + 50_000
    assert event.time_to_zero_s == pytest.approx((zero_at - last) * 1e-9, abs=1e-9)
    assert event.zero_in_time is in_time
    assert event.live_time_to_zero_s == 0.123          # the soak's own figure is kept


def test_a_fault_needs_evidence_of_load_to_count_as_a_load_fault():
    """A sensor timeout after a 300 ms gap in the answered stamps is the machine's (the soak
    says why); the same fault on a stream without a gap, or any fault outside the load
    faults, is a failure."""
    from hydraulic_arc.core.safety import Fault
    from hydraulic_arc.tools.soak.checks import EventChecks

    class Rows(EventChecks):
        def __init__(self, gap_s):
            self.node_params = {'safety.sensor_timeout_s': 0.25,
                                'control.sample_period_s': 0.002}
            stamps = [k * 2_000_000 for k in range(200)]
            stamps += [stamps[-1] + int(gap_s * 1e9) + k * 2_000_000 for k in range(10)]
            faults = [0] * 200 + [int(Fault.SENSOR_TIMEOUT)] * 10
            self.states = [(100.0 + s * 1e-9, s, 0.0, 0.0, f) for s, f in zip(stamps, faults)]

        def states_since(self, since):
            return [r for r in self.states if r[0] >= since]

    stalled, live = Rows(0.3), Rows(0.002)
    why = stalled.load_evidence(0.0, int(Fault.SENSOR_TIMEOUT))
    assert 'sensor_timeout after a 300 ms gap' in why
    assert live.load_evidence(0.0, int(Fault.SENSOR_TIMEOUT)) == ''
    assert stalled.load_evidence(0.0, int(Fault.SENSOR_TIMEOUT | Fault.SENSOR_IMPLAUSIBLE)) == ''
    event = soak.Event('unexpected', 'x', 1.0, '', detected=True, recovered=True)
    assert not event.ok                       # no evidence of load: a failure
    event.load_evidence = why
    assert event.ok


def test_a_stall_seen_late_live_is_left_to_the_bag_and_a_missed_fault_is_a_failure():
    from hydraulic_arc.tools.soak.cli import _progress_word
    # The soak's process can itself be held up by the stopped simulator: the live 0 V is
    # late, the bag's publish times decide (docs/reliability.md).
    late = soak.Event('stall', '0.50 s', 532.3, 'sensor_timeout', limit_s=0.27, detected=True,
                      time_to_zero_s=1.004, zero_in_time=False, recovered=True)
    assert not late.ok
    assert _progress_word(late) == ('0 V received 1004 ms after the stop; '
                                    'judged by the bag at the end')
    missed = soak.Event('stall', '0.50 s', 1.0, 'sensor_timeout', limit_s=0.27,
                        detected=False, recovered=True, detail='no fault')
    assert _progress_word(missed) == 'FAILED: no fault'
    assert _progress_word(soak.Event('nan', 'x', 0.0, 'sensor_implausible', detected=True,
                                     recovered=True)) == 'ok'
