"""The compiled nominal path answers exactly as the Python path, sample for sample.

Two axes get the same random streams of raw messages, fed as controller_node's handlers
feed them: one with ``nominal_path: python``, one with ``compiled`` (its handlers try
``Axis.feed_*_bytes`` first and parse only what the compiled path hands back). The
streams mix nominal samples with everything the compiled path must leave to Python: lost,
re-sent, late and invalid stamps, stamp jumps, backlogs, bytes that are not a message,
a second layout, implausible and non-finite values, following errors, the soft limits,
stale samples, a wrong sample period, sensor timeouts, fault resets, moves and scenarios,
parameter changes, lifecycle changes. After every call the outputs must be equal, and
whenever the compiled side is synchronised (as the node's other callbacks do) every
attribute of the axis, its supervisor, valve adapter, law and statistics: tolerance 0,
floats compared by their bits, types included.
"""

import collections
import math
import random
import struct

import numpy as np
import pytest

from hydraulic_arc.bags.wire import (fluid_pressure_template, joint_state_template,
                                     parse_fluid_pressure, parse_joint_state_named,
                                     parse_joint_state_pv)
from hydraulic_arc.core import nominal
from hydraulic_arc.core._jit import JIT
from hydraulic_arc.core.controllers import I_YD
from hydraulic_arc.core.axis import ANGLE, PRESSURE, VELOCITY, Axis, ControllerNodeOptions
from hydraulic_arc.core.safety import Fault, SafetyParams
from hydraulic_arc.core.setup_config import load_setup

pytestmark = pytest.mark.skipif(not JIT, reason='the compiled path needs numba')

NS = 1_000_000_000
WALL0 = 1_765_000_000 * NS
NOW0 = 5000.0
#: Attributes that are the compiled path's own bookkeeping, or objects compared apart.
OWN = {'_nominal', '_nominal_held', 'nominal_answers', '_ni', '_nf', '_ndiffs', '_ntable',
       '_no_table', '_layouts', 'options', 'controller', 'supervisor',
       'valve', 'stats', 'state', '_table', '_trajectory', '_excitation', 'scenario',
       'control'}


def same(a, b, where='') -> None:
    """Assert a == b bit for bit (floats by their bytes), types and structure included."""
    assert type(a) is type(b), f'{where}: {type(a).__name__} vs {type(b).__name__}'
    if isinstance(a, float):
        assert struct.pack('<d', a) == struct.pack('<d', b), f'{where}: {a!r} vs {b!r}'
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f'{where}: {a!r} vs {b!r}'
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f'{where}[{i}]')
    elif isinstance(a, dict):
        assert list(a) == list(b), f'{where}: keys {list(a)} vs {list(b)}'
        for key in a:
            same(a[key], b[key], f'{where}.{key}')
    elif isinstance(a, collections.deque):
        same(list(a), list(b), where)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), where
    else:
        assert a == b, f'{where}: {a!r} vs {b!r}'


def snapshot(axis: Axis) -> dict:
    axis.sync()
    trajectory = axis._trajectory
    return {
        'axis': {k: v for k, v in vars(axis).items() if k not in OWN},
        'supervisor': dict(vars(axis.supervisor)),
        'valve': dict(vars(axis.valve)),
        'law': (axis.controller.state.copy(), axis.controller.internals.copy()),
        'state': axis.state.copy(),
        'stats': {k: (np.frombuffer(v, np.int64).copy() if k.startswith('_') else v)
                  for k, v in vars(axis.stats).items()},
        'reference': (type(trajectory).__name__, type(axis._table).__name__,
                      [trajectory.sample(t) for t in (0.0, 0.37, 2.5, 50.0)]
                      if trajectory is not None else None)}


