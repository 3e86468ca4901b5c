"""The in-process loop without ROS: the interface contract, the simulated axis in lock-step,
the control thread's deadlines, faults and overruns, the trace, and the UDP drive pair."""

from __future__ import annotations

import json
import pathlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from hydraulic_arc.core.axis import STATE_NAMES, Axis, AxisOptions
from hydraulic_arc.core.safety import Fault
from hydraulic_arc.core.setup_config import load_controller, load_safety, load_setup
from hydraulic_arc.core.simulation import simulate
from hydraulic_arc.hardware import clock
from hydraulic_arc.hardware.interface import HardwareError, check_sample, load_interface
from hydraulic_arc.hardware.loop import ControlLoop
from hydraulic_arc.hardware.sim import SimAxis
from hydraulic_arc.hardware.trace import TraceRing, trace_inputs, write_trace

ROOT = pathlib.Path(__file__).resolve().parent.parent
I_E, I_U, I_FAULT = (STATE_NAMES.index(n) for n in ('e', 'u', 'fault'))


def make_axis(period_s: float, **safety):
    control = load_controller('arcv', 'tuned', sample_period_s=period_s)
    axis = Axis(control, load_safety().replace(**safety), AxisOptions())
    axis.controller.reset()
    axis.controller.step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # compiled before the loop runs
    return axis


# -- the contract --------------------------------------------------------------------------
@pytest.mark.parametrize('spec, words', [
    ('no_colon', "give it as 'package.module:Class'"),
    ('hydraulic_arc.not_there:X', 'cannot import hydraulic_arc.not_there'),
    ('hydraulic_arc.hardware.sim:Nope', 'has no class Nope'),
    ('hydraulic_arc.hardware.interface:HardwareError', 'has no read(), write()'),
])
def test_a_bad_hardware_name_is_one_clear_line(spec, words):
    with pytest.raises(HardwareError) as err:
        load_interface(spec, {})
    assert words in str(err.value) and '\n' not in str(err.value)


def test_the_constructors_own_error_names_the_class():
    with pytest.raises(HardwareError, match=r"SimAxis\(params\) failed: ConfigError: unknown "
                                            r"hardware_params colour"):
        load_interface('hydraulic_arc.hardware.sim:SimAxis', {'colour': 'red'})


def test_a_read_is_checked_for_its_shape_only():
    assert check_sample((np.int64(5), 1.0, 2.0, 3.0), False) == (5, 1.0, 2.0, 3.0, None)
    assert check_sample((5, 1.0, 2.0, 7.0, 3.0), True) == (5, 1.0, 2.0, 4.0, (7.0, 3.0))
    for bad, words in (((5, 1.0, 2.0), 'returned 3 values'), ((5.5, 1, 2, 3), 'not an integer'),
                       (None, 'not a tuple')):
        with pytest.raises(HardwareError, match=words):
            check_sample(bad, False)


def test_a_rigs_own_class_outside_the_package_loads_by_name():
    hw = load_interface('rig_axis:RigAxis', {'sample_period_s': 0.001, 'gain_rad_s_per_v': 1.0})
    assert type(hw).__module__ == 'rig_axis' and hw.period_s == 0.001


# -- the simulated axis, lock-step ----------------------------------------------------------
def test_the_simulated_axis_stepped_by_the_axis_equals_simulate():
    """read → Axis.step → write, one sample per cycle, equals simulate to 1e-9 V."""
    s = load_setup('sine_dist', 'arcv')
    scenario = s.scenario.replace(duration_s=0.4)
    result = simulate(scenario, s.controller, s.plant, s.sensor)
    axis = Axis(s.controller, load_safety().replace(command_ramp_s=0.0),
                AxisOptions(reference_mode='scenario'), scenario)
    hw = SimAxis({'scenario': 'sine_dist', 'stamps': 'sample',
                  'sample_period_s': s.controller.sample_period_s})
    hw.sim.scenario = scenario
    axis.activate()
    commands = []
    for k in range(result.t.size):
        stamp, theta, omega, p_l = hw.read(0)
        assert axis.step(stamp, theta, omega, p_l, k * s.controller.sample_period_s)
        commands.append(axis.valve_value)
        hw.write(axis.valve_value)
    assert axis.supervisor.fault_code == 0
    np.testing.assert_allclose(commands, result.command, rtol=0, atol=1e-9)
    np.testing.assert_allclose(hw.sim.x, result.final_state, rtol=1e-9, atol=1e-9)


def test_a_late_cycle_finds_the_plant_integrated_on_its_own_clock():
    hw = SimAxis({'sample_period_s': 0.001})
    first = hw.read(10_000_000_000)
    hw.write(1.0)
    later = hw.read(10_000_000_000 + 5_200_000)     # 5.2 periods later: 4 samples missed
    assert later[0] - first[0] == 5_000_000 and hw.caught_up == 4 and hw.sim.k == 5


