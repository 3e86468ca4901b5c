"""The simulated axis as a hardware interface: the plant and sensors of ``actuator_sim_node``.

``hardware:=hydraulic_arc.hardware.sim:SimAxis`` runs the plant in the controller's own
process: each :meth:`SimAxis.write` integrates one sample with the command held (the same
:class:`~hydraulic_arc.core.simulation.ActuatorSim` as the node, so a run stepped sample by
sample equals :func:`~hydraulic_arc.core.simulation.simulate`), and :meth:`SimAxis.read`
measures the next one. With ``stamps: wall`` the plant keeps to this host's clock, as a
real axis does: a cycle that comes late finds the plant integrated on with the last command
held (the samples missed are lost, as on a rig), and each sample is stamped on the plant's
sample grid from the first read on. With ``stamps: sample`` it advances exactly one sample
per cycle (lock-step), stamped k·T_s from 1 s on.

``hardware_params``:

- ``plant_file``: a params file in ``actuator_sim.yaml``'s format (``plant.*``,
  ``sensor.*``); empty: the package's;
- ``scenario`` / ``scenarios_file``: the scenario whose disturbance T_ed(t) acts (default
  ``p2p``: none);
- ``sample_period_s``: the plant's sample (the node passes ``control.sample_period_s``);
- ``substeps``: RK4 substeps per sample;
- ``command_limit_v``: the valve input saturates at ± this (10 V);
- ``stamps``: ``wall`` (the plant on this host's system clock) or ``sample`` (lock-step,
  k·T_s: a comparison with ``simulate``);
- ``pressures``: ``load`` (P_L) or ``chambers`` (P_A, P_B = (P_s ± P_L)/2).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from hydraulic_arc.core.params import CONFIG_DIR, ConfigError
from hydraulic_arc.core.setup_config import load_plant, load_plant_file, load_scenario
from hydraulic_arc.core.simulation import DEFAULT_SUBSTEPS, ActuatorSim, chamber_pressures
from hydraulic_arc.hardware.interface import HardwareInterface

#: The stamp of sample 0 with ``stamps: sample`` (ns): positive, as a ROS time must be.
SAMPLE_STAMP_START_NS = 1_000_000_000

DEFAULTS = {'plant_file': '', 'scenario': 'p2p', 'scenarios_file': '',
            'sample_period_s': 0.0002, 'substeps': DEFAULT_SUBSTEPS, 'command_limit_v': 10.0,
            'stamps': 'wall', 'pressures': 'load'}


def _options(params: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict:
    """Return ``defaults`` updated with ``params``; an unknown name is a ConfigError."""
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ConfigError(f"unknown hardware_params {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(defaults))})")
    return {**defaults, **params}


class SimAxis(HardwareInterface):
    """The simulated plant and sensors, one sample per cycle."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        super().__init__(params)
        opts = _options(params, DEFAULTS)
        if opts['stamps'] not in ('wall', 'sample'):
            raise ConfigError(f"stamps must be 'wall' or 'sample', got {opts['stamps']!r}")
        if opts['pressures'] not in ('load', 'chambers'):
            raise ConfigError(f"pressures must be 'load' or 'chambers', got "
                              f"{opts['pressures']!r}")
        period_s = float(opts['sample_period_s'])
        if not 1e-6 <= period_s <= 1.0:
            raise ConfigError(f'sample_period_s must lie in 1e-6..1 s, got {period_s:g}')
        plant, sensor = (load_plant_file(opts['plant_file']) if opts['plant_file']
                         else load_plant(CONFIG_DIR))
        scenario = load_scenario(str(opts['scenario']), CONFIG_DIR,
                                 scenarios_file=str(opts['scenarios_file']))
        self.sim = ActuatorSim(plant, scenario, sensor, period_s, int(opts['substeps']))
        self.limit_v = float(opts['command_limit_v'])
        self.sample_stamps = opts['stamps'] == 'sample'
        self.chambers = opts['pressures'] == 'chambers'
        self.period_ns = int(round(period_s * 1e9))
        self.writes = 0
        self.caught_up = 0          # samples integrated with the command held (late cycles)
        self._held = 0.0
        self._anchor_ns: int | None = None
        # The plant's kernels compile (or load from the cache) now, not in the first cycle.
        self.sim.measure()

    def read(self, now_ns: int) -> tuple:
        """Measure the current sample, stamped on the plant's sample grid."""
        sim = self.sim
        if self.sample_stamps:
            stamp = SAMPLE_STAMP_START_NS + sim.k * self.period_ns
        else:
            if self._anchor_ns is None:
                self._anchor_ns = now_ns - sim.k * self.period_ns
            due = (now_ns - self._anchor_ns) // self.period_ns
            while sim.k < due:          # the plant ran on while the cycle was late
                sim.advance(self._held)
                self.caught_up += 1
            stamp = self._anchor_ns + sim.k * self.period_ns
        theta, omega, p_l = sim.measure()
        if self.chambers:
            p_a, p_b = chamber_pressures(p_l, self.sim.plant.supply_pressure_pa)
            return stamp, theta, omega, p_a, p_b
        return stamp, theta, omega, p_l

    def write(self, command: float) -> None:
        """Integrate one sample with ``command`` held (saturated; NaN is 0 V)."""
        u = command if math.isfinite(command) else 0.0
        self._held = min(max(u, -self.limit_v), self.limit_v)
        self.sim.advance(self._held)
        self.writes += 1
