"""The soak verb (issue 12, "A long run with faults"): its pure parts, and a 30 s real run.

The real run starts the simulator, the controller and the recorder as processes on
localhost DDS (a domain of this module) and lets the seeded injector abuse the controller;
it asserts the report's checks that do not depend on the machine's speed. The delays to 0 V
are measured figures of the report (the README, "Soak test"), not asserted here: the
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
    assert wire.parse_joint_state(cdr['angle'].pack(123, 0.5), 0) == (123, 0.5)
    assert wire.parse_fluid_pressure(cdr['load_pressure'].pack(123, 1e5)) == (123, 1e5)
    rng = np.random.default_rng(7)
    variants = set()
    for _ in range(40):
        for topic, variant, data in soak.corrupt_messages(rng, cdr):
            variants.add(variant)
            parse = (wire.parse_joint_state(data, 0) if topic == 'angle'
                     else wire.parse_fluid_pressure(data))
            assert parse is None, (topic, variant, data.hex())
            # Padded to a multiple of 4 by a transport, it must still be invalid.
            padded = data + bytes(-len(data) % 4)
            parse = (wire.parse_joint_state(padded, 0) if topic == 'angle'
                     else wire.parse_fluid_pressure(padded))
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
    # Every kind of issue 12 was injected at least once with this seed.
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
