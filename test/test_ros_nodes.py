"""Real ROS 2 tests: the nodes as processes on localhost DDS, driven from this process.

Every test runs on ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` with domain ids this module
claimed (``lease_domains``: no other run on the machine has them), and stops every process
it starts.
"""

import json
import math
import os
import pathlib
import signal
import struct
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import (GetParameters, SetParameters,  # noqa: E402
                                SetParametersAtomically)
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ros_helpers import Spinner, fault_story, lease_domains, state_fault  # noqa: E402

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.core.controllers import INTERNALS  # noqa: E402
from hydraulic_arc.core.metrics import result_metrics  # noqa: E402
from hydraulic_arc.core.params import node_params  # noqa: E402
from hydraulic_arc.core.safety import fault_names  # noqa: E402
from hydraulic_arc.bags.wire import CdrMessage, SensorParser, parse_float64  # noqa: E402
from hydraulic_arc.nodes.common import (CONTROL_QOS, DIAGNOSTICS_QOS,  # noqa: E402
                                        STATE_QOS, ns_to_stamp, stamp_to_ns)
from hydraulic_arc.core.setup_config import load_setup  # noqa: E402
from hydraulic_arc.core.simulation import simulate  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
DOMAINS = lease_domains(7)              # this module's ids, claimed for the whole session
DOMAIN = DOMAINS[0]
FAULT = len(INTERNALS)                  # index of the fault bits in controller_state
I_E = INTERNALS.index('e')
PERIOD_NS = 200_000


def _env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
               PYTHONUNBUFFERED='1')
    return env


class Procs:
    """Child processes of one test; all are stopped at the end."""

    def __init__(self, tmp_path: pathlib.Path, domain: int) -> None:
        self.tmp_path = tmp_path
        self.env = _env(domain)
        self.procs = []

    def start(self, name: str, argv: list) -> subprocess.Popen:
        log = open(self.tmp_path / f'{name}.log', 'wb')
        proc = subprocess.Popen([sys.executable, '-m'] + argv, stdout=log,
                                stderr=subprocess.STDOUT, env=self.env, cwd=ROOT)
        self.procs.append((proc, log))
        return proc

    def stop(self) -> None:
        for proc, _ in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc, log in self.procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path, DOMAIN)
    yield p
    p.stop()