# -- the deadlines -------------------------------------------------------------------------
def test_deadlines_stay_on_their_grid_and_a_missed_one_is_skipped():
    assert clock.next_deadline(1000, 1100, 200) == (1200, 0)
    assert clock.next_deadline(1000, 1450, 200) == (1600, 2)      # 1200 and 1400 missed
    start = clock.aligned_start(1_234_567, 200_000, 0.5)
    assert start % 200_000 == 100_000 and 1_234_567 < start <= 1_234_567 + 400_000
    sleep = clock.deadline_sleeper()
    wake = clock.monotonic_ns() + 2_000_000
    sleep(wake)
    assert clock.monotonic_ns() >= wake


# -- the control thread --------------------------------------------------------------------
def run_loop(axis, hw, seconds, trace=None):
    lock = threading.RLock()
    loop = ControlLoop(axis, hw, lock, trace=trace)
    axis.activate()
    loop.start()
    time.sleep(seconds)
    loop.stop()
    return loop


@pytest.mark.realtime
def test_the_loop_answers_every_cycle_and_holds_a_target():
    axis = make_axis(0.001)
    hw = SimAxis({'sample_period_s': 0.001})
    loop = ControlLoop(axis, hw, threading.RLock())
    axis.activate()
    loop.start()
    time.sleep(0.3)
    with loop.lock:
        ok, _ = axis.set_target(0.05)
    time.sleep(1.2)
    loop.stop()
    assert ok and loop.cycles > 200 and loop.answered == loop.cycles
    # The loop kept its period on average (a loaded machine skips deadlines, never drifts).
    assert loop.cycles + loop.missed == pytest.approx(1.5e3, rel=0.15)
    # A jerk-limited move of 0.05 rad in about 0.5 s, then held to the tuned gains' error.
    assert axis.supervisor.fault_code == 0, axis.supervisor.reason
    assert abs(hw.sim.x[0] - 0.05) < 1e-3 and abs(axis.state[I_E]) < 1e-3, hw.sim.x


@pytest.mark.realtime
def test_an_exception_from_the_interface_latches_hardware_error_and_writes_zero():
    axis = make_axis(0.001)
    hw = load_interface('rig_axis:RigAxis', {'sample_period_s': 0.001, 'fail_after': 50})
    loop = run_loop(axis, hw, 0.4)
    assert axis.supervisor.fault_code & Fault.HARDWARE_ERROR
    assert 'hardware error: read(): OSError: bus timeout' in axis.supervisor.reason
    assert loop.errors and loop.hardware_errors >= 1
    assert hw.writes[-1] == 0.0 and all(w == 0.0 for w in hw.writes[51:])
    assert not axis.enabled


def test_an_overrun_past_max_overrun_latches_and_writes_zero():
    axis = make_axis(0.001, max_overrun_s=0.05)
    hw = load_interface('rig_axis:RigAxis', {'sample_period_s': 0.001})
    loop = ControlLoop(axis, hw, threading.RLock())
    axis.activate()
    loop.overran(3)                   # 3 ms missed: counted only
    assert axis.supervisor.fault_code == 0 and loop.overruns == 1
    loop.overran(80)                  # 80 ms: past max_overrun_s
    assert axis.supervisor.fault_code & Fault.OVERRUN and hw.writes == [0.0]
    assert loop.missed == 83 and loop.longest_missed == 80


# -- the trace -----------------------------------------------------------------------------
def test_the_ring_hands_every_row_over_and_counts_what_it_overwrote(tmp_path):
    ring = TraceRing(tmp_path / 'ring', 8, create=True)
    reader = TraceRing(tmp_path / 'ring')
    state = np.arange(len(STATE_NAMES), dtype=float)
    row = memoryview(state).cast('B')
    for n in range(5):
        ring.put(n + 1, 100 + n, 200 + n, 1, 0.5, n, 0, 0, 0, 0, -n, row)
    start, lost, ints, floats = reader.take(0, final=False)     # one row behind the producer
    assert (start, lost, ints[:, 0].tolist()) == (4, 0, [1, 2, 3, 4])
    for n in range(5, 20):
        ring.put(n + 1, 100 + n, 200 + n, 1, 0.5, n, 0, 0, 0, 0, -n, row)
    start, lost, ints, floats = reader.take(start, final=True)
    assert lost == 20 - 4 - 8 and ints[:, 0].tolist() == list(range(13, 21))
    assert floats[-1, 6] == -19 and floats[-1, 7:].tolist() == state.tolist()


