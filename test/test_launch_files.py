"""The launch files' arguments and the nodes they build, without the launch package.

``launch`` and ``launch_ros`` are not installable from the registries (docs/ros_env_notes.md); the
README's hand check runs the real ones from source. Here the few classes the files use are
recording stand-ins, so what is tested is the files' own logic: which arguments exist
(the launch files' docstrings), which remappings, params files and values each node gets.
"""

import importlib.util
import pathlib
import sys
import types

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARE = '/opt/share/hydraulic_arc'


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _Config:
    """LaunchConfiguration: performs to the value the test gave (or the declared default)."""

    def __init__(self, name):
        self.name = name

    def perform(self, context):
        value = context[self.name]
        return value.perform(context) if isinstance(value, _Config) else value


@pytest.fixture
def load(monkeypatch):
    modules = {
        'launch': types.SimpleNamespace(LaunchDescription=lambda items: list(items)),
        'launch.actions': types.SimpleNamespace(DeclareLaunchArgument=_Recorded,
                                                OpaqueFunction=_Recorded),
        'launch.substitutions': types.SimpleNamespace(LaunchConfiguration=_Config),
        'launch_ros.actions': types.SimpleNamespace(LifecycleNode=_Recorded, Node=_Recorded),
        'ament_index_python.packages': types.SimpleNamespace(
            get_package_share_directory=lambda name: SHARE),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)

    def loader(name):
        spec = importlib.util.spec_from_file_location(name.replace('.', '_'),
                                                      ROOT / 'launch' / name)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        items = module.generate_launch_description()
        declared = {a.args[0]: a.kwargs.get('default_value') for a in items
                    if a.args and isinstance(a.args[0], str)}
        build = next(a.kwargs['function'] for a in items if 'function' in a.kwargs)

        def nodes(**given):
            context = {k: v for k, v in declared.items() if v is not None}
            context.update(given)
            return {a.kwargs['name']: a.kwargs for a in build(context)}

        return declared, nodes

    return loader


def test_rig_launch_arguments_are_the_documented_ones(load):
    declared, _ = load('rig.launch.py')
    assert set(declared) >= {'namespace', 'joint_states', 'pressure', 'pressure_a',
                             'pressure_b', 'command', 'params_file', 'sample_period_s',
                             'output_dir', 'record'}
    # The driver's period has no default: a wrong T_s is what made the rig chatter.
    assert declared['sample_period_s'] is None and declared['record'] == 'true'


def test_rig_launch_at_1ms_with_one_joint_state(load):
    _, nodes = load('rig.launch.py')
    built = nodes(sample_period_s='0.001', joint_states='/drv/joint_states',
                  pressure='/drv/p_l', command='/drv/cmd', output_dir='/bags')
    ctrl, rec = built['controller_node'], built['recorder_node']
    remaps = dict(ctrl['remappings'])
    assert remaps == {'angle': '/drv/joint_states', 'velocity': '/drv/joint_states',
                      'load_pressure': '/drv/p_l', 'valve_command': '/drv/cmd'}
    # controller.yaml, then the 1 ms gains, then the arguments: later entries win.
    files, overrides = ctrl['parameters'][:-1], ctrl['parameters'][-1]
    assert files == [f'{SHARE}/config/controller.yaml', f'{SHARE}/config/controller_1ms.yaml']
    assert overrides['control.sample_period_s'] == 0.001 and overrides['autostart'] is False
    # No motion until commanded on the rig, whatever the params file says.
    assert 'scenario' not in overrides and overrides['reference_mode'] == 'hold'
    # The recorder subscribes as the controller does and counts gaps at the same period.
    assert rec['remappings'] == ctrl['remappings']
    from hydraulic_arc.bags.recording import RECORDER_TOPICS

    assert rec['parameters'] == [{'output_dir': '/bags', 'sample_period_s': 0.001,
                                  'sensor_qos': 'reliable', 'thread_priority': 0,
                                  'topics': [t.replace('valve_command',
                                                       'valve_command:std_msgs/msg/Float64')
                                             for t in RECORDER_TOPICS],
                                  'max_bag_size': 0, 'max_bag_duration': 0,
                                  'snapshot_duration_s': 0.0, 'trace_on_fault': True}]
    assert overrides['valve_message'] == 'float64'
    assert ctrl['namespace'] == rec['namespace'] == 'axis'


def test_rig_launch_chambers_own_params_file_and_no_record(load):
    _, nodes = load('rig.launch.py')
    built = nodes(sample_period_s='0.0005', pressure_a='/drv/pa', pressure_b='/drv/pb',
                  params_file='/site/axis1.yaml', record='false', sensor_qos='best_effort')
    ctrl = built['controller_node']
    assert set(built) == {'controller_node'}
    remaps = dict(ctrl['remappings'])
    assert remaps['pressure_a'] == '/drv/pa' and remaps['pressure_b'] == '/drv/pb'
    assert 'load_pressure' not in remaps
    # No shipped gains for 0.5 ms: the user's file alone, then the arguments.
    assert ctrl['parameters'][:-1] == ['/site/axis1.yaml']
    overrides = ctrl['parameters'][-1]
    assert overrides['pressure_source'] == 'chambers' and overrides['sensor_qos'] == 'best_effort'


