"""``rigcheck --hardware`` end to end on localhost DDS: a short run of the UDP drive and the
in-process loop, whose report must agree with its own trace read back independently."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip('rclpy')

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from ros_helpers import lease_domains, ros_env  # noqa: E402

from hydraulic_arc.core.axis import STATE_NAMES  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOMAIN, = lease_domains(1)


def rigcheck(*argv, timeout=300):
    return subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'rigcheck', *argv],
                          cwd=ROOT, env=ros_env(DOMAIN), capture_output=True, text=True,
                          timeout=timeout)


def test_the_hardware_report_agrees_with_its_trace(tmp_path):
    proc = rigcheck('--hardware', 'udp', '--rate', '1000', '--duration', '4', '--out',
                    str(tmp_path), '--json', '--domain-id', str(DOMAIN))
    # 0: every aim held; 1: measured, an aim failed (a loaded machine can do that).
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    loop, trace = report['loop'], report['trace']
    assert report['hardware'] == 'udp' and loop['mode'] == 'hardware'
    assert 3000 <= loop['cycles'] <= 6000, loop['cycles']
    # Read back with mcap's own ROS 2 decoder, not the package's.
    commands, states = 0, []
    with open(trace['path'], 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            if channel.topic == '/axis/valve_command':
                commands += 1
            elif channel.topic == '/axis/controller_state':
                states.append(msg.position[STATE_NAMES.index('fault')])
    assert commands == trace['valve_commands'] == trace['cycles'] >= loop['cycles']
    assert len(states) == trace['answered'] and trace['lost'] == 0
    assert report['faults']['bits'] == int(np.bitwise_or.reduce(np.array(states, int)))
    assert set(report['cpu_percent']) == {'device', 'controller', 'trace_writer'}
    assert all(v is not None and v > 0 for v in report['cpu_percent'].values())
    assert report['device']['watchdog_trips'] >= 1     # the controller's deactivate: silence
    assert set(report['aims']) == {'no_fault', 'overruns_le_0.1pct', 'trace_complete',
                                   'hold_error_le_2mrad'}
    assert report['aims']['trace_complete']


@pytest.mark.parametrize('argv, words', [
    (['--rt-cpu', '0'], '--rt-cpu 0: needs --hardware'),
    (['--hardware', 'udp', '--controller-param', 'python_gc'], 'give it as NAME:=VALUE'),
    (['--hardware', 'can'], "invalid choice: 'can'"),
])
def test_bad_hardware_input_is_refused(argv, words):
    proc = rigcheck(*argv, timeout=60)
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
