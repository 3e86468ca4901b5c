"""Real DDS tests of the rig loop's real-time behaviour (issue 15, items 1 and 3).

- freshest sample only: a 200 ms SIGSTOP of the controller process while a driver with
  wall stamps keeps publishing ends in 0 V and a latched fault, never in a command computed
  from a stale sample, and the skipped samples are counted;
- a sample older than ``safety.max_sample_age_s`` latches ``sample_stale`` and gets 0 V;
  a fault reset goes through only once the samples are fresh again;
- real-time settings the system does not permit (no CAP_SYS_NICE, no memlock) are one
  warning each, saying how to permit them, and the node runs.

The driver is actuator_sim_node in real-time mode with ``stamps: wall`` (the system clock
at publication, as a fieldbus driver stamps). Every process runs on localhost DDS in a
domain of this module.
"""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64, Header  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ros_helpers import Processes, Spinner, ros_domain  # noqa: E402

from hydraulic_arc.core.axis import I_FAULT, STATE_NAMES  # noqa: E402
from hydraulic_arc.core.safety import Fault, fault_names  # noqa: E402
from hydraulic_arc.nodes.common import STATE_QOS  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
DOMAIN = 160 + os.getpid() % 30
I_U = STATE_NAMES.index('u')
NS = '/rt15'
AGE_S = 0.1
#: 2 ms (500 Hz): on the shared 2-core test machine a Python driver, the controller and
#: this test cannot all keep 1 kHz (measured: the driver's stamps came 1.5 ms apart).
PERIOD, GAINS = '0.002', 'controller_2ms.yaml'


def driver_argv() -> list:
    # Sensor noise: the held axis gets small non-zero commands, whose ages are checked.
    return ['-m', 'hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
            '--params-file', str(CONFIG / 'actuator_sim.yaml'), '-r', f'__ns:={NS}',
            '-p', 'mode:=realtime', '-p', 'stamps:=wall', '-p', 'scenario:=sine',
            '-p', 'sensor.angle_noise_std_rad:=1e-5', '-p', 'stop_at_end:=false',
            '-p', 'autostart:=true', '-p', f'sample_period_s:={PERIOD}']


def controller_args(*extra: str) -> list:
    return ['--ros-args', '--params-file', str(CONFIG / 'controller.yaml'),
            '--params-file', str(CONFIG / GAINS), '-r', f'__ns:={NS}',
            '-p', 'autostart:=true', '-p', 'reference_mode:=hold',
            '-p', f'control.sample_period_s:={PERIOD}', *extra]


class Client(Spinner):
    """The test's node: controller_state and valve_command with their DDS publish times."""

    def __init__(self) -> None:
        self.node = rclpy.create_node('test_realtime_rig')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.states = []          # (source timestamp ns, JointState)
        self.commands = []
        self.node.create_subscription(JointState, f'{NS}/controller_state', self._on_state,
                                      STATE_QOS)
        self.node.create_subscription(Float64, f'{NS}/valve_command',
                                      lambda m: self.commands.append(m.data), 100)

    def _on_state(self, msg: JointState, info) -> None:
        self.states.append((info['source_timestamp'], msg))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def rig(tmp_path):
    procs = Processes(tmp_path, DOMAIN)
    with ros_domain(DOMAIN):
        rclpy.init()
        client = Client()
        try:
            yield procs, client
        finally:
            client.close()
            rclpy.try_shutdown()
            procs.close()


def _stamp_ns(msg: JointState) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


#: The input set-ups, the driver's side and the controller's: the angle, the velocity and the
#: pressure on three topics (the simulator's), the rig's one JointState (angle and velocity
#: of joint ``vane``) as rig.launch.py starts it (``angle`` and ``velocity`` remapped to the
#: one topic), and with ``velocity_source: angle_message``.
ONE_JOINT_STATE = ['-p', 'joint_states:=true', '-p', 'joint_name:=vane']
INPUTS = {
    'topics': ([], []),
    'one_joint_state': (ONE_JOINT_STATE, ['-r', 'angle:=joint_states',
                                          '-r', 'velocity:=joint_states',
                                          '-p', 'joint_name:=vane']),
    'angle_message': (ONE_JOINT_STATE, ['-r', 'angle:=joint_states', '-p', 'joint_name:=vane',
                                        '-p', 'velocity_source:=angle_message']),
}


