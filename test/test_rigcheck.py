"""The rigcheck verb end to end on localhost DDS (skipped without rclpy): a short run at 500 Hz.

The run's aims may fail on a loaded machine (it is a measuring tool); what must hold is that
it runs, measures, and that what it reports agrees with its bag read back independently
(mcap_ros2's decoder, not the package's CDR reader) and with the recorder's own count.
ROS_DOMAIN_ID 231 (170-189 are used by other rig tests), localhost discovery.
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip('rclpy')

from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.core.axis import STATE_NAMES  # noqa: E402
from hydraulic_arc.core.safety import fault_names  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
RATE_HZ, DURATION_S = 500.0, 5.0


@pytest.fixture(scope='module')
def rigcheck_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('rigcheck')
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='231',
               PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'rigcheck', '--rate',
                           str(RATE_HZ), '--duration', str(DURATION_S), '--out', str(out),
                           '--json'], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    # 0: every aim held; 1: measured, an aim failed (a loaded machine can do that).
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    return json.loads(proc.stdout), out, proc.returncode


def test_rigcheck_report_agrees_with_its_bag(rigcheck_run):
    report, out, code = rigcheck_run
    assert code == (0 if all(report['aims'].values()) else 1)
    bag = pathlib.Path(report['bag'])
    assert bag.parent == out and bag.is_file()
    s = report['samples']
    # The driver cannot publish more than one sample per period (+ the one at its start);
    # a loaded machine can make it publish fewer (its timer catches up whole samples), but
    # not under half in 5 s.
    assert 0.5 * RATE_HZ * DURATION_S <= s['published'] <= RATE_HZ * DURATION_S + 1
    assert s['answered'] + s['skipped'] == s['published']
    assert 0 <= s['answered'] <= s['recorded'] <= s['published']

    joints, states, publish_ns = [], [], []
    for topic, _, msg in rb.read_bag(bag, ['/axis/joint_states', '/axis/controller_state']):
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        (joints if topic == '/axis/joint_states' else states).append(
            (stamp, list(msg.position)))
    publish_ns = [m.publish_time for _, c, m in rb.read_bag_raw(
        bag, {'/axis/controller_state'}.__contains__)]
    assert len(joints) == s['recorded']
    # The recorder's own count (its closing line) is what the report and the bag say.
    assert f"/axis/joint_states {s['recorded']} " in report['recorder_line']
    r = report['recorder']['/axis/joint_states']
    assert r['recorded'] == s['recorded'] and r['dropped'] == s['published'] - s['recorded']

    # Answers: the first controller_state per recorded sample stamp.
    sample_stamps = {stamp for stamp, _ in joints}
    first = {}
    for i, (stamp, _) in enumerate(states):
        if stamp in sample_stamps and stamp not in first:
            first[stamp] = i
    assert len(first) == s['answered']
    rows = sorted(first.values())
    ages = np.array([(publish_ns[i] - states[i][0]) / 1e9 for i in rows])
    if rows:
        # Same numbers from another decoder: equal to float rounding (1 ns).
        assert abs(np.percentile(ages, 50) - report['age_s']['p50']) <= 1e-9
        assert abs(ages.max() - report['age_s']['max']) <= 1e-9
    i_fault = STATE_NAMES.index('fault')
    bits = 0
    for i in rows:
        bits |= int(states[i][1][i_fault])
    assert report['faults']['bits'] == bits
    assert report['faults']['names'] == fault_names(bits)

    # CPU from /proc over the run: each process worked, none beyond the machine.
    for name, value in report['cpu_percent'].items():
        assert value is not None and 0.0 < value <= 100.0 * report['cpus'], name
    assert set(report['exit_status'].values()) <= {0}, report['exit_status']


def test_rigcheck_refuses_bad_input_with_one_line(tmp_path):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='232')
    for argv, words in ((['--rate', '0'], '--rate must lie'),
                        (['--duration', '1'], '--duration must lie'),
                        (['--out', str(tmp_path / 'missing')], 'is not a folder')):
        proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'rigcheck', *argv],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], proc.stderr


def test_rigcheck_refuses_a_domain_with_other_nodes(tmp_path):
    # Its driver must never feed somebody else's controller (a rig's on the same domain).
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID='232')
    other = subprocess.Popen([sys.executable, '-c',
                              'import rclpy, time\n'
                              'rclpy.init()\n'
                              'node = rclpy.create_node("rig_operator", namespace="/axis")\n'
                              'print("up", flush=True)\n'
                              'rclpy.spin(node)\n'], env=env, stdout=subprocess.PIPE,
                             text=True)
    try:
        assert other.stdout.readline().strip() == 'up'
        proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'rigcheck',
                               '--duration', '5', '--out', str(tmp_path), '--json'], cwd=ROOT,
                              env=env,
                              capture_output=True, text=True, timeout=120)
    finally:
        other.kill()
        other.wait()
    assert proc.returncode == 2, proc.stderr
    assert 'has nodes already (/axis/rig_operator)' in proc.stderr
    # Seen at the start (nothing started) or, on a slow machine, before the activation.
    assert 'samples' not in proc.stdout
