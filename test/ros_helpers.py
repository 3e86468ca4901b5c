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

from hydraulic_arc.tools.localhost_dds import localhost_dds, localhost_env  # noqa: E402


def ros_env(domain: int) -> Dict[str, str]:
    """Return this process's environment with localhost discovery on ``domain``."""
    return localhost_env(domain, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED='1')


@contextlib.contextmanager
def ros_domain(domain: int) -> Iterator[None]:
    """Set localhost discovery and ``domain`` in ``os.environ`` (for rclpy in this process)."""
    with localhost_dds(domain):
        yield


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

    def call(self, srv_type, name: str, request, timeout: float = 20.0):
        """Call service ``name`` and return its response (fail after ``timeout`` s)."""
        client = self.node.create_client(srv_type, name)
        try:
            self.spin_until(client.service_is_ready, timeout, name)
            future = client.call_async(request)
            self.spin_until(future.done, timeout, f'{name} response')
            return future.result()
        finally:
            self.node.destroy_client(client)
