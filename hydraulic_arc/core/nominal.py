"""The compiled nominal path: controller_node's per-sample work where every check passes.

:class:`hydraulic_arc.core.axis.Axis` answers every sample in Python. On a rig (the angle
and the velocity in one JointState: ``velocity_source: angle_message``, or ``topic`` with
``angle`` and ``velocity`` remapped to one topic as rig.launch.py does; or on a JointState
topic each, as the simulator sends them; ``pressure_source: load``, equal stamps; the first
joint of a JointState or the one ``joint_name`` names) almost every sample is *nominal*:
its messages have the layouts seen before, a stamp that advances by about T_s,
plausible values, an error within the limit, a command inside the soft limits. Such a
sample cost the node's Python about 107 µs cold on a 2-core VM (docs/per-sample-path.md);
these kernels do the very same arithmetic compiled, from the messages' bytes to the answer.

The contract with the Python path, which stays the one that decides every other case:

- **The kernels never latch a fault and never decide anything the Python path would
  decide differently.** Each kernel first checks everything that could make the sample
  non-nominal (a layout or stamp it does not know, a join it does not hold, a stamp check,
  an overrun, the age, plausibility, a reference it does not have, the following error,
  a command that is not finite or meets a soft limit). If any check fails it returns
  :data:`BAIL` *before writing anything* (the law's state, which the law writes as it
  runs, is restored), and the Axis hands the same message, unchanged, to its Python
  path (:meth:`Axis.sync` first writes the compiled state back).
- **The state is one state.** While the compiled path runs, the values it changes live in
  two arrays (:data:`I` and :data:`F` indices below); :meth:`Axis.sync` copies them back
  into the Axis's attributes before any other method reads them. A test feeds random
  streams to a Python-only Axis and to one with this path and compares every output and,
  after each sync, every attribute, with tolerance 0 (``test/test_nominal.py``).
- **The arithmetic is Python's**: the same operations in the same order on the same
  float64 values; ``max``/``min`` keep Python's choice between equal values (the first),
  ``round`` is ``np.rint`` (both round half to even), the median of the stamp differences
  is the mean of the middle two as :func:`statistics.median` computes it.

Equations: the law is :func:`hydraulic_arc.core.controllers.controller_step` itself
(e, p of (21); the adaptive term (24) with the projection (16)–(18) and the varying bound
(39); the robust terms (25), (29)–(30); see ``controllers._arc_step``), called on the same
state row; the reference is the table of (23) the Python path built.
"""

from __future__ import annotations

import numpy as np

from hydraulic_arc.core._jit import njit
from hydraulic_arc.core.controllers import I_E, I_U, controller_step_record

#: Kernel results: taken (HELD_NOW: and it completed a sample, now held for the answer).
DONE, BAIL, NOTHING, HELD_NOW = 0, 1, 2, 3

NS = 1_000_000_000
PERIOD_BLOCK = 64

# -- the integer state (I) ------------------------------------------------------------------
(RECV_ANGLE, RECV_VELOCITY, RECV_PRESSURE, LATEST_ANGLE, LATEST_VELOCITY, LATEST_PRESSURE,
 PEND_STAMP, PEND_MASK, LAST_NS, N_DIFFS, HELD, HELD_STAMP, SKIPPED, SKIPPING, LAST_SKIPPED,
 CYCLING, LAST_OVERRUN, OVERRUNS, LONGEST, SAMPLES, STAMP_NS, K, STEPS, ANCHOR_NS, START_NS,
 HAS_MEASURED, HAS_ERROR_T, ANSWERED,
 # parameters (read only here); J_BITS: the channels of the joint message (JOINT_BITS: the
 # angle and the velocity of one JointState; ANGLE_BIT: the angle, the velocity on a topic
 # of its own, V_SIZE and V_AT)
 WINDOW_NS, PERIOD_NS, REF_MODE, J_SIZE, J_POS_AT, J_VEL_AT, P_SIZE, P_AT, J_BITS, V_SIZE,
 V_AT, N_I) = range(40)

# -- the float state (F) --------------------------------------------------------------------
(PEND_THETA, PEND_OMEGA, PEND_P, LAST_NOW, ANCHOR_S, AXIS_TIME, MEASURED, HELD_THETA,
 HELD_OMEGA, HELD_P, LAST_SAMPLE_S, ERROR_T, VALVE_LAST, COMMAND, VALVE_VALUE,
 # parameters
 PERIOD_S, TOLERANCE, MAX_OVERRUN, MAX_AGE, ANGLE_MIN, ANGLE_MAX, VELOCITY_LIMIT, SUPPLY,
 FE_LIMIT, RAMP_S, RAMP_FROM, RAMP_LIMIT, COMMAND_LIMIT, SOFT_MIN, SOFT_MAX, SLEW, OFFSET,
 GAIN, REF_Y, REF_Y1, REF_Y2, P2P_START, P2P_DURATION, N_F) = range(39)

