"""What both rig checks share: the child processes, the check's own node, CPU from /proc.

``rigcheck`` (the topic mode, :mod:`hydraulic_arc.tools.rigcheck`) and ``rigcheck
--hardware`` (the in-process loop, :mod:`hydraulic_arc.tools.rigcheck_hardware`) start their
processes, drive the controller's lifecycle and read CPU times the same way.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from hydraulic_arc.core.errors import HydraulicArcError

NAMESPACE = '/axis'
#: Hold before the move (s): the controller's hold on activation is part of the check.
HOLD_S = 1.0
#: Aim: the error while holding the target.
HOLD_ERROR_AIM_RAD = 0.002
DRIVER_STATUS = 'actuator_sim_node: simulated axis'
RECORDER_STATUS = 'recorder_node: bag'
#: How long rigcheck listens for other nodes on its domain before it starts (s).
DISCOVERY_S = 3.0


class RigCheckError(HydraulicArcError):
    """The run could not be started or measured; the message is one line."""


def cpu_seconds(pid: int) -> Optional[float]:
    """Return user + system CPU seconds of a process from /proc/PID/stat; None if gone."""
    try:
        text = pathlib.Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()     # after "pid (comm) "
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def machine_busy() -> Optional[tuple[int, int]]:
    """Return (busy, total) jiffies of all CPUs from /proc/stat; None without it."""
    try:
        first = pathlib.Path('/proc/stat').read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    values = [int(v) for v in first[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)
    return sum(values) - idle, sum(values)


class Processes:
    """The run's children, each in its own process group; every group is killed at the end."""

    def __init__(self, env: Dict[str, str], logdir: pathlib.Path) -> None:
        self.env = env
        self.logdir = logdir
        self.procs: Dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: List[str]) -> None:
        with open(self.logdir / f'{name}.log', 'wb') as out:
            self.procs[name] = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                                env=self.env, stdin=subprocess.DEVNULL,
                                                start_new_session=True)

    def check_alive(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RigCheckError(f'{name} exited with status {proc.returncode}: '
                                    f'{self.tail(name)}')

    def tail(self, name: str, lines: int = 1) -> str:
        try:
            text = (self.logdir / f'{name}.log').read_text(errors='replace').strip()
        except OSError:
            return ''
        return ' | '.join(text.splitlines()[-lines:]) or '(no output)'

    def cpu(self) -> Dict[str, Optional[float]]:
        return {name: cpu_seconds(proc.pid) for name, proc in self.procs.items()}

    def stop(self, name: str, timeout_s: float = 15.0) -> Optional[int]:
        proc = self.procs.get(name)
        if proc is None:
            return None
        if proc.poll() is None:
            self._signal(proc, signal.SIGINT)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._signal(proc, signal.SIGKILL)
            return proc.wait()

    @staticmethod
    def _signal(proc: subprocess.Popen, sig: int) -> None:
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def kill_all(self) -> None:
        for proc in self.procs.values():
            self._signal(proc, signal.SIGKILL)
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                pass


class RigClient:
    """rigcheck's own node: lifecycle calls, the target, the /diagnostics counts."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        from hydraulic_arc.nodes.common import CONTROL_QOS

        rclpy.init()
        self.node = rclpy.create_node('rigcheck', namespace=NAMESPACE)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.status: Dict[str, Dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.change_state = self.node.create_client(ChangeState, 'controller_node/change_state')
        self.get_state = self.node.create_client(GetState, 'controller_node/get_state')
        self._get = GetState
        self.start_sim = self.node.create_client(Trigger, 'actuator_sim_node/start')
        self.target = self.node.create_publisher(Float64, 'target_angle', CONTROL_QOS)
        self._float64 = Float64
        self._change = ChangeState
        self._trigger = Trigger

    def _on_diag(self, msg: Any) -> None:
        for status in msg.status:
            if status.name in (DRIVER_STATUS, RECORDER_STATUS):
                values = {kv.key: kv.value for kv in status.values}
                values['message'] = status.message
                self.status[status.name] = values

    def spin(self, seconds: float, until: Optional[Callable[[], bool]] = None,
             alive: Optional[Callable[[], None]] = None) -> bool:
        """Spin for up to ``seconds``; True as soon as ``until`` holds."""
        deadline = time.monotonic() + seconds
        last_check = 0.0
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            self.executor.spin_once(timeout_sec=0.05)
            if alive is not None and time.monotonic() - last_check > 0.5:
                alive()
                last_check = time.monotonic()
        return until is not None and until()

    def call(self, client: Any, request: Any, what: str, timeout_s: float = 30.0,
             alive: Optional[Callable[[], None]] = None) -> Any:
        """Call a service, re-sending the request until it is answered (one may be lost)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not client.service_is_ready():
                self.spin(0.1, alive=alive)
                continue
            future = client.call_async(request)
            if self.spin(min(5.0, max(0.1, deadline - time.monotonic())), future.done, alive):
                return future.result()
        raise RigCheckError(f'{what} did not answer within {timeout_s:g} s')

    def transition(self, transition_id: int, what: str, goal: str,
                   alive: Callable[[], None]) -> None:
        from lifecycle_msgs.msg import Transition

        request = self._change.Request(transition=Transition(id=transition_id))
        result = self.call(self.change_state, request, f'controller_node {what}', alive=alive)
        if result.success:
            return
        # A re-sent request is refused when the first one (answered late) already did it.
        state = self.call(self.get_state, self._get.Request(), 'controller_node get_state',
                          alive=alive).current_state.label
        if state != goal:
            raise RigCheckError(f'controller_node refused to {what} (it is {state})')

    def start_driver(self, alive: Callable[[], None], timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        message = ''
        while time.monotonic() < deadline:
            result = self.call(self.start_sim, self._trigger.Request(), 'actuator_sim_node',
                               alive=alive)
            if result.success:
                return
            message = result.message
            self.spin(0.2, alive=alive)
        raise RigCheckError(f'the driver did not start: {message}')

    def refuse_others(self, domain_id: int, ours: Sequence[str]) -> None:
        """Raise RigCheckError when the domain has a node that is not one of ``ours``."""
        names = sorted(f"{ns.rstrip('/')}/{name}" for name, ns
                       in self.node.get_node_names_and_namespaces())
        names.remove(f'{NAMESPACE}/rigcheck')
        for name in ours:
            if name in names:
                names.remove(name)
        if names:
            raise RigCheckError(f'ROS_DOMAIN_ID {domain_id} has nodes already '
                                f'({", ".join(names[:4])}): give --domain-id a free one')

    def send_target(self, angle_rad: float) -> None:
        self.target.publish(self._float64(data=float(angle_rad)))

    def count(self, status: str, key: str) -> Optional[int]:
        value = self.status.get(status, {}).get(key)
        return int(value) if value is not None and value.isdigit() else None

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown()


def _max(values: np.ndarray) -> Optional[float]:
    """Return the largest finite value (NaN: the law did not run, e.g. after a fault)."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def tracking(e: np.ndarray, yd: np.ndarray, stamps: np.ndarray, target_rad: float,
             target_sent_ns: Optional[int]) -> Dict[str, Any]:
    """Return the tracking part of a rig check: max |e| during the move to ``target_rad``
    (from its sending to the first sample with y_d at the target), while holding it after,
    and at the end (None where the run has no such part)."""
    out: Dict[str, Any] = {'target_rad': target_rad, 'move_max_abs_e_rad': None,
                           'hold_max_abs_e_rad': None, 'hold_s': None,
                           'final_abs_e_rad': (float(e[-1]) if e.size and np.isfinite(e[-1])
                                               else None)}
    if target_sent_ns is not None and e.size:
        after = np.flatnonzero(stamps >= target_sent_ns)
        done = after[np.abs(yd[after] - target_rad) < 1e-9] if after.size else after
        if after.size:
            end = done[0] if done.size else e.size
            out['move_max_abs_e_rad'] = _max(e[after[0]:end])
        if done.size:
            out['hold_max_abs_e_rad'] = _max(e[done[0]:])
            out['hold_s'] = float((stamps[-1] - stamps[done[0]]) / 1e9)
    return out


def _percentiles(values: np.ndarray) -> Dict[str, Optional[float]]:
    if values.size == 0:
        return {'p50': None, 'p99': None, 'max': None}
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max())}



def _ms(value: Optional[float]) -> str:
    return '-' if value is None else f'{value * 1e3:.3f} ms'


def _mrad(value: Optional[float]) -> str:
    return '-' if value is None else f'{value * 1e3:.3f} mrad'



def fifo_permitted(priority: int) -> bool:
    """Return whether this process may run a child at SCHED_FIFO ``priority`` (chrt -f)."""
    try:
        done = subprocess.run(['chrt', '-f', str(priority), 'true'], capture_output=True,
                              timeout=10)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


