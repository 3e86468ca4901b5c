"""The soak's node processes: simulator, controller and recorder, each in a process group."""

from __future__ import annotations

import argparse
import os
import pathlib
import signal
import subprocess
import time
from typing import Sequence

from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import PERIOD_GAINS, load_setup
from hydraulic_arc.tools.demo import NodeCommand, _Children, node_commands
from hydraulic_arc.tools.soak.event import CONTROLLER, LEAD_NS, PERIOD_S, SCENARIO


class ProcessGroups(_Children):
    """The demo's children, each in a process group of its own, killed as groups."""

    def start(self, command: NodeCommand) -> None:
        log = self.logdir / f'{command.name}.log'
        with open(log, 'wb') as out:
            proc = subprocess.Popen(command.argv, stdout=out, stderr=subprocess.STDOUT,
                                    env=self.env, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        self.procs.append((command.name, proc, log))

    def proc(self, name: str) -> subprocess.Popen:
        return next(p for n, p, _ in self.procs if n == name)

    def signal(self, name: str, sig: int) -> None:
        try:
            os.killpg(self.proc(name).pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, timeout_s: float = 10.0, names: Sequence[str] | None = None
             ) -> dict[str, int]:
        """SIGCONT and SIGINT each group, SIGKILL what is left after ``timeout_s``."""
        chosen = [(n, p) for n, p, _ in self.procs if names is None or n in names]
        for name, proc in chosen:
            if proc.poll() is None:
                self.signal(name, signal.SIGCONT)     # a stalled simulator must see SIGINT
                self.signal(name, signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        codes = {}
        for name, proc in chosen:
            try:
                codes[name] = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.signal(name, signal.SIGKILL)
                codes[name] = proc.wait()
        return codes

    def kill_all(self) -> None:
        """SIGKILL every group (also children of a leader that exited)."""
        for name, _, _ in self.procs:
            self.signal(name, signal.SIGKILL)


def rss_mib(pid: int) -> float | None:
    """Return the resident memory of a process in MiB (psutil, else /proc/PID/status)."""
    try:
        import psutil
        return psutil.Process(pid).memory_info().rss / 2 ** 20
    except ImportError:
        pass
    except Exception:  # noqa: BLE001 - the process is gone
        return None
    try:
        for line in pathlib.Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def soak_commands(bag: pathlib.Path) -> list[NodeCommand]:
    """Return the simulator, controller and recorder processes of the soak.

    The demo's real-time commands, with the controller at its rig defaults (reference
    ``hold`` until ``~/start_scenario``, the command ramp of controller.yaml) and the shipped
    2 ms gains; the simulator runs on past the scenario's 10 s for the whole soak, and the
    controller evaluates the sine past its 10 s table sample by sample (a table of the whole
    soak would be recomputed on every ``~/start_scenario``).
    """
    setup = load_setup(SCENARIO, CONTROLLER, 'tuned', sample_period_s=PERIOD_S)
    demo_args = argparse.Namespace(scenario=SCENARIO, controller=CONTROLLER, mode='realtime',
                                   gains='tuned', compose=False, record=str(bag),
                                   no_record=False)
    commands = node_commands(demo_args, setup, CONFIG_DIR)
    for command in commands:
        if command.name == 'controller_node':
            command.argv = _drop_overrides(command.argv, ('reference_mode',
                                                          'safety.command_ramp_s'))
            command.argv += ['--params-file', str(CONFIG_DIR / PERIOD_GAINS[PERIOD_S])]
            # The injected samples are stamped LEAD_NS ahead: the simulator's next samples
            # then lie behind them, one per period, by no fault of the stream. Count them
            # out of max_stamps_behind, so that only a stream that runs backwards latches.
            behind = int(LEAD_NS / (PERIOD_S * 1e9)) + 5
            command.argv += ['-p', f'safety.max_stamps_behind:={behind}']
        elif command.name == 'actuator_sim_node':
            command.argv += ['-p', 'stop_at_end:=false']
    return commands


def _drop_overrides(argv: list[str], names: Sequence[str]) -> list[str]:
    """Return ``argv`` without its ``-p NAME:=value`` pairs for these names."""
    out: list[str] = []
    skip = False
    for i, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word == '-p' and i + 1 < len(argv) and argv[i + 1].split(':=')[0] in names:
            skip = True
            continue
        out.append(word)
    return out
