"""The soak's injectors, one function per abuse, and the schedule that draws them.

Each injector takes the harness and the run's numpy Generator, injects its abuse, runs the
checks of its event (``soak.expect_zero`` / ``soak.expect_no_fault``) and returns the
:class:`~hydraulic_arc.tools.soak.event.Event`.
"""

from __future__ import annotations

import math
import signal
import struct
import time
from typing import Any, Callable, Sequence

import numpy as np

from hydraulic_arc.tools.soak.event import (ACTIVATE, CLEANUP, CONFIGURE, DEACTIVATE,
                                            DETECT_WAIT_S, FOREIGN_DETECT_S, FOREIGN_VALUE,
                                            GAP_S, INJECTED_KINDS, LEAD_NS, PERIOD_S,
                                            STAMP_TRIES, WATCHDOG_S, Event)
from hydraulic_arc.tools.soak.harness import Soak


def inject_nan(soak: Soak, rng: np.random.Generator) -> Event:
    """NaN or ±inf on one sensor topic in 1-5 complete samples (stamped now)."""
    topic = str(rng.choice(['angle', 'velocity', 'load_pressure']))
    value = float(rng.choice([math.nan, math.inf, -math.inf]))
    n = int(rng.integers(1, 6))
    event = Event('nan', f'{topic}={value} x{n}', soak.elapsed(), 'sensor_implausible',
                  limit_s=0.0)
    t0 = time.monotonic()
    stamps = []
    for _ in range(n):
        stamps.append(time.time_ns() + LEAD_NS)
        soak.sample(stamps[-1], {'angle': soak.theta(), topic: value})
        soak.spin(PERIOD_S)
    soak.expect_zero(event, t0, 2, stamps=stamps)
    return event


def inject_stall(soak: Soak, rng: np.random.Generator) -> Event:
    """The simulator stopped (SIGSTOP) for 0.4-1.2 s: no sample arrives."""
    stall_s = float(rng.uniform(0.4, 1.2))
    timeout_s = float(soak.node_params.get('safety.sensor_timeout_s', 0.25))
    event = Event('stall', f'{stall_s:.2f} s', soak.elapsed(), 'sensor_timeout',
                  limit_s=timeout_s + WATCHDOG_S)
    t0 = time.monotonic()
    event.wall_stop_ns = time.time_ns()     # the bag's clock: stall_times_from_bag
    soak.children.signal('actuator_sim_node', signal.SIGSTOP)
    try:
        soak.spin(stall_s)
    finally:
        soak.children.signal('actuator_sim_node', signal.SIGCONT)
    soak.expect_zero(event, t0, 1)
    return event


def inject_stamp(soak: Soak, rng: np.random.Generator) -> Event:
    """One complete sample with an implausible stamp (future, past, 1970, step, invalid)."""
    variant = str(rng.choice(['future_1h', 'past', 'epoch_1970', 'clock_step',
                              'nanosec_invalid']))
    now = time.time_ns()
    stamp = {'future_1h': now + 3600 * 10 ** 9,
             'past': now - int(rng.uniform(0.5, 30.0) * 1e9),
             'epoch_1970': 10 ** 9,
             'clock_step': now + int(rng.uniform(0.5, 5.0) * 1e9),
             'nanosec_invalid': now}[variant]
    event = Event('stamp', variant, soak.elapsed(), 'stamp_implausible', limit_s=0.0)
    t0 = time.monotonic()
    if variant == 'nanosec_invalid':
        # nanosec = 0xffffffff (sec of now): not a valid builtin_interfaces/Time. Either
        # outcome is safe and documented: the axis latches a stamp fault (answered with
        # stamp 0), or the wire parser rejects the message as malformed (dropped, counted
        # in corrupt_messages, never used).
        soak.spin(0.6, lambda: soak.corrupt_counted is not None)
        before = soak.corrupt_counted or 0
        for topic, cdr in soak.cdr.items():
            data = bytearray(cdr.pack(stamp, soak.theta() if topic == 'angle' else 0.0))
            struct.pack_into('<I', data, 8, 0xffffffff)
            soak.pubs[topic].publish(bytes(data))
        want = before + len(soak.cdr)
        outcome = soak.spin(DETECT_WAIT_S, lambda: soak.fault_seen(t0, 16)()
                            or (soak.corrupt_counted or 0) >= want)
        if outcome and not soak.fault_seen(t0, 16)():
            event.expect, event.limit_s = 'stamp fault, or dropped as corrupt', None
            event.detected = soak.corrupt_counted == want
            event.detail = (f'dropped as corrupt: corrupt_messages {before} -> '
                            f'{soak.corrupt_counted};')
            soak.expect_no_fault(event, t0, settle_s=0.0)
            return event
        answered = [0]
    else:
        # A sample stamped in the past latches on the arrival of its first message (core.axis,
        # input assembly), but it may never be answered: a simulator sample completed
        # meanwhile makes the join drop it. A broken driver clock sends many; up to
        # STAMP_TRIES samples (one sample period apart) until the fault shows.
        answered = []
        for i in range(STAMP_TRIES):
            answered.append(stamp + i * int(PERIOD_S * 1e9))
            soak.sample(answered[-1], {'angle': soak.theta()})
            if soak.spin(0.05, soak.fault_seen(t0, 16)):
                break
        event.detail = f'{len(answered)} sample(s) sent;'
    # No stamp variant needs its own answer: the controller answers only the newest complete
    # sample, so a simulator sample taken in the same drain supersedes an injected
    # future one (its fault latched on the way), as the join drops a past one. The fault and
    # the 0 V are what count; an injected sample that is answered must carry both.
    soak.expect_zero(event, t0, 16, stamps=answered, require_answer=False)
    return event


