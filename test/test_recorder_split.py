"""Split recordings: rosbag2's rules without ROS, then recorder_node on localhost DDS.

Without ROS: :class:`hydraulic_arc.bags.split.SplitBagWriter` splits where rosbag2's
``SequentialWriter::should_split_bagfile`` does (size at a chunk boundary, duration strictly
past the limit), writes one ``metadata.yaml`` that Jazzy's decoder (the transcription in
``test_rosbag2_jazzy``) and the independent ``rosbags`` reader accept, and reads back as one
run. With DDS: a driver at 1 kHz in its own process (``bag_publisher.py --paced``) into a
recorder with ``max_bag_duration`` 1 s, every published message in the folder exactly once.
"""

import math
import pathlib
import signal
import sys
import warnings

import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from test_rosbag2_jazzy import _decode_bag_metadata, _key  # noqa: E402

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.bags import split  # noqa: E402

NS = 1_000_000_000
F64 = 'std_msgs/msg/Float64'


def _float64(value: float) -> bytes:
    return rb.encode(F64, rb.float64(value))


def _metadata(folder: pathlib.Path) -> dict:
    """Return metadata.yaml as Jazzy's MetadataIo decodes it (raises Rejected if it would)."""
    root = yaml.compose((folder / 'metadata.yaml').read_text())
    return _decode_bag_metadata(_key(root, 'rosbag2_bagfile_information'))


def _check_rosbags(folder: pathlib.Path, counts: dict) -> None:
    """The independent reader opens the folder and finds each topic's messages once."""
    rosbags = pytest.importorskip('rosbags.rosbag2')
    seen: dict = {}
    with rosbags.Reader(folder) as reader:
        for connection, _, _ in reader.messages():
            seen[connection.topic] = seen.get(connection.topic, 0) + 1
        assert reader.message_count == sum(counts.values())
    assert seen == counts


def test_duration_split_is_rosbag2s_rule_and_metadata_lists_every_file(tmp_path):
    folder = tmp_path / 'run'
    # 1 kHz for 3.5 s; the limit is 1 s: a file ends with the last message at most 1 s
    # after its first, the next file starts with the first message more than 1 s after it.
    with split.SplitBagWriter(folder, max_bag_duration_s=1) as bag:
        bag.add_metadata(recording.METADATA_NAME, {'controller': 'arcv'})
        for i in range(3500):
            bag.write_raw('u', F64, _float64(i), 10 * NS + i * 1_000_000)
    names = sorted(p.name for p in folder.iterdir())
    assert names == ['metadata.yaml', 'run_0.mcap', 'run_1.mcap', 'run_2.mcap', 'run_3.mcap']
    info = _metadata(folder)
    assert info['version'] == 9 and info['ros_distro'] == 'jazzy'
    assert info['relative_file_paths'] == [f'run_{k}.mcap' for k in range(4)]
    # The first file holds 0 ms .. 1000 ms (1000 ms is not *more* than 1 s after 0 ms).
    assert [(f['path'], f['starting_time'], f['duration'], f['message_count'])
            for f in info['files']] == [
        ('run_0.mcap', 10 * NS, NS, 1001), ('run_1.mcap', 11 * NS + 1_000_000, NS, 1001),
        ('run_2.mcap', 12 * NS + 2_000_000, NS, 1001),
        ('run_3.mcap', 13 * NS + 3_000_000, 496_000_000, 497)]
    assert info['message_count'] == 3500 and info['starting_time'] == 10 * NS
    assert info['duration'] == 3_499_000_000
    assert [(t['name'], t['message_count']) for t in info['topics']] == [('/u', 3500)]
    # Each message once, in order, across the files; every file carries the provenance.
    values = [m.data for _, _, m in rb.read_bag(folder)]
    assert values == [float(i) for i in range(3500)]
    for k in range(4):
        assert recording.bag_metadata(folder / f'run_{k}.mcap')[
            recording.METADATA_NAME] == {'controller': 'arcv'}
    _check_rosbags(folder, {'/u': 3500})


