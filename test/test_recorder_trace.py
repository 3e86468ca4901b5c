"""The ring buffer, fault traces and snapshot mode: without ROS, then recorder_node on DDS.

Without ROS: the ring buffer's two bounds (time, bytes) and its memory as Python holds it
(tracemalloc) at 5 kHz on seven topics; :class:`~hydraulic_arc.bags.trace.FaultWatch` on the
controller's own ``controller_state`` layout; :class:`~hydraulic_arc.bags.trace.TraceWriter`
merging faults that come close together. On localhost DDS, in this process: a recorder with
``trace_on_fault`` fed a ``controller_state`` whose fault code latches, the trace bag it
writes, the one line when the folder has gone (and the ring buffer going on), and
``~/snapshot`` writing the last N seconds and nothing else.
"""

import pathlib
import sys
import time
import tracemalloc

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.bags.ring import MESSAGE_OVERHEAD, Record, RingBuffer  # noqa: E402
from hydraulic_arc.bags.trace import FaultWatch, TraceWriter  # noqa: E402
from hydraulic_arc.core.safety import Fault  # noqa: E402

NS = 1_000_000_000
#: A lock-step sample's topics with their CDR sizes as the nodes publish them (bytes).
SAMPLE_SIZES = {'/clock': 12, '/angle': 64, '/velocity': 64, '/load_pressure': 32,
                '/valve_command': 12, '/controller_state': 460, '/diagnostics': 300}


def _feed(ring: RingBuffer, rate_hz: float, seconds: float, round_s: float = 0.002,
          check=None) -> None:
    """Append rounds of fresh bytes objects as the data thread does (every topic at rate)."""
    period_ns = int(round(NS / rate_hz))
    per_round = int(round(round_s * rate_hz))
    t = NS
    for _ in range(int(seconds / round_s)):
        batch = []
        for _ in range(per_round):
            for topic, size in SAMPLE_SIZES.items():
                # Two int objects, as the recorder's receive and publish times are.
                batch.append(Record(topic, 'x/msg/Y', bytes(size), t, t - 1000))
            t += period_ns
        ring.append_batch(batch)
        if check is not None:
            check(ring)


def test_ring_keeps_the_last_seconds_and_its_byte_bound_at_5khz_on_every_topic():
    # Time bound: 2 s kept of 10 s fed; every message in the window, none older.
    ring = RingBuffer(2.0, 1 << 30)
    _feed(ring, 5000.0, 10.0)
    oldest, newest = ring.span()
    # A round (2 ms) goes whole: the oldest kept is within one round of 2 s back.
    assert 2.0 <= (newest - oldest) / NS <= 2.0 + 0.002 + 1e-9
    assert ring.evicted_for_bytes == 0
    # Byte bound: 4 MiB at 5 kHz on seven topics (~8.4 MB/s counted) holds ~0.5 s; the
    # bound holds after every append.
    limit = 4 << 20
    small = RingBuffer(10.0, limit)
    _feed(small, 5000.0, 3.0, check=lambda r: _assert_at_most(r.nbytes, limit))
    held = (small.span()[1] - small.span()[0]) / NS
    counted = sum(SAMPLE_SIZES.values()) + MESSAGE_OVERHEAD * len(SAMPLE_SIZES)
    assert held == pytest.approx(limit / (counted * 5000.0), rel=0.02)
    assert small.evicted_for_bytes > 0


def _assert_at_most(value, limit):
    assert value <= limit, (value, limit)


def test_ring_counted_bytes_are_the_memory_python_holds():
    # What the bound is worth: the memory the buffer keeps alive (bytes objects, records,
    # rounds), measured by tracemalloc, against what it counts. The count may exceed what
    # is held (the per-message overhead is rounded up from CPython's object sizes), never
    # fall short of it, and by at most 20 %.
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        ring = RingBuffer(3.0, 1 << 30)
        _feed(ring, 5000.0, 3.0)
        held = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert held <= ring.nbytes <= 1.2 * held, (ring.nbytes, held)


def _state_messages(codes):
    names = list(recording.CONTROLLER_STATE_NAMES)
    values = np.zeros((len(codes), len(names)))
    values[:, -1] = codes
    stamps = np.arange(1, len(codes) + 1, dtype=np.int64) * 1_000_000
    return recording.joint_state_template(names, n_position=len(names)).pack(
        stamps, position=values)