def corrupt_messages(rng: np.random.Generator, cdr: dict[str, Any]
                     ) -> list[tuple[str, str, bytes]]:
    """Return 1-5 malformed CDR messages (topic, variant, bytes) built from valid ones."""
    from hydraulic_arc.bags import recording

    out = []
    position_at = recording.joint_state_template([recording.JOINT_NAME], n_position=1) \
        .dtype.fields['position'][1]
    for _ in range(int(rng.integers(1, 6))):
        topic = str(rng.choice(['angle', 'load_pressure']))
        variant = str(rng.choice(['truncated', 'huge_count', 'encapsulation_0x03',
                                  'first_byte_0x7f']))
        if topic == 'load_pressure' and variant == 'huge_count':
            variant = 'truncated'           # FluidPressure has no sequence
        data = bytearray(cdr[topic].pack(time.time_ns(), 0.0))
        if variant == 'truncated':
            # At least 8 bytes short: padding to a multiple of 4 cannot complete it.
            data = data[:int(rng.integers(8, len(data) - 7))]
        elif variant == 'huge_count':
            # The position count (1) precedes position[0], maybe with alignment padding.
            at = next(i for i in range(position_at - 4, 0, -4)
                      if struct.unpack_from('<I', data, i)[0] == 1)
            struct.pack_into('<I', data, at, 0xffffffff)
        elif variant == 'encapsulation_0x03':
            data[1] = 0x03
        else:
            data[0] = 0x7f
        out.append((topic, variant, bytes(data)))
    return out


def inject_corrupt(soak: Soak, rng: np.random.Generator) -> Event:
    """Malformed CDR on the sensor topics: dropped and counted, no fault, no change."""
    messages = corrupt_messages(rng, soak.cdr)
    event = Event('corrupt', ','.join(f'{t}:{v}' for t, v, _ in messages), soak.elapsed(),
                  'counted in corrupt_messages')
    soak.spin(0.6, lambda: soak.corrupt_counted is not None)
    before = soak.corrupt_counted
    t0 = time.monotonic()
    for topic, _, data in messages:
        soak.pubs[topic].publish(data)
        soak.spin(PERIOD_S)
    want = (before or 0) + len(messages)
    counted = soak.spin(DETECT_WAIT_S, lambda: (soak.corrupt_counted or 0) >= want)
    event.detected = before is not None and counted and soak.corrupt_counted == want
    event.detail = f'corrupt_messages {before} -> {soak.corrupt_counted} (sent {len(messages)});'
    soak.expect_no_fault(event, t0, settle_s=0.0)
    return event


