"""The valve characterisation and the pressure limit in closed loop, through the axis core.

Closes the loop offline through :class:`hydraulic_arc.core.axis.Axis` (what controller_node
runs per sample, its valve adapter included) and
:class:`hydraulic_arc.core.simulation.ActuatorSim` (the full-order plant with the valve's
dead band, offset and end stops), the value sent going to the simulated valve. Two studies,
one JSON line per case:

- ``deadband``: ARC(v) on ``sine_dist`` (0.2 ms, tuned gains) with an ideal valve, with a
  dead band of ``--pos``/``--neg`` V and an offset of ``--offset`` V, and with the
  compensation set from what ``identify`` reports for that valve (its edges: the offset at
  the band's centre, which gives the same steps; see docs/commissioning.md);
- ``end_stop``: a 0.5 rad target move into an end stop at 0.3 rad with the pressure limit
  on, held, then a move back to 0 rad: the largest |P_L| at the stop, the faults, and the
  tracking after the stop.

    .venv/bin/python benchmarks/valve_study.py deadband
    .venv/bin/python benchmarks/valve_study.py end_stop
"""

import argparse
import json

import numpy as np

from hydraulic_arc.core.axis import ANGLE, PRESSURE, VELOCITY, Axis, AxisOptions
from hydraulic_arc.core.safety import SafetyParams, fault_names
from hydraulic_arc.core.setup_config import load_setup
from hydraulic_arc.core.simulation import ActuatorSim


def closed_loop(axis: Axis, sim: ActuatorSim, samples: int, period_s: float, k0: int = 0,
                on_sample=None) -> dict:
    """Run ``samples`` samples from index ``k0``; return the signals of the run."""
    period_ns = int(round(period_s * 1e9))
    theta_true = np.empty(samples)
    reference = np.empty(samples)
    pressure = np.empty(samples)
    faults = np.empty(samples, dtype=np.int64)
    for i in range(samples):
        k = k0 + i
        if on_sample is not None:
            on_sample(k)
        theta, omega, p_l = sim.measure()
        stamp, now = (k + 1) * period_ns, k * period_s
        axis.feed_message(stamp, ((ANGLE, theta), (VELOCITY, omega)), now)
        axis.feed_message(stamp, ((PRESSURE, p_l),), now)
        theta_true[i], reference[i], pressure[i] = sim.x[0], axis.state[0], sim.x[2]
        faults[i] = axis.supervisor.fault_code
        sim.advance(axis.valve_value)
    return {'theta': theta_true, 'yd': reference, 'p_l': pressure, 'fault': faults}


def deadband_case(label: str, plant_changes: dict, options: dict, duration_s: float) -> dict:
    """ARC(v) on sine_dist through the axis core, with a valve and a compensation."""
    setup = load_setup('sine_dist', 'arcv', 'tuned')
    period_s = setup.controller.sample_period_s
    scenario = setup.scenario.replace(duration_s=duration_s)
    sim = ActuatorSim(setup.plant.replace(**plant_changes), scenario, setup.sensor, period_s)
    limits = SafetyParams(command_ramp_s=0.0, following_error_limit_rad=1e3)
    axis = Axis(setup.controller, limits, AxisOptions(reference_mode='scenario', **options),
                scenario)
    axis.activate()
    run = closed_loop(axis, sim, int(round(duration_s / period_s)), period_s)
    after = int(round(1.0 / period_s)) + 1
    error = run['theta'][after:] - run['yd'][after:]
    return {'study': 'deadband', 'case': label, 'plant': plant_changes, 'compensation': options,
            'max_abs_error_after_1s_rad': float(np.max(np.abs(error))),
            'rms_error_rad': float(np.sqrt(np.mean(error ** 2))),
            'faults': fault_names(int(np.bitwise_or.reduce(run['fault'])))}


def end_stop_case(limit_pa: float) -> dict:
    """A move into an end stop with the pressure limit, then back out."""
    period_s = 0.001
    setup = load_setup('sine', 'arcv', 'tuned', sample_period_s=period_s)
    plant = setup.plant.replace(end_stop_max_rad=0.3)
    scenario = setup.scenario.replace(amplitude_rad=0.0, disturbance_amplitude_nm=0.0)
    sim = ActuatorSim(plant, scenario, setup.sensor, period_s)
    supply = setup.controller.supply_pressure_pa
    limits = SafetyParams(command_ramp_s=0.0, following_error_limit_rad=1e3,
                          pressure_limit_pos_pa=limit_pa, pressure_limit_neg_pa=limit_pa,
                          pressure_limit_band_pa=0.1 * supply)
    axis = Axis(setup.controller, limits, AxisOptions(target_max_velocity_rad_s=1.0), scenario)
    axis.activate()
    moves = {200: 0.5, 4000: 0.0}

    def on_sample(k: int) -> None:
        if k in moves:
            ok, message = axis.set_target(moves[k])
            assert ok, message
    run = closed_loop(axis, sim, 7000, period_s, on_sample=on_sample)
    at_stop = slice(200, 4000)                  # the move into the stop, held there
    error = np.abs(run['theta'] - run['yd'])
    back = error[4000:]                         # the target back inside the travel
    off_stop = int(np.argmax(run['yd'][4000:] < 0.3 - 1e-6))   # the reference leaves it
    tracking = np.flatnonzero(back[off_stop:] > 1e-3)
    return {'study': 'end_stop', 'stop_rad': 0.3, 'target_rad': 0.5,
            'pressure_limit_pa': limit_pa or None, 'supply_pa': supply,
            'band_pa': 0.1 * supply,
            'max_abs_p_l_at_stop_pa': float(np.max(np.abs(run['p_l'][at_stop]))),
            'max_theta_rad': float(np.max(run['theta'])),
            'faults': fault_names(int(np.bitwise_or.reduce(run['fault']))),
            'tracks_within_1mrad_after_s': (float(tracking[-1] + 1) * period_s
                                            if tracking.size else 0.0),
            'max_abs_error_last_s_rad': float(np.max(back[-1000:]))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('study', choices=('deadband', 'end_stop'))
    parser.add_argument('--pos', type=float, default=0.5, help='dead band, positive side (V)')
    parser.add_argument('--neg', type=float, default=0.4, help='dead band, negative side (V)')
    parser.add_argument('--offset', type=float, default=0.1, help='valve offset (V)')
    parser.add_argument('--duration', type=float, default=6.0)
    args = parser.parse_args(argv)
    if args.study == 'deadband':
        valve = {'valve_deadband_pos_v': args.pos, 'valve_deadband_neg_v': args.neg,
                 'valve_offset_v': args.offset}
        # What identify reports for this valve without a known offset: the edges, split at
        # the band's centre (the same steps around the same null).
        centre = args.offset + (args.pos - args.neg) / 2
        half = (args.pos + args.neg) / 2
        compensation = {'valve_offset': centre, 'valve_deadband_pos_v': half,
                        'valve_deadband_neg_v': half, 'valve_deadband_threshold_v': 0.005}
        for label, plant, options in (('ideal valve', {}, {}),
                                      ('dead band, no compensation', valve, {}),
                                      ('dead band, compensated', valve, compensation)):
            print(json.dumps(deadband_case(label, plant, options, args.duration)), flush=True)
    else:
        for limit in (0.0, 0.8e7, 1.0e7):
            print(json.dumps(end_stop_case(limit)), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
