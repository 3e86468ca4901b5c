"""The valve adapter: what goes on the wire for a command in volts."""

from __future__ import annotations


class ValveAdapter:
    """The value sent for a command in volts: slew limit, then sign, scale and offset.

    value = offset + s·scale·u_slewed, s = −1 when inverted. The slew limit bounds
    |Δu| ≤ slew·Δt between answered samples; a stop (:meth:`stop`) is never slewed, it sends
    the offset at once. Because u is within ±command_limit_v before it is adapted,
    |value − offset| ≤ scale·command_limit_v always holds.

    :param options: any object with ``valve_offset``, ``valve_scale``, ``valve_invert`` and
        ``valve_slew_v_per_s`` (the axis options).
    """

    def __init__(self, options) -> None:
        self.configure(options)
        self.last_v = 0.0

    def configure(self, options) -> None:
        """Use new adapter settings from the next command on."""
        self.offset = options.valve_offset
        self.gain = -options.valve_scale if options.valve_invert else options.valve_scale
        self.slew_v_per_s = options.valve_slew_v_per_s

    def value(self, command_v: float, dt_s: float) -> float:
        """Return the value to send for ``command_v`` (limited), ``dt_s`` after the last."""
        if self.slew_v_per_s > 0.0:
            step = self.slew_v_per_s * max(dt_s, 0.0)
            command_v = min(max(command_v, self.last_v - step), self.last_v + step)
        self.last_v = command_v
        return self.offset + self.gain * command_v

    def stop(self) -> float:
        """Return the value of 0 V (the offset) and forget the slew state."""
        self.last_v = 0.0
        return self.offset