def inject_lifecycle(soak: Soak, rng: np.random.Generator) -> Event:
    """Invalid change_state requests; the node answers success: false and keeps running."""
    variant = str(rng.choice(['configure_while_active', 'activate_while_active',
                              'cleanup_while_active', 'unknown_id', 'deactivate_twice']))
    event = Event('lifecycle', variant, soak.elapsed(), 'refused, node alive')
    t0 = time.monotonic()
    if variant == 'deactivate_twice':
        event.expect, event.limit_s = 'refused, 0 V while inactive', 0.0
        first = soak.transition(DEACTIVATE)
        second = soak.transition(DEACTIVATE)        # deactivate while inactive
        third = soak.transition(CONFIGURE)          # configure while inactive
        state = soak.lifecycle()
        event.detected = first and not second and not third and state == 'inactive'
        event.detail = (f'deactivate {first}, deactivate again {second}, configure {third}, '
                        f'state {state};')
        soak.expect_zero(event, t0, 0, restore=soak.reactivate)
        return event
    transition = {'configure_while_active': CONFIGURE, 'activate_while_active': ACTIVATE,
                  'cleanup_while_active': CLEANUP, 'unknown_id': 99}[variant]
    answered = soak.transition(transition)
    state = soak.lifecycle()
    event.detected = not answered and state == 'active'
    event.detail = f'success {answered}, state {state};'
    soak.expect_no_fault(event, t0)
    return event


#: Parameter changes: (name, value, must be accepted). Valid ones are restored afterwards.
PARAMETER_CHANGES = (
    ('safety.following_error_limit_rad', 0.12, True),
    ('control.ks1', 4000.0, True),
    ('safety.sensor_timeout_s', 0.3, True),
    ('control.k1', -5.0, False),                          # outside the declared range
    ('control.k1', math.nan, False),
    ('control.k1', 'abc', False),                         # wrong type
    ('safety.following_error_window_s', 0.01, False),     # below the delay: a relation
    ('control.inertia_min_kgm2', 1e3, False),             # above inertia_max_kgm2
    ('scenario', 'p2p', False),                           # read-only
)


def inject_params(soak: Soak, rng: np.random.Generator) -> Event:
    """One parameter change: a valid one applied (then restored) or an invalid one rejected."""
    name, value, valid = PARAMETER_CHANGES[int(rng.integers(len(PARAMETER_CHANGES)))]
    event = Event('params', f'{name}={value!r}', soak.elapsed(),
                  'applied' if valid else 'rejected, value kept')
    t0 = time.monotonic()
    old = soak.param(name)
    ok, reason = soak.set_param(name, value)
    now = soak.param(name)
    if valid:
        restored, _ = soak.set_param(name, old)
        event.detected = ok and now == value and restored and soak.param(name) == old
    else:
        event.detected = not ok and (now == old or (isinstance(old, float) and math.isnan(old)
                                                    and math.isnan(now)))
    event.detail = f'successful {ok} ({reason}); value {old!r} -> {now!r};'
    soak.expect_no_fault(event, t0)
    return event


def inject_foreign(soak: Soak, rng: np.random.Generator) -> Event:
    """A second publisher on valve_command (sending -0.0 V) until the fault is seen."""
    rate_hz = float(rng.choice([10.0, 50.0, 200.0]))
    event = Event('foreign', f'{rate_hz:g} Hz', soak.elapsed(), 'foreign_commander',
                  limit_s=FOREIGN_DETECT_S)
    from hydraulic_arc.nodes.common import raw_publisher

    pub = raw_publisher(soak.node, soak._foreign_type, 'valve_command', soak._control_qos)
    data = struct.pack('<4sd', b'\x00\x01\x00\x00', FOREIGN_VALUE)
    last = [0.0]

    def send() -> None:
        if time.monotonic() - last[0] >= 1.0 / rate_hz:
            last[0] = time.monotonic()
            pub.publish(data)
    t0 = time.monotonic()

    def restore() -> tuple[bool, str]:
        soak.node.destroy_publisher(pub)
        return soak.reset_fault(retry_s=5.0)
    soak.expect_zero(event, t0, 64, restore=restore, while_waiting=send)
    return event


#: The injectors: kind → function (the module docstring's table).
INJECTORS: dict[str, Callable[[Soak, np.random.Generator], Event]] = {
    'nan': inject_nan, 'stall': inject_stall, 'stamp': inject_stamp,
    'corrupt': inject_corrupt, 'lifecycle': inject_lifecycle, 'params': inject_params,
    'foreign': inject_foreign}
assert tuple(INJECTORS) == INJECTED_KINDS, 'event.INJECTED_KINDS names the injectors'


def schedule(rng: np.random.Generator, kinds: Sequence[str]):
    """Yield (gap before, kind) forever: first every kind once in random order, then at random."""
    for kind in rng.permutation(list(kinds)):
        yield float(rng.uniform(*GAP_S)), str(kind)
    while True:
        yield float(rng.uniform(*GAP_S)), str(rng.choice(list(kinds)))