def test_fault_watch_reports_bits_when_they_latch_not_while_they_stay():
    overrun, stale = int(Fault.OVERRUN), int(Fault.SAMPLE_STALE)
    soft = int(Fault.SOFT_LIMIT)                          # not latching: no trace
    codes = [0, 0, overrun, overrun, overrun | stale, overrun | stale, 0, soft, 0, overrun]
    watch = FaultWatch()
    assert [watch.new_faults(m) for m in _state_messages(codes)] == [
        0, 0, overrun, 0, stale, 0, 0, 0, 0, overrun]
    assert watch.new_faults(b'\x00\x01\x00\x00 not a JointState') == 0


def test_faults_close_together_make_one_trace_and_later_ones_never_overlap(tmp_path):
    ring = RingBuffer(20.0, 1 << 30)
    written = []

    def write_bag(path, records, keys):
        written.append((path.name, [r.log_ns for r in records], keys))
        return len(records)

    traces = TraceWriter(ring, tmp_path, before_s=1.0, after_s=0.5, write_bag=write_bag,
                         log_info=lambda line: None, log_error=lambda line: None)
    traces.start()
    try:
        t = 10 * NS
        ms = 1_000_000
        for k in range(8000):                         # 8 s of one topic at 1 kHz
            ring.append_batch([Record('/x', 'x/msg/Y', b'', t + k * ms, t + k * ms)])
            if k == 3000:
                traces.fault(int(Fault.OVERRUN), t + k * ms)
            if k == 3300:                             # inside the first one's 0.5 s after
                traces.fault(int(Fault.SAMPLE_STALE), t + k * ms)
            if k == 4500:                             # 0.7 s after that trace ended
                traces.fault(int(Fault.FOLLOWING_ERROR), t + k * ms)
            if k % 100 == 0:
                time.sleep(0.001)                     # let the writer thread run
        deadline = time.monotonic() + 10.0
        while len(written) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        traces.stop()
    assert len(written) == 2, [w[0] for w in written]
    (name1, times1, keys1), (name2, times2, keys2) = written
    assert name1.startswith('trace_') and name1.endswith('_overrun.mcap')
    assert keys1['trace_fault'] == 'sample_stale+overrun'
    # First trace: 1 s before the first fault to 0.5 s after the second, each message once.
    assert times1[0] == t + 2000 * ms and times1[-1] == t + 3800 * ms
    assert len(times1) == 1801
    # Second: 1 s before would reach back into the first trace: it starts after its end.
    assert times2[0] == t + 3801 * ms and times2[-1] == t + 5000 * ms
    assert name2.endswith('_following_error.mcap')


# ---------------------------------------------------------------------------------------------
# recorder_node on localhost DDS, in this process

rclpy = pytest.importorskip('rclpy')

from ros_helpers import NodeSpinner, lease_domains, ros_domain  # noqa: E402

DOMAINS = lease_domains(2)


class _Rig:
    """A recorder and a source node on a private context, spun by one executor."""

    def __init__(self, context, rec, source, executor):
        self.context, self.rec, self.source, self.executor = context, rec, source, executor
        self.spinner = NodeSpinner(source, executor)