@pytest.fixture(scope='module')
def ros():
    """This process's own rclpy context and node on the module's domain."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(DOMAIN)
    rclpy.init()
    node = rclpy.create_node('test_ros_nodes')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    yield Ros(node, executor)
    node.destroy_node()
    rclpy.try_shutdown()


class Ros(Spinner):
    """Publishers, subscribers and clients of the test node, with a spin-until helper."""

    def __init__(self, node, executor) -> None:
        self.node = node
        self.executor = executor
        self.commands, self.states, self.diags = [], [], []
        node.create_subscription(Float64, 'valve_command',
                                 lambda m: self.commands.append(m.data), CONTROL_QOS)
        node.create_subscription(JointState, 'controller_state', self.states.append,
                                 STATE_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append,
                                 DIAGNOSTICS_QOS)
        self.angle = node.create_publisher(JointState, 'angle', CONTROL_QOS)
        self.velocity = node.create_publisher(JointState, 'velocity', CONTROL_QOS)
        self.pressure = node.create_publisher(FluidPressure, 'load_pressure', CONTROL_QOS)
        self.ns = 10 ** 9

    def clear(self) -> None:
        self.commands.clear()
        self.states.clear()
        self.diags.clear()

    def sample(self, theta: float, omega: float = 0.0, p_l: float = 0.0,
               wait: bool = True) -> float | None:
        """Publish one complete sample (next stamp) and return the command answering it."""
        self.ns += PERIOD_NS
        stamp = ns_to_stamp(self.ns)
        angle = JointState(name=['axis'], position=[theta])
        angle.header.stamp = stamp
        vel = JointState(name=['axis'], velocity=[omega])
        vel.header.stamp = stamp
        pres = FluidPressure(fluid_pressure=p_l)
        pres.header.stamp = stamp
        n = len(self.states)
        self.angle.publish(angle)
        self.velocity.publish(vel)
        self.pressure.publish(pres)
        if not wait:
            return None
        self.spin_until(lambda: len(self.states) > n, 5.0, 'controller_state')
        return self.states[-1].position[-2]   # 'u', the command sent with this state

    def diag(self, node: str):
        """Return the latest status of a node on /diagnostics, or None."""
        for array in reversed(self.diags):
            for status in array.status:
                if status.name.startswith(node):
                    return status
        return None

    def lifecycle(self, *transitions: int) -> None:
        for t in transitions:
            # 60 s: on a heavily loaded machine 20 s is not enough for one transition.
            assert self.change_state('/controller_node', t, 60.0), f'transition {t} refused'


def _level(status) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


# The test's stamps start in 1970, not on this host's clock: no sample-age check.
CONTROLLER = ['hydraulic_arc.nodes.controller_node', '--ros-args',
              '--params-file', str(CONFIG / 'controller.yaml'), '-p', 'autostart:=true',
              '-p', 'scenario:=sine', '-p', 'safety.sensor_timeout_s:=0.3',
              '-p', 'safety.max_sample_age_s:=0.0',
              '-p', 'safety.following_error_limit_rad:=0.05',
              '-p', 'safety.following_error_delay_s:=0.001']


@pytest.fixture(scope='module')
def controller(ros, tmp_path_factory):
    """One controller_node (autostart) that the safety tests feed with samples directly."""
    p = Procs(tmp_path_factory.mktemp('controller'), DOMAIN)
    p.start('controller_node', CONTROLLER)
    ros.spin_until(lambda: ros.diag('controller_node') is not None, 30.0, 'controller')
    yield p
    p.stop()


@pytest.fixture
def fresh(ros, controller):
    """Re-arm the controller (deactivate, activate): faults cleared, new reference."""
    ros.lifecycle(Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE)
    ros.clear()
    return ros


def _wait_diag(ros, node: str, level: int, text: str = '', keep=None) -> None:
    """Spin until ``node`` reports ``level`` with ``text`` on /diagnostics (5 s at most).

    :param keep: a sample (θ, θ̇, P_L) re-sent every 0.1 s meanwhile: /diagnostics comes at
        4 Hz, and without samples the 0.3 s sensor timeout of these tests would latch a
        second fault while the test waits.
    """
    def seen() -> bool:
        status = ros.diag(node)
        return status is not None and _level(status) == level and text in status.message

    deadline = time.monotonic() + 5.0
    while not seen():
        assert time.monotonic() < deadline, f'no {node} diagnostics {level} {text!r}'
        if keep is not None:
            ros.sample(*keep)
        ros.spin_for(0.1)


# -- wire helpers (no DDS) ----------------------------------------------------------------
@pytest.mark.parametrize('names, position, velocity, frame', [
    (['axis'], [0.25], [-1.5], ''),
    (['a', 'long_joint_name', 'c'], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], 'base_link'),
    ([], [], [7.0], 'x'),
    (['axis'], [0.5], [], 'odd'),
])
def test_parse_joint_state_reads_any_layout(names, position, velocity, frame):
    """The raw reader finds position[0] / velocity[0] behind any names and frame_id."""
    msg = JointState(name=names, position=position, velocity=velocity, effort=[9.0])
    msg.header.stamp = ns_to_stamp(12 * 10 ** 9 + 345)
    msg.header.frame_id = frame
    # serialize_message may leave padding uninitialised; the numbers are what is read.
    data = bytes(serialize_message(msg))
    parser = SensorParser()
    for array, values in ((0, position), (1, velocity)):
        ns, value = parser.joint_array(data, array)
        assert ns == 12 * 10 ** 9 + 345
        if values:
            assert value == values[0]          # exact: the same eight bytes
        else:
            assert math.isnan(value)           # empty: the sample is implausible
    assert parser.joint_array(data[:10], 0) is None


def test_parse_fluid_pressure_and_float64():
    msg = FluidPressure(fluid_pressure=-2.5e6, variance=3.0)
    msg.header.stamp = ns_to_stamp(7 * 10 ** 9 + 1)
    msg.header.frame_id = 'p'
    assert SensorParser().fluid_pressure(bytes(serialize_message(msg))) == (7 * 10 ** 9 + 1,
                                                                             -2.5e6)
    assert parse_float64(bytes(serialize_message(Float64(data=-3.25)))) == -3.25
    assert parse_float64(b'\x00\x01') is None


def test_pre_serialised_messages_decode_as_the_normal_ones():
    """What the nodes publish as bytes is the message a normal publisher would send."""
    stamp = 3 * 10 ** 9 + 200_000
    angle = CdrMessage(recording.joint_state_template(['axis'], n_position=1), 'position')
    msg = deserialize_message(angle.pack(stamp, 0.125), JointState)
    assert (stamp_to_ns(msg.header.stamp), list(msg.name), list(msg.position),
            list(msg.velocity)) == (stamp, ['axis'], [0.125], [])
    names = [f'n{i}' for i in range(20)]
    state = CdrMessage(recording.joint_state_template(names, n_position=20), 'position')
    values = [0.5 * i for i in range(20)]
    msg = deserialize_message(state.pack_doubles(stamp, struct.pack('<20d', *values)),
                              JointState)
    assert list(msg.name) == names and list(msg.position) == values
    with pytest.raises(ValueError):
        state.pack_doubles(stamp, b'\x00' * 8)
    command = CdrMessage(recording.float64_template(), 'data')
    assert deserialize_message(command.pack(0, -9.5), Float64).data == -9.5
    clock = CdrMessage(recording.clock_template())
    assert stamp_to_ns(deserialize_message(clock.pack(stamp), Clock).clock) == stamp


# -- closed loop ------------------------------------------------------------------------
def _demo(tmp_path, *args: str, domain: int, config_dir: pathlib.Path | None = None) -> dict:
    """Run the demo without its recorder (test_recorder_node covers the recorded demo)."""
    env = _env(domain)
    if config_dir is not None:
        env['HYDRAULIC_ARC_CONFIG_DIR'] = str(config_dir)
    out = subprocess.run([sys.executable, '-m', 'hydraulic_arc.tools.demo', '--json',
                          '--no-record',
                          '--domain-id', str(domain), *args], capture_output=True,
                         text=True, timeout=120, cwd=ROOT, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_lockstep_equals_simulate(tmp_path):
    """0.5 s of sine_dist with ARC(v) through two processes equals simulate to 1e-9."""
    metrics = _demo(tmp_path, '--scenario', 'sine_dist', '--controller', 'arcv',
                    '--duration', '0.5', '--compare', domain=DOMAINS[1])
    setup = load_setup('sine_dist', 'arcv')
    ref = result_metrics(simulate(setup.scenario.replace(duration_s=0.5), setup.controller,
                                  setup.plant, setup.sensor, 'sine_dist'),
                         setup.controller.command_limit_v)
    assert metrics['equals_simulate'] is True
    assert metrics['steps'] == ref['steps'] == 2500
    for key in ('max_abs_error_rad', 'rms_error_rad', 'max_abs_command_v',
                'T_estimate_rms_error_nm', 'estimate_in_bounds_fraction'):
        assert metrics[key] == pytest.approx(ref[key], rel=1e-9, abs=0.0), key
    for key in ('J', 'B', 'T'):
        assert metrics['estimates_final'][key] == pytest.approx(
            ref['estimates_final'][key], rel=1e-9, abs=0.0)
    # It tracks: sub-milliradian error under the 800 N·m disturbance (simulate: 0.97 mrad).
    assert metrics['max_abs_error_rad'] < 2e-3
    assert metrics['loop']['steps_per_s'] > 50


def test_lockstep_p2p_with_its_reference_in_chunks_equals_simulate(tmp_path):
    """The p2p move (from 1 s) at 1 ms: the node evaluates its reference a chunk at a time
    (core.simulation.ReferenceTable), simulate the whole table; they agree to 1e-9."""
    from hydraulic_arc.tools import demo
    metrics = _demo(tmp_path, '--scenario', 'p2p', '--controller', 'arcv', '--duration', '1.6',
                    '--period', '0.001', '--compare', domain=DOMAINS[1])
    setup = demo._setup(demo.demo_options(scenario='p2p', controller='arcv', duration=1.6,
                                          period=0.001))     # the demo's own set-up
    ref = result_metrics(simulate(setup.scenario, setup.controller,
                                  setup.plant, setup.sensor, 'p2p'),
                         setup.controller.command_limit_v)
    assert metrics['equals_simulate'] is True and metrics['steps'] == ref['steps'] == 1600
    for key in ('max_abs_error_rad', 'rms_error_rad', 'max_abs_command_v'):
        assert metrics[key] == pytest.approx(ref[key], rel=1e-9, abs=0.0), key
    assert metrics['max_abs_command_v'] > 0.5          # the move was under way by 1.6 s


def test_lockstep_excite_valve_sends_simulates_prbs(tmp_path):
    """The open-loop excite_valve through the nodes (reference_mode scenario): the commands
    the controller node sent are simulate's to 1e-12 V, and the metrics agree (1e-9)."""
    saved = tmp_path / 'excite_valve.npz'
    metrics = _demo(tmp_path, '--scenario', 'excite_valve', '--controller', 'pid',
                    '--duration', '1.0', '--compare', '--save', str(saved), domain=DOMAINS[1])
    assert metrics['equals_simulate'] is True and metrics['controller'] == 'open_loop'
    setup = load_setup('excite_valve', 'pid')
    run = simulate(setup.scenario.replace(duration_s=1.0), setup.controller, setup.plant,
                   setup.sensor, 'excite_valve')
    u_sim = run.internals[:, INTERNALS.index('u')]
    u_node = np.load(saved)['internals'][:, INTERNALS.index('u')]
    assert u_node.shape == u_sim.shape == (5000,)
    np.testing.assert_allclose(u_node, u_sim, rtol=0.0, atol=1e-12)
    assert np.count_nonzero(u_node) == 2500              # 0 V at rest, then the ±0.3 V PRBS
    assert metrics['faulted_samples'] == 0