@pytest.mark.realtime
def test_a_traced_run_reads_back_as_a_run_with_every_cycle(tmp_path):
    from hydraulic_arc.bags import recording
    from hydraulic_arc.tools import analysis

    axis = make_axis(0.001)
    hw = SimAxis({'sample_period_s': 0.001})
    ring = TraceRing(tmp_path / 'ring', 4000, create=True)
    loop = run_loop(axis, hw, 0.5, trace=ring)
    ring.close()
    meta = recording.provenance('controller_node', 'arcv', 'p2p', 0.001,
                                axis.control.to_mapping(), axis.supervisor.params.to_mapping(),
                                namespace='/axis', inputs=yaml.safe_dump(trace_inputs('/axis', False)))
    counts = write_trace(TraceRing(tmp_path / 'ring'), tmp_path / 't.mcap', meta, '/axis',
                         'axis', None)
    assert counts['cycles'] == loop.cycles and counts['lost'] == 0
    assert counts['first_cycle'] == 1 and counts['last_cycle'] == loop.cycles
    run = analysis.load_run(tmp_path / 't.mcap')
    assert run.t.size == loop.answered and run.controller == 'arcv'
    # The samples and the rows decode as the control thread stored them.
    np.testing.assert_allclose(run.measured[-1, 0], hw.sim.measure()[0], atol=1e-3)
    assert analysis.run_metrics(run)['excluded']['faulted_samples'] == 0
    raw = analysis.load_raw(tmp_path / 't.mcap')
    assert len(raw['/axis/valve_command'].data) == loop.cycles


# -- the UDP drive -------------------------------------------------------------------------
@pytest.fixture
def device(tmp_path):
    log = open(tmp_path / 'device.log', 'w+')
    proc = subprocess.Popen([sys.executable, '-m', 'hydraulic_arc.hardware.udp_device',
                             '--rate', '1000', '--watchdog-s', '0.02'], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=log, text=True)
    ready = json.loads(proc.stdout.readline())
    yield proc, ready['port']
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.terminate()
    proc.wait(10)
    log.close()


@pytest.mark.realtime
def test_a_stopped_udp_device_ends_in_zero_volts_and_a_sensor_timeout(device):
    proc, port = device
    axis = make_axis(0.001, sensor_timeout_s=0.02)
    hw = load_interface('hydraulic_arc.hardware.udp:UdpAxis', {'device_port': port,
                                                                'sample_period_s': 0.001})
    lock = threading.RLock()
    loop = ControlLoop(axis, hw, lock)
    hw.activate()
    axis.activate()
    loop.start()
    try:
        deadline = time.monotonic() + 10
        while loop.answered < 300 and time.monotonic() < deadline:
            time.sleep(0.05)
        with lock:
            ok, _ = axis.set_target(0.1)
        time.sleep(0.5)
        with lock:
            assert ok and axis.supervisor.fault_code == 0, axis.supervisor.reason
            assert hw.enable and axis.valve_value != 0.0
        proc.send_signal(signal.SIGSTOP)
        stopped = time.time()
        time.sleep(0.2)
        with lock:
            faulted = axis.supervisor.fault_code
            value, reason = axis.valve_value, axis.supervisor.reason
        proc.send_signal(signal.SIGCONT)
    finally:
        loop.stop()
        hw.deactivate()
    assert faulted == Fault.SENSOR_TIMEOUT and value == 0.0, reason
    latched = axis.history.records[0]
    # Latched once the last sample was sensor_timeout_s old (the device's last sample came
    # up to a period before the SIGSTOP; 30 ms of scheduling margin on a loaded machine).
    assert latched.bits == Fault.SENSOR_TIMEOUT
    assert 0.02 - 0.002 <= latched.time_s - stopped <= 0.02 + 0.03


@pytest.mark.realtime
def test_the_devices_own_watchdog_zeroes_its_valve_when_commands_stop(device):
    proc, port = device
    hw = load_interface('hydraulic_arc.hardware.udp:UdpAxis', {'device_port': port})
    hw.activate()
    hw.enable = True
    samples = []
    for _ in range(100):              # 0.1 s of commands at 1 kHz
        time.sleep(0.001)
        sample = hw.read(0)
        if sample is not None:
            samples.append(sample)
        hw.write(0.5)
    hw.sock.close()                   # the controller gone: no 0 V, no goodbye
    hw.sock = None
    time.sleep(0.2)
    proc.terminate()
    out = proc.communicate(timeout=10)[0].splitlines()
    events = [json.loads(line) for line in out]
    trip = [e for e in events if e.get('event') == 'watchdog']
    summary = events[-1]
    assert samples and samples[-1][0] > samples[0][0]
    assert trip and trip[0]['valve_v'] == 0.0 and 20.0 <= trip[0]['silent_ms'] < 40.0
    assert summary['summary'] and summary['watchdog_trips'] == 1 and summary['commands'] >= 50
