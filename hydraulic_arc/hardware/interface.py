"""The hardware interface contract, and loading a rig's class by name.

Modelled on ros2_control's ``hardware_interface::SystemInterface``: the controller calls

- ``Class(params)`` once, at configure, with the node's ``hardware_params.*`` as
  ``{name: value}`` (the prefix removed): open nothing yet that needs the rig powered;
- :meth:`HardwareInterface.activate` before the first read (open the bus, enable the drive);
- per cycle :meth:`HardwareInterface.read`, then the axis step, then
  :meth:`HardwareInterface.write`;
- :meth:`HardwareInterface.deactivate` at deactivate and shutdown: leave the valve at 0 V.

``read(now_ns)`` returns the newest sample, or None when no new one came since the last
read. It must not wait: a read that blocks stops the loop, and only the device's own
watchdog is left to close the valve. ``now_ns`` is this host's system time at the cycle's
wake-up (``time.time_ns()``), which a simulated device may use as its stamp.

A sample is ``(stamp_ns, theta_rad, omega_rad_s, load_pressure_pa)``, or with
``pressure_source: chambers`` ``(stamp_ns, theta_rad, omega_rad_s, p_a_pa, p_b_pa)``.
``write(command)`` takes the value the valve adapter made (volts with the default
``valve_scale`` 1; the offset and dead-band steps included), once per cycle, also while
faulted (then the offset: 0 V).

An exception in any method latches ``hardware_error`` and the loop writes 0 V; an exception
in ``write`` of that 0 V is logged and the loop keeps trying every cycle.
"""

from __future__ import annotations

import importlib
import math
import operator
from typing import Any, Mapping

from hydraulic_arc.core.errors import HydraulicArcError


class HardwareError(HydraulicArcError):
    """A hardware interface cannot be loaded or returned a malformed sample (one line)."""


class HardwareInterface:
    """The base class a rig's interface may derive from (duck typing is enough).

    :attr:`wall_stamps` True: the stamps are this host's system time (or a clock
    synchronised to it), so the sample's age is checked against ``safety.max_sample_age_s``;
    False: the device's own clock, no age check.
    """

    wall_stamps: bool = True

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.params = dict(params)

    def activate(self) -> None:
        """Open the device before the first read."""

    def read(self, now_ns: int) -> tuple | None:
        """Return the newest sample, or None when none came since the last read."""
        raise NotImplementedError

    def write(self, command: float) -> None:
        """Send one valve command."""
        raise NotImplementedError

    def deactivate(self) -> None:
        """Leave the valve at 0 V and close the device."""


def load_interface(spec: str, params: Mapping[str, Any]):
    """Import ``package.module:Class`` and return ``Class(params)``.

    :raises HardwareError: one line naming what is wrong (format, module, class, a missing
        method, or the constructor's own error).
    """
    module_name, sep, class_name = spec.partition(':')
    if not sep or not module_name or not class_name.isidentifier():
        raise HardwareError(f"hardware {spec!r}: give it as 'package.module:Class'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise HardwareError(f'hardware {spec!r}: cannot import {module_name}: {exc}') from None
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise HardwareError(f'hardware {spec!r}: {module_name} has no class {class_name}')
    missing = [name for name in ('read', 'write') if not callable(getattr(cls, name, None))]
    if missing:
        raise HardwareError(f"hardware {spec!r}: {class_name} has no "
                            f"{', '.join(name + '()' for name in missing)}")
    try:
        return cls(dict(params))
    except Exception as exc:  # noqa: BLE001 - the rig's class: any error is one line
        raise HardwareError(f'hardware {spec!r}: {class_name}(params) failed: '
                            f'{type(exc).__name__}: {exc}') from None


def check_sample(sample: Any, chambers: bool) -> tuple:
    """Return ``(stamp_ns, θ, θ̇, P_L, (P_A, P_B) or None)`` of a read, or raise HardwareError.

    Values are not judged here (the supervisor does: a NaN angle is ``sensor_implausible``);
    only the shape: a 4-tuple, or a 5-tuple with the chambers, and an integer stamp.
    """
    try:
        n = len(sample)
    except TypeError:
        raise HardwareError(f'read() returned {type(sample).__name__}, not a tuple') from None
    want = 5 if chambers else 4
    if n != want:
        raise HardwareError(f'read() returned {n} values; pressure_source '
                            f"{'chambers' if chambers else 'load'} needs {want}")
    stamp = sample[0]
    try:
        stamp = operator.index(stamp)       # int, numpy integers
    except TypeError:
        if not (isinstance(stamp, float) and math.isfinite(stamp) and stamp.is_integer()):
            raise HardwareError(f'read() stamp {stamp!r} is not an integer of ns') from None
        stamp = int(stamp)
    if chambers:
        p_a, p_b = float(sample[3]), float(sample[4])
        return stamp, float(sample[1]), float(sample[2]), p_a - p_b, (p_a, p_b)
    return stamp, float(sample[1]), float(sample[2]), float(sample[3]), None
