"""The localhost-only DDS environment every ROS run of the package uses; imports no ROS.

Anything here that starts DDS (``demo``, ``bench``, the ROS tests) sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own, so that no
traffic leaves the loopback interface and runs side by side on one machine do not meet.
rclpy reads both at ``rclpy.init``: set them before it, in this process
(:func:`localhost_dds`) or in a child's environment (:func:`localhost_env`).

A domain id "of its own" is claimed with :func:`lease_domains`: an exclusive ``fcntl`` lock
on one file per id under the temporary directory, held for the life of the process (the
kernel drops it when the process ends, however it ends). Two test suites, a demo and a soak
started side by side on one machine therefore never share a domain, where ids derived from
the process id could meet.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import os
import pathlib
import tempfile
from typing import IO, Dict, Iterator, List, Mapping, Optional, Sequence

from hydraulic_arc.core.errors import HydraulicArcError

#: The two variables, in the order they are set.
KEYS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')

#: The ids :func:`lease_domains` hands out by default. 0 (every ROS tool's default) and the
#: ids above 149 stay outside, for a rig's own fixed domain and for hand-picked runs.
AUTO_DOMAINS = range(10, 150)

#: The open lock file of every id this process holds.
_HELD: Dict[int, IO[str]] = {}


def lock_dir() -> pathlib.Path:
    """Return the folder of the per-domain lock files (created on first use)."""
    folder = pathlib.Path(tempfile.gettempdir()) / 'hydraulic_arc-dds-domains'
    folder.mkdir(exist_ok=True)
    return folder


def _try_lock(domain_id: int) -> bool:
    """Take the lock of ``domain_id`` for this process; False where another process holds it."""
    if domain_id in _HELD:
        return False
    handle = open(lock_dir() / f'domain-{domain_id}.lock', 'a')
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:             # BlockingIOError: held by another process
        handle.close()
        return False
    _HELD[domain_id] = handle
    return True


def lease_domains(count: int = 1, pool: Sequence[int] = AUTO_DOMAINS) -> List[int]:
    """
    Claim ``count`` ROS_DOMAIN_IDs that no other process on this machine holds.

    The ids stay claimed until :func:`release_domains` or the end of the process. The search
    starts at an offset derived from the process id, so that processes started together
    rarely try the same locks first; the lock, not the offset, is what keeps them apart.

    :param count: how many ids.
    :param pool: the ids to choose from.
    :return: the ids, in the order claimed.
    :raises HydraulicArcError: where fewer than ``count`` ids of ``pool`` are free.
    """
    # Never the id of this process's own environment: the caller's nodes may be on it, and
    # a test leased its own id could not tell its restored environment from its lease.
    own = os.environ.get('ROS_DOMAIN_ID', '').strip()
    span = f'{min(pool)}..{max(pool)}' if pool else 'an empty pool'
    pool = [d for d in pool if str(d) != own]
    got: List[int] = []
    start = os.getpid() % max(len(pool), 1)
    for i in range(len(pool)):
        if len(got) == count:
            break
        domain_id = pool[(start + i) % len(pool)]
        if _try_lock(domain_id):
            got.append(domain_id)
    if len(got) < count:
        release_domains(got)
        raise HydraulicArcError(
            f'only {len(got)} of {count} ROS_DOMAIN_IDs free in {span} '
            f'(locks in {lock_dir()}): too many ROS runs at once on this machine')
    return got


def claim_domain(domain_id: int) -> bool:
    """Claim one given id, as :func:`lease_domains` would; False where another process has it.

    A run given a fixed id (``--domain-id``) claims it so that automatic leases avoid it;
    where it is taken already the caller decides (a warning: the user chose the id).
    """
    return domain_id in _HELD or _try_lock(int(domain_id))


def release_domains(domain_ids: Sequence[int]) -> None:
    """Give back ids this process claimed (others are ignored)."""
    for domain_id in domain_ids:
        handle = _HELD.pop(domain_id, None)
        if handle is not None:
            handle.close()      # closing the file drops the lock


# At exit, as the kernel would: closed here, no open file is left for the interpreter to
# warn about (a ResourceWarning per id at the end of every test run).
atexit.register(lambda: release_domains(list(_HELD)))


def localhost_env(domain_id: int, base: Optional[Mapping[str, str]] = None,
                  **extra: str) -> Dict[str, str]:
    """
    Return an environment for a child process: ``base`` with localhost discovery on a domain.

    :param domain_id: the ``ROS_DOMAIN_ID`` (0-232).
    :param base: the environment to start from; this process's when None.
    :param extra: more variables to set (e.g. ``PYTHONPATH``).
    :return: a new dict; ``base`` is not changed.
    :raises ValueError: for a domain id outside 0-232.
    """
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f'ROS_DOMAIN_ID must lie in 0..232, got {domain_id}')
    env = dict(os.environ if base is None else base)
    env.update({KEYS[0]: 'LOCALHOST', KEYS[1]: str(int(domain_id))}, **extra)
    return env


def apply_localhost(domain_id: int) -> None:
    """Set localhost discovery on ``domain_id`` in this process, for good (a verb's run)."""
    env = localhost_env(domain_id, {})
    os.environ.update({key: env[key] for key in KEYS})


@contextlib.contextmanager
def localhost_dds(domain_id: int) -> Iterator[Dict[str, str]]:
    """
    Set localhost discovery on ``domain_id`` in this process for a block, then restore.

    :return: (as the context value) the child environment of the same domain.
    """
    saved = {key: os.environ.get(key) for key in KEYS}
    apply_localhost(domain_id)
    try:
        yield localhost_env(domain_id)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