def test_lockstep_equals_simulate_with_noise_and_quantisation(tmp_path):
    """With sensor noise and an encoder quantum the node starts (23) from the measured
    first sample; simulate does the same, so the two still agree (to 1e-9)."""
    import shutil

    import yaml

    from hydraulic_arc.core.params import node_section

    config = tmp_path / 'config'
    shutil.copytree(ROOT / 'config', config)
    path = config / 'actuator_sim.yaml'
    data = yaml.safe_load(path.read_text())
    sensor = node_section(data, 'actuator_sim_node')['sensor']
    sensor.update(encoder_resolution_rad=1e-5, angle_noise_std_rad=2e-5,
                  velocity_noise_std_rad_s=1e-3, pressure_noise_std_pa=2e4, noise_seed=11)
    path.write_text(yaml.safe_dump(data))
    saved = tmp_path / 'state.npz'
    metrics = _demo(tmp_path, '--scenario', 'sine_dist', '--controller', 'arcv',
                    '--duration', '0.3', '--save', str(saved), domain=DOMAINS[6],
                    config_dir=config)
    setup = load_setup('sine_dist', 'arcv', config_dir=config)
    assert setup.sensor.angle_noise_std_rad == 2e-5          # the edited file was read
    result = simulate(setup.scenario.replace(duration_s=0.3), setup.controller, setup.plant,
                      setup.sensor, 'sine_dist')
    # The noisy, quantised first sample moved the reference's start off the true θ(0) = 0.
    assert result.signal('yd')[0] == result.measured[0, 0] != 0.0
    # The demo sees only the measured angle, so its error figures are not simulate's (true
    # error); what it must reproduce is every internal of every sample: reference, error
    # seen by the law, estimates, band and command.
    data = np.load(saved)
    assert metrics['steps'] == 1500 and data['internals'].shape == result.internals.shape
    np.testing.assert_array_equal(data['k'], np.arange(1500))
    np.testing.assert_allclose(data['internals'], result.internals, rtol=1e-9, atol=1e-300)