#: Channel bits of the join (ANGLE, VELOCITY, PRESSURE of hydraulic_arc.core.axis).
ANGLE_BIT, VELOCITY_BIT, PRESSURE_BIT = 0b001, 0b010, 0b100
JOINT_BITS, ALL_BITS = ANGLE_BIT | VELOCITY_BIT, 0b111

#: REF_MODE: the reference of the sample, as Axis._reference gives it.
REF_HOLD, REF_TABLE, REF_AFTER_MOVE = 0, 1, 2


@njit
def _py_max(a, b):
    """Python's ``max(a, b)``: ``a`` unless ``b > a``."""
    return b if b > a else a


@njit
def _py_min(a, b):
    """Python's ``min(a, b)``: ``a`` unless ``b < a``."""
    return b if b < a else a


@njit
def _layout_ok(b, size, pos, val):
    if b.size != size:
        return False
    for i in range(pos.size):
        if b[pos[i]] != val[i]:
            return False
    return True


@njit
def _f64(b, at):
    return b[at:at + 8].view(np.float64)[0]


@njit
def _hold_newest(ints, floats, diffs, stamp, theta, omega, p_l, now):
    """Axis._hold_newest on a nominal stamp: the stamp checks, then hold the sample.

    Returns BAIL (nothing written) where Axis._check_stamp would drop, latch or restart
    the stream; else DONE, the sample held.
    """
    last = ints[LAST_NS]
    diff = stamp - last
    if diff <= 0:                      # a duplicate (dropped) or a stamp back (Python)
        return BAIL
    steady_ns = np.int64((now - floats[LAST_NOW]) * 1e9)
    if diff > _py_max(steady_ns, ints[PERIOD_NS]) + ints[WINDOW_NS]:
        return BAIL                    # a stamp jump, or a late first sample (Python)
    n = ints[N_DIFFS]
    measured = 0.0
    if n + 1 == PERIOD_BLOCK:
        block = diffs.copy()
        block[n] = diff
        block.sort()
        half = PERIOD_BLOCK // 2
        measured = (block[half - 1] + block[half]) / 2 * 1e-9   # statistics.median
        expected = floats[PERIOD_S]
        if abs(measured - expected) > floats[TOLERANCE] * expected:
            return BAIL                # sample_period_mismatch latches (Python)
    # -- commit
    ints[LAST_NS] = stamp
    floats[LAST_NOW] = now
    floats[AXIS_TIME] = _py_max((stamp - ints[ANCHOR_NS]) * 1e-9, now - floats[ANCHOR_S])
    diffs[n] = diff
    if n + 1 == PERIOD_BLOCK:
        ints[N_DIFFS] = 0
        floats[MEASURED] = measured
        ints[HAS_MEASURED] = 1
    else:
        ints[N_DIFFS] = n + 1
    if ints[HELD]:
        ints[SKIPPED] += 1
        ints[SKIPPING] += 1
    ints[HELD] = 1
    ints[HELD_STAMP] = stamp
    floats[HELD_THETA] = theta
    floats[HELD_OMEGA] = omega
    floats[HELD_P] = p_l
    return DONE


@njit
def _stamp(b):
    """The header stamp at offset 4 (``<iI``); -1 for an invalid one (nanosec ≥ 1e9)."""
    nanosec = np.int64(b[8:12].view(np.uint32)[0])
    if nanosec >= NS:
        return np.int64(-1)
    return np.int64(b[4:8].view(np.int32)[0]) * NS + nanosec