class Messages:
    """Raw JointState / FluidPressure bytes, as a driver sends them (and worse)."""

    def __init__(self) -> None:
        self.joint = joint_state_template(['vane'], n_position=1, n_velocity=1)
        self.wide = joint_state_template(['other', 'vane'], n_position=2, n_velocity=2)
        self.pressure = fluid_pressure_template()
        # velocity_source topic on two topics: an angle JointState and a velocity one, as
        # actuator_sim_node sends them (one array each).
        self.angle = {False: joint_state_template(['vane'], n_position=1),
                      True: joint_state_template(['other', 'vane'], n_position=2)}
        self.velocity = {False: joint_state_template(['vane'], n_velocity=1),
                         True: joint_state_template(['other', 'vane'], n_velocity=2)}

    @staticmethod
    def _pack(template, stamp_ns, values: dict, nanosec=None) -> bytes:
        buf = bytearray(template.template)
        fields = template.dtype.fields
        sec, ns = divmod(stamp_ns, NS)
        struct.pack_into('<iI', buf, fields['sec'][1], sec, ns if nanosec is None else nanosec)
        for name, value in values.items():
            struct.pack_into('<d', buf, fields[name][1], value)
        return bytes(buf)

    def joint_state(self, stamp_ns, theta, omega, wide=False, nanosec=None) -> bytes:
        template = self.wide if wide else self.joint
        return self._pack(template, stamp_ns, {'position': theta, 'velocity': omega}, nanosec)

    def fluid_pressure(self, stamp_ns, p_l, nanosec=None) -> bytes:
        return self._pack(self.pressure, stamp_ns, {'fluid_pressure': p_l}, nanosec)

    def angle_only(self, stamp_ns, theta, wide=False, nanosec=None) -> bytes:
        return self._pack(self.angle[wide], stamp_ns, {'position': theta}, nanosec)

    def velocity_only(self, stamp_ns, omega, wide=False, nanosec=None) -> bytes:
        return self._pack(self.velocity[wide], stamp_ns, {'velocity': omega}, nanosec)


class Side:
    """One axis fed as controller_node feeds it (``_joint_handler``, ``_pressure_handler``)."""

    def __init__(self, compiled: bool, control, safety, options, scenario,
                 two_topics: bool = False) -> None:
        self.axis = Axis(control, safety, options.replace(
            nominal_path='compiled' if compiled else 'python'), scenario)
        self.compiled = compiled and self.axis.nominal_configured
        # two_topics: velocity_source topic, the angle and the velocity on a JointState each.
        self.channels = [(ANGLE, 0)] if two_topics else [(ANGLE, 0), (VELOCITY, 1)]
        if self.compiled:                     # as controller_node does when it subscribes
            self.axis.prepare_nominal(velocity_in_joint_state=not two_topics)
        self.corrupt = 0
        self.taken = 0

    def joint(self, data: bytes, now: float) -> None:
        if self.compiled and self.axis.feed_joint_state_bytes(data, now):
            self.taken += 1
            return
        self._parse_and_feed(data, now, self.channels)

    def velocity(self, data: bytes, now: float) -> None:
        if self.compiled and self.axis.feed_velocity_bytes(data, now):
            self.taken += 1
            return
        self._parse_and_feed(data, now, [(VELOCITY, 1)])

    def _parse_and_feed(self, data: bytes, now: float, channels) -> None:
        axis = self.axis
        joint = axis.options.joint_name
        if joint:
            named = parse_joint_state_named(data, joint)
            if named is None:
                self.corrupt += 1
                return
            for channel, index in channels:
                axis.feed(channel, named[0], named[index + 1], now, named[3], defer=True)
            return
        parsed = parse_joint_state_pv(data)
        if parsed is None:
            self.corrupt += 1
            return
        for channel, index in channels:
            axis.feed(channel, parsed[0], parsed[index + 1], now, defer=True)

    def pressure(self, data: bytes, now: float) -> None:
        if self.compiled and self.axis.feed_fluid_pressure_bytes(data, now):
            self.taken += 1
            return
        parsed = parse_fluid_pressure(data)
        if parsed is None:
            self.corrupt += 1
            return
        self.axis.feed(PRESSURE, parsed[0], parsed[1], now, defer=True)

    def answer(self, now: float, wall_ns: int, confirm_ns: int):
        """As ControllerNode._on_sensor after the look: answer, confirm, count."""
        axis = self.axis
        if not axis.answer_newest(now, wall_ns):
            return None
        fresh = axis.confirm_fresh(confirm_ns)
        out = (fresh, axis.valve_value, axis.command_v, axis.stamp_ns, axis.state.copy(),
               axis.enabled, axis.reference_started)
        axis.reference_started = False
        if axis.active:
            axis.count_answer(1000, 500, confirm_ns - axis.stamp_ns > axis.period_ns)
        return out