def test_composed_lockstep_equals_simulate(tmp_path):
    """The same run with both nodes in one process (one executor) equals simulate too."""
    metrics = _demo(tmp_path, '--scenario', 'sine_dist', '--controller', 'arcv',
                    '--duration', '0.5', '--compare', '--compose', domain=DOMAINS[2])
    assert metrics['equals_simulate'] is True
    loop = metrics['loop']
    assert loop['composed'] is True and loop['steps'] == 2500
    assert loop['child_exit_status'] == {'composed': 0}
    # The controller's own latency figures: sample complete -> command published.
    assert 0.0 < loop['latency_us_p50'] <= loop['latency_us_p99'] <= loop['latency_us_max']
    assert loop['controller_samples'] == 2500
    assert 'late_fraction' not in loop          # lock-step: stamps are simulated time


def test_realtime_demo_reports_latency_and_late_samples(tmp_path):
    metrics = _demo(tmp_path, '--mode', 'realtime', '--scenario', 'sine',
                    '--duration', '1.0', domain=DOMAINS[3])
    loop = metrics['loop']
    assert 0.0 < loop['latency_us_p50'] <= loop['latency_us_p99']
    assert 0.0 <= loop['late_fraction'] <= 1.0
    # The controller counted what the demo collected (the simulator stopped before).
    assert abs(loop['controller_samples'] - loop['steps']) <= 1


