"""ROS tests of recorder_node on localhost DDS (skipped without rclpy).

Each test has its own ROS_DOMAIN_ID (``DOMAINS``, claimed by ``lease_domains``) and localhost-only discovery; every child
process runs in its own process group, killed when the test ends (``procs`` fixture).
"""

import pathlib
import signal
import sys
import time

import pytest

pytest.importorskip('rclpy')

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from ros_helpers import Processes, lease_domains, raw_round_trip  # noqa: E402
from test_recording import short_run  # noqa: E402

from hydraulic_arc.tools import analysis
from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
ALL_TOPICS = "['angle','velocity','load_pressure','valve_command','controller_state'," \
             "'/diagnostics','/clock']"
#: How long the recorder may take to write what was published at full speed (s). It
#: drains ~19k msg/s alone on the 2-core dev machine (60,016 messages: ~3 s); generous
#: for a loaded machine, and the wait ends as soon as the counts are reached.
RECORD_TIMEOUT_S = 90.0
DOMAINS = lease_domains(6)              # claimed: no other run on this machine has them


@pytest.fixture
def procs(tmp_path):
    """Return ``procs(domain) -> Processes``; every process group started is killed at the end."""
    started = []

    def make(domain):
        group = Processes(tmp_path, domain)
        started.append(group)
        return group

    yield make
    for group in started:
        group.close()


def _start_recorder(group, folder, name, *extra):
    return group.start('recorder', [
        '-m', 'hydraulic_arc.nodes.recorder_node', '--ros-args',
        '-p', f'output_dir:={folder}', '-p', f'file_name:={name}',
        '-p', f'topics:={ALL_TOPICS}', *extra])


def _publish_until_recorded(group, bag):
    """Publish the bag; return once the recorder's /diagnostics counts have it all."""
    pub = group.start('publisher', [str(ROOT / 'test' / 'bag_publisher.py'), str(bag),
                                    '--until-recorded', str(RECORD_TIMEOUT_S),
                                    '--linger', '0'])
    code, out = group.wait(pub, RECORD_TIMEOUT_S + 90.0)
    assert code == 0, out


@pytest.fixture(scope='module')
def lockstep_bag(tmp_path_factory):
    result, setup = short_run('sine_dist', 'arcv', duration_s=2.0)  # 10,000 samples at 5 kHz
    path = tmp_path_factory.mktemp('src') / 'lockstep.mcap'
    recording.write_simulation_bag(path, result, setup)
    return path, result


def test_lockstep_5khz_every_sample_recorded_byte_identical(lockstep_bag, tmp_path, procs):
    src, result = lockstep_bag
    group = procs(DOMAINS[0])
    rec = _start_recorder(group, tmp_path, 'live.mcap')
    _publish_until_recorded(group, src)
    code, out = group.stop(rec, signal.SIGINT)
    assert code == 0, out
    assert 'closed' in out and '(dropped 0)' in out
    live = analysis.load_raw(tmp_path / 'live.mcap')
    offline = analysis.load_raw(src)
    n = result.t.size
    for topic, _ in recording.SAMPLE_TOPICS:
        name = rb.resolve_topic(topic)
        # Every sample, in order, with the very bytes the offline path wrote.
        assert live[name].data == offline[name].data, name
        assert len(live[name].data) == n
        assert 'reliable' in live[name].qos_yaml and live[name].type_hash.startswith('RIHS01')
    run = analysis.load_run(tmp_path / 'live.mcap')
    assert run.samples_dropped == {'angle': 0, 'controller_state': 0}
    assert run.stamps_ns.size == n


def test_sigkill_leaves_complete_chunks_readable(lockstep_bag, tmp_path, procs):
    src, result = lockstep_bag
    group = procs(DOMAINS[1])
    rec = _start_recorder(group, tmp_path, 'killed.mcap', '-p', 'chunk_size:=65536')
    _publish_until_recorded(group, src)  # every message is in the writer now
    code, _ = group.stop(rec, signal.SIGKILL)
    assert code == -signal.SIGKILL
    with pytest.warns(rb.TruncatedBagWarning):
        raw = analysis.load_raw(tmp_path / 'killed.mcap')
    angles = raw['/angle'].data
    # At most one 64 KiB chunk (~90 samples of all topics) is lost, the rest is intact.
    assert result.t.size - 200 <= len(angles) <= result.t.size
    assert angles == analysis.load_raw(src)['/angle'].data[:len(angles)]
    # And here none: the recorder ends its open chunk before it publishes the counts that
    # the publisher waited for, so every message counted was in the file when it was killed
    # (issue 16.3: the counts once ran ahead of the file by one chunk, 482 /angle messages).
    # Every topic: the open chunk holds whichever topics were taken last.
    for topic, _ in recording.SAMPLE_TOPICS:
        name = rb.resolve_topic(topic)
        assert len(raw[name].data) == result.t.size, name


def test_unwritable_folder_fails_at_start_with_one_line(tmp_path, procs):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    group = procs(DOMAINS[2])
    rec = _start_recorder(group, blocker, 'x.mcap')
    code, out = group.wait(rec, 30.0)
    assert code == 1, out
    errors = [line for line in out.splitlines() if 'error' in line]
    assert len(errors) == 1 and 'not a folder' in errors[0]