def test_size_split_happens_at_a_chunk_boundary_and_loses_nothing(tmp_path):
    folder = tmp_path / 'sized'
    chunk = 8192
    with split.SplitBagWriter(folder, max_bag_size=20_000, chunk_size=chunk,
                              compression='none') as bag:
        for i in range(20_000):
            bag.write_raw('u', F64, _float64(i), NS + i * 1000)
    info = _metadata(folder)
    sizes = [(folder / f['path']).stat().st_size for f in info['files']]
    assert len(sizes) >= 4, sizes
    # rosbag2 splits when the file holds max_bag_size or more, checked per message; the
    # file grows a chunk at a time, so each closed file is past the limit by less than one
    # chunk plus its summary and index (an upper bound of 2 chunks, with room to spare).
    for size in sizes[:-1]:
        assert 20_000 <= size < 20_000 + 2 * chunk, sizes
    assert sum(f['message_count'] for f in info['files']) == 20_000
    stamps = [t for _, t, _ in rb.read_bag(folder)]
    assert stamps == sorted(set(stamps)) and len(stamps) == 20_000
    _check_rosbags(folder, {'/u': 20_000})


@pytest.mark.parametrize('size', [1, 1023, -1])
def test_a_size_below_the_mcap_minimum_is_refused_as_rosbag2_refuses_it(tmp_path, size):
    with pytest.raises(rb.BagError, match='minimum split size|negative'):
        split.SplitBagWriter(tmp_path / 'x', max_bag_size=size)
    assert not (tmp_path / 'x').exists()
    split.SplitBagWriter(tmp_path / 'ok', max_bag_size=split.MIN_SPLIT_SIZE).close()


def test_split_on_request_and_no_empty_file(tmp_path):
    folder = tmp_path / 'asked'
    bag = split.SplitBagWriter(folder)
    assert bag.split() == folder / 'asked_0.mcap'       # nothing written yet: no new file
    for i in range(10):
        bag.write_raw('u', F64, _float64(i), NS + i)
    assert bag.split() == folder / 'asked_1.mcap'
    for i in range(10, 15):
        bag.write_raw('u', F64, _float64(i), NS + i)
    assert bag.split() == folder / 'asked_2.mcap'
    bag.close()                                          # asked_2 never got a message
    info = _metadata(folder)
    assert [(f['path'], f['message_count']) for f in info['files']] == [
        ('asked_0.mcap', 10), ('asked_1.mcap', 5)]
    assert not (folder / 'asked_2.mcap').exists()
    _check_rosbags(folder, {'/u': 15})


def test_a_killed_split_recording_reads_in_file_order_without_metadata_yaml(tmp_path):
    folder = tmp_path / 'killed'
    bag = split.SplitBagWriter(folder, max_bag_duration_s=1)
    for i in range(12):                                   # 12 files: _10 after _9
        bag.write_raw('u', F64, _float64(i), NS + i * (NS + 1))
    bag.flush()                                           # what the recorder does each second
    # No close: the writer was killed; the last file has no summary, no metadata.yaml.
    assert not (folder / 'metadata.yaml').exists()
    assert [p.name for p in rb.bag_files(folder)] == [f'killed_{k}.mcap' for k in range(12)]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', rb.TruncatedBagWarning)
        values = [m.data for _, _, m in rb.read_bag(folder)]
    assert values == [float(i) for i in range(12)]


# ---------------------------------------------------------------------------------------------
# recorder_node on localhost DDS

rclpy = pytest.importorskip('rclpy')

from ros_helpers import Processes, lease_domains  # noqa: E402
from test_recording import short_run  # noqa: E402

