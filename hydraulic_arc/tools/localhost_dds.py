"""The localhost-only DDS environment every ROS run of the package uses; imports no ROS.

Anything here that starts DDS (``demo``, ``bench``, the ROS tests) sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own, so that no
traffic leaves the loopback interface and runs side by side on one machine do not meet.
rclpy reads both at ``rclpy.init``: set them before it, in this process
(:func:`localhost_dds`) or in a child's environment (:func:`localhost_env`).
"""

from __future__ import annotations

import contextlib
import os
from typing import Dict, Iterator, Mapping, Optional

#: The two variables, in the order they are set.
KEYS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')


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