def run_stream(seed: int, steps: int, period_s: float, scenario_name: str = 'sine_dist',
               faults: float = 1.0, jitter_ns: int = 0, script: dict | None = None,
               safety_changes: dict | None = None, option_changes: dict | None = None,
               two_topics: bool = False):
    """Feed one random stream to both sides; return (sides, answers, calls).

    :param faults: scales the rate of every event but the nominal sample (0: none).
    :param jitter_ns: stamps off their period by up to this (a driver without a fieldbus).
    :param script: step → (method, args) called on both axes at that step.
    :param two_topics: ``velocity_source: topic`` with the angle and the velocity on a
        JointState topic each (three messages per sample).
    """
    rng = random.Random(seed)
    script = script or {}
    scale = faults
    setup = load_setup(scenario_name, 'arcv', sample_period_s=period_s)
    safety = SafetyParams().replace(command_ramp_s=0.05, max_sample_age_s=0.02,
                                    max_overrun_s=0.05, following_error_delay_s=0.0,
                                    **(safety_changes or {}))
    options = ControllerNodeOptions().replace(**{'velocity_source': 'angle_message',
                                                 **(option_changes or {})})
    if two_topics:
        options = options.replace(velocity_source='topic')
    sides = [Side(c, setup.controller, safety, options, setup.scenario, two_topics)
             for c in (False, True)]
    messages = Messages()
    period_ns = int(round(period_s * NS))
    k, now, wall = 0, NOW0, WALL0
    theta, offset, follow = 0.0, 0.0, 0.0
    answers, slow, unanswered = 0, 0, 0
    calls = collections.Counter()

    def both(method, *args):
        results = [getattr(side.axis, method)(*args) for side in sides]
        if method == 'values':           # the compiled path's own count differs, by design
            assert results[0].pop('compiled_answers') == 0
            results[1].pop('compiled_answers')
        same(results[0], results[1], method)
        return results[0]

    def compare():
        same(snapshot(sides[0].axis), snapshot(sides[1].axis), f'seed {seed} step {step}')
        assert sides[0].corrupt == sides[1].corrupt

    both('activate')
    for step in range(steps):
        if step in script:
            both(*script[step])
        r = rng.random() / scale if scale else 1.0
        if sides[0].axis.supervisor.faulted and rng.random() < 0.05:
            r = 0.0                                # a reset after a while
        if r < 0.002:
            both('sync')
            both('reset_fault', now)
            calls['reset'] += 1
        elif r < 0.0027:
            both('set_target', rng.uniform(-0.4, 0.4))
            calls['target'] += 1
        elif r < 0.0032:
            both('start_scenario')
            calls['scenario'] += 1
        elif r < 0.008:
            both('set_params', None, safety.replace(
                following_error_limit_rad=rng.choice([0.05, 0.2, 1.0])), None)
            calls['params'] += 1
        elif r < 0.009:
            both('deactivate')
            both('activate')
            calls['lifecycle'] += 1
        if rng.random() < 0.02:
            compare()
            calls['compare'] += 1
        elif r < 0.02:
            both('tick', now + rng.choice([0.0, 0.0, 0.0, 0.01, 0.3]))
        elif r < 0.025:
            both('values')
        # -- the next sample's messages
        k += 1
        stamp = WALL0 + k * period_ns
        kind = rng.random()
        if kind < 0.002 * scale:
            stamp += 50 * NS                       # a clock step
        elif kind < 0.003 * scale:
            stamp -= 50 * NS                       # a stamp far back (a driver's 1970)
        elif kind < 0.004 * scale:                 # a jump just past the stamp window
            stamp += int(safety.stamp_window_s * NS) + 2 * period_ns
        elif kind < 0.01 * scale:
            stamp -= rng.choice([1, 2, 3]) * period_ns   # late or out of order
        elif kind < 0.012 * scale:
            k += 100                               # a gap in the stream
            stamp = WALL0 + k * period_ns
        if slow or rng.random() < 0.002 * scale:
            slow = slow - 1 if slow else 100       # a driver at half the rate for a while
            k += 1
            stamp = WALL0 + k * period_ns
        now = NOW0 + (k * period_ns) / NS + rng.uniform(0.0, 2e-4)
        stamp += rng.randint(-jitter_ns, jitter_ns)
        if rng.random() < 0.003 * scale:
            now += 0.3                             # this process stalled
        wall = stamp + rng.choice([30_000, 60_000, 150_000]) + (
            rng.choice([25_000_000, 50_000_000]) if rng.random() < 0.003 * scale else 0)
        # the axis moves a little; now and then far (following error) or to a soft limit
        theta = follow + rng.uniform(-1e-4, 1e-4)   # the axis follows the reference
        if rng.random() < 0.003 * scale:
            offset = rng.choice([0.0, 0.0, 0.5, 3.2, -3.2])
        angle = theta + offset
        if rng.random() < 0.002 * scale:
            angle = rng.choice([math.nan, 100.0, math.inf])
        omega = rng.uniform(-0.01, 0.01)
        p_l = rng.uniform(-1e5, 1e5) if rng.random() > 0.002 * scale else 1e12
        wide = rng.random() < 0.005 * scale
        nanosec = NS + 5 if rng.random() < 0.002 * scale else None
        joint = (messages.angle_only(stamp, angle, wide, nanosec) if two_topics
                 else messages.joint_state(stamp, angle, omega, wide, nanosec))
        pressure = messages.fluid_pressure(stamp, p_l)
        if rng.random() < 0.002 * scale:
            joint = joint[:20]                     # not a JointState
        order = [('joint', joint), ('pressure', pressure)]
        if two_topics:
            velocity = messages.velocity_only(stamp, omega, rng.random() < 0.005 * scale,
                                              NS + 5 if rng.random() < 0.002 * scale else None)
            if rng.random() < 0.002 * scale:
                velocity = velocity[:20]           # not a JointState
            order.insert(1, ('velocity', velocity))
            if rng.random() < 0.3:
                rng.shuffle(order)
        elif rng.random() < 0.3:
            order.reverse()
        drop = rng.random()
        if drop < 0.005 * scale:
            order = order[:1]                      # one message lost
        elif drop < 0.01 * scale:
            order.append(order[0])                 # one re-sent
        for which, data in order:
            for side in sides:
                getattr(side, which)(data, now)
        if unanswered or rng.random() < 0.001 * scale:
            unanswered = unanswered - 1 if unanswered else 60   # a long backlog: an overrun
            continue
        if rng.random() < 0.1 * scale:
            continue                               # a backlog: answered with a later one
        results = [side.answer(now + 1e-5, wall, wall + 20_000) for side in sides]
        same(results[0], results[1], f'seed {seed} step {step} answer')
        answers += results[0] is not None
        if results[0] is not None and math.isfinite(results[0][4][I_YD]):
            follow = results[0][4][I_YD] - offset
        if results[0] is not None:
            bits = int(results[0][4][-1])
            calls['soft limit'] += bool(bits & Fault.SOFT_LIMIT)
            calls['overrun'] += bool(bits & Fault.OVERRUN)
            calls['stale'] += bool(bits & Fault.SAMPLE_STALE)
            calls['joint missing'] += bool(bits & Fault.JOINT_MISSING)
        if sides[1].axis._nominal and results[0] is not None:
            calls[f'reference {sides[1].axis._ni[nominal.REF_MODE]}'] += 1
    compare()
    return sides, answers, calls


