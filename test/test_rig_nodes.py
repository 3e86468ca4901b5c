"""Real ROS 2 tests of the rig path: params files under a namespace, the simulator as a driver.

Files keyed ``controller_node:`` would be silently ignored under ``/axis``; the shipped ones
are keyed ``/**``.
The nodes run as processes on localhost DDS (a domain of this module); the values are read
back through each node's GetParameters service, as ``ros2 param get`` does.
"""

import pathlib
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from ros_helpers import (NodeSpinner, Processes, fault_story, lease_domains,  # noqa: E402
                         ros_domain)

from hydraulic_arc.core.params import node_params  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
DOMAINS = lease_domains(4)              # claimed: no other run on this machine has them
DOMAIN = DOMAINS[0]


def _get(node, executor, service: str, names: list, timeout_s: float = 30.0) -> list:
    """Return the values of ``names`` from a get_parameters service (retried, see Spinner)."""
    return NodeSpinner(node, executor).call(GetParameters, service,
                                            GetParameters.Request(names=names),
                                            timeout_s).values


def test_params_files_apply_in_a_namespace_and_unknown_entries_are_named(tmp_path):
    extra = tmp_path / 'site.yaml'
    # A site file as a user writes one: a changed soft limit, a typo'd gain name, and a plant
    # value for the simulator (the same /** key reaches both nodes).
    extra.write_text('/**:\n  ros__parameters:\n    safety:\n      soft_angle_max_rad: 1.25\n'
                     '    control:\n      ks_1: 5000.0\n')
    sim_extra = tmp_path / 'plant.yaml'
    sim_extra.write_text('/**:\n  ros__parameters:\n    plant:\n      inertia_kgm2: 31.5\n')
    procs = Processes(tmp_path, DOMAIN)
    try:
        ctrl = procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node', '--ros-args',
                                    '-r', '__ns:=/axis',
                                    '--params-file', str(CONFIG / 'controller.yaml'),
                                    '--params-file', str(extra)])
        procs.start('sim', ['-m', 'hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
                            '-r', '__ns:=/axis', '-p', 'autostart:=false',
                            '--params-file', str(CONFIG / 'actuator_sim.yaml'),
                            '--params-file', str(sim_extra)])
        with ros_domain(DOMAIN):
            rclpy.init()
            try:
                node = rclpy.create_node('test_rig_nodes')
                executor = SingleThreadedExecutor()
                executor.add_node(node)
                ks1, soft, limit = _get(node, executor, '/axis/controller_node/get_parameters',
                                        ['control.ks1', 'safety.soft_angle_max_rad',
                                         'safety.soft_angle_min_rad'])
                inertia, = _get(node, executor, '/axis/actuator_sim_node/get_parameters',
                                ['plant.inertia_kgm2'])
                node.destroy_node()
            finally:
                rclpy.try_shutdown()
        # controller.yaml's tuned gain; the paper's default (400) would mean it was ignored.
        tuned = node_params(ROOT / 'config' / 'controller.yaml',
                            'controller_node')['control.ks1']
        assert tuned != 400.0 and ks1.double_value == tuned
        assert soft.double_value == 1.25 and limit.double_value == -3.0
        assert inertia.double_value == 31.5
        deadline = time.monotonic() + 10.0
        while 'control.ks_1' not in procs.output(ctrl) and time.monotonic() < deadline:
            time.sleep(0.1)
        log = procs.output(ctrl)
        warning = [line for line in log.splitlines() if 'match no parameter' in line]
        # The one entry that matches no declared parameter is named, nothing else is.
        assert len(warning) == 1 and 'control.ks_1' in warning[0], log
        assert '/axis/controller_node' in warning[0]
    finally:
        procs.close()