@pytest.mark.parametrize('inputs', list(INPUTS))
def test_a_stalled_controller_ends_in_zero_and_sample_stale_never_a_stale_command(rig, inputs):
    procs, client = rig
    driver_extra, ctrl_extra = INPUTS[inputs]
    procs.start('driver', driver_argv() + driver_extra)
    # 0.1 s instead of the default 0.02 s: on the shared 2-core test machine (load ~10)
    # the samples answered are up to ~60 ms old without any stall; those of the 200 ms
    # stall are older still.
    ctrl = procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node',
                                *controller_args('-p', f'safety.max_sample_age_s:={AGE_S}',
                                                 *ctrl_extra)])
    client.spin_until(lambda: len(client.states) > 50, 60.0, 'the controller answering')
    # A start-up on a loaded machine may trip the overrun: reset it, as on a rig, and
    # have 200 answers in a row without a fault before the stall.
    client.call(Trigger, f'{NS}/controller_node/reset_fault', Trigger.Request())

    def clean_run() -> bool:
        tail = client.states[-200:]
        return len(tail) == 200 and not any(s.position[I_FAULT] for _, s in tail)

    def faults_seen() -> str:
        codes = sorted({int(s.position[I_FAULT]) for _, s in client.states[-200:]})
        return ', '.join(fault_names(code) for code in codes)
    try:
        client.spin_until(clean_run, 30.0, '200 answers without a fault')
    except AssertionError as exc:
        # Which fault held the run off (a loaded machine's start-up, or a defect) is the
        # first thing to know from a failure here.
        raise AssertionError(f'{exc}; {len(client.states)} states, fault bits of the last '
                             f'200: {faults_seen()}') from None
    answered_before = len(client.states)
    stop_ns = time.time_ns()                   # the driver's stamps are this clock
    os.kill(ctrl.pid, signal.SIGSTOP)          # the controller process stalls 200 ms ...
    time.sleep(0.2)
    os.kill(ctrl.pid, signal.SIGCONT)          # ... while the driver kept publishing
    # After the stall the newest sample may be fresh (the driver kept publishing): then the
    # 200 ms without an answer while samples came is the overrun; if the controller got to
    # an old sample first, it is sample_stale. Either latches, and 0 V goes out.
    stall_faults = Fault.SAMPLE_STALE | Fault.OVERRUN
    client.spin_until(lambda: any(int(s.position[I_FAULT]) & stall_faults
                                  for _, s in client.states[answered_before:]),
                      20.0, 'a latched fault after the stall')
    client.spin_for(0.5)
    states = client.states
    # From the 200 clean answers on (a start-up fault before them was reset).
    first = next(i for i in range(answered_before - 200, len(states))
                 if int(states[i][1].position[I_FAULT]) & stall_faults)
    assert first >= answered_before - 5, (
        f'the fault came before the stall: answer {first} of {answered_before}, '
        f'{fault_names(int(states[first][1].position[I_FAULT]))}')
    # Latched: every answer after the fault carries it and commands 0 V; so does the valve.
    assert all(int(s.position[I_FAULT]) & stall_faults and s.position[I_U] == 0.0
               for _, s in states[first:])
    assert client.commands and client.commands[-1] == 0.0
    # No command computed from a stale sample: every answer with a non-zero command went
    # out (DDS source timestamp) at most the age limit + 30 ms after its sample's stamp
    # (30 ms: room for the loaded machine to preempt the controller between its age check
    # and its publish call); the oldest samples of the stall are 200 ms old.
    ages = [(published - _stamp_ns(s), _stamp_ns(s)) for published, s in states
            if s.position[I_U] != 0.0]
    assert len(ages) > 100, 'the controller did not command before the stall'
    late = [(age, stamp) for age, stamp in ages if age >= (AGE_S + 0.03) * 1e9]
    # One exception, and only one: the answer in progress at the SIGSTOP, checked fresh
    # and stopped before its publish call returned (a clean-clone run under two CPU hogs
    # caught one so: 201.0 ms; the window is the publish call itself, and a driver's
    # deadline QoS is what sees it). Its sample is stamped before the stop; a command from
    # a sample of the stall (stamped after the stop) is the defect this test is for.
    story = ', '.join(f'{age / 1e6:.1f} ms old, stamped {(stamp - stop_ns) / 1e6:+.1f} ms '
                      'from the stop' for age, stamp in late)
    assert len(late) <= 1 and all(stamp <= stop_ns for _, stamp in late), story
    # The backlog was drained, not answered: the samples skipped are counted.
    stats = json.loads(client.call(Trigger, f'{NS}/controller_node/loop_stats',
                                   Trigger.Request()).message)
    assert stats['skipped_samples'] + stats['missing_samples'] > 0, stats