@pytest.mark.parametrize('seed', range(8))
def test_random_streams_give_equal_answers_and_state(seed):
    sides, answers, calls = run_stream(seed, 4000, 0.001 if seed % 2 else 0.0002)
    messages = 2 * 4000
    python, compiled = sides
    assert python.taken == 0 and python.axis.nominal_answers == 0
    assert compiled.axis.nominal_answers > 0.2 * answers
    # The compiled path took most messages, and handed many back: both paths were tested.
    assert compiled.taken > 0.3 * messages, compiled.taken
    assert compiled.taken < 0.99 * messages, compiled.taken
    assert answers > 1000 and calls['compare'] > 50


def test_faults_the_compiled_path_must_leave_to_python_are_seen():
    """The streams above reach the overrun, the stale sample and the soft limits."""
    totals = collections.Counter()
    for seed in range(3):
        totals += run_stream(seed, 4000, 0.001)[2]
    assert totals['overrun'] and totals['stale']
    _, _, calls = run_stream(3, 3000, 0.001, faults=0.1,
                             safety_changes={'soft_angle_min_rad': -5e-5,
                                             'soft_angle_max_rad': 5e-5})
    assert calls['soft limit'] > 20, calls


@pytest.mark.parametrize('seed', range(3))
def test_a_named_joint_alike(seed):
    """``joint_name`` (the rig's set-up): the joint found in either of two layouts; a
    message without it latches joint_missing (the Python path)."""
    sides, answers, _ = run_stream(20 + seed, 3000, 0.001, faults=0.5,
                                   option_changes={'joint_name': 'vane'})
    assert sides[1].taken > 0.4 * 6000 and answers > 2000
    _, _, calls = run_stream(30 + seed, 1500, 0.001, faults=0.5,
                             option_changes={'joint_name': 'other'})
    assert calls['joint missing'] > 0


