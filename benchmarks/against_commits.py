"""Per-sample cost of controller_node at other commits, side by side with the relay floor.

Each TREE is a checkout (``git worktree add ../base 7f68a08``); every figure of a run
comes from that tree's own code (``PYTHONPATH=TREE``), the driver and the relay from this
one's. Two measurements, in rounds, the trees' order rotated every round:

- ``running``: the relay, then controller_node of each tree (its ``config/controller.yaml``
  and ``controller_1ms.yaml``, hold, ``velocity_source: angle_message``), at 1 kHz under
  ``relay_floor driver``, 5,000 samples after 2 s of warm-up, in every order of the
  targets per round; the CPU per sample of the whole process, ``/proc/PID/task/*/schedstat``.
  Every controller gets the same DDS transport (UDP on loopback, the package's
  ``config/fastdds_udp_loopback.xml``; trees before 2026-12-19 did not set it themselves);
- ``lockstep``: ``bench.demo_loop('lockstep', 2.0, ..., compose=True)`` of each tree
  (sine_dist, arcv, 0.2 ms, simulator and controller in one process): the controller's
  ``compute_us_p50`` and ``latency_us_p50`` and the loop's ``steps_per_s``.

    .venv/bin/python -m benchmarks.against_commits --rounds 1 --domain 194 $PWD ../base

A TREE written ``TREE+python`` is that tree's controller with ``nominal_path: python``: for a
tree from before the per-sample step was written once, which still had a compiled nominal
path beside the Python one (running only). The summary pairs the
runs of one order: TREE / TREE+python, and the first TREE / each other TREE. ``--rt-priority P``
schedules the running measurement as ``relay_floor measure --rt-priority P`` does.

Starts DDS on localhost only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the given domain and
the ones after it). Prints one JSON line per run, then the medians.
"""

import argparse
import itertools
import json
import pathlib
import statistics
import subprocess
import sys

from hydraulic_arc.tools import relay as relay_floor
from hydraulic_arc.tools.localhost_dds import localhost_env

#: This tree: its relay and DDS profile serve every TREE's run.
ROOT = pathlib.Path(__file__).resolve().parents[1]

LOCKSTEP = '''import json, sys
from hydraulic_arc.tools import bench
loop = bench.demo_loop('lockstep', 2.0, int(sys.argv[1]), 120.0, compose=True).loop
print(json.dumps({k: loop[k] for k in ('compute_us_p50', 'latency_us_p50', 'steps_per_s')}))
'''


def controller(tree: str, env: dict, rt_priority: int = 0) -> tuple[list[str], dict]:
    """The controller of TREE; TREE+python: with ``nominal_path: python`` (an older tree)."""
    tree, _, path = tree.partition('+')
    args = relay_floor._controller_arguments(0.001, pathlib.Path(tree) / 'config')
    if path:
        args += ['-p', f'nominal_path:={path}']
    if rt_priority:
        args += ['-p', f'thread_priority:={rt_priority + 1}']
    own = dict(env, PYTHONPATH=tree, ROS_AUTOMATIC_DISCOVERY_RANGE='SYSTEM_DEFAULT',
               FASTRTPS_DEFAULT_PROFILES_FILE=str(ROOT / 'config' / 'fastdds_udp_loopback.xml'))
    return [sys.executable, '-m', 'hydraulic_arc.nodes.controller_node', '--ros-args', *args], own


def cpu_per_sample(command: list[str], own_env: dict, env: dict,
                   rt_priority: int = 0) -> tuple[float, float]:
    """Run ``command`` under the 1 kHz driver; return (CPU µs per sample, answered share)."""
    prefix = ('chrt', '-f', str(rt_priority)) if rt_priority else ()
    run = relay_floor._measured_run(command, 1000.0, 5000, 2.0, env, 120.0, target_env=own_env,
                                    driver_prefix=prefix)
    return run['cpu_us_per_sample'], run['answered_fraction']


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('trees', nargs='+')
    parser.add_argument('--rounds', type=int, default=1)
    parser.add_argument('--domain', type=int, default=194)
    parser.add_argument('--skip-running', action='store_true')
    parser.add_argument('--skip-lockstep', action='store_true')
    parser.add_argument('--rt-priority', type=int, default=0,
                        help='as relay_floor measure --rt-priority: the driver at SCHED_FIFO '
                        'P, the relay and the controllers at P+1')
    opts = parser.parse_args()
    env = localhost_env(opts.domain)
    trees = []
    for tree in opts.trees:
        base, plus, path = tree.partition('+')
        trees.append(f'{pathlib.Path(base).resolve()}{plus}{path}')
    rt = opts.rt_priority
    relay = [*(['chrt', '-f', str(rt + 1)] if rt else []), sys.executable, '-m',
             'hydraulic_arc.tools.relay', 'relay']
    targets = {'relay': (relay, dict(env, PYTHONPATH=str(ROOT)))}
    targets.update({tree: controller(tree, env, rt) for tree in trees})
    running = {name: [] for name in targets}
    ratios = {tree: [] for tree in trees}
    lockstep = {tree: [] for tree in trees}
    paired: dict[str, list[float]] = {}
    for r in range(opts.rounds):
        if not opts.skip_running:
            for order in itertools.permutations(targets):
                got = {}
                for name in order:
                    got[name] = cpu_per_sample(*targets[name], env, rt)
                    running[name].append(got[name])
                for tree in trees:
                    ratios[tree].append(got[tree][0] / got['relay'][0])
                    base = tree.partition('+')[0]
                    if tree != base and base in got:      # TREE / TREE+python, this order
                        paired.setdefault(f'{base} / {tree}', []).append(
                            got[base][0] / got[tree][0])
                    elif tree != trees[0]:                # the first TREE / each other one
                        paired.setdefault(f'{trees[0]} / {tree}', []).append(
                            got[trees[0]][0] / got[tree][0])
                print(json.dumps({'running': {n: [round(v, 3) for v in got[n]] for n in order}}),
                      flush=True)
        if not opts.skip_lockstep:
            plain = [t for t in trees if '+' not in t]    # the lock-step demo's own set-up
            shift = r % max(len(plain), 1)
            for i, tree in enumerate(plain[shift:] + plain[:shift]):
                done = subprocess.run(
                    [sys.executable, '-c', LOCKSTEP, str(opts.domain + 1 + i)], cwd=tree,
                    env=dict(localhost_env(opts.domain + 1 + i), PYTHONPATH=tree),
                    capture_output=True, text=True, timeout=300)
                figures = json.loads(done.stdout.strip().splitlines()[-1])
                lockstep[tree].append(figures)
                print(json.dumps({'lockstep': tree, **figures}), flush=True)
    summary = {}
    for name, runs in running.items():
        if runs:
            summary[name] = {'cpu_us_per_sample': statistics.median(c for c, _ in runs),
                             'answered_min': min(a for _, a in runs)}
            if name in ratios:
                summary[name].update(ratio=statistics.median(ratios[name]),
                                     ratio_range=[min(ratios[name]), max(ratios[name])])
    for tree, runs in lockstep.items():
        if runs:
            summary.setdefault(tree, {}).update(
                {f'lockstep_{k}': statistics.median(f[k] for f in runs) for k in runs[0]})
    for name, values in paired.items():
        summary[name] = {'median': statistics.median(values),
                         'range': [min(values), max(values)],
                         'below_1': sum(v < 1.0 for v in values), 'orders': len(values)}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