@njit
def _feed(ints, floats, diffs, stamp, bits, theta, omega, p_l, now):
    """Axis.feed of one message's channels (``bits``), deferred, on a nominal join."""
    if stamp < 0:
        return BAIL
    last = ints[LAST_NS]
    if last - stamp > ints[WINDOW_NS]:
        return BAIL                    # stamp_implausible on arrival (Python)
    mask = ints[PEND_MASK]
    if mask != 0 and ints[PEND_STAMP] != stamp:
        return BAIL                    # a second sample in the join table (Python)
    if mask == 0 and stamp == last:
        return BAIL                    # a re-sent sample: dropped (Python)
    if mask & bits:
        return BAIL                    # the same channel twice
    if mask | bits == ALL_BITS:
        if not bits & ANGLE_BIT:
            theta = floats[PEND_THETA]
        if not bits & VELOCITY_BIT:
            omega = floats[PEND_OMEGA]
        if not bits & PRESSURE_BIT:
            p_l = floats[PEND_P]
        if _hold_newest(ints, floats, diffs, stamp, theta, omega, p_l, now) != DONE:
            return BAIL
        ints[PEND_MASK] = 0
        result = HELD_NOW
    else:
        result = DONE
        ints[PEND_STAMP] = stamp
        ints[PEND_MASK] = mask | bits
        if bits & ANGLE_BIT:
            floats[PEND_THETA] = theta
        if bits & VELOCITY_BIT:
            floats[PEND_OMEGA] = omega
        if bits & PRESSURE_BIT:
            floats[PEND_P] = p_l
    if bits & ANGLE_BIT:
        ints[RECV_ANGLE] += 1
        ints[LATEST_ANGLE] = stamp
    if bits & VELOCITY_BIT:
        ints[RECV_VELOCITY] += 1
        ints[LATEST_VELOCITY] = stamp
    if bits & PRESSURE_BIT:
        ints[RECV_PRESSURE] += 1
        ints[LATEST_PRESSURE] = stamp
    return result


@njit
def feed_joint_state(b, pos, val, ints, floats, diffs, now):
    """A raw JointState (the angle, and the velocity where J_BITS has it, of its joint): DONE
    or HELD_NOW, or BAIL untouched."""
    if not _layout_ok(b, ints[J_SIZE], pos, val):
        return BAIL
    bits = ints[J_BITS]
    omega = _f64(b, ints[J_VEL_AT]) if bits & VELOCITY_BIT else 0.0
    return _feed(ints, floats, diffs, _stamp(b), bits, _f64(b, ints[J_POS_AT]), omega, 0.0,
                 now)


@njit
def feed_velocity(b, pos, val, ints, floats, diffs, now):
    """A raw JointState of the velocity topic (the velocity of its joint): DONE or HELD_NOW,
    or BAIL untouched."""
    if not _layout_ok(b, ints[V_SIZE], pos, val):
        return BAIL
    return _feed(ints, floats, diffs, _stamp(b), VELOCITY_BIT, 0.0, _f64(b, ints[V_AT]), 0.0,
                 now)


@njit
def feed_fluid_pressure(b, pos, val, ints, floats, diffs, now):
    """A raw FluidPressure (the load pressure): DONE or HELD_NOW, or BAIL untouched."""
    if not _layout_ok(b, ints[P_SIZE], pos, val):
        return BAIL
    return _feed(ints, floats, diffs, _stamp(b), PRESSURE_BIT, 0.0, 0.0,
                 _f64(b, ints[P_AT]), now)