@pytest.mark.parametrize('seed', range(2))
def test_velocity_source_topic_on_one_joint_state_alike(seed):
    """rig.launch.py's set-up: ``velocity_source: topic`` with ``angle`` and ``velocity``
    remapped to one JointState; the node then hands that JointState to the compiled path
    as with ``angle_message``, and the answers and state are the Python path's."""
    sides, answers, _ = run_stream(40 + seed, 3000, 0.001, faults=0.5,
                                   option_changes={'velocity_source': 'topic',
                                                   'joint_name': 'vane' if seed else ''})
    assert sides[1].axis.options.velocity_source == 'topic'
    assert sides[1].taken > 0.4 * 6000 and answers > 2000
    assert sides[1].axis.nominal_answers > 0.2 * answers


@pytest.mark.parametrize('seed', range(4))
def test_angle_and_velocity_on_two_topics_alike(seed):
    """``velocity_source: topic`` with the angle and the velocity on a JointState topic each
    (the lock-step simulator's set-up: three messages per sample, in any order), with and
    without ``joint_name``."""
    sides, answers, _ = run_stream(50 + seed, 3000, 0.001 if seed % 2 else 0.0002,
                                   faults=1.0 if seed < 2 else 0.3, two_topics=True,
                                   option_changes={'joint_name': 'vane' if seed % 2 else ''})
    assert sides[1].axis.options.velocity_source == 'topic'
    assert sides[1].taken > 0.3 * 9000 and answers > 1500
    assert sides[1].axis.nominal_answers > 0.2 * answers


