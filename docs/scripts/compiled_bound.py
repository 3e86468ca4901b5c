"""A bound, not the shipped path: what one compiled call per sample costs, hot and cold.

The controller's per-sample Python costs about 44 µs hot and about 107 µs cold (``relay_floor
python-path 5000 --no-publish [--sleep]``, docs/per-sample-path.md). This script times the
smallest form a compiled nominal path could take: from the two messages' bytes
(``np.frombuffer``), one numba call reads both stamps and the three values at their offsets
in the CDR layouts, checks that the stamps agree and the values are within bounds, runs the
shipped law (``controllers.controller_step``, ARC(v), the 1 ms gains) on a hold reference,
limits the command and writes both outputs into their CDR layouts, whose bytes are then
taken (``tobytes``). It has no join table, no stamp-period check, no fault latching and no
statistics, which the real path would need, so its cost is a lower bound.

    .venv/bin/python docs/scripts/compiled_bound.py busy    # spin between samples (hot)
    .venv/bin/python docs/scripts/compiled_bound.py sleep   # sleep between samples (cold)

Prints the fastest sample, the median and the mean of 5,000 samples (thread CPU time, µs).
"""

import sys
import time

import numpy as np
from numba import njit

from hydraulic_arc.bags.wire import (CdrMessage, float64_template, fluid_pressure_template,
                                     joint_state_template)
from hydraulic_arc.core import controllers
from hydraulic_arc.core.axis import STATE_NAMES
from hydraulic_arc.core.setup_config import load_setup

NS = 1_000_000_000


@njit(cache=False)
def _f64(b: np.ndarray, at: int) -> float:
    return b[at:at + 8].view(np.float64)[0]


@njit(cache=False)
def _stamp(b: np.ndarray, at: int) -> int:
    sec = np.int64(b[at:at + 4].view(np.int32)[0])
    return sec * NS + np.int64(b[at + 4:at + 8].view(np.uint32)[0])


@njit(cache=False)
def sample(kind, ctrl, cstate, jb, pb, at, bounds, out_cmd, out_state, internals):
    """One nominal sample: 0 when answered, > 0 where the real path would take over."""
    stamp = _stamp(jb, at[0])
    if _stamp(pb, at[3]) != stamp:
        return 1
    theta, omega, p_l = _f64(jb, at[1]), _f64(jb, at[2]), _f64(pb, at[4])
    if not (abs(theta) < bounds[0] and abs(omega) < bounds[1] and abs(p_l) < bounds[2]):
        return 2
    u = controllers.controller_step(kind, ctrl[0], cstate, theta, omega, p_l, 0.0, 0.0, 0.0,
                                    internals)
    u = min(max(u, -bounds[3]), bounds[3])
    out_cmd[at[5]:at[5] + 8].view(np.float64)[0] = u
    state = out_state[at[6]:at[6] + 8 * internals.size].view(np.float64)
    for i in range(internals.size):
        state[i] = internals[i]
    return 0


def main() -> int:
    mode = sys.argv[1] if len(sys.argv) > 1 else 'busy'
    setup = load_setup('sine_dist', 'arcv', sample_period_s=0.001)
    law = controllers.Controller(setup.controller)
    joint_t = joint_state_template(['vane'], n_position=1, n_velocity=1)
    pressure_t = fluid_pressure_template()
    command_t = float64_template()
    state_t = joint_state_template(STATE_NAMES, n_position=len(STATE_NAMES))
    joint, pressure = CdrMessage(joint_t, 'position'), CdrMessage(pressure_t, 'fluid_pressure')
    at = np.array([joint_t.dtype.fields['sec'][1], joint_t.dtype.fields['position'][1],
                   joint_t.dtype.fields['velocity'][1], pressure_t.dtype.fields['sec'][1],
                   pressure_t.dtype.fields['fluid_pressure'][1],
                   command_t.dtype.fields['data'][1], state_t.dtype.fields['position'][1]],
                  dtype=np.int64)
    out_cmd = np.frombuffer(bytearray(command_t.template), np.uint8).copy()
    out_state = np.frombuffer(bytearray(state_t.template), np.uint8).copy()
    internals = np.zeros(len(controllers.INTERNALS))
    bounds = np.array([10.0, 100.0, 1e8, setup.controller.command_limit_v])
    period = 1_000_000
    start = (time.time_ns() // period + 5) * period
    times = []
    answer = -1
    for k in range(6000):
        stamp = start + k * period
        if mode == 'sleep':
            time.sleep(max(stamp + 50_000 - time.time_ns(), 0) * 1e-9)
        while time.time_ns() < stamp + 50_000:
            pass
        joint_bytes, pressure_bytes = joint.pack(stamp, 0.001), pressure.pack(stamp, 2e5)
        begin = time.thread_time_ns()
        answer = sample(law._kind, law._kernel, law.state,
                        np.frombuffer(joint_bytes, np.uint8),
                        np.frombuffer(pressure_bytes, np.uint8), at, bounds, out_cmd,
                        out_state, internals)
        command, state = out_cmd.tobytes(), out_state.tobytes()
        if k >= 1000:
            times.append(time.thread_time_ns() - begin)
    times.sort()
    print(f'{mode}: fastest {times[0] / 1e3:.1f} µs, median {times[len(times) // 2] / 1e3:.1f} '
          f'µs, mean {sum(times) / len(times) / 1e3:.1f} µs (last answer {answer}, '
          f'{len(command) + len(state)} bytes out)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
