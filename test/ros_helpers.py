"""Helpers for the tests that start DDS (imported by them; holds no tests).

The contract of docs/ros_env_notes.md: everything that starts DDS runs with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own. Child
processes start in a process group of their own and :class:`Processes` kills every group it
started when the test ends, passed or failed, so no node outlives its test.
"""

import contextlib
import os
import pathlib
import signal
import subprocess
import sys
import time
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hydraulic_arc.tools.localhost_dds import (lease_domains, localhost_dds,  # noqa: E402,F401
                                              localhost_env)


def ros_env(domain: int) -> Dict[str, str]:
    """Return this process's environment with localhost discovery on ``domain``."""
    return localhost_env(domain, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED='1')


@contextlib.contextmanager
def ros_domain(domain: int) -> Iterator[None]:
    """Set localhost discovery and ``domain`` in ``os.environ`` (for rclpy in this process)."""
    with localhost_dds(domain):
        yield


def fault_story(stamps_s: Sequence[float], faults: Sequence[int], limit: int = 6) -> str:
    """
    Say which fault bits were set and when: each change of the fault code in a state stream.

    :param stamps_s: the stamp of each state (s).
    :param faults: its fault code (the ``fault`` entry of controller_state).
    :return: e.g. ``'sample 812 at 1.624 s: sensor_timeout; sample 815 at 1.630 s:
        sensor_timeout+following_error'`` (times from the first stamp), 'no fault' if none.
    """
    from hydraulic_arc.core.safety import fault_names

    t0 = stamps_s[0] if len(stamps_s) else 0.0
    changes, last = [], 0
    for i, (stamp, code) in enumerate(zip(stamps_s, faults)):
        code = int(code)
        if code != last:
            changes.append(f'sample {i} at {stamp - t0:.3f} s: {fault_names(code)}')
            last = code
    if not changes:
        return 'no fault'
    more = f' (+{len(changes) - limit} more changes)' if len(changes) > limit else ''
    return '; '.join(changes[:limit]) + more


class FaultCode(int):
    """A fault code that prints its bit names and the stamp of its state, so that a failed
    ``assert fault(state) == 0`` says which bits were set and when."""

    def __new__(cls, code: int, stamp_s: Optional[float] = None) -> 'FaultCode':
        obj = super().__new__(cls, int(code))
        obj.stamp_s = stamp_s
        return obj

    def __repr__(self) -> str:
        from hydraulic_arc.core.safety import fault_names

        at = '' if self.stamp_s is None else f' in the state stamped {self.stamp_s:.6f} s'
        return f'{int(self)} ({fault_names(self)}{at})'

    __str__ = __repr__


def state_fault(state, index: int) -> FaultCode:
    """Return the fault code of a controller_state message (entry ``index``) with its stamp."""
    stamp = state.header.stamp.sec + 1e-9 * state.header.stamp.nanosec
    return FaultCode(int(state.position[index]), stamp)


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass  # the group is gone already