def test_the_valve_adapter_and_its_slew_limit_alike():
    sides, answers, _ = run_stream(7, 3000, 0.001, faults=0.3, option_changes={
        'valve_slew_v_per_s': 20.0, 'valve_offset': 0.25, 'valve_scale': 2.0,
        'valve_invert': True})
    assert sides[1].taken > 0.6 * 6000 and answers > 2000


def test_stamps_with_jitter_measure_the_period_alike():
    """The median of 64 stamp differences (and a period mismatch) as the Python path has it."""
    sides, answers, _ = run_stream(11, 3000, 0.001, faults=0.2, jitter_ns=150_000)
    assert sides[1].taken > 0.8 * 6000 and answers > 2000
    assert sides[0].axis.measured_period_s != 0.001       # the jitter shows in the median


@pytest.mark.parametrize('period_s', [0.001, 0.0002])
def test_a_move_and_a_scenario_are_answered_alike(period_s):
    """A target_angle move (Python while it runs, compiled once it is over) and a
    scenario's table (compiled), without faults."""
    steps = int(2.5 / period_s) if period_s == 0.001 else 6000
    script = {300: ('set_target', 0.12), steps // 2: ('start_scenario',)}
    sides, answers, calls = run_stream(5, steps, period_s, faults=0.0, script=script)
    python, compiled = sides
    assert answers == steps and python.corrupt == 0
    assert compiled.taken > 0.6 * 2 * steps
    print(calls)
    for mode in (nominal.REF_HOLD, nominal.REF_AFTER_MOVE, nominal.REF_TABLE):
        assert calls[f'reference {mode}'] > 100


def test_a_bail_leaves_the_compiled_state_untouched():
    """A sample the compiled path refuses (here: an implausible angle) changes nothing."""
    setup = load_setup('sine_dist', 'arcv', sample_period_s=0.001)
    side = Side(True, setup.controller, SafetyParams(),
                ControllerNodeOptions().replace(velocity_source='angle_message'),
                setup.scenario)
    axis, messages = side.axis, Messages()
    axis.activate()
    for k in range(1, 400):
        stamp = WALL0 + k * 1_000_000
        side.joint(messages.joint_state(stamp, 0.01, 0.0), NOW0 + k * 1e-3)
        side.pressure(messages.fluid_pressure(stamp, 1e5), NOW0 + k * 1e-3)
        assert side.answer(NOW0 + k * 1e-3, stamp + 50_000, stamp + 60_000) is not None
    assert axis._nominal and side.taken > 700
    before = (axis._ni.copy(), axis._nf.copy(), axis._ndiffs.copy(),
              axis.controller.state.copy(), axis.state.copy())
    stamp = WALL0 + 400 * 1_000_000
    data = messages.joint_state(stamp, 100.0, 0.0)        # implausible: the Python path's
    assert axis.feed_joint_state_bytes(data, NOW0 + 0.4)  # fed: the join holds it
    assert axis.feed_fluid_pressure_bytes(messages.fluid_pressure(stamp, 1e5), NOW0 + 0.4)
    kept = (axis._ni.copy(), axis._nf.copy(), axis._ndiffs.copy(),
            axis.controller.state.copy(), axis.state.copy())
    control = axis.controller
    assert nominal.answer_newest(axis._ni, axis._nf, axis._ntable, control._kind,
                                 control._kernel, control.state, control.internals,
                                 axis.state, NOW0 + 0.4, stamp + 50_000) == nominal.BAIL
    for a, b in zip(kept, (axis._ni, axis._nf, axis._ndiffs, axis.controller.state,
                           axis.state)):
        assert a.tobytes() == b.tobytes()
    assert any(a.tobytes() != b.tobytes() for a, b in zip(before, kept))   # the feed wrote
    assert axis.answer_newest(NOW0 + 0.4, stamp + 50_000)   # the Python path answers it
    assert not axis._nominal and axis.supervisor.faulted and axis.command_v == 0.0