from hydraulic_arc.tools import analysis  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: The sample topics of a lock-step run (no /diagnostics: the recorder's own would start
#: the recording before the driver does).
TOPICS = "['angle','velocity','load_pressure','valve_command','controller_state','/clock']"
DOMAINS = lease_domains(3)


@pytest.fixture
def procs(tmp_path):
    started = []

    def make(domain):
        group = Processes(tmp_path, domain)
        started.append(group)
        return group

    yield make
    for group in started:
        group.close()


def _source_bag(folder: pathlib.Path, duration_s: float) -> pathlib.Path:
    """A lock-step run decimated to 1 kHz (stamps 1 ms apart), without /diagnostics."""
    result, setup = short_run('sine_dist', 'arcv', duration_s=duration_s)
    path = folder / 'source_1khz.mcap'
    recording.write_simulation_bag(path, result, setup, decimate=5, diagnostics_period_s=0)
    return path


def test_a_1khz_run_split_by_duration_holds_every_message_once(tmp_path, procs):
    src = _source_bag(tmp_path, 3.5)
    published = {t: n for t, (_, n) in rb.bag_topics(src).items()}
    assert published['/angle'] == 3500
    group = procs(DOMAINS[0])
    out = tmp_path / 'out'
    out.mkdir()
    rec = group.start('recorder', [
        '-m', 'hydraulic_arc.nodes.recorder_node', '--ros-args', '-p', f'output_dir:={out}',
        '-p', 'file_name:=run', '-p', f'topics:={TOPICS}', '-p', 'max_bag_duration:=1',
        '-p', 'sample_period_s:=0.001'])
    pub = group.start('driver', [str(ROOT / 'test' / 'bag_publisher.py'), str(src), '--paced',
                                 '--until-recorded', '60', '--linger', '0'])
    code, log = group.wait(pub, 180.0)
    assert code == 0, log
    code, log = group.stop(rec, signal.SIGINT)
    assert code == 0, log
    folder = out / 'run'
    info = _metadata(folder)
    counts = {t['name']: t['message_count'] for t in info['topics']}
    assert counts == published            # every message the driver published, once
    assert sum(f['message_count'] for f in info['files']) == sum(published.values())
    # The split points are rosbag2's rule applied to the messages in the order written. The
    # recorder writes each round topic by topic, so a round reaches the file out of
    # log-time order: a file's earliest message may precede the one that opened it by up to
    # a round, a few ms when the recorder keeps up, up to DRAIN_MAX messages of a topic
    # (~0.5 s seen here at 1 kHz) on a loaded machine. Hence the 0.5 s; an exact check of
    # the rule is the in-order test above.
    starts = [f['starting_time'] for f in info['files']]
    for f in info['files']:
        assert f['duration'] <= NS + NS // 2, info['files']
    for k in range(1, len(starts)):
        assert starts[k] - starts[k - 1] > NS // 2, starts
    span_s = info['duration'] / NS
    # 3.5 s paced at 1 kHz: the publisher's pacing on a loaded machine may stretch the span;
    # the number of files is what the span gives (at least one more per second past 1 s).
    assert len(info['files']) >= math.ceil(span_s) >= 4, (span_s, info['files'])
    assert len(info['files']) <= 2 * math.ceil(span_s), (span_s, info['files'])
    assert span_s < 3.5 + 1.0, span_s
    _check_rosbags(folder, published)
    # analyze reads the folder as one run: every sample, no gap.
    run = analysis.load_run(folder)
    assert run.stamps_ns.size == 3500
    assert run.samples_dropped == {'angle': 0, 'controller_state': 0}


def test_max_bag_size_below_the_minimum_is_one_line_and_no_recording(tmp_path, procs):
    group = procs(DOMAINS[1])
    rec = group.start('recorder', [
        '-m', 'hydraulic_arc.nodes.recorder_node', '--ros-args', '-p', f'output_dir:={tmp_path}',
        '-p', 'file_name:=small', '-p', 'max_bag_size:=1000'])
    code, log = group.wait(rec, 30.0)
    assert code == 1, log
    errors = [line for line in log.splitlines() if 'error' in line]
    assert len(errors) == 1 and 'minimum split size' in errors[0] and '1024' in errors[0], log
    assert not (tmp_path / 'small').exists()


def test_split_bagfile_service_starts_the_next_file_at_a_message_boundary(tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    from ros_helpers import NodeSpinner, ros_domain
    from hydraulic_arc.nodes import recorder_node

    with ros_domain(DOMAINS[2]):
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            rec = recorder_node.RecorderNode(context=context, parameter_overrides=[
                Parameter('output_dir', value=str(tmp_path)),
                Parameter('file_name', value='asked'),
                Parameter('topics', value=['valve_command']),
                Parameter('controller_node', value='')])
            source = rclpy.create_node('source', context=context)
            pub = source.create_publisher(Float64, 'valve_command', 1000)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(rec)
            executor.add_node(source)
            spinner = NodeSpinner(source, executor)
            spinner.spin_until(lambda: pub.get_subscription_count() > 0, 20.0, 'matching')

            def publish(values):
                for v in values:
                    pub.publish(Float64(data=float(v)))
                spinner.spin_until(lambda: rec.counts['/valve_command'] >= values[-1] + 1,
                                   20.0, 'the recorder to have them')

            publish(range(0, 40))
            answer = spinner.call(Trigger, '/recorder_node/split_bagfile', Trigger.Request())
            assert answer.success and answer.message.endswith('asked_1.mcap'), answer
            publish(range(40, 100))
            rec.close()
            executor.shutdown()
            source.destroy_node()
            rec.destroy_node()
        finally:
            rclpy.shutdown(context=context)
    info = _metadata(tmp_path / 'asked')
    assert [(f['path'], f['message_count']) for f in info['files']] == [
        ('asked_0.mcap', 40), ('asked_1.mcap', 60)]
    values = [m.data for _, _, m in rb.read_bag(tmp_path / 'asked')]
    assert values == [float(v) for v in range(100)]
