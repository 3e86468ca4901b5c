"""The real-time settings of controller_node without ROS (hydraulic_arc.nodes.realtime)."""

import errno
import gc
import os
import pathlib

import pytest

from hydraulic_arc.core.params import ConfigError, RealtimeOptions
from hydraulic_arc.core.safety import markdown_table, parameter_table
from hydraulic_arc.nodes import realtime

ROOT = pathlib.Path(__file__).resolve().parent.parent


def options(**changes) -> RealtimeOptions:
    return RealtimeOptions().replace(**changes)


def collect(opts):
    warnings, infos = [], []
    done = realtime.apply_realtime(opts, warnings.append, infos.append)
    return done, warnings, infos


def test_nothing_asked_is_nothing_done_and_nothing_said():
    assert collect(options()) == ({'thread_priority': 0, 'lock_memory': False,
                                   'cpu_affinity': []}, [], [])


def test_a_priority_not_permitted_is_one_warning_saying_how_to_permit_it(monkeypatch):
    def refuse(pid, policy, param):
        raise PermissionError(errno.EPERM, 'Operation not permitted')
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', refuse)
    done, warnings, infos = collect(options(thread_priority=80))
    assert done['thread_priority'] == 0
    assert len(warnings) == 1
    assert 'thread_priority 80 not applied' in warnings[0]
    assert 'CAP_SYS_NICE' in warnings[0] and 'limits.conf' in warnings[0]
    assert infos == ['real-time settings in effect: thread_priority off (SCHED_OTHER), '
                     'lock_memory off, cpu_affinity any core']


def test_mlockall_refused_is_one_warning_naming_the_memlock_limit(monkeypatch):
    class Libc:
        @staticmethod
        def mlockall(flags):
            assert flags == realtime.MCL_CURRENT | realtime.MCL_FUTURE
            return -1
    monkeypatch.setattr(realtime.ctypes, 'CDLL', lambda *a, **k: Libc())
    monkeypatch.setattr(realtime.ctypes, 'get_errno', lambda: errno.ENOMEM)
    done, warnings, _ = collect(options(lock_memory=True))
    assert done['lock_memory'] is False and len(warnings) == 1
    assert 'lock_memory not applied' in warnings[0] and 'memlock' in warnings[0]


def test_a_core_that_does_not_exist_is_a_warning_and_the_affinity_stays():
    before = os.sched_getaffinity(0)
    done, warnings, _ = collect(options(cpu_affinity=(4095,)))
    assert done['cpu_affinity'] == [] and len(warnings) == 1
    assert 'cpu_affinity [4095] not applied' in warnings[0]
    assert os.sched_getaffinity(0) == before


def test_the_cores_allowed_now_are_applied_and_reported():
    cores = tuple(sorted(os.sched_getaffinity(0)))
    done, warnings, infos = collect(options(cpu_affinity=cores))
    assert done['cpu_affinity'] == list(cores) and not warnings
    assert f'cpu_affinity {list(cores)}' in infos[0]


def test_cpu_affinity_entries_are_checked():
    with pytest.raises(ConfigError, match='every entry'):
        RealtimeOptions.from_mapping({**RealtimeOptions().to_mapping(),
                                      'cpu_affinity': [0, -1]})


def test_gc_is_frozen_after_configure_off_while_active_and_run_between_samples():
    guard = realtime.GcGuard('between_samples')
    assert gc.isenabled()
    try:
        guard.configured()
        assert gc.get_freeze_count() > 0              # what configure built: never scanned
        guard.activated()
        assert not gc.isenabled()                     # no collection inside a sample
        gc.collect()                                  # every generation's count back to 0
        assert guard.collect_due() == -1 and guard.collections == 0   # nothing due yet
        collections = guard.collections
        garbage = [[] for _ in range(gc.get_threshold()[0] + 10)]   # young generation due
        assert guard.collect_due() >= 0 and guard.collections == collections + 1
        assert guard.longest_ns > 0
        del garbage
        guard.deactivated()
        assert gc.isenabled()
        guard.cleaned_up()
        assert gc.get_freeze_count() == 0             # a new configure freezes afresh
    finally:
        gc.unfreeze()
        gc.enable()


def test_gc_automatic_leaves_python_alone():
    guard = realtime.GcGuard('automatic')
    guard.configured()
    guard.activated()
    assert gc.isenabled() and guard.collect_due() == -1
    guard.deactivated()
    assert gc.isenabled()


def test_the_settings_table_in_docs_is_generated():
    """The real-time page names the table; the docs hook renders it from RealtimeOptions."""
    import importlib.util
    spec = importlib.util.spec_from_file_location('parameters_hook',
                                                  ROOT / 'docs' / 'hooks' / 'parameters.py')
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    page = (ROOT / 'docs' / 'realtime.md').read_text()
    assert '<!-- parameter-table: RealtimeOptions -->' in page
    assert markdown_table(parameter_table(RealtimeOptions)) in hook.render(page)


def test_the_controller_keeps_off_shared_memory_unless_a_transport_was_chosen(tmp_path):
    (tmp_path / realtime.LOOPBACK_PROFILE).write_text('<profiles/>')
    # LOCALHOST: rmw_fastrtps would install shared memory itself; the loopback profile.
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    said = realtime.keep_off_shared_memory(env, tmp_path)
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                   'FASTRTPS_DEFAULT_PROFILES_FILE': str(tmp_path / realtime.LOOPBACK_PROFILE)}
    assert 'SYSTEM_DEFAULT' in said
    # Any other range (a rig's): Fast DDS's own switch.
    for discovery in ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, {}):
        env = dict(discovery)
        assert realtime.keep_off_shared_memory(env, tmp_path) == 'FASTDDS_BUILTIN_TRANSPORTS=UDPv4'
        assert env == {**discovery, 'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
    # A choice already made is left alone.
    for chosen in ({'FASTDDS_BUILTIN_TRANSPORTS': 'DEFAULT'},
                   {'FASTRTPS_DEFAULT_PROFILES_FILE': '/rig/profile.xml'}):
        env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', **chosen}
        assert realtime.keep_off_shared_memory(env, tmp_path) == ''
        assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', **chosen}


def test_the_shipped_loopback_profile_binds_udp_to_127_0_0_1_only():
    import xml.etree.ElementTree as ET
    from hydraulic_arc.core.params import CONFIG_DIR
    root = ET.parse(CONFIG_DIR / realtime.LOOPBACK_PROFILE).getroot()
    text = {el.tag.split('}')[-1]: (el.text or '').strip() for el in root.iter()}
    assert text['useBuiltinTransports'] == 'false' and text['type'] == 'UDPv4'
    addresses = [el.text for el in root.iter() if el.tag.endswith('address')]
    assert addresses and set(addresses) == {'127.0.0.1'}
