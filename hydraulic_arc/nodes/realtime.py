"""Real-time settings of the control thread, and the garbage collector kept out of the loop.

The names follow ros2_control's controller_manager (``thread_priority``, ``lock_memory``,
``cpu_affinity``); the values are :class:`hydraulic_arc.core.params.RealtimeOptions`. Only
the standard library: ``os.sched_setscheduler`` (SCHED_FIFO), ``os.sched_setaffinity`` and
libc's ``mlockall`` through ctypes. The priority and the affinity go to every thread the
process has when they are applied (at configure): the thread that spins the executor, where
every callback runs, and the middleware's threads, which receive the samples and hand them
to the executor. Those are on the control path too: left at normal priority, a sample can
wait behind the recorder for milliseconds on a loaded machine (``rigcheck --rt-priority``,
docs/rig-load.md).

A setting the system does not permit (no CAP_SYS_NICE or rtprio limit, no CAP_IPC_LOCK or
memlock limit, a core that does not exist) is one warning that says how to permit it; the
node runs without it. docs/realtime.md says what to set on a rig.

The collector (``python_gc: between_samples``): after configure everything built so far is
moved out of the collector's sight (``gc.freeze()``), and while the node is active automatic
collection is off; :meth:`GcGuard.collect_due`, called by the watchdog (its thread holds
the axis lock that the sample path holds, so never in the middle of a sample), runs the
collection of the oldest generation whose count is past its threshold, as Python's own
trigger would, but at a time of our choosing. Deactivation turns automatic collection back on.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import pathlib
import threading
import time
from typing import Callable, MutableMapping

from hydraulic_arc.core.params import CONFIG_DIR, RealtimeOptions

__all__ = ['apply_realtime', 'GcGuard', 'TRANSPORT_ENV', 'keep_off_shared_memory']

MCL_CURRENT, MCL_FUTURE = 1, 2

#: Fast DDS's choice of built-in transports (read when the participant is created).
TRANSPORT_ENV = 'FASTDDS_BUILTIN_TRANSPORTS'
#: Fast DDS's XML profile file, and the package's profile: UDP on loopback only.
PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
LOOPBACK_PROFILE = 'fastdds_udp_loopback.xml'
RANGE_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'


def keep_off_shared_memory(environ: MutableMapping[str, str] | None = None,
                           config_dir: pathlib.Path | None = None) -> str:
    """Give this process's DDS participant UDP only, not Fast DDS's shared memory.

    Fast DDS's shared-memory transport puts a message into the reader's port under a mutex
    shared between processes. A process stopped (SIGSTOP, Ctrl-Z, a debugger) while it
    holds one makes every other writer to that port wait, inside ``publish()``, until it
    runs again or the lock attempt times out (about 1 s); rclpy holds the GIL there, so
    every thread of the writer's process waits with it, the watchdog included: with the
    simulator stopped, the controller's /diagnostics publish can wait in
    ``SharedMemManager::Port::try_push`` for a port mutex the simulator holds, and the 0 V
    of the sensor timeout goes out long after it is due. Over UDP a
    stopped process costs a writer nothing: the kernel drops what its socket cannot hold,
    and reliable DDS repairs it.

    Set before ``rclpy.init`` (the participant reads the environment once):

    - ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: rmw_fastrtps (Jazzy) then installs
      shared memory and UDP itself and ignores both settings below, so the range becomes
      ``SYSTEM_DEFAULT`` with the package's profile ``config/fastdds_udp_loopback.xml``:
      UDP bound to 127.0.0.1, unicast discovery to 127.0.0.1 (the same reach as LOCALHOST,
      and its peers find it as they find each other);
    - any other range: ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``.

    A choice already made, in ``FASTDDS_BUILTIN_TRANSPORTS`` or in an XML profile
    (``FASTRTPS_DEFAULT_PROFILES_FILE``), is left alone: ``FASTDDS_BUILTIN_TRANSPORTS=DEFAULT``
    brings shared memory back. Other RMWs ignore these variables.

    :return: what was set, as ``NAME=value`` words, or '' when nothing was.
    """
    environ = os.environ if environ is None else environ
    if TRANSPORT_ENV in environ or environ.get(PROFILES_ENV):
        return ''
    if environ.get(RANGE_ENV, '').upper() == 'LOCALHOST':
        profile = pathlib.Path(CONFIG_DIR if config_dir is None else config_dir) / LOOPBACK_PROFILE
        if not profile.is_file():
            return ''
        environ[PROFILES_ENV] = str(profile)
        environ[RANGE_ENV] = 'SYSTEM_DEFAULT'
        return f'{PROFILES_ENV}={profile} {RANGE_ENV}=SYSTEM_DEFAULT'
    environ[TRANSPORT_ENV] = 'UDPv4'
    return f'{TRANSPORT_ENV}=UDPv4'

PRIORITY_HINT = ('SCHED_FIFO needs CAP_SYS_NICE or an rtprio limit: add "@realtime - rtprio '
                 '98" to /etc/security/limits.conf (or a file in limits.d), put the rig user '
                 'in group realtime and log in again; in a container: --cap-add=SYS_NICE '
                 'and --ulimit rtprio=98')
MEMLOCK_HINT = ('mlockall needs CAP_IPC_LOCK or a memlock limit above the process size: add '
                '"@realtime - memlock unlimited" to /etc/security/limits.conf (or limits.d); '
                'in a container: --ulimit memlock=-1')


def process_threads() -> list[int]:
    """Return the ids of this process's threads, the calling one first (Linux)."""
    me = threading.get_native_id()
    try:
        others = [int(tid) for tid in os.listdir('/proc/self/task') if int(tid) != me]
    except OSError:
        others = []
    return [me] + others


