"""The soak with simulator stalls only, and a py-spy dump of the controller in each stop.

The check behind docs/realtime.md ("Shared memory and a stopped process"): ``soak`` with
its injectors replaced by the stall alone (SIGSTOP of the simulator for 0.4-1.2 s), and
0.4 s into every stop a ``py-spy dump --native`` of the controller appended to
``stalldumps.txt`` in the output folder (py-spy must be installed; without it the dumps
say so and the soak runs on). ``every_kind_injected`` fails by construction; the figure is
``zero_v_in_time`` and the stall rows of the table. Run on localhost DDS:

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/stall_soak.py --minutes 3 --seed 1 --out out/stall
"""

import argparse
import pathlib
import shutil
import subprocess
import sys
import threading
import time

import hydraulic_arc.tools.soak.cli as soak_cli
import hydraulic_arc.tools.soak.injectors as injectors


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    soak_cli.add_arguments(parser)
    args = parser.parse_args()
    out = pathlib.Path(args.out or 'out/stall_soak')
    dumps = out.parent / f'{out.name}-stalldumps.txt'
    py_spy = shutil.which('py-spy') or str(pathlib.Path(sys.executable).parent / 'py-spy')
    stall = injectors.inject_stall

    def stall_with_dump(soak, rng):
        pid = soak.children.proc('controller_node').pid

        def dump() -> None:
            time.sleep(0.4)
            at = time.time()
            try:
                done = subprocess.run([py_spy, 'dump', '--native', '--pid', str(pid)],
                                      capture_output=True, text=True, timeout=10)
                text = done.stdout + done.stderr
            except (OSError, subprocess.TimeoutExpired) as exc:
                text = f'no dump: {exc}\n'
            with open(dumps, 'a') as f:
                f.write(f'=== {at:.3f} (soak t {soak.elapsed():.1f} s)\n{text}\n')
        threading.Thread(target=dump, daemon=True).start()
        return stall(soak, rng)

    soak_cli.INJECTORS = {'stall': stall_with_dump}
    return soak_cli.run(args)


if __name__ == '__main__':
    raise SystemExit(main())