def test_simulator_stands_in_for_a_1khz_driver(tmp_path):
    """One JointState (joint vane), chamber pressures, skewed stamps, best effort, 1 kHz.

    Lock-step, so the run is exact: each published sample is answered with +1 V, which the
    simulator holds over the 5 plant steps (0.2 ms) of one 1 ms sample.
    """
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from hydraulic_arc.core.setup_config import load_plant, load_scenario
    from hydraulic_arc.core.simulation import ActuatorSim
    from hydraulic_arc.nodes.actuator_sim_node import chamber_pressures

    procs = Processes(tmp_path, DOMAINS[1])
    got = {'joint': [], 'load': {}, 'a': {}, 'b': {}}
    try:
        procs.start('sim', ['-m', 'hydraulic_arc.nodes.actuator_sim_node', '--ros-args',
                            '-r', '__ns:=/drv',
                            '--params-file', str(CONFIG / 'actuator_sim.yaml'),
                            '-p', 'scenario:=p2p', '-p', 'joint_states:=true',
                            '-p', 'joint_name:=vane', '-p', 'pressures:=both',
                            '-p', 'sensor_qos:=best_effort', '-p', 'publish_period_s:=0.001',
                            '-p', 'pressure_stamp_skew_s:=0.0003'])
        with ros_domain(DOMAINS[1]):
            rclpy.init()
            try:
                node = rclpy.create_node('driver_check', namespace='/drv')
                executor = SingleThreadedExecutor()
                executor.add_node(node)
                command = node.create_publisher(Float64, 'valve_command', 10)

                def on_joint(msg):
                    got['joint'].append(msg)
                    command.publish(Float64(data=1.0))

                def keep(key):
                    def store(msg):
                        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
                        got[key][stamp] = msg.fluid_pressure
                    return store

                qos = qos_profile_sensor_data
                node.create_subscription(JointState, 'joint_states', on_joint, qos)
                for key, topic in (('load', 'load_pressure'), ('a', 'pressure_a'),
                                   ('b', 'pressure_b')):
                    node.create_subscription(FluidPressure, topic, keep(key), qos)
                deadline = time.monotonic() + 60.0
                while len(got['joint']) < 40:
                    assert time.monotonic() < deadline, f"{len(got['joint'])} samples"
                    executor.spin_once(timeout_sec=0.05)
                for _ in range(20):
                    executor.spin_once(timeout_sec=0.01)
                node.destroy_node()
            finally:
                rclpy.try_shutdown()
    finally:
        procs.close()
    joints = got['joint'][:40]
    stamps = [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in joints]
    assert all(m.name == ['vane'] and len(m.position) == 1 and len(m.velocity) == 1
               for m in joints)
    # Sample stamps: exactly 1 ms apart (a resend repeats a stamp, so compare distinct ones).
    distinct = sorted(set(stamps))
    assert all(b - a == 1_000_000 for a, b in zip(distinct, distinct[1:]))
    plant, sensor = load_plant(CONFIG)
    sim = ActuatorSim(plant, load_scenario('p2p', CONFIG), sensor, 0.0002, 2)
    for k, stamp in enumerate(distinct[:30]):
        msg = next(m for m, s in zip(joints, stamps) if s == stamp)
        theta, omega, p_l = sim.measure()
        # Exactly the offline plant under the held command (same kernel, same steps).
        assert abs(msg.position[0] - theta) < 1e-12 and abs(msg.velocity[0] - omega) < 1e-9
        skewed = stamp + 300_000
        assert got['load'][skewed] == p_l
        p_a, p_b = chamber_pressures(p_l, plant.supply_pressure_pa)
        assert got['a'][skewed] == p_a and got['b'][skewed] == p_b
        # P_A − P_B reproduces P_L to rounding (1e-6 Pa of 21 MPa), both in [0, P_s].
        assert abs((got['a'][skewed] - got['b'][skewed]) - p_l) < 1e-6
        assert 0.0 <= p_b <= plant.supply_pressure_pa and 0.0 <= p_a <= plant.supply_pressure_pa
        for _ in range(5):
            sim.advance(1.0)