class Processes:
    """
    Child processes of one test, each in its own process group, output to a log file.

    :param folder: where the logs go (``<name>.log``).
    :param domain: the ``ROS_DOMAIN_ID`` of every child.
    """

    def __init__(self, folder: pathlib.Path, domain: int) -> None:
        self.folder = pathlib.Path(folder)
        self.domain = domain
        self._started: List[Tuple[subprocess.Popen, pathlib.Path, object]] = []

    def start(self, name: str, argv: Sequence[str]) -> subprocess.Popen:
        """Start ``python argv...`` in a new session (process group); output to a log."""
        log_path = self.folder / f'{name}.log'
        log = open(log_path, 'w')
        proc = subprocess.Popen([sys.executable, *argv], env=ros_env(self.domain), cwd=ROOT,
                                stdout=log, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        proc.log_path = log_path  # type: ignore[attr-defined]
        self._started.append((proc, log_path, log))
        return proc

    @staticmethod
    def output(proc: subprocess.Popen) -> str:
        """Return what the process has written so far."""
        return proc.log_path.read_text(errors='replace')  # type: ignore[attr-defined]

    def wait(self, proc: subprocess.Popen, timeout_s: float) -> Tuple[Optional[int], str]:
        """Wait for the process to exit; kill its group if it runs past ``timeout_s``."""
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            _signal_group(proc, signal.SIGKILL)
            proc.wait(timeout=10)
            return None, self.output(proc) + f'\n[killed after {timeout_s} s]'
        return proc.returncode, self.output(proc)

    def stop(self, proc: subprocess.Popen, sig: int = signal.SIGINT,
             timeout_s: float = 20.0) -> Tuple[Optional[int], str]:
        """Send ``sig`` to the process group and wait (killing it after ``timeout_s``)."""
        _signal_group(proc, sig)
        return self.wait(proc, timeout_s)

    def close(self) -> None:
        """Kill every process group started that is still there and close the logs."""
        for proc, _, _ in self._started:
            _signal_group(proc, signal.SIGKILL)  # also children of a leader that exited
        for proc, _, log in self._started:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            log.close()  # type: ignore[attr-defined]


def raw_round_trip(messages: Sequence[object], domain: int, node_name: str,
                   timeout_s: float = 10.0) -> List[Optional[bytes]]:
    """
    Publish each rclpy message on a topic of its own; return what a raw subscription gets.

    Runs a private rclpy context in this process on ``domain`` (localhost only) and
    republishes until every topic has delivered once or ``timeout_s`` has passed.

    :return: per message, the CDR bytes received, None where nothing came.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    with ros_domain(domain):
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            node = Node(node_name, context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            got: Dict[int, bytes] = {}
            pubs = []
            for i, msg in enumerate(messages):
                node.create_subscription(type(msg), f'rt{i}',
                                         lambda b, i=i: got.setdefault(i, b), 10, raw=True)
                pubs.append(node.create_publisher(type(msg), f'rt{i}', 10))
            deadline = time.monotonic() + timeout_s
            while len(got) < len(messages) and time.monotonic() < deadline:
                for pub, msg in zip(pubs, messages):
                    pub.publish(msg)
                executor.spin_once(timeout_sec=0.05)
            executor.shutdown()
            node.destroy_node()
            return [got.get(i) for i in range(len(messages))]
        finally:
            rclpy.shutdown(context=context)


class Spinner:
    """An rclpy test node's waits and service calls; subclasses set ``node`` and ``executor``."""

    node = None
    executor = None
    #: how many requests the latest :meth:`call` sent (1 unless an answer was lost)
    requests_sent = 0

    def spin_until(self, predicate, timeout: float = 10.0, what: str = '') -> None:
        """Spin until ``predicate()`` holds; fail the test after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds``."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, srv_type, name: str, request, timeout: float = 20.0,
             retry_s: float = 2.0):
        """
        Call service ``name`` and return its response; fail after ``timeout`` s.

        A request is sent again every ``retry_s`` s until one is answered or the deadline
        passes: a first request can be lost while the response reader is still being matched
        (the service looks ready, the answer never comes), as ``ros2 param`` and
        ``ros2 service call`` cope with by waiting and retrying. Only for requests that may be
        repeated (queries, idempotent sets and transitions); the first answer wins.
        """
        client = self.node.create_client(srv_type, name)
        try:
            deadline = time.monotonic() + timeout
            self.spin_until(client.service_is_ready, timeout, f'{name} to be ready')
            sent = 0
            while True:
                future = client.call_async(request)
                sent += 1
                self.requests_sent = sent
                resend_at = min(deadline, time.monotonic() + retry_s)
                while not future.done() and time.monotonic() < resend_at:
                    self.executor.spin_once(timeout_sec=0.02)
                if future.done():
                    return future.result()
                client.remove_pending_request(future)
                assert time.monotonic() < deadline, (
                    f'{name} did not answer within {timeout:g} s ({sent} requests sent)')
        finally:
            self.node.destroy_client(client)

    def change_state(self, node_name: str, transition_id: int, timeout: float = 20.0) -> bool:
        """
        Ask lifecycle node ``node_name`` (full name) for a transition; return its success.

        Retried as :meth:`call` is, which a transition is not safe for on its own: where the
        answer to an accepted request was lost, the repeat is refused (the node is there
        already). So the state is read before, and a refusal after more than one request
        counts as success when the state did change (only the lost first one can have done it).
        """
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState, GetState

        def state() -> str:
            return self.call(GetState, f'{node_name}/get_state', GetState.Request(),
                             timeout).current_state.label

        before = state()
        result = self.call(ChangeState, f'{node_name}/change_state',
                           ChangeState.Request(transition=Transition(id=transition_id)),
                           timeout)
        if result.success or self.requests_sent == 1:
            return result.success
        return state() != before

    def wait_controller_matched(self, states: int = 1, commands: int = 1,
                                timeout: float = 60.0, status: Optional[str] = None) -> dict:
        """
        Wait until controller_node's own writers have matched our readers; return its values.

        Seeing the controller's publisher (or its 0 V of configure arriving) is not enough:
        DDS matches both ways, and a volatile sample the writer sends before it has matched
        a reader never reaches that reader. The controller's /diagnostics says what its
        writers matched (``controller_state_subscribers``, ``valve_command_subscribers``).
        Only for a domain with one controller of that name (each test's own domain);
        ``status``: the DiagnosticStatus name to read; None: the one ``demo`` waits for
        (``demo.CONTROLLER_STATUS``).
        """
        from diagnostic_msgs.msg import DiagnosticArray

        from hydraulic_arc.tools.demo import CONTROLLER_STATUS

        if status is None:
            status = CONTROLLER_STATUS

        latest: dict = {}

        def on_diagnostics(msg) -> None:
            for entry in msg.status:
                if entry.name == status:
                    latest.clear()
                    latest.update({kv.key: kv.value for kv in entry.values})

        sub = self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 50)
        try:
            self.spin_until(
                lambda: (int(latest.get('controller_state_subscribers', 0)) >= states
                         and int(latest.get('valve_command_subscribers', 0)) >= commands),
                timeout, f"the controller's writers to match {states} controller_state and "
                         f'{commands} valve_command readers (last status: {latest or "none"})')
            return dict(latest)
        finally:
            self.node.destroy_subscription(sub)

    def start_simulator(self, node_name: str, timeout: float = 60.0) -> None:
        """Start actuator_sim_node ``node_name`` (full name) once it has matched its peers.

        Its ``~/start`` refuses until the command publisher and a sensor subscriber have
        matched, so it is asked again until the deadline; 'already running' (or finished)
        after a lost answer means the lost request started it.
        """
        from std_srvs.srv import Trigger

        deadline = time.monotonic() + timeout
        while True:
            result = self.call(Trigger, f'{node_name}/start', Trigger.Request(),
                               max(deadline - time.monotonic(), 1.0))
            if result.success or result.message in ('already running', 'already finished'):
                return
            assert time.monotonic() < deadline, f'{node_name} did not start: {result.message}'
            self.spin_for(0.2)


class NodeSpinner(Spinner):
    """A :class:`Spinner` on a node and executor made by the test."""

    def __init__(self, node, executor) -> None:
        self.node = node
        self.executor = executor