def _each_thread(call: Callable[[int], None]) -> None:
    """Call ``call(tid)`` for the calling thread (errors raised), then for the others."""
    first, *others = process_threads()
    call(first)
    for tid in others:
        try:
            call(tid)
        except OSError:
            pass              # a thread that ended meanwhile


def apply_realtime(options: RealtimeOptions, warn: Callable[[str], None],
                   info: Callable[[str], None], this_thread_only: bool = False) -> dict:
    """Apply the settings to every thread of the process; return what took effect.

    :param this_thread_only: the priority and the affinity go to the calling thread alone
        (the control thread of the in-process loop, where no middleware thread is on the
        control path); ``lock_memory`` is for the whole process either way.

    :param warn: called once per setting that could not be applied, with how to permit it.
    :param info: called once with a summary of what was applied (when anything was asked).
    :return: ``{'thread_priority': int, 'lock_memory': bool, 'cpu_affinity': list}`` of
        what is in effect (0, False, [] where not asked or not permitted).
    """
    done = {'thread_priority': 0, 'lock_memory': False, 'cpu_affinity': []}
    each = (lambda call: call(threading.get_native_id())) if this_thread_only else _each_thread
    if options.cpu_affinity:
        cores = sorted(set(options.cpu_affinity))
        try:
            each(lambda tid: os.sched_setaffinity(tid, cores))
            done['cpu_affinity'] = sorted(os.sched_getaffinity(threading.get_native_id()))
        except OSError as exc:
            allowed = sorted(os.sched_getaffinity(0))
            warn(f'cpu_affinity {cores} not applied ({exc.strerror}): the cores this '
                 f'process may use are {allowed}; running on any of them')
    if options.lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library('c'), use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            done['lock_memory'] = True
        else:
            code = ctypes.get_errno()
            warn(f'lock_memory not applied (mlockall: {os.strerror(code)}): {MEMLOCK_HINT}; '
                 'running with pageable memory')
    if options.thread_priority > 0:
        try:
            param = os.sched_param(options.thread_priority)
            each(lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, param))
            done['thread_priority'] = options.thread_priority
        except OSError as exc:
            why = PRIORITY_HINT if exc.errno == errno.EPERM else exc.strerror
            warn(f'thread_priority {options.thread_priority} not applied '
                 f'({exc.strerror}): {why}; running with the normal scheduler')
    if options.thread_priority or options.lock_memory or options.cpu_affinity:
        info('real-time settings in effect: '
             f"thread_priority {done['thread_priority'] or 'off (SCHED_OTHER)'}, "
             f"lock_memory {'on' if done['lock_memory'] else 'off'}, "
             f"cpu_affinity {done['cpu_affinity'] or 'any core'}")
    return done


class GcGuard:
    """Keep Python's garbage collector out of the active loop (``python_gc``)."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        self.collections = 0
        self.longest_ns = 0
        self._disabled = False

    def configured(self) -> None:
        """After configure: collect once, then freeze what exists (never scanned again)."""
        if self.mode == 'between_samples':
            gc.collect()
            gc.freeze()

    def cleaned_up(self) -> None:
        """Lifecycle cleanup: unfreeze, so that a new configure does not pile up garbage."""
        if self.mode == 'between_samples':
            gc.unfreeze()

    def activated(self) -> None:
        """While active, no automatic collection (it would run inside a sample)."""
        if self.mode == 'between_samples' and gc.isenabled():
            gc.disable()
            self._disabled = True

    def deactivated(self) -> None:
        """Give collection back to Python."""
        if self._disabled:
            self._disabled = False
            gc.enable()

    def collect_due(self) -> int:
        """Between samples: run the collection Python would have run by now; -1 if none.

        The oldest generation whose count reached its threshold is collected (the young
        one, a few tens of µs after ``gc.freeze()``, is by far the most frequent).
        """
        if not self._disabled:
            return -1
        counts, thresholds = gc.get_count(), gc.get_threshold()
        if counts[0] < thresholds[0]:
            return -1           # Python's own trigger starts at the youngest generation too
        due = -1
        for generation in range(3):
            if thresholds[generation] and counts[generation] >= thresholds[generation]:
                due = generation
        if due < 0:
            return -1
        start = time.perf_counter_ns()
        gc.collect(due)
        self.longest_ns = max(self.longest_ns, time.perf_counter_ns() - start)
        self.collections += 1
        return due
