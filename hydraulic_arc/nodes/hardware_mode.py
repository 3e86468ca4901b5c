"""controller_node's in-process loop: the hardware interface bound to the node's lifecycle.

With ``hardware:=package.module:Class`` controller_node subscribes to no sensor and publishes
no ``valve_command``: :class:`HardwareMode` loads the class at configure
(:func:`~hydraulic_arc.hardware.interface.load_interface`, ``hardware_params.*`` without the
prefix, plus ``sample_period_s`` = ``control.sample_period_s`` unless given), activates it
and starts the control thread (:class:`~hydraulic_arc.hardware.loop.ControlLoop`) at
activate, and at deactivate stops the thread, writes 0 V and deactivates it. The lifecycle,
parameters, services and /diagnostics stay the node's.

Monitoring without DDS in the loop: a thread of its own publishes, every
``monitor_period_s``, the latest ``controller_state``, ``joint_states`` (position and
velocity, as ros2_control's joint_state_broadcaster does) and ``load_pressure`` (or
``pressure_a`` / ``pressure_b``), and logs what the control thread left to log. With
``trace_dir`` set, every cycle goes to a full-rate trace bag
``trace_dir/hardware_<date>_<time>.mcap`` written by a process of its own
(:mod:`hydraulic_arc.hardware.trace`).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys
import threading
import time
from typing import Any, Optional

from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
import yaml

from hydraulic_arc.bags import recording
from hydraulic_arc.bags.wire import CdrMessage, JointStateWire, fluid_pressure_template
from hydraulic_arc.core.axis import I_FAULT
from hydraulic_arc.core.controllers import I_U
from hydraulic_arc.hardware.interface import HardwareError, load_interface
from hydraulic_arc.hardware.loop import ControlLoop
from hydraulic_arc.hardware.trace import (RING_SECONDS, TraceRing, ring_folder, trace_inputs,
                                          writer_command)
from hydraulic_arc.nodes.common import declare_prefixed, raw_publisher
from hydraulic_arc.nodes.realtime import apply_realtime

PARAMS_PREFIX = 'hardware_params.'
#: The decimated sample topics: reliable, as joint_state_broadcaster publishes, keep last 10
#: (published from the executor's thread, never from the control thread).
MONITOR_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class HardwareMode:
    """Bind a hardware interface and the control thread to a controller_node.

    :param node: the :class:`~hydraulic_arc.nodes.controller_node.ControllerNode`.
    """

    def __init__(self, node) -> None:
        self.node = node
        self.spec = node.options.hardware
        self.params = declare_prefixed(node, PARAMS_PREFIX)
        self.interface: Any = None
        self.loop: Optional[ControlLoop] = None
        self.active = False               # the control thread runs
        self.interface_active = False     # between the interface's activate and deactivate
        self.trace: Optional[TraceRing] = None
        self.trace_path: Optional[pathlib.Path] = None
        self.writer: Optional[subprocess.Popen] = None
        self._runs = 0
        self._realtime: dict | None = None
        self._last: tuple = ()
        joint = node.options.joint_name or recording.JOINT_NAME
        self.joint = joint
        # Pre-serialised, as the state row: publishing bytes holds the GIL for a few µs,
        # converting a Python message for tens (the control thread waits for the GIL).
        self._joint_wire = JointStateWire(joint)
        self._pressure_wire = CdrMessage(fluid_pressure_template(), 'fluid_pressure')
        self._joint_pub = raw_publisher(node, JointState, 'joint_states', MONITOR_QOS)
        chambers = node.options.pressure_source == 'chambers'
        self._pressure_pubs = ([(raw_publisher(node, FluidPressure, name, MONITOR_QOS), i)
                                for name, i in (('pressure_a', 0), ('pressure_b', 1))]
                               if chambers else
                               [(raw_publisher(node, FluidPressure, 'load_pressure',
                                               MONITOR_QOS), None)])
        self.chambers = chambers
        self._monitor: Optional[threading.Thread] = None
        self._monitor_stop = threading.Event()

    # -- lifecycle -------------------------------------------------------------------------
    def configure(self) -> bool:
        """Load and construct the interface; False (logged) when it cannot be."""
        params = dict(self.params)
        params.setdefault('sample_period_s', self.node.axis.control.sample_period_s)
        try:
            self.interface = load_interface(self.spec, params)
        except HardwareError as exc:
            self.node.get_logger().error(str(exc))
            return False
        return True

    def activate(self) -> bool:
        """Activate the interface, open the trace, start the control thread."""
        node, axis = self.node, self.node.axis
        try:
            self.interface.activate()
        except Exception as exc:  # noqa: BLE001 - the rig's class: one line
            node.get_logger().error(f'hardware {self.spec}: activate() failed: '
                                    f'{type(exc).__name__}: {exc}')
            return False
        self.interface_active = True
        axis.activate()
        if node.options.trace_dir:
            self._open_trace()
        lock = node.axis_lock
        self.loop = ControlLoop(axis, self.interface, lock, chambers=self.chambers,
                                wall_stamps=getattr(self.interface, 'wall_stamps', True),
                                trace=self.trace, on_start=self._on_thread_start,
                                between_cycles=node.gc.collect_due)
        # The control thread waits for the GIL at each wake-up while another thread runs
        # Python: bound that wait to a quarter period.
        sys.setswitchinterval(min(0.005, max(5e-5, axis.control.sample_period_s / 4)))
        self.active = True
        self.loop.start()
        self._monitor_stop.clear()
        self._monitor = threading.Thread(target=self._monitor_loop, name='monitor',
                                         daemon=True)
        self._monitor.start()
        node.get_logger().info(
            f'hardware {self.spec}: control loop at {1 / axis.control.sample_period_s:g} Hz'
            + (f', trace {self.trace_path}' if self.trace_path else ''))
        return True

    def deactivate(self) -> None:
        """Stop the control thread, write 0 V, deactivate the interface, close the trace."""
        if not self.active:
            return
        self.active = False
        self.loop.stop()
        self._monitor_stop.set()
        if self._monitor is not None and self._monitor is not threading.current_thread():
            self._monitor.join(timeout=2.0)
        self._monitor = None
        node = self.node
        with node.axis_lock:
            value = node.axis.deactivate()
            self._write(value)
        self.interface_active = False
        try:
            self.interface.deactivate()
        except Exception as exc:  # noqa: BLE001
            node.get_logger().error(f'hardware {self.spec}: deactivate() failed: '
                                    f'{type(exc).__name__}: {exc}')
        self.publish_monitor()
        self._close_trace()

    def cleanup(self) -> None:
        """Drop the interface (a new configure constructs it again)."""
        self.deactivate()
        self.interface = None

    def write_zero(self) -> None:
        """Write 0 V through the activated interface now, while the control thread does not
        run (it writes every cycle itself)."""
        if self.interface_active and not self.active:
            self._write(self.node.axis.stop())

    def _write(self, value: float) -> None:
        try:
            self.interface.write(value)
        except Exception as exc:  # noqa: BLE001
            self.node.get_logger().error(f'hardware {self.spec}: write() of 0 V failed: '
                                         f'{type(exc).__name__}: {exc}')

    def _on_thread_start(self) -> None:
        """In the control thread: its real-time settings (priority, affinity, mlockall)."""
        node = self.node
        if self._realtime is None:
            logger = node.get_logger()
            self._realtime = apply_realtime(node.realtime_options, logger.warning, logger.info,
                                            this_thread_only=True)
            node.realtime_in_effect = self._realtime
        elif self._realtime.get('thread_priority'):
            os.sched_setscheduler(0, os.SCHED_FIFO,
                                  os.sched_param(self._realtime['thread_priority']))

    # -- the trace ---------------------------------------------------------------------------
    def _open_trace(self) -> None:
        node, axis = self.node, self.node.axis
        folder = pathlib.Path(node.options.trace_dir).expanduser()
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            node.get_logger().error(f'trace_dir {folder}: {exc.strerror}: no trace')
            return
        self._runs += 1
        stamp = time.strftime('%Y%m%d_%H%M%S')
        bag = folder / f'hardware_{stamp}.mcap'
        n = 1
        while bag.exists():
            n += 1
            bag = folder / f'hardware_{stamp}_{n}.mcap'
        period = axis.control.sample_period_s
        capacity = max(1024, int(RING_SECONDS / period))
        base = ring_folder() / f'hydraulic_arc-trace-{os.getpid()}-{self._runs}'
        ring_path, meta_path = base.with_suffix('.ring'), base.with_suffix('.json')
        meta = recording.provenance(
            'controller_node', axis.control.controller, node.options.scenario, period,
            axis.control.to_mapping(), axis.supervisor.params.to_mapping(),
            namespace=node.get_namespace(), hardware=self.spec,
            hardware_params=json.dumps(self.params, sort_keys=True, default=str),
            inputs=yaml.safe_dump(trace_inputs(node.get_namespace(), self.chambers),
                                  sort_keys=True))
        try:
            self.trace = TraceRing(ring_path, capacity, create=True)
            meta_path.write_text(json.dumps(meta))
            self.writer = subprocess.Popen(
                writer_command(ring_path, bag, meta_path, node.get_namespace(),
                               self.joint), stdin=subprocess.DEVNULL)
        except OSError as exc:
            node.get_logger().error(f'trace: cannot start the writer: {exc}: no trace')
            self.trace = None
            return
        self.trace_path = bag

    def _close_trace(self) -> None:
        if self.trace is None:
            return
        self.trace.close()
        writer, self.writer = self.writer, None
        lost = self.trace.lost
        self.trace = None
        node = self.node
        if writer is not None:
            try:
                writer.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                node.get_logger().error('trace writer: still writing after 30 s; left running')
        node.get_logger().info(f'trace {self.trace_path} closed'
                               + (f' ({lost} rows lost: the writer fell behind)' if lost else ''))

    # -- monitoring --------------------------------------------------------------------------
    def _monitor_loop(self) -> None:
        """Publish the monitor every ``monitor_period_s`` while the loop runs.

        A thread of its own rather than an executor timer: each wake of rclpy's executor
        builds its wait set over every entity of the lifecycle node (a few hundred µs of
        Python at 100 Hz); this thread only takes the lock for a copy and publishes bytes.
        """
        period = self.node.options.monitor_period_s
        stop = self._monitor_stop
        while not stop.wait(period):
            try:
                self.publish_monitor()
            except Exception as exc:  # noqa: BLE001 - monitoring must not end the node
                if not self.node.context.ok():
                    return
                self.node.get_logger().error(f'monitor: {type(exc).__name__}: {exc}',
                                             throttle_duration_sec=5.0)

    def publish_monitor(self) -> None:
        """Publish the latest answer (decimated) and log what the control thread left."""
        node = self.node
        loop = self.loop
        if loop is not None and loop.errors:
            errors, loop.errors[:] = list(loop.errors), []
            for line in errors:
                node.get_logger().error(line)
        with node.axis_lock:
            axis = node.axis
            sample = axis.last_sample
            if sample is None:
                return
            stamp_ns = axis.stamp_ns
            row = axis.state.copy()
            fault = axis.supervisor.fault_code
        # A fault latched in a cycle without a new sample (a read that raised, the sensor
        # timeout) is shown on the latest row: the bits and the 0 V now in effect.
        if row[I_FAULT] != fault:
            row[I_FAULT], row[I_U] = fault, axis.command_v
        key = (sample, fault)
        if key == self._last:
            return
        self._last = key
        state = row.tobytes()
        node.publish_state(stamp_ns, state)
        self._joint_pub.publish(self._joint_wire.pack(stamp_ns, sample[1], sample[2]))
        chambers = sample[4]
        for pub, i in self._pressure_pubs:
            value = sample[3] if i is None else (chambers[i] if chambers else math.nan)
            pub.publish(self._pressure_wire.pack(stamp_ns, float(value)))

    def values(self) -> dict:
        """Return the /diagnostics values of the loop."""
        loop = self.loop
        values = {'hardware': self.spec, 'trace': str(self.trace_path or '')}
        if loop is None:
            return values
        summary = loop.summary()
        late = summary['wake_late_us']
        values.update({'cycles': summary['cycles'], 'cycle_overruns': summary['overruns'],
                       'missed_deadlines': summary['missed_deadlines'],
                       'no_sample_cycles': summary['no_sample'],
                       'hardware_errors': summary['hardware_errors'],
                       'wake_late_p99_us': late['p99'] if late['p99'] is not None else -1,
                       'wake_late_max_us': late['max'],
                       'work_max_us': summary['work_us']['max'],
                       'trace_rows': summary['trace_rows'] or 0,
                       'trace_lost': summary['trace_lost'] or 0,
                       'control_thread': 'running' if loop.running else 'stopped'})
        return values

    def loop_stats(self) -> dict:
        """Return the loop's summary (``~/loop_stats``), with the collector's work."""
        if self.loop is None:
            return {'mode': 'hardware'}
        gc = self.node.gc
        return {**self.loop.summary(), 'gc_collections': gc.collections,
                'gc_longest_us': gc.longest_ns * 1e-3}


__all__ = ['HardwareMode', 'PARAMS_PREFIX']