def test_sim_launch_records_by_default_and_takes_the_period(load):
    declared, nodes = load('sim_axis.launch.py')
    assert declared['record'] == 'true' and 'sample_period_s' in declared
    built = nodes()                                         # the old default: 2 ms
    assert set(built) == {'actuator_sim_node', 'controller_node', 'recorder_node'}
    ctrl = built['controller_node']
    assert ctrl['parameters'][:-1] == [f'{SHARE}/config/controller.yaml',
                                       f'{SHARE}/config/controller_2ms.yaml']
    assert built['actuator_sim_node']['parameters'][-1]['sample_period_s'] == 0.002
    assert ctrl['parameters'][-1]['reference_mode'] == 'scenario'      # today's behaviour
    assert built['recorder_node']['parameters'][-1]['sample_period_s'] == 0.002
    built = nodes(sample_period_s='0.0002', record='false', gains='controller_paper_gains.yaml')
    assert set(built) == {'actuator_sim_node', 'controller_node'}
    ctrl = built['controller_node']['parameters']
    assert ctrl[:-1] == [f'{SHARE}/config/controller_paper_gains.yaml']
    assert 'control.accel_filter_hz' not in ctrl[-1]
    # The paper's gains at 2.5 ms: the (39) filter is put below Nyquist (200 Hz).
    ctrl = nodes(period='0.0025', gains='controller_paper_gains.yaml')['controller_node']
    assert ctrl['parameters'][-1]['control.accel_filter_hz'] == pytest.approx(80.0)


def test_rig_launch_valve_message_sets_the_controller_and_the_recorder(load):
    """A forward_command_controller rig: the controller sends Float64MultiArray and the
    recorder records valve_command as that type (a Float64 subscription would never match)."""
    _, nodes = load('rig.launch.py')
    built = nodes(sample_period_s='0.001', valve_message='float64_multi_array')
    assert built['controller_node']['parameters'][-1]['valve_message'] == 'float64_multi_array'
    topics = built['recorder_node']['parameters'][-1]['topics']
    assert 'valve_command:std_msgs/msg/Float64MultiArray' in topics
    assert not any(t == 'valve_command' or t.endswith('msg/Float64') and
                   t.startswith('valve_command') for t in topics)
    with pytest.raises(RuntimeError, match='valve_message'):
        nodes(sample_period_s='0.001', valve_message='volts')


def test_rig_launch_real_time_arguments_reach_the_controller_only_when_given(load):
    declared, nodes = load('rig.launch.py')
    assert {'thread_priority', 'lock_memory', 'cpu_affinity'} <= set(declared)
    plain = nodes(sample_period_s='0.001')['controller_node']['parameters'][-1]
    # Not given: the params file decides (off unless a site file turns them on).
    assert not {'thread_priority', 'lock_memory', 'cpu_affinity'} & set(plain)
    given = nodes(sample_period_s='0.001', thread_priority='80', lock_memory='true',
                  cpu_affinity='[1, 3]')['controller_node']['parameters'][-1]
    assert given['thread_priority'] == 80 and given['lock_memory'] is True
    assert given['cpu_affinity'] == [1, 3]
    assert nodes(sample_period_s='0.001', cpu_affinity='2')['controller_node'][
        'parameters'][-1]['cpu_affinity'] == [2]
    with pytest.raises(RuntimeError, match='thread_priority: not an integer'):
        nodes(sample_period_s='0.001', thread_priority='high')


def test_rig_launch_recorder_priority_reaches_the_recorder_and_is_checked(load):
    declared, nodes = load('rig.launch.py')
    assert 'recorder_priority' in declared
    rec = nodes(sample_period_s='0.001', thread_priority='80',
                recorder_priority='70')['recorder_node']['parameters'][0]
    assert rec['thread_priority'] == 70
    for bad, why in (('high', 'not an integer'), ('120', 'not in 0..99')):
        with pytest.raises(RuntimeError, match=f'recorder_priority: .*{why}'):
            nodes(sample_period_s='0.001', recorder_priority=bad)