@njit
def answer_newest(ints, floats, table, kind, ctrl, cstate, internals, state, now, wall_ns):
    """Axis.answer_newest on a nominal held sample: DONE, NOTHING held, or BAIL untouched.

    ``wall_ns`` < 0: no age check (simulated time).
    """
    if not ints[HELD]:
        return NOTHING
    skipped = ints[SKIPPING]
    overrun = skipped != 0 and ints[CYCLING] != 0
    period_s = floats[PERIOD_S]
    if overrun and floats[MAX_OVERRUN] > 0.0 and skipped * period_s > floats[MAX_OVERRUN]:
        return BAIL                    # overrun latches (Python)
    stamp = ints[HELD_STAMP]
    theta, omega, p_l = floats[HELD_THETA], floats[HELD_OMEGA], floats[HELD_P]
    if wall_ns >= 0:
        limit = floats[MAX_AGE]
        if limit > 0.0 and not (wall_ns - stamp) * 1e-9 <= limit:
            return BAIL                # sample_stale latches (Python)
    if not (floats[ANGLE_MIN] <= theta <= floats[ANGLE_MAX]
            and abs(omega) <= floats[VELOCITY_LIMIT] and abs(p_l) <= floats[SUPPLY]):
        return BAIL                    # sensor_implausible latches (Python)
    k = np.int64(np.rint((stamp - ints[START_NS]) / (period_s * 1e9)))
    last_k = ints[K]
    dt_s = (k - last_k) * period_s if last_k >= 0 else period_s
    mode = ints[REF_MODE]
    if mode == REF_HOLD:
        yd, yd1, yd2 = floats[REF_Y], floats[REF_Y1], floats[REF_Y2]
    elif mode == REF_TABLE:
        if not 0 <= k < table.shape[1]:
            return BAIL                # past the table: the trajectory itself (Python)
        yd, yd1, yd2 = table[0, k], table[1, k], table[2, k]
    else:
        if not k * period_s - floats[P2P_START] >= floats[P2P_DURATION]:
            return BAIL                # the move still runs (Python)
        yd, yd1, yd2 = floats[REF_Y], floats[REF_Y1], floats[REF_Y2]
    kept_state = cstate.copy()
    kept_internals = internals.copy()
    u_law = controller_step_record(kind, ctrl, cstate, theta, omega, p_l, yd, yd1, yd2,
                                   internals)
    error = state[I_E]
    t_s = floats[AXIS_TIME]
    bail = not (np.isfinite(error) and abs(error) <= floats[FE_LIMIT])   # following error
    bail = bail or not np.isfinite(u_law)
    soft = ((theta >= floats[SOFT_MAX] and u_law > 0.0)
            or (theta <= floats[SOFT_MIN] and u_law < 0.0))
    if bail or soft:
        cstate[:] = kept_state
        internals[:] = kept_internals
        return BAIL
    ramp_s, command_limit = floats[RAMP_S], floats[COMMAND_LIMIT]
    elapsed = t_s - floats[RAMP_FROM]
    if ramp_s <= 0.0 or elapsed >= ramp_s:
        limit = command_limit
    else:
        limit = _py_min(floats[RAMP_LIMIT] * _py_max(elapsed, 0.0) / ramp_s, command_limit)
    u = _py_min(_py_max(u_law, -limit), limit)
    command = u
    if floats[SLEW] > 0.0:
        step = floats[SLEW] * _py_max(dt_s, 0.0)
        last_v = floats[VALVE_LAST]
        command = _py_min(_py_max(command, last_v - step), last_v + step)
    # -- commit
    ints[HELD] = 0
    ints[SKIPPING] = 0
    ints[LAST_SKIPPED] = skipped
    ints[CYCLING] = 1
    ints[LAST_OVERRUN] = 1 if overrun else 0
    if overrun:
        ints[OVERRUNS] += 1
        ints[LONGEST] = _py_max(ints[LONGEST], skipped)
    ints[SAMPLES] += 1
    ints[STAMP_NS] = stamp
    ints[K] = k
    ints[STEPS] += 1
    ints[ANSWERED] += 1
    ints[HAS_ERROR_T] = 1
    floats[ERROR_T] = t_s
    floats[LAST_SAMPLE_S] = now
    floats[VALVE_LAST] = command
    floats[COMMAND] = u
    floats[VALVE_VALUE] = floats[OFFSET] + floats[GAIN] * command
    state[I_U] = u
    state[state.size - 1] = 0.0        # the fault bits: none
    return DONE


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now, on a scratch state.

    The first call of a numba function compiles it: seconds, or tens of milliseconds from
    the cache. In the first nominal sample's callback that would make the sample stale;
    :class:`hydraulic_arc.core.axis.Axis` calls this where it is configured for the path.
    """
    from hydraulic_arc.core.controllers import INTERNALS, Controller
    from hydraulic_arc.core.params import ControllerParams

    law = Controller(ControllerParams())
    ints, floats = np.zeros(N_I, dtype=np.int64), np.zeros(N_F)
    ints[J_SIZE] = ints[P_SIZE] = ints[V_SIZE] = -1   # no layout: the feeds return BAIL
    # Typed as the Axis calls them: read-only bytes (np.frombuffer), C-contiguous arrays.
    data, none = np.frombuffer(bytes(16), np.uint8), np.zeros(0, dtype=np.int64)
    diffs = np.zeros(PERIOD_BLOCK, dtype=np.int64)
    feed_joint_state(data, none, none.astype(np.uint8), ints, floats, diffs, 0.0)
    feed_fluid_pressure(data, none, none.astype(np.uint8), ints, floats, diffs, 0.0)
    feed_velocity(data, none, none.astype(np.uint8), ints, floats, diffs, 0.0)
    state = np.zeros(len(INTERNALS) + 1)
    ints[HELD] = 1                                  # a held sample, answered once
    floats[ANGLE_MAX] = floats[VELOCITY_LIMIT] = floats[SUPPLY] = 1.0
    floats[PERIOD_S], floats[FE_LIMIT] = 1e-3, 1.0
    answer_newest(ints, floats, np.zeros((3, 0)), law._kind, law._kernel, law.state.copy(),
                  state[:-1], state, 0.0, -1)


def layout_arrays(pieces) -> tuple[np.ndarray, np.ndarray]:
    """Return a remembered layout's constant bytes as (positions, values) arrays."""
    positions, values = [], []
    for at, const in pieces:
        positions.extend(range(at, at + len(const)))
        values.extend(const)
    return np.array(positions, dtype=np.int64), np.array(values, dtype=np.uint8)


__all__ = ['DONE', 'BAIL', 'NOTHING', 'HELD_NOW', 'feed_joint_state', 'feed_velocity',
           'feed_fluid_pressure', 'answer_newest', 'layout_arrays']