#: Faults a loaded machine can trip in a healthy real-time loop, each with the evidence it
#: leaves (the gap in the answered stamps, as a share of the parameter named): the sensor
#: stream stalled (half the timeout), the controller fell behind (skipped samples: half its
#: overrun limit), a sample delivered or processed late and the next one on time (the stamps
#: step forward by more than the steady time between them: a step of the whole window), or
#: the controller answered an old sample (its own measurement, no gap needed). Looked up by
#: name: SAMPLE_STALE and OVERRUN exist once the controller has them.
LOAD_FAULTS = {'SENSOR_TIMEOUT': ('safety.sensor_timeout_s', 0.5),
               'OVERRUN': ('safety.max_overrun_s', 0.5),
               'STAMP_IMPLAUSIBLE': ('safety.stamp_window_s', 1.0),
               'SAMPLE_STALE': (None, 0.0)}


def _load_fault_evidence(bits: int, stamps: list, first: int) -> str | None:
    """
    Return why fault ``bits`` at state ``first`` came from machine load, None where they did not.

    A stall, an overrun or a late sample shows in the stamps of the samples the controller
    answered: with 2 ms sampling, a gap of half the fault's limit (125 ms of a 250 ms
    timeout) is no jitter. A stale sample is the controller's own measurement of lateness.
    """
    from hydraulic_arc.core.safety import Fault, SafetyParams, fault_names

    params = node_params(CONFIG / 'controller.yaml', 'controller_node')
    if first == 0:
        # Faulted before the test saw an answer: the stream before it is unseen, so no gap
        # can show; the controller's own measurement of lateness (a stale sample) is then
        # the evidence for the load faults that came with it.
        other = bits & ~sum(int(getattr(Fault, n, 0)) for n in LOAD_FAULTS)
        if other or not bits & getattr(Fault, 'SAMPLE_STALE', 0):
            return None
        return (f'{fault_names(bits)}: at the first answer the test saw, with a stale sample '
                '(measured by the controller) before it')
    gaps = np.diff(stamps[:first + 1])
    at = int(np.argmax(gaps))
    why = []
    for name, (limit_key, share) in LOAD_FAULTS.items():
        bit = getattr(Fault, name, 0)
        if not bits & bit:
            continue
        if limit_key is None:
            why.append(f'{name.lower()} (measured by the controller)')
            continue
        limit = params.get(limit_key, getattr(SafetyParams(), limit_key.split('.')[1]))
        if gaps[at] < share * limit:
            return None                 # such a fault on a live stream: the controller's
        why.append(f'{name.lower()} after a {gaps[at] * 1e3:.0f} ms gap in the stream at '
                   f'sample {at} ({limit_key} {limit * 1e3:g} ms)')
    other = bits & ~sum(int(getattr(Fault, n, 0)) for n in LOAD_FAULTS)
    if other:
        return None
    return f'{fault_names(bits)}: ' + '; '.join(why)