def test_rig_run_in_a_namespace_is_recorded_once_with_provenance_and_analyzed(tmp_path):
    """Simulated 1 kHz driver (one JointState), controller and recorder as the rig launch
    starts them in /rig: the params files apply, joint_states is recorded once with the
    input mapping, the provenance carries the controller's own values, a run-time parameter
    change is on /parameter_events, and analyze reads the bag as it is.

    Lock-step (the simulator owns /clock) so that the run equals ``simulate`` at 1 ms.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from lifecycle_msgs.msg import Transition
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from hydraulic_arc.bags import recording
    from hydraulic_arc.bags import rosbag_mcap as rb
    from hydraulic_arc.core.metrics import result_metrics
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.core.simulation import simulate
    from hydraulic_arc.tools import analysis

    duration = '0.4'
    remaps = ['-r', 'angle:=joint_states', '-r', 'velocity:=joint_states']
    common = ['--ros-args', '-r', '__ns:=/rig', '-p', 'use_sim_time:=true']
    procs = Processes(tmp_path, DOMAINS[2])
    bag = tmp_path / 'rig.mcap'
    try:
        rec = procs.start('rec', ['-m', 'hydraulic_arc.nodes.recorder_node', *common, *remaps,
                                  '-p', f'output_dir:={tmp_path}', '-p', 'file_name:=rig.mcap',
                                  '-p', 'sample_period_s:=0.001'])
        procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node', *common, *remaps,
                             '--params-file', str(CONFIG / 'controller.yaml'),
                             '--params-file', str(CONFIG / 'controller_1ms.yaml'),
                             '-p', 'scenario:=p2p', '-p', f'duration_s:={duration}',
                             # track the scenario from activation, no ramp: as simulate does
                             '-p', 'reference_mode:=scenario',
                             '-p', 'safety.command_ramp_s:=0.0',
                             # lock-step runs at the pace the shared CPUs allow
                             '-p', 'safety.sensor_timeout_s:=30.0'])
        sim = procs.start('sim', ['-m', 'hydraulic_arc.nodes.actuator_sim_node', *common,
                                  '--params-file', str(CONFIG / 'actuator_sim.yaml'),
                                  '-p', 'scenario:=p2p', '-p', f'duration_s:={duration}',
                                  '-p', 'sample_period_s:=0.001', '-p', 'autostart:=false',
                                  '-p', 'joint_states:=true', '-p', 'joint_name:=vane'])
        with ros_domain(DOMAINS[2]):
            rclpy.init()
            try:
                node = rclpy.create_node('rig_check')
                executor = SingleThreadedExecutor()
                executor.add_node(node)

                spinner = NodeSpinner(node, executor)

                def call(srv, name, request, timeout_s=60.0):
                    return spinner.call(srv, name, request, timeout_s)

                for t in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                    assert spinner.change_state('/rig/controller_node', t, 60.0), t
                # A run-time change, as a commissioning engineer makes one (same value, so
                # the run still equals simulate): it must reach the bag.
                tuned = node_params(ROOT / 'config' / 'controller.yaml',
                                    'controller_node')['control.ks1']
                value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=tuned)
                result = call(SetParameters, '/rig/controller_node/set_parameters',
                              SetParameters.Request(parameters=[
                                  Parameter(name='control.ks1', value=value)]))
                assert result.results[0].successful
                counts, controller = {}, {}

                def on_diagnostics(msg):
                    for status in msg.status:
                        if status.name.startswith('recorder_node'):
                            counts.update({kv.key: kv.value for kv in status.values})
                        elif status.name == 'controller_node: axis controller':
                            controller.update({kv.key: kv.value for kv in status.values})

                node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
                # controller_state is volatile: the recorder gets the first sample's only once
                # the controller's writer has matched it (discovery runs both ways, and on a
                # loaded machine the simulator's match can come first).
                spinner.spin_until(lambda: int(controller.get(
                    'controller_state_subscribers', 0)) >= 1, 60.0,
                    "the recorder matched by the controller's controller_state writer")
                spinner.start_simulator('/rig/actuator_sim_node', 60.0)
                # Stop the recorder only once it reports every sample written (its counts
                # on /diagnostics, each second): a loaded machine may lag behind the run.
                wanted = {'count /rig/controller_state': '400', 'count /rig/joint_states': '400'}
                deadline = time.monotonic() + 180.0
                while any(counts.get(k) != v for k, v in wanted.items()):
                    assert time.monotonic() < deadline, f'recorder counts {counts}'
                    executor.spin_once(timeout_sec=0.1)
                # The controller says what its writers matched (demo waits on it): the
                # recorder on controller_state; the simulator and the recorder on the valve.
                assert int(controller['controller_state_subscribers']) >= 1, controller
                assert int(controller['valve_command_subscribers']) >= 2, controller
                node.destroy_node()
            finally:
                rclpy.try_shutdown()
        assert 'finished' in procs.output(sim)
        code, log = procs.stop(rec)
        assert code == 0, log
    finally:
        procs.close()
    topics = rb.bag_topics(bag)
    # One driver topic for both inputs: recorded once, one message per sample.
    assert '/rig/joint_states' in topics and '/rig/velocity' not in topics
    assert '/rig/angle' not in topics
    assert topics['/rig/joint_states'][1] == topics['/rig/controller_state'][1] == 400
    info = recording.bag_metadata(bag)[recording.METADATA_NAME]
    assert analysis.bag_inputs(info)['velocity'] == '/rig/joint_states'
    assert (info['controller'], info['scenario'], info['sample_period_s']) == (
        'arcv', 'p2p', '0.001')
    control, safety = recording.controller_params_from_metadata(info)
    assert control.ks1 == tuned and safety.sensor_timeout_s == 30.0
    assert topics['/parameter_events'][1] >= 1
    # analyze reads the bag as it is, and it is the run simulate gives at 1 ms.
    run = analysis.load_run(bag)
    metrics = analysis.run_metrics(run)
    setup = load_setup('p2p', 'arcv', sample_period_s=0.001)
    ref = result_metrics(simulate(setup.scenario.replace(duration_s=0.4), setup.controller,
                                  setup.plant, setup.sensor, 'p2p'),
                         setup.controller.command_limit_v)
    assert metrics['samples_dropped'] == {'angle': 0, 'controller_state': 0}
    for key in ('max_abs_error_rad', 'rms_error_rad', 'max_abs_command_v'):
        assert metrics[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-15), key


def test_rig_holds_on_activation_then_tracks_a_target_move_at_1khz(tmp_path):
    """The rig test: the simulator as a 1 kHz driver (one JointState ``vane``, chamber
    pressures), the controller as rig.launch.py starts it (namespace, controller.yaml + the
    1 ms gains, reference_mode hold, pressure_source chambers, the command ramp on).

    Activation must not move the axis (|Δθ| < 1e-4 rad over the first 1 s of samples); a
    0.3 rad ``target_angle`` then tracks with max |e| ≤ 1 mrad (the README's aim; 0.30 mrad
    offline with ``simulate --sample-period 0.001``). Lock-step, so the shared CPUs set only
    the pace, not the result.
    """
    from lifecycle_msgs.msg import Transition
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from hydraulic_arc.core.axis import STATE_NAMES
    from hydraulic_arc.nodes.common import STATE_QOS

    i_yd, i_e, i_fault = (STATE_NAMES.index(n) for n in ('yd', 'e', 'fault'))
    remaps = ['-r', 'angle:=joint_states', '-r', 'velocity:=joint_states']
    common = ['--ros-args', '-r', '__ns:=/axis', '-p', 'use_sim_time:=true']
    procs = Processes(tmp_path, DOMAINS[3])
    try:
        procs.start('ctrl', ['-m', 'hydraulic_arc.nodes.controller_node', *common, *remaps,
                             '--params-file', str(CONFIG / 'controller.yaml'),
                             '--params-file', str(CONFIG / 'controller_1ms.yaml'),
                             '-p', 'control.sample_period_s:=0.001',
                             '-p', 'reference_mode:=hold', '-p', 'pressure_source:=chambers',
                             '-p', 'joint_name:=vane', '-p', 'velocity_source:=angle_message',
                             # lock-step runs at the pace the shared CPUs allow
                             '-p', 'safety.sensor_timeout_s:=30.0'])
        procs.start('sim', ['-m', 'hydraulic_arc.nodes.actuator_sim_node', *common,
                            '--params-file', str(CONFIG / 'actuator_sim.yaml'),
                            # Run on past duration_s: lock-step runs as fast as it can,
                            # and this test node may see the first 1,000 answers well after
                            # they were sent, on a loaded machine later than any duration
                            # the run could be given. The processes are stopped at the end
                            # of the test.
                            '-p', 'scenario:=p2p', '-p', 'duration_s:=12.0',
                            '-p', 'stop_at_end:=false',
                            '-p', 'sample_period_s:=0.001', '-p', 'autostart:=false',
                            '-p', 'joint_states:=true', '-p', 'joint_name:=vane',
                            '-p', 'pressures:=chambers'])
        with ros_domain(DOMAINS[3]):
            rclpy.init()
            try:
                node = rclpy.create_node('rig_move_check')
                executor = SingleThreadedExecutor()
                executor.add_node(node)
                states, angles = [], []
                node.create_subscription(JointState, '/axis/controller_state',
                                         lambda m: states.append(list(m.position)), STATE_QOS)
                node.create_subscription(JointState, '/axis/joint_states',
                                         lambda m: angles.append(m.position[0]), STATE_QOS)
                target = node.create_publisher(Float64, '/axis/target_angle', 10)

                def spin_until(predicate, what, timeout_s=120.0):
                    deadline = time.monotonic() + timeout_s
                    while not predicate():
                        assert time.monotonic() < deadline, what
                        executor.spin_once(timeout_sec=0.02)

                spinner = NodeSpinner(node, executor)
                for t in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                    assert spinner.change_state('/axis/controller_node', t, 60.0), t
                spinner.start_simulator('/axis/actuator_sim_node', 60.0)
                spin_until(lambda: len(states) >= 1000 and len(angles) >= 1000,
                           '1 s of samples')
                first_second = list(angles[:1000])
                held = [s[i_yd] for s in states[:1000]]
                start = len(states)
                target.publish(Float64(data=0.3))
                spin_until(lambda: len(states) > start and any(
                    abs(s[i_yd] - 0.3) < 1e-9 for s in states[start:]), 'the move to finish')
                end = len(states) + 300          # and 0.3 s settled at the target
                spin_until(lambda: len(states) >= end, 'settling')
                node.destroy_node()
            finally:
                rclpy.try_shutdown()
    finally:
        procs.close()
    # No motion until commanded: the reference holds the measured angle, the axis stays.
    assert max(first_second) - min(first_second) < 1e-4
    assert max(held) - min(held) < 1e-4
    move = states[start:end]
    assert all(s[i_fault] == 0 for s in states[:end]), fault_story(
        [k * 1e-3 for k in range(end)], [s[i_fault] for s in states[:end]])
    errors = [abs(s[i_e]) for s in move]
    assert max(errors) <= 1e-3, max(errors)
    assert abs(move[-1][i_yd] - 0.3) < 1e-9
