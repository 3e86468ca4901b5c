"""Bare deadline loops: how long this machine keeps a real-time thread waiting.

``python benchmarks/wake_stalls.py --rate 5000 --seconds 10 --cores 0,1`` starts one process
per listed core (pinned to it, SCHED_FIFO 70 when permitted, else normal), each sleeping to
an absolute deadline grid at ``--rate`` with nothing else to do, and prints per process the
wake-ups later than ``--gap-ms`` (time into the run, lateness) and the machine's steal time
over the run (``/proc/stat``: time a virtual machine's hypervisor gave its CPUs to someone
else). A loop of the package can be no better than this floor: run it on the rig computer
with the cores the controller and the drive will use.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from hydraulic_arc.hardware.clock import deadline_sleeper, monotonic_ns


def steal_jiffies() -> int:
    """Return the machine's steal time so far (jiffies, /proc/stat's 8th column)."""
    with open('/proc/stat') as f:
        return int(f.readline().split()[8])


def one_loop(rate_hz: float, seconds: float, gap_ms: float, core: int) -> dict:
    """Run one bare loop pinned to ``core``; return its late wake-ups."""
    os.sched_setaffinity(0, [core])
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
        policy = 'SCHED_FIFO 70'
    except PermissionError:
        policy = 'normal'
    sleep = deadline_sleeper()
    period = int(round(1e9 / rate_hz))
    start = monotonic_ns()
    deadline, end = start + period, start + int(seconds * 1e9)
    late, wakes, steal0 = [], 0, steal_jiffies()
    while deadline < end:
        sleep(deadline)
        woke = monotonic_ns()
        wakes += 1
        if woke - deadline > gap_ms * 1e6:
            late.append([round((deadline - start) * 1e-9, 3), round((woke - deadline) * 1e-6, 1)])
        deadline += period
        if woke > deadline:
            deadline = woke + period
    return {'core': core, 'policy': policy, 'wake_ups': wakes, 'late_ms': late,
            'steal_s': (steal_jiffies() - steal0) / os.sysconf('SC_CLK_TCK')}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=5000.0)
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--cores', default='0,1', help='one loop per core, e.g. 0,1 or 1,1')
    parser.add_argument('--gap-ms', type=float, default=5.0)
    parser.add_argument('--one', type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one is not None:
        print(json.dumps(one_loop(args.rate, args.seconds, args.gap_ms, args.one)))
        return 0
    cores = [int(c) for c in args.cores.split(',')]
    procs = [subprocess.Popen([sys.executable, __file__, '--rate', str(args.rate), '--seconds',
                               str(args.seconds), '--gap-ms', str(args.gap_ms), '--one',
                               str(core)], stdout=subprocess.PIPE, text=True)
             for core in cores]
    for proc in procs:
        print(proc.communicate()[0].strip())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