def test_realtime_tracks_and_both_nodes_report(ros, procs):
    """Real-time mode (2 ms sampling, see demo.REALTIME_PERIOD_S) tracks 0.5 sin t.

    A fault fails the test, naming its bits and when they came, unless it is one a loaded
    machine trips in a healthy loop (:data:`LOAD_FAULTS`) with the evidence of the load in
    the stream. Then the test says so (a warning), checks the fault's 0 V, and checks the
    tracking on the samples before it; with less than 1 s of them it is skipped, saying why.
    """
    period = ['-p', 'sample_period_s:=0.002']
    procs.start('sim', ['hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
                        '--params-file', str(CONFIG / 'actuator_sim.yaml'),
                        '-p', 'mode:=realtime', '-p', 'scenario:=sine',
                        '-p', 'stop_at_end:=false', '-p', 'autostart:=true',
                        '-r', '__ns:=/rt'] + period)
    procs.start('ctrl', ['hydraulic_arc.nodes.controller_node', '--ros-args',
                         '--params-file', str(CONFIG / 'controller.yaml'),
                         '-p', 'autostart:=true', '-p', 'scenario:=sine',
                         '-p', 'reference_mode:=scenario',
                         '-p', 'control.sample_period_s:=0.002',
                         '-p', 'control.accel_filter_hz:=100.0', '-r', '__ns:=/rt'])
    states = []
    ros.node.create_subscription(JointState, '/rt/controller_state', states.append,
                                 STATE_QOS)
    ros.spin_until(lambda: len(states) > 0, 40.0, 'real-time controller_state')
    ros.spin_for(2.0)
    # Both nodes report at 4 Hz; on a loaded machine the first report may come late.
    ros.spin_until(lambda: ros.diag('actuator_sim_node') is not None
                   and ros.diag('controller_node') is not None, 15.0,
                   'diagnostics from both nodes')
    stamps = np.array([s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec for s in states])
    faults = [int(s.position[FAULT]) for s in states]
    errors = np.array([abs(s.position[I_E]) for s in states])
    commands = np.array([s.position[-2] for s in states])
    story = fault_story(stamps, faults)
    faulted = [i for i, code in enumerate(faults) if code]
    end = len(states)
    if faulted:
        first = faulted[0]
        evidence = _load_fault_evidence(faults[first], stamps, first)
        log = [line for line in (procs.tmp_path / 'ctrl.log').read_text(errors='replace')
               .splitlines() if 'ERROR' in line or 'fault' in line][:3]
        assert evidence is not None, (
            f'the controller faulted in a real-time run with no load to explain it: {story}; '
            f'controller log: {log}')
        # A load fault is still a fault: 0 V from then on (latched).
        assert np.all(commands[first:] == 0.0), f'commands after the fault: {story}'
        end = first
        message = f'machine load tripped a fault after {stamps[first] - stamps[0]:.2f} s: ' \
                  f'{evidence}; tracking checked on the {first} samples before it; ' \
                  f'controller log: {log}'
        warnings.warn(message)
        if stamps[max(end - 1, 0)] - stamps[0] < 1.0:
            pytest.skip(message + ' (too few to check)')
    span = stamps[end - 1] - stamps[0]
    assert span > (1.5 if end == len(states) else 1.0)   # the plant ran near real time
    assert end / span > 100                    # at least 100 control steps per second
    worst = int(np.argmax(errors[:end]))
    gaps = np.diff(stamps[:worst + 1])
    assert errors[worst] < 0.05, (             # tracks (offline at 2 ms: 2.1 mrad)
        f'|e| {errors[worst]:.4f} rad at sample {worst} ({stamps[worst] - stamps[0]:.3f} s); '
        f'largest stamp gap before it {gaps.max() * 1e3 if gaps.size else 0.0:.1f} ms; {story}')
    sim = ros.diag('actuator_sim_node')
    ctrl = ros.diag('controller_node')
    assert _level(sim) in (0, 1), sim.message
    if end == len(states):
        assert _level(ctrl) == 0, (ctrl.message, story)


