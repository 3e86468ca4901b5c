"""The relay floor's CPU accounting (no DDS: the measurement itself is bench's)."""

import os
import time

from hydraulic_arc.tools import relay_floor


def test_process_cpu_counts_every_thread_of_the_process():
    # Burn 50 ms of this thread's CPU: the process total (schedstat, all threads) must grow
    # by at least that much, less 20 % for the clocks' different accounting granularity.
    before = relay_floor.process_cpu_ns(os.getpid())
    start = time.thread_time_ns()
    while time.thread_time_ns() - start < 50_000_000:
        pass
    grown = relay_floor.process_cpu_ns(os.getpid()) - before
    assert grown >= 40_000_000


def test_the_entry_point_names_its_commands():
    assert relay_floor.main(['nothing']) == 2