@pytest.mark.skipif(shutil.which('setpriv') is None, reason='needs setpriv (util-linux)')
def test_real_time_settings_not_permitted_warn_once_each_and_the_node_runs(rig):
    procs, client = rig
    procs.start('driver', driver_argv())
    # Without CAP_SYS_NICE and CAP_IPC_LOCK (and the default rtprio 0 / memlock 8 MiB
    # limits), as for a rig user whose limits.conf has not been set up.
    exec_argv = ['setpriv', '--bounding-set=-sys_nice,-ipc_lock', sys.executable, '-m',
                 'hydraulic_arc.nodes.controller_node',
                 *controller_args('-p', 'thread_priority:=80', '-p', 'lock_memory:=true',
                                  '-p', 'cpu_affinity:=[0]')]
    ctrl = procs.start('ctrl', ['-c', f'import os; os.execvp("setpriv", {exec_argv!r})'])
    client.spin_until(lambda: len(client.states) > 200, 60.0, 'the controller answering')
    client.call(Trigger, f'{NS}/controller_node/reset_fault', Trigger.Request())
    log = procs.output(ctrl)
    assert log.count('thread_priority 80 not applied') == 1, log
    assert 'CAP_SYS_NICE' in log and 'limits.conf' in log
    assert log.count('lock_memory not applied') == 1 and 'memlock' in log
    # A permitted setting is applied: core 0 exists here.
    assert 'cpu_affinity [0]' in log and 'cpu_affinity not applied' not in log
    assert ctrl.poll() is None                 # it runs


def test_a_stale_sample_latches_sample_stale_zero_and_reset_needs_fresh_samples(rig):
    """Samples that reach the controller 250 ms after their stamp (a lagging driver)."""
    procs, client = rig
    # Limit 0.1 s (not the default 0.02 s): this shared machine takes up to tens of ms
    # from the test's publish to the controller's answer. The sensor timeout is longer
    # than the waits that keep the stale stamps increasing, and the stamp window wider
    # than the 250 ms jump back to fresh stamps (else that is a stamp fault).
    ctrl = procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node',
                                *controller_args('-p', f'safety.max_sample_age_s:={AGE_S}',
                                                 '-p', 'safety.sensor_timeout_s:=2.0',
                                                 '-p', 'safety.stamp_window_s:=1.0')])
    node = client.node
    pubs = [node.create_publisher(JointState, f'{NS}/angle', 100),
            node.create_publisher(JointState, f'{NS}/velocity', 100),
            node.create_publisher(FluidPressure, f'{NS}/load_pressure', 100)]
    client.spin_until(lambda: all(p.get_subscription_count() for p in pubs), 60.0,
                      'the controller subscribed')
    # Not "a command came": the one 0 V of configure is lost when it goes out before the
    # controller's writer matched our reader (a clean-clone CI run waited 60 s for it so).
    client.wait_controller_matched(states=1, commands=1)
    # A service answer: its executor spins (a sample sent before waits, and is old).
    client.call(Trigger, f'{NS}/controller_node/loop_stats', Trigger.Request())

    def publish(age_s: float, theta: float = 0.001) -> tuple:
        count = len(client.states)
        ns = time.time_ns() - int(age_s * 1e9)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        pubs[0].publish(JointState(header=Header(stamp=stamp), name=['vane'],
                                   position=[theta]))
        pubs[1].publish(JointState(header=Header(stamp=stamp), name=['vane'],
                                   velocity=[0.0]))
        pubs[2].publish(FluidPressure(header=Header(stamp=stamp), fluid_pressure=0.0))
        client.spin_until(lambda: len(client.states) > count, 10.0, 'the answer')
        client.spin_for(0.01)
        _, state = client.states[-1]
        assert _stamp_ns(state) == ns
        return int(state.position[I_FAULT]), state.position[I_U]

    stale = 0.25
    assert publish(0.0, 0.0) == (0, 0.0)      # the first sample: the reference holds it
    fault, u = publish(0.0)
    assert fault == 0 and u < 0.0             # 1 mrad above the held angle: drive back
    time.sleep(stale + 0.05)                  # so that the old stamp is still the newest
    fault, u = publish(stale)
    assert fault & Fault.SAMPLE_STALE and u == 0.0
    assert client.commands[-1] == 0.0
    publish(stale)
    reset = client.call(Trigger, f'{NS}/controller_node/reset_fault', Trigger.Request())
    assert not reset.success and 'sample stale' in reset.message
    fault, u = publish(0.0)
    assert fault & Fault.SAMPLE_STALE and u == 0.0     # latched until the reset
    reset = client.call(Trigger, f'{NS}/controller_node/reset_fault', Trigger.Request())
    assert reset.success, reset.message
    assert publish(0.0)[0] == 0
    assert ctrl.poll() is None