# -- safety paths -----------------------------------------------------------------------
def test_normal_sample_gives_a_command_and_no_fault(fresh):
    u = fresh.sample(0.0)
    assert math.isfinite(u) and abs(u) <= 10.0
    u = fresh.sample(-0.002)           # behind the reference: drive positive
    assert u > 0.0
    assert state_fault(fresh.states[-1], FAULT) == 0
    assert fresh.commands[-1] == u


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, 0.0, 3e7), (0.0, 50.0, 0.0)])
def test_implausible_sensor_gives_zero_latched_fault_and_reset(fresh, bad):
    fresh.sample(0.0)
    assert fresh.sample(*bad) == 0.0
    assert fresh.commands[-1] == 0.0
    assert state_fault(fresh.states[-1], FAULT) & 2
    assert fresh.sample(-0.002) == 0.0     # latched: good samples still get 0 V
    _wait_diag(fresh, 'controller_node', 2, 'implausible', keep=(-0.002,))
    assert fresh.sample(-0.002) == 0.0     # fresh and plausible: the cause is gone
    result = fresh.call(Trigger, '/controller_node/reset_fault', Trigger.Request())
    assert result.success, result.message
    assert 'estimates kept' in result.message
    fresh.sample(0.0)
    assert fresh.sample(-0.002) > 0.0       # controlling again, reference restarted


def test_reset_refused_while_the_cause_persists(fresh):
    fresh.sample(0.0)
    fresh.sample(math.inf)
    result = fresh.call(Trigger, '/controller_node/reset_fault', Trigger.Request())
    assert not result.success and 'implausible' in result.message


def test_sensor_timeout_gives_zero_and_error(fresh):
    fresh.sample(0.0)
    fresh.sample(-0.002)
    n = len(fresh.commands)
    fresh.spin_for(0.6)                          # timeout 0.3 s
    assert fresh.commands[n:] and all(u == 0.0 for u in fresh.commands[n:])
    _wait_diag(fresh, 'controller_node', 2, 'timeout')


def test_following_error_latches(fresh):
    fresh.sample(0.0)
    fresh.sample(0.0)
    for _ in range(10):                          # 0.1 rad off for 2 ms > delay 1 ms
        u = fresh.sample(0.1)
    assert u == 0.0
    assert state_fault(fresh.states[-1], FAULT) & 4
    _wait_diag(fresh, 'controller_node', 2, 'following error', keep=(0.0,))
    assert fresh.sample(0.0) == 0.0              # latched


def test_soft_limit_cuts_commands_towards_it(fresh):
    fresh.sample(3.05)                           # above the soft limit 3.0 rad
    assert fresh.sample(3.048, -0.1) == 0.0      # the law wants positive: cut
    assert state_fault(fresh.states[-1], FAULT) == 8
    _wait_diag(fresh, 'controller_node', 1, 'soft angle limit', keep=(3.048, -0.1))
    assert fresh.sample(3.052, 0.1) < 0.0        # back towards the range: allowed


def test_rejected_parameter_change_keeps_old_values(fresh):
    def value(v: float) -> ParameterValue:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)

    def get(*names):
        res = fresh.call(GetParameters, '/controller_node/get_parameters',
                         GetParameters.Request(names=list(names)))
        return [v.double_value for v in res.values]

    # Validated as a whole: a good ks1 and a J lower bound above the upper bound (40).
    bad = [Parameter(name='control.ks1', value=value(123.0)),
           Parameter(name='control.inertia_min_kgm2', value=value(50.0))]
    result = fresh.call(SetParametersAtomically, '/controller_node/set_parameters_atomically',
                        SetParametersAtomically.Request(parameters=bad)).result
    assert not result.successful and 'inertia_min_kgm2' in result.reason
    tuned_ks1 = node_params(ROOT / 'config' / 'controller.yaml',
                            'controller_node')['control.ks1']
    assert tuned_ks1 != 123.0
    assert get('control.ks1', 'control.inertia_min_kgm2') == [tuned_ks1, 20.0]
    result = fresh.call(SetParameters, '/controller_node/set_parameters',
                        SetParameters.Request(parameters=bad[1:])).results
    assert not result[0].successful and 'must be less than' in result[0].reason
    assert get('control.inertia_min_kgm2') == [20.0]
    out_of_range = SetParameters.Request(parameters=[
        Parameter(name='control.k1', value=value(-1.0))])
    result = fresh.call(SetParameters, '/controller_node/set_parameters', out_of_range)
    assert not result.results[0].successful
    assert get('control.k1') == [30.0]
    good = SetParameters.Request(parameters=[Parameter(name='control.ks1',
                                                       value=value(5000.0))])
    result = fresh.call(SetParameters, '/controller_node/set_parameters', good)
    assert result.results[0].successful
    assert get('control.ks1') == [5000.0]
    fresh.call(SetParameters, '/controller_node/set_parameters', SetParameters.Request(
        parameters=[Parameter(name='control.ks1', value=value(tuned_ks1))]))


