"""A rig's own hardware interface, outside the package: what ``hardware:=rig_axis:RigAxis``
loads by name (the tests put this folder on the path).

A toy axis in plain Python, as a rig engineer might first write one against a bench: the
valve drives the angle through an integrator (θ̇ = gain·u), the load pressure follows
the command, and the stamps are this host's system time. It records what it was asked,
so that the tests can check the calls.
"""

from __future__ import annotations


class RigAxis:
    """θ̇ = gain · u, P_L = pressure_per_volt · u; ``fail_after`` reads raise (0: never)."""

    wall_stamps = True

    def __init__(self, params: dict) -> None:
        self.gain = float(params.get('gain_rad_s_per_v', 0.05))
        self.pressure_per_volt = float(params.get('pressure_per_volt_pa', 1e5))
        self.period_s = float(params['sample_period_s'])
        self.fail_after = int(params.get('fail_after', 0))
        self.theta = float(params.get('start_rad', 0.0))
        self.u = 0.0
        self.calls: list[str] = []
        self.writes: list[float] = []
        self.reads = 0

    def activate(self) -> None:
        self.calls.append('activate')

    def read(self, now_ns: int):
        self.reads += 1
        if self.fail_after and self.reads > self.fail_after:
            raise OSError('bus timeout')
        return now_ns, self.theta, self.gain * self.u, self.pressure_per_volt * self.u

    def write(self, command: float) -> None:
        self.u = command
        self.theta += self.gain * command * self.period_s
        self.writes.append(command)

    def deactivate(self) -> None:
        self.calls.append('deactivate')
        self.u = 0.0