def test_rigcheck_starts_the_controller_with_the_parameters_rig_launch_gives(load, tmp_path):
    # rigcheck stands for a run through rig.launch.py: its controller must get the launch
    # file's remappings and no option the launch file does not set (an option such as
    # velocity_source:=angle_message, which rig.launch.py does not set, would measure a path
    # the rig's own launch never takes).
    from hydraulic_arc.tools import rigcheck

    _, nodes = load('rig.launch.py')
    ctrl = nodes(sample_period_s='0.001', joint_states='joint_states',
                 pressure='load_pressure', command='valve_command')['controller_node']
    argv = rigcheck.node_commands(0.001, 10.0, 'reliable', tmp_path, 'x')['controller']
    remaps = {a.split(':=')[0]: a.split(':=')[1]
              for flag, a in zip(argv, argv[1:]) if flag == '-r' and not a.startswith('__')}
    assert remaps == {k: v for k, v in ctrl['remappings'] if k != v}   # others: the names
    given = {a.split(':=')[0] for flag, a in zip(argv, argv[1:]) if flag == '-p'}
    overrides = ctrl['parameters'][-1]
    # What rigcheck sets beyond the launch file's overrides: the joint's name (a rig's
    # params file names it) and the sensors' QoS (a launch argument, default reliable).
    assert given - set(overrides) == {'joint_name', 'sensor_qos'}, given - set(overrides)


def test_rig_launch_recording_arguments_reach_the_recorder_and_are_checked(load):
    declared, nodes = load('rig.launch.py')
    assert declared['trace_on_fault'] == 'true' and declared['max_bag_size'] == '0'
    params = nodes(sample_period_s='0.001')['recorder_node']['parameters'][0]
    assert (params['max_bag_size'], params['max_bag_duration'], params['snapshot_duration_s'],
            params['trace_on_fault']) == (0, 0, 0.0, True)
    params = nodes(sample_period_s='0.001', max_bag_size='1048576', max_bag_duration='10',
                   snapshot_duration_s='30', trace_on_fault='false')[
        'recorder_node']['parameters'][0]
    assert (params['max_bag_size'], params['max_bag_duration'], params['snapshot_duration_s'],
            params['trace_on_fault']) == (1048576, 10, 30.0, False)
    for name, bad in (('max_bag_size', '1e6'), ('max_bag_duration', 'ten'),
                      ('trace_on_fault', 'maybe')):
        with pytest.raises(RuntimeError, match=f'{name}: not'):
            nodes(sample_period_s='0.001', **{name: bad})


def test_hardware_launch_starts_the_udp_drive_and_the_controller_with_its_interface(load):
    declared, nodes = load('hardware.launch.py')
    assert declared['sample_period_s'] is None and declared['device'] == 'true'
    built = nodes(sample_period_s='0.0002', thread_priority='71', device_priority='70',
                  trace_dir='/traces')
    assert set(built) == {'udp_device', 'controller_node'}
    device, ctrl = built['udp_device'], built['controller_node']
    args = device['arguments']
    assert args[args.index('--port') + 1] == '47100' and args[args.index('--rate') + 1] == '5000.0'
    assert args[args.index('--rt-priority') + 1] == '70'
    overrides = ctrl['parameters'][-1]
    assert overrides['hardware'] == 'hydraulic_arc.hardware.udp:UdpAxis'
    assert overrides['hardware_params.device_port'] == 47100
    assert overrides['trace_dir'] == '/traces' and overrides['thread_priority'] == 71
    assert overrides['safety.sensor_timeout_s'] == 0.02 and overrides['autostart'] is False
    assert overrides['reference_mode'] == 'hold'
    # No shipped gains at 0.2 ms beyond controller.yaml's own (tuned there).
    assert ctrl['parameters'][:-1] == [f'{SHARE}/config/controller.yaml']
    # A rig's own drive: no emulator, the rig's class.
    built = nodes(sample_period_s='0.001', device='false', hardware='my_rig.bus:Axis1')
    assert set(built) == {'controller_node'}
    overrides = built['controller_node']['parameters'][-1]
    assert overrides['hardware'] == 'my_rig.bus:Axis1'
    assert 'hardware_params.device_port' not in overrides
    assert built['controller_node']['parameters'][1] == f'{SHARE}/config/controller_1ms.yaml'
    for bad, words in ((dict(hardware='no_class'), "package.module:Class"),
                       (dict(device_port='70000'), 'not in 1..65535'),
                       (dict(device='maybe'), 'not true or false')):
        with pytest.raises(RuntimeError, match=words):
            nodes(sample_period_s='0.001', **bad)


def test_rigcheck_hardware_starts_what_hardware_launch_starts(load, tmp_path):
    from hydraulic_arc.tools import rigcheck_hardware

    _, nodes = load('hardware.launch.py')
    overrides = nodes(sample_period_s='0.001', device_port='47100',
                      trace_dir=str(tmp_path))['controller_node']['parameters'][-1]
    argv = rigcheck_hardware.hardware_commands('udp', 0.001, tmp_path, 47100)['controller']
    given = dict(a.split(':=', 1) for flag, a in zip(argv, argv[1:])
                 if flag == '-p')
    for name in ('hardware', 'hardware_params.device_port', 'trace_dir', 'reference_mode',
                 'autostart', 'safety.sensor_timeout_s'):
        assert str(overrides[name]).lower() == given[name].lower(), name