def test_sigterm_publishes_zero_and_exits_cleanly(ros, procs):
    ros.clear()
    proc = procs.start('term', CONTROLLER + ['-r', '__node:=controller_node',
                                             '-r', '__ns:=/term'])
    commands = []
    ros.node.create_subscription(Float64, '/term/valve_command',
                                 lambda m: commands.append(m.data), CONTROL_QOS)
    pubs = [ros.node.create_publisher(t, f'/term/{name}', CONTROL_QOS) for t, name in
            ((JointState, 'angle'), (JointState, 'velocity'), (FluidPressure, 'load_pressure'))]
    ros.spin_until(lambda: all(p.get_subscription_count() for p in pubs), 30.0, 'subs')
    ros.spin_for(0.3)
    # One sample at a time: samples that arrive together get one answer (the freshest),
    # and the first answered one is the angle the reference holds.
    for i, theta in enumerate((0.0, -0.002, -0.004)):
        stamp = ns_to_stamp(10 ** 9 + i * PERIOD_NS)
        msgs = [JointState(name=['axis'], position=[theta]),
                JointState(name=['axis'], velocity=[0.1]), FluidPressure()]
        count = len(commands)
        for pub, msg in zip(pubs, msgs):
            msg.header.stamp = stamp
            pub.publish(msg)
        ros.spin_until(lambda: len(commands) > count, 10.0, f'the answer to sample {i}')
    # The 0 V of configure may come before the match; the last answer drives up.
    ros.spin_until(lambda: commands[-1] != 0.0, 10.0, 'commands')
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(10) == 0
    ros.spin_for(0.3)
    assert commands[-1] == 0.0


def test_one_joint_state_for_angle_and_velocity_with_stamp_skew(ros, procs):
    """A driver's single JointState serves angle and velocity by remapping both to it."""
    procs.start('remap', ['hydraulic_arc.nodes.controller_node', '--ros-args',
                          '--params-file', str(CONFIG / 'controller.yaml'),
                          '-p', 'autostart:=true', '-p', 'max_stamp_skew_s:=0.001',
                          '-p', 'safety.max_sample_age_s:=0.0', '-r', '__ns:=/remap', '-r', 'angle:=joint_states',
                          '-r', 'velocity:=joint_states'])
    states = []
    ros.node.create_subscription(JointState, '/remap/controller_state', states.append,
                                 STATE_QOS)
    joint = ros.node.create_publisher(JointState, '/remap/joint_states', CONTROL_QOS)
    pressure = ros.node.create_publisher(FluidPressure, '/remap/load_pressure', CONTROL_QOS)
    ros.spin_until(lambda: joint.get_subscription_count() >= 1
                   and pressure.get_subscription_count() >= 1, 30.0, 'remapped subs')
    ros.spin_for(0.3)
    # angle and velocity remapped to one topic: one subscription feeds both inputs.
    assert joint.get_subscription_count() == 1
    for i, theta in enumerate((0.0, -0.002)):
        js = JointState(name=['axis'], position=[theta], velocity=[0.0])
        js.header.stamp = ns_to_stamp(10 ** 9 + i * PERIOD_NS)
        pr = FluidPressure(fluid_pressure=0.0)
        pr.header.stamp = ns_to_stamp(10 ** 9 + i * PERIOD_NS + 300_000)   # 0.3 ms later
        joint.publish(js)
        pressure.publish(pr)
        ros.spin_until(lambda: len(states) > i, 5.0, f'state {i}')
    assert [state_fault(s, FAULT) for s in states] == [0, 0]
    # The sample time is the newest stamp; the second sample lags the reference: u > 0.
    assert states[-1].header.stamp.nanosec == PERIOD_NS + 300_000
    assert states[-1].position[-2] > 0.0
