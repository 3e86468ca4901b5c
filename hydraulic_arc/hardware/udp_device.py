"""A fieldbus drive emulated in a process of its own: the plant on its own clock, over UDP.

``python -m hydraulic_arc.hardware.udp_device --port 47100 --rate 5000`` runs the simulated
axis (``actuator_sim.yaml``'s plant and sensors, :class:`~hydraulic_arc.core.simulation.
ActuatorSim`) on the grid n·T_s of CLOCK_MONOTONIC. Each cycle it

1. takes the newest command datagram (:mod:`hydraulic_arc.hardware.udp`); the host that
   sent it is where the samples go;
2. zeroes its valve when no command came for ``--watchdog-s`` or the enable flag is off
   (its own watchdog, whatever the controller does: a line on stdout when it trips and when
   commands come back);
3. measures and sends the sample, stamped with this host's system time;
4. integrates the plant over one period with the valve command held.

It prints one JSON line ``{"ready": true, "port": P}`` once bound, event lines as they happen,
and a JSON summary when it ends (``--duration`` passed, SIGTERM or SIGINT). ``--rt-priority``
runs its loop at SCHED_FIFO, as a drive's firmware runs, and ``--cpu`` on one core.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import sys
import time
from typing import Optional, Sequence

from hydraulic_arc.core.errors import HydraulicArcError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import load_plant, load_plant_file, load_scenario
from hydraulic_arc.core.simulation import DEFAULT_SUBSTEPS, ActuatorSim, chamber_pressures
from hydraulic_arc.hardware.clock import deadline_sleeper, monotonic_ns, next_deadline
from hydraulic_arc.hardware.udp import (COMMAND, COMMAND_MAGIC, FLAG_ENABLE, SAMPLE,
                                        SAMPLE_MAGIC, STATUS_WATCHDOG)


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='python -m hydraulic_arc.hardware.udp_device',
                                     description='An emulated UDP drive of the hydraulic axis.')
    parser.add_argument('--host', default='127.0.0.1', help='address to bind (default '
                        '%(default)s)')
    parser.add_argument('--port', type=int, default=0, help='UDP port to bind; 0: any (the '
                        'ready line names it)')
    parser.add_argument('--rate', type=float, default=5000.0, metavar='HZ',
                        help='sampling rate (default %(default)g Hz)')
    parser.add_argument('--duration', type=float, default=0.0, metavar='S',
                        help='stop after this long; 0: run until SIGTERM/SIGINT')
    parser.add_argument('--watchdog-s', type=float, default=0.02, metavar='S',
                        help='zero the valve when no command came for this long (default '
                             '%(default)g s)')
    parser.add_argument('--plant-file', default='', help="params file in actuator_sim.yaml's "
                        'format; default: the package one')
    parser.add_argument('--scenario', default='p2p', help='scenario whose disturbance acts '
                        '(default %(default)s: none)')
    parser.add_argument('--command-limit', type=float, default=10.0, metavar='V',
                        help='the valve input saturates at ± this (default %(default)g V)')
    parser.add_argument('--rt-priority', type=int, default=0, metavar='PRIO',
                        help='SCHED_FIFO priority of the loop (0: normal scheduling)')
    parser.add_argument('--cpu', type=int, default=None, metavar='CORE',
                        help='run on this core only (default: any)')
    args = parser.parse_args(argv)
    if not 1.0 <= args.rate <= 50000.0:
        parser.error(f'--rate must lie in 1..50000 Hz, got {args.rate:g}')
    if not 0 <= args.port < 65536:
        parser.error(f'--port must lie in 0..65535, got {args.port}')
    if args.watchdog_s <= 0.0:
        parser.error('--watchdog-s must be > 0')
    return args


def say(**fields) -> None:
    print(json.dumps(fields), flush=True)


def run(args: argparse.Namespace) -> dict:
    """Run the device until the duration passes or a signal comes; return the summary."""
    period_ns = int(round(1e9 / args.rate))
    period_s = period_ns * 1e-9
    plant, sensor = (load_plant_file(args.plant_file) if args.plant_file
                     else load_plant(CONFIG_DIR))
    sim = ActuatorSim(plant, load_scenario(args.scenario, CONFIG_DIR), sensor, period_s,
                      DEFAULT_SUBSTEPS)
    sim.measure()                   # kernels compiled (or loaded) before the first cycle
    sim.advance(0.0)
    sim = ActuatorSim(plant, load_scenario(args.scenario, CONFIG_DIR), sensor, period_s,
                      DEFAULT_SUBSTEPS)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((args.host, args.port))
    sock.setblocking(False)
    if args.cpu is not None:
        os.sched_setaffinity(0, [args.cpu])
    if args.rt_priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    say(ready=True, port=sock.getsockname()[1], rate_hz=args.rate)
    rx = bytearray(256)
    tx = bytearray(SAMPLE.size)
    peer = None
    command = 0.0
    enabled = False
    last_command_ns: Optional[int] = None
    tripped = False
    counts = {'cycles': 0, 'sent': 0, 'commands': 0, 'malformed': 0, 'watchdog_trips': 0,
              'overruns': 0, 'missed': 0}
    watchdog_ns = int(args.watchdog_s * 1e9)
    limit = args.command_limit
    sleep_until = deadline_sleeper()
    start = monotonic_ns()
    deadline = (start // period_ns + 2) * period_ns      # on the grid n·T
    end_ns = start + int(args.duration * 1e9) if args.duration > 0 else None
    seq = 0
    while not stop and (end_ns is None or deadline < end_ns):
        sleep_until(deadline)
        now = monotonic_ns()
        counts['cycles'] += 1
        while True:
            try:
                n, sender = sock.recvfrom_into(rx)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue
            if n != COMMAND.size or rx[:4] != COMMAND_MAGIC:
                counts['malformed'] += 1
                continue
            _, _, flags, _, value = COMMAND.unpack_from(rx)
            peer = sender
            counts['commands'] += 1
            last_command_ns = now
            enabled = bool(flags & FLAG_ENABLE)
            command = min(max(value, -limit), limit) if math.isfinite(value) else 0.0
        silent = last_command_ns is not None and now - last_command_ns > watchdog_ns
        if silent and not tripped:
            tripped = True
            counts['watchdog_trips'] += 1
            say(event='watchdog', valve_v=0.0,
                silent_ms=round((now - last_command_ns) * 1e-6, 3))
        elif tripped and not silent:
            tripped = False
            say(event='commands_back')
        valve = command if enabled and not silent else 0.0
        if peer is not None:
            theta, omega, p_l = sim.measure()
            p_a, p_b = chamber_pressures(p_l, plant.supply_pressure_pa)
            seq = (seq + 1) & 0xFFFFFFFF
            SAMPLE.pack_into(tx, 0, SAMPLE_MAGIC, seq, STATUS_WATCHDOG if tripped else 0,
                             time.time_ns(), theta, omega, p_l, p_a, p_b)
            try:
                sock.sendto(tx, peer)
                counts['sent'] += 1
            except (BlockingIOError, ConnectionRefusedError):
                pass
        sim.advance(valve)
        deadline, missed = next_deadline(deadline, monotonic_ns(), period_ns)
        if missed:
            counts['overruns'] += 1
            counts['missed'] += missed
    sock.close()
    return counts


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in argv:        # started as a launch Node: the ROS arguments are not ours
        argv = argv[:argv.index('--ros-args')]
    args = parse_args(argv)
    try:
        counts = run(args)
    except (OSError, ValueError, HydraulicArcError) as exc:
        print(f'hydraulic_arc: error: udp_device: {exc}', file=sys.stderr)
        return 2
    say(summary=True, **counts)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