def test_a_backlog_is_taken_by_the_completing_callback_and_only_its_newest_sample_answered():
    # controller_node in a child process (test/drain_probe.py), its subscriptions swapped
    # for queues that count takes. Steady state: the callback whose message completes the
    # sample (the FluidPressure, sent second) looks once on each of the two subscriptions
    # (two empty takes per sample), the other does not look, and every sample is answered
    # once. After a 10 ms stall the oldest JointState's callback completes nothing and
    # looks for nothing; the oldest FluidPressure's completes the oldest sample, takes the
    # 18 waiting messages, answers only the newest sample, once, and counts the 9 complete
    # samples before it skipped. Then a message that latches a fault but completes nothing.
    from hydraulic_arc.tools.localhost_dds import release_domains
    from ros_helpers import lease_domains, ros_env
    domain = lease_domains(1)[0]
    try:
        done = subprocess.run([sys.executable, str(ROOT / 'test' / 'drain_probe.py')],
                              env=ros_env(domain), capture_output=True, text=True,
                              timeout=120)
    finally:
        release_domains([domain])
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    # A loaded machine may hold this process up past an age or overrun limit: that is
    # answered too (0 V), and the counts below stay what they are.
    assert not result['faulted'] or result['reason'].startswith(('sample stale', 'overrun')), \
        result
    assert result['steady'] == {'joint_takes': 0, 'pressure_takes': 200, 'answers': 100}
    assert result['backlog'] == {'joint_takes': 0, 'joint_answers': 0, 'pressure_takes': 20,
                                 'pressure_answers': 1, 'skipped': 9,
                                 'answered_behind_newest_ns': 0, 'left_waiting': 0}
    # A message that latches a fault on arrival (stamped 10 s back) and completes no sample:
    # its own callback sends 0 V and drops valve_enable, not the next answer (where a loaded
    # machine latched a fault before, 0 V and the enable went out then).
    arrival = result['arrival']
    if not result['faulted']:
        assert arrival['latched'].startswith('stamp implausible'), arrival
        assert arrival['commands'] == [0.0] and arrival['enables'] == [False], arrival


def _shm_segments(pid: int) -> set:
    """Fast DDS shared-memory segments mapped by a process."""
    maps = pathlib.Path(f'/proc/{pid}/maps').read_text().splitlines()
    return {line.split()[-1] for line in maps if '/dev/shm/fastrtps_' in line}


def _udp_addresses(pid: int) -> set:
    """Local IPv4 addresses (hex, as /proc/net/udp has them) of a process's UDP sockets."""
    inodes = set()
    for fd in pathlib.Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    rows = pathlib.Path(f'/proc/{pid}/net/udp').read_text().splitlines()[1:]
    return {row.split()[1].split(':')[0] for row in rows if row.split()[9] in inodes}


def test_the_controller_talks_udp_on_loopback_and_maps_no_shared_memory(rig):
    # A process stopped while it holds a Fast DDS shared-memory port lock makes every
    # writer to that port wait inside publish(), with the GIL: the soak saw the controller's
    # watchdog held up for the whole 0.5 s of a simulator stop (docs/realtime.md). Under
    # LOCALHOST the controller runs on the package's UDP-loopback profile instead.
    procs, client = rig
    driver = procs.start('driver', driver_argv())
    ctrl = procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node',
                                *controller_args()])
    client.spin_until(lambda: len(client.states) > 50, 60.0, 'the controller answering')
    assert _shm_segments(driver.pid), 'the driver (LOCALHOST, rmw defaults) maps none'
    assert _shm_segments(ctrl.pid) == set()
    addresses = _udp_addresses(ctrl.pid)
    assert addresses == {'0100007F'}, addresses          # 127.0.0.1 only
    assert 'DDS transport: UDP only, no shared memory' in procs.output(ctrl)
    # bench's relay floor (tools/relay.py) runs on the controller's transport, or its
    # ratio would count shared memory against UDP as the controller's work.
    relay = procs.start('relay', ['-m', 'hydraulic_arc.tools.relay', 'relay',
                                  '--ros-args', '-r', '__ns:=/relay15'])
    client.spin_until(lambda: ('relay_floor', '/relay15') in
                      client.node.get_node_names_and_namespaces(), 30.0, 'the relay node')
    assert _shm_segments(relay.pid) == set()
    assert _udp_addresses(relay.pid) == {'0100007F'}