def test_live_messages_are_cdr_identical_to_offline_encoder():
    """What a raw subscription receives for messages built as the nodes build them."""
    import array

    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from hydraulic_arc.nodes.common import ns_to_stamp
    from hydraulic_arc.nodes.controller_node import STATE_NAMES

    ns = 123 * 10 ** 9 + 456_800_000
    values = [0.1 * i - 0.7 for i in range(len(STATE_NAMES))]
    angle = JointState(name=['axis'], position=[0.25])
    angle.header.stamp = ns_to_stamp(ns)
    vel = JointState(name=['axis'], velocity=[-1.5])
    vel.header.stamp = ns_to_stamp(ns)
    pressure = FluidPressure(fluid_pressure=-2.5e6)
    pressure.header.stamp = ns_to_stamp(ns)
    state = JointState(name=STATE_NAMES, position=array.array('d', values))
    state.header.stamp = ns_to_stamp(ns)
    msgs = [Clock(clock=ns_to_stamp(ns)), angle, vel, pressure, Float64(data=3.75), state]
    names = list(recording.CONTROLLER_STATE_NAMES)
    ours = [recording.clock_template().pack([ns])[0],
            recording.joint_state_template(['axis'], n_position=1).pack(
                [ns], position=[0.25])[0],
            recording.joint_state_template(['axis'], n_velocity=1).pack(
                [ns], velocity=[-1.5])[0],
            recording.fluid_pressure_template().pack([ns], fluid_pressure=[-2.5e6],
                                                     variance=[0.0])[0],
            recording.float64_template().pack(data=[3.75])[0],
            recording.joint_state_template(names, n_position=len(names)).pack(
                [ns], position=[values])[0]]
    # Localhost discovery on a domain of its own (DOMAINS[3]), in a private rclpy context.
    assert raw_round_trip(msgs, DOMAINS[3], 'cdr_identity') == ours


def test_take_queued_falls_back_to_the_executor_without_the_internal_call(monkeypatch):
    from hydraulic_arc.nodes import recorder_node

    class OtherRclpySubscription:
        msg_type, raw, handle = object, True, object()  # a handle without take_message

    monkeypatch.setattr(recorder_node, '_take_works', True)
    assert list(recorder_node.take_queued(OtherRclpySubscription())) == []
    # Not tried again: the executor's public path delivers every message from then on.
    assert recorder_node._take_works is False


def test_a_write_that_fails_mid_run_stops_the_recorder_and_keeps_what_was_written(tmp_path):
    # The data thread writes; a write error there (a full disk) must stop the node with the
    # error (the executor raises it within its 0.2 s timer), never leave it running without
    # recording, and what was written before is in the file.
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64

    from ros_helpers import ros_domain
    from hydraulic_arc.nodes import recorder_node

    with ros_domain(DOMAINS[5]):
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            rec = recorder_node.RecorderNode(context=context, parameter_overrides=[
                Parameter('output_dir', value=str(tmp_path)),
                Parameter('file_name', value='cut.mcap'),
                Parameter('topics', value=['valve_command']),
                Parameter('controller_node', value='')])
            write = rec.bag.write_raw
            written = []

            def write_until_full(*args, **kwargs):
                if len(written) == 50:
                    raise rb.BagError('disk full (the test)')
                write(*args, **kwargs)
                written.append(args[0])
            rec.bag.write_raw = write_until_full
            source = Node('source', context=context)
            pub = source.create_publisher(Float64, 'valve_command', 1000)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(rec)
            executor.add_node(source)
            deadline = time.monotonic() + 30.0
            with pytest.raises(recorder_node.RecorderError, match='disk full'):
                while time.monotonic() < deadline:
                    pub.publish(Float64(data=1.0))
                    executor.spin_once(timeout_sec=0.002)
            assert len(written) == 50 and rec._take.failed
            rec.close()
            executor.shutdown()
            source.destroy_node()
            rec.destroy_node()
        finally:
            rclpy.shutdown(context=context)
    assert rb.bag_topics(tmp_path / 'cut.mcap')['/valve_command'][1] == 50


def test_demo_records_a_live_lockstep_run_that_replay_reproduces(tmp_path):
    # The real nodes in lock-step, recorded by recorder_node: every sample is in the bag,
    # and re-running the same controller over the recorded sensors gives the very same
    # command, bit for bit.
    import json
    import os
    import subprocess

    bag = tmp_path / 'demo.mcap'
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(DOMAINS[4]))
    proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'demo', '--scenario',
                           'sine_dist', '--controller', 'arcv', '--duration', '0.3',
                           '--record', str(bag), '--json'], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads(proc.stdout)
    assert metrics['bag'] == str(bag)
    topics = rb.bag_topics(bag)
    for topic in ('/angle', '/velocity', '/load_pressure', '/controller_state'):
        assert topics[topic][1] == 1500, topic
    run = analysis.load_run(bag)
    assert analysis.run_metrics(run)['samples_dropped'] == {'angle': 0, 'controller_state': 0}
    out = tmp_path / 'replayed.mcap'
    proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', 'replay', str(bag),
                           '--controller', 'arcv', '--out', str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert 'command_max_abs_difference_v   0.0' in proc.stdout