@pytest.fixture
def rig():
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from hydraulic_arc.nodes import recorder_node

    made = []

    def make(domain, **params):
        with ros_domain(domain):
            context = rclpy.Context()
            rclpy.init(context=context)
        overrides = [Parameter(k, value=v) for k, v in dict(controller_node='', **params).items()]
        rec = recorder_node.RecorderNode(context=context, parameter_overrides=overrides)
        source = rclpy.create_node('source', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(rec)
        executor.add_node(source)
        made.append(_Rig(context, rec, source, executor))
        return made[-1]

    yield make
    for r in made:
        r.rec.close()
        r.executor.shutdown()
        r.source.destroy_node()
        r.rec.destroy_node()
        rclpy.shutdown(context=r.context)


def test_a_latched_fault_writes_one_trace_and_an_unwritable_folder_is_one_line(tmp_path, rig):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from hydraulic_arc.nodes.common import ns_to_stamp

    out = tmp_path / 'bags'
    out.mkdir()
    r = rig(DOMAINS[0], output_dir=str(out), file_name='run.mcap',
            topics=['controller_state'], trace_on_fault=True, trace_before_s=0.5,
            trace_after_s=0.3)
    pub = r.source.create_publisher(JointState, 'controller_state', 1000)
    status = {}
    r.source.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: status.update({s.name: s for s in m.status}), 10)
    r.spinner.spin_until(lambda: pub.get_subscription_count() > 0, 20.0, 'matching')
    names = list(recording.CONTROLLER_STATE_NAMES)
    sent = []

    def send(code, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = JointState(name=names, position=[0.0] * (len(names) - 1) + [float(code)])
            msg.header.stamp = ns_to_stamp(time.time_ns())
            pub.publish(msg)
            sent.append(code)
            r.spinner.spin_for(0.005)              # ~150-200 Hz

    send(0, 1.0)
    send(int(Fault.OVERRUN), 0.1)
    send(int(Fault.OVERRUN | Fault.SAMPLE_STALE), 0.6)
    r.spinner.spin_until(lambda: r.rec.traces.written, 10.0, 'the trace')
    trace, = r.rec.traces.written
    assert trace.parent == out and trace.name.endswith('_overrun.mcap')
    raw = rb.read_bag_raw(trace)
    times = [m.log_time for _, _, m in raw]
    meta = recording.bag_metadata(trace)[recording.METADATA_NAME]
    fault_ns = int(meta['trace_fault_time_ns'])
    assert meta['trace_fault'] == 'sample_stale+overrun' and meta['source'] == 'recorder_node'
    # 0.5 s before the first fault, 0.3 s after the second (~0.1 s later, as it came); a
    # message every ~5 ms, so the ends are within 50 ms of the window's (a loaded machine's
    # pauses).
    events = [int(e.split(':')[0]) for e in meta['trace_faults'].split()]
    assert len(events) == 2 and events[0] == fault_ns and 0.1 <= (events[1] - fault_ns) / NS
    end_ns = int(meta['trace_end_ns'])
    assert end_ns == events[1] + 3 * NS // 10
    assert 0.45 <= (fault_ns - times[0]) / NS <= 0.5
    assert 0 <= (end_ns - times[-1]) / NS <= 0.05
    assert times == sorted(times)
    # The folder goes (a disk unmounted): the next fault's trace is one error line and in
    # /diagnostics; the ring buffer goes on.
    for path in out.iterdir():
        path.unlink()
    out.rmdir()
    send(0, 0.2)
    send(int(Fault.FOLLOWING_ERROR), 0.6)
    r.spinner.spin_until(lambda: r.rec.trace_error, 10.0, 'the trace error')
    assert 'not written' in r.rec.trace_error and 'No such file' in r.rec.trace_error
    key = 'recorder_node: bag'
    level = lambda: ord(status[key].level) if key in status else None  # noqa: E731 (a byte)
    r.spinner.spin_until(lambda: level() == 2, 5.0, 'ERROR on /diagnostics')
    assert 'not written' in status[key].message
    held_before = r.rec.ring.newest_ns
    send(0, 0.2)
    assert r.rec.ring.newest_ns > held_before


def test_snapshot_writes_the_last_n_seconds_and_nothing_else(tmp_path, rig):
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    r = rig(DOMAINS[1], output_dir=str(tmp_path), topics=['valve_command'],
            snapshot_duration_s=1.0)
    assert r.rec.bag is None
    pub = r.source.create_publisher(Float64, 'valve_command', 1000)
    r.spinner.spin_until(lambda: pub.get_subscription_count() > 0, 20.0, 'matching')
    n = 0
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        pub.publish(Float64(data=float(n)))
        n += 1
        r.spinner.spin_for(0.004)
    r.spinner.spin_until(lambda: r.rec.counts['/valve_command'] == n, 10.0, 'all received')
    assert list(tmp_path.iterdir()) == []          # nothing written before the call
    answer = r.spinner.call(Trigger, '/recorder_node/snapshot', Trigger.Request())
    assert answer.success, answer.message
    snapshot, = tmp_path.iterdir()
    assert snapshot.name.startswith('snapshot_') and answer.message.startswith(str(snapshot))
    decoded = list(rb.read_bag(snapshot))
    values = [m.data for _, _, m in decoded]
    times = [t for _, t, _ in decoded]
    # The newest second, through the newest message, without a hole: a message every
    # 4-10 ms, so the span is within 50 ms of 1 s and never more.
    assert values == [float(v) for v in range(n - len(values), n)]
    assert 0.95 <= (times[-1] - times[0]) / NS <= 1.0
    assert 50 < len(values) < n / 2                  # ~100 Hz here: 1 s of 3 s
    meta = recording.bag_metadata(snapshot)[recording.METADATA_NAME]
    assert meta['snapshot_duration_s'] == '1.0' and meta['source'] == 'recorder_node'
