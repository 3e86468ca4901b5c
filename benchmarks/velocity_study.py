"""Velocity source without a velocity topic: ``python -m benchmarks.velocity_study``.

Closes the loop offline through :class:`hydraulic_arc.core.axis.Axis` (what controller_node
runs) and :class:`hydraulic_arc.core.simulation.ActuatorSim` with an encoder of
``--counts`` counts per revolution, and compares the tracking of the measured velocity
(``velocity_source: topic``) with the estimate from the quantised angle
(``velocity_source: estimate``) at several low-pass cut-offs. Prints one JSON object per
row: source, cut-off, max |e| after 1 s, rms e, rms of the command's sample-to-sample
change (chatter).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from hydraulic_arc.core.axis import ANGLE, PRESSURE, VELOCITY, Axis, AxisOptions
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.core.setup_config import load_setup
from hydraulic_arc.core.simulation import ActuatorSim


def run_case(scenario: str, counts: int, source: str, cutoff_hz: float,
             duration_s: float, period_s: float, estimator: str = 'tracking') -> dict:
    """Return the metrics of one closed-loop run."""
    setup = load_setup(scenario, 'arcv', 'tuned')
    control = setup.controller.replace(sample_period_s=period_s)
    sensor = setup.sensor.replace(encoder_resolution_rad=2 * math.pi / counts)
    scen = setup.scenario.replace(duration_s=duration_s)
    sim = ActuatorSim(setup.plant, scen, sensor, period_s)
    options = AxisOptions(reference_mode='scenario', velocity_source=source,
                                    velocity_filter=estimator, velocity_filter_hz=cutoff_hz)
    limits = SafetyParams(command_ramp_s=0.0, following_error_limit_rad=1e3,
                          sample_period_tolerance=10.0, stamp_window_s=3600.0)
    axis = Axis(control, limits, options, scen)
    axis.activate()
    n = int(round(duration_s / period_s))
    period_ns = int(round(period_s * 1e9))
    errors, commands = np.empty(n), np.empty(n)
    for k in range(n):
        theta, omega, p_l = sim.measure()
        stamp = k * period_ns
        now = k * period_s
        axis.feed(ANGLE, stamp, theta, now)
        if source == 'topic':
            axis.feed(VELOCITY, stamp, omega, now)
        axis.feed(PRESSURE, stamp, p_l, now)
        errors[k] = sim.x[0] - axis.state[0]          # true θ − y_d
        commands[k] = axis.command_v
        sim.advance(axis.command_v)
    after = int(round(1.0 / period_s))
    return {'scenario': scenario, 'counts_per_rev': counts, 'source': source,
            'filter': estimator if source == 'estimate' else None,
            'cutoff_hz': cutoff_hz if source == 'estimate' else None,
            'max_abs_error_after_1s_rad': float(np.max(np.abs(errors[after:]))),
            'rms_error_rad': float(np.sqrt(np.mean(errors ** 2))),
            'rms_command_step_v': float(np.sqrt(np.mean(np.diff(commands) ** 2))),
            'faults': axis.supervisor.fault_code}


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; print one JSON line per case."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='sine')
    parser.add_argument('--counts', type=int, default=65536)
    parser.add_argument('--duration', type=float, default=3.0)
    parser.add_argument('--period', type=float, default=0.0002)
    parser.add_argument('--cutoffs', default='50,100,200,500')
    args = parser.parse_args(argv)
    print(json.dumps(run_case(args.scenario, args.counts, 'topic', 100.0, args.duration,
                              args.period)))
    for estimator in ('lowpass', 'tracking'):
        for cutoff in (float(c) for c in args.cutoffs.split(',')):
            print(json.dumps(run_case(args.scenario, args.counts, 'estimate', cutoff,
                                      args.duration, args.period, estimator)), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
