"""Parameters: frozen, self-validating dataclasses and their params-file YAML.

Every physical parameter carries its unit in its name and in its field metadata, so one
table serves the ROS nodes (parameter descriptors), the command line and the parameter
reference of the docs (docs/parameters.md).
Values come from ROS 2 params-file YAML (``/**: ros__parameters: ...``, so that a file applies
under any namespace) in ``config/``; the offline tools read the same files as the nodes.
"""

from __future__ import annotations

import array
import collections
import dataclasses
import math
import os
import pathlib
import warnings
from typing import Any, Mapping

import yaml

from hydraulic_arc.core.errors import ConfigError  # noqa: F401 - the name callers import


def find_config_dir() -> pathlib.Path:
    """Return the shipped ``config/`` folder: source tree, colcon or pip install.

    The package's one config finder (the CLI, the nodes and the tools all use it, through
    :data:`CONFIG_DIR`). ``HYDRAULIC_ARC_CONFIG_DIR`` overrides; then the source checkout's
    ``config/``; then ``<prefix>/share/hydraulic_arc/config`` above the installed package
    (colcon's and pip's data_files layout); then the ament index, where there is one (a
    package installed in another prefix than its Python files).
    """
    override = os.environ.get('HYDRAULIC_ARC_CONFIG_DIR')
    if override:
        return pathlib.Path(override)
    here = pathlib.Path(__file__).resolve()
    source = here.parents[2] / 'config'
    if (source / 'scenarios.yaml').is_file():
        return source
    for parent in here.parents:
        installed = parent / 'share' / 'hydraulic_arc' / 'config'
        if (installed / 'scenarios.yaml').is_file():
            return installed
    try:  # ament_index_python is ROS's but pure Python and rclpy-free
        from ament_index_python.packages import get_package_share_directory
        indexed = pathlib.Path(get_package_share_directory('hydraulic_arc')) / 'config'
        if (indexed / 'scenarios.yaml').is_file():
            return indexed
    except Exception:  # noqa: BLE001 - no ament index or no package in it
        pass
    return source


CONFIG_DIR = find_config_dir()


#: The annotation of a string-array field (a ROS string[] parameter; a tuple, so frozen).
STRINGS = 'tuple[str, ...]'
#: The annotation of an integer-array field (a ROS integer[] parameter, e.g. CPU cores).
INTS = 'tuple[int, ...]'


def spec(default: Any, unit: str, description: str, low: float | None = None,
         high: float | None = None, read_only: bool = False,
         choices: tuple[str, ...] | None = None) -> Any:
    """Declare a dataclass field with its unit, description and allowed range.

    :param default: default value (its Python type is the parameter's type).
    :param unit: physical unit, '' for dimensionless or text.
    :param description: one sentence for the parameter table and the ROS descriptor.
    :param low: inclusive lower limit, or None.
    :param high: inclusive upper limit, or None.
    :param read_only: True when changing the value at run time makes no sense.
    :param choices: allowed values of a string parameter.
    """
    return dataclasses.field(default=default, metadata={
        'unit': unit, 'description': description, 'low': low, 'high': high,
        'read_only': read_only, 'choices': choices})


class Params:
    """Mixin: validation, mapping I/O and kernel tuples for the parameter dataclasses."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            _check_field(type(self).__name__, f, value)
        self.validate()

    def validate(self) -> None:
        """Check relations between fields; raise ConfigError naming the key."""

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], source: str = '',
                     require_all: bool = True):
        """Build from a mapping (a params file's ``ros__parameters``), strictly.

        :param values: parameter name to value.
        :param source: where the values came from, for error messages.
        :param require_all: reject a mapping that lacks one of the fields.
        :raises ConfigError: on a missing, unknown or invalid key.
        """
        where = f'{source}: ' if source else ''
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ConfigError(f"{where}unknown key '{unknown[0]}' for {cls.__name__}")
        if require_all:
            missing = [f.name for f in dataclasses.fields(cls) if f.name not in values]
            if missing:
                raise ConfigError(f"{where}missing key '{missing[0]}' for {cls.__name__}")
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                kwargs[f.name] = _coerce(cls.__name__, f, values[f.name], where)
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            raise ConfigError(f'{where}{exc}') from None

    def to_mapping(self) -> dict[str, Any]:
        """Return the fields as a plain dict (YAML and ROS friendly)."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any):
        """Return a validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def kernel(self) -> tuple:
        """Return the numeric fields as floats in a named tuple the compiled kernels read."""
        nt = _KERNEL_TYPES[type(self)]
        return nt(*(float(getattr(self, name)) for name in nt._fields))


_KERNEL_TYPES: dict[type, type] = {}


def _register_kernel_type(cls: type) -> type:
    """Create ``<Class>Kernel``, the named tuple of a Params class's numeric fields.

    It is a module-level class (importable by name) so that numba's on-disk cache, which
    keys compiled kernels on their argument types, finds it again in the next process.
    """
    numeric = [f.name for f in dataclasses.fields(cls) if f.type in ('float', 'int', 'bool')]
    nt = collections.namedtuple(cls.__name__ + 'Kernel', numeric, module=__name__)
    _KERNEL_TYPES[cls] = nt
    globals()[nt.__name__] = nt
    return nt


def _coerce(owner: str, f: dataclasses.Field, value: Any, where: str) -> Any:
    if f.type == 'float':
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}key '{f.name}' of {owner} must be a number, "
                              f'got {value!r}')
        return float(value)
    if f.type == 'int':
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}key '{f.name}' of {owner} must be an integer, "
                              f'got {value!r}')
        return value
    if f.type == 'bool':
        if not isinstance(value, bool):
            raise ConfigError(f"{where}key '{f.name}' of {owner} must be true or false, "
                              f'got {value!r}')
        return value
    if f.type == STRINGS:
        if isinstance(value, str) or not isinstance(value, (list, tuple)) or not all(
                isinstance(item, str) for item in value):
            raise ConfigError(f"{where}key '{f.name}' of {owner} must be a list of strings, "
                              f'got {value!r}')
        return tuple(value)
    if f.type == INTS:      # rclpy gives an integer[] parameter as an array.array('q')
        if value is None:   # ROS: an empty list given (``-p name:=[]``) has no type
            return ()
        if isinstance(value, str) or not isinstance(value, (list, tuple, array.array)) or not all(
                isinstance(item, int) and not isinstance(item, bool) for item in value):
            raise ConfigError(f"{where}key '{f.name}' of {owner} must be a list of integers, "
                              f'got {value!r}')
        return tuple(value)
    if f.type == 'str':
        if not isinstance(value, str):
            raise ConfigError(f"{where}key '{f.name}' of {owner} must be a string, "
                              f'got {value!r}')
        return value
    return value


def _check_field(owner: str, f: dataclasses.Field, value: Any) -> None:
    meta = f.metadata
    if f.type == INTS:
        low, high = meta.get('low'), meta.get('high')
        for item in value:
            if (low is not None and item < low) or (high is not None and item > high):
                raise ConfigError(f"key '{f.name}' of {owner}: every entry must lie in "
                                  f'[{low}, {high}], got {list(value)}')
        return
    if f.type in ('float', 'int'):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"key '{f.name}' of {owner} must be finite, got {value}")
        low, high = meta.get('low'), meta.get('high')
        if low is not None and value < low:
            raise ConfigError(f"key '{f.name}' of {owner} must be >= {low:g}, got {value:g}")
        if high is not None and value > high:
            raise ConfigError(f"key '{f.name}' of {owner} must be <= {high:g}, got {value:g}")
    choices = meta.get('choices')
    if choices and value not in choices:
        raise ConfigError(f"key '{f.name}' of {owner} must be one of {', '.join(choices)}, "
                          f'got {value!r}')


def _require_less(owner: str, low_name: str, low: float, high_name: str, high: float):
    if not low < high:
        raise ConfigError(f"key '{low_name}' of {owner} ({low:g}) must be less than "
                          f"'{high_name}' ({high:g})")


@dataclasses.dataclass(frozen=True)
class PlantParams(Params):
    """The true full-order plant, equations (1)-(6), Section 4 values.

    Beyond the paper (all off by default, so that the paper's plant is exactly the default):
    the valve's dead band, zero offset and unequal gains where the command enters (5)
    (:func:`hydraulic_arc.core.plant.valve_opening`), and end stops with a stiff contact
    added to (1) (:func:`hydraulic_arc.core.plant.end_stop_torque`).
    """

    inertia_kgm2: float = spec(30.0, 'kg·m²', 'Load inertia J_m.', 1e-6, 1e6)
    viscous_damping_nms_per_rad: float = spec(
        45.0, 'N·m·s/rad', 'Viscous damping and friction coefficient B_m.', 0.0, 1e6)
    displacement_m3_per_rad: float = spec(
        1.9167e-4, 'm³/rad', 'Volumetric displacement D_m of the vane actuator.', 1e-9, 1.0)
    hydraulic_stiffness_n_per_m5: float = spec(
        4.05e12, 'N/m⁵', 'Pressure gain 4·β_e/V_m of the chambers and hoses.', 1e3, 1e18)
    leakage_m5_per_ns: float = spec(
        9.5e-11, 'm⁵/(N·s)', 'Total internal leakage coefficient C_tm = C_sl.', 0.0, 1e-3)
    valve_flow_gain: float = spec(
        3.765e-8, 'm⁴/(s·V·√N)', 'Valve flow gain k_to = C_d·w·√(1/ρ)·K_v·K_vi.', 1e-15, 1.0)
    supply_pressure_pa: float = spec(21e6, 'Pa', 'Supply pressure P_s (return at 0 Pa).',
                                     1e3, 1e9)
    valve_time_constant_s: float = spec(
        0.005, 's', 'Servo-valve time constant τ_v of (5); 0 makes the valve ideal (7).',
        0.0, 1.0)
    coulomb_friction_nm: float = spec(
        0.0, 'N·m', 'Unmodelled Coulomb friction f̃ = -F_c·tanh(θ̇/v_s); 0 in the paper.',
        0.0, 1e6)
    friction_velocity_rad_s: float = spec(
        0.01, 'rad/s', 'Smoothing velocity v_s of the unmodelled friction.', 1e-9, 1e3)
    valve_offset_v: float = spec(
        0.0, 'V', 'Valve zero offset: the command at which the spool is centred (its null); '
        '0: none.', -10.0, 10.0)
    valve_deadband_pos_v: float = spec(
        0.0, 'V', 'Spool overlap on the positive side: commands in [offset, offset + this] '
        'give no flow, beyond it the spool opens by the excess; 0: none.', 0.0, 10.0)
    valve_deadband_neg_v: float = spec(
        0.0, 'V', 'Spool overlap on the negative side: commands in [offset − this, offset] '
        'give no flow; 0: none.', 0.0, 10.0)
    valve_gain_neg_ratio: float = spec(
        1.0, '', 'Flow gain of the negative side over that of the positive side (unequal '
        'metering edges); 1: equal.', 0.01, 100.0)
    end_stop_min_rad: float = spec(
        -1e9, 'rad', 'Lower end stop of the rotor; -1e9: none (no stop within reach).',
        -1e9, 1e9)
    end_stop_max_rad: float = spec(
        1e9, 'rad', 'Upper end stop of the rotor; 1e9: none (no stop within reach).',
        -1e9, 1e9)
    end_stop_stiffness_nm_per_rad: float = spec(
        1e7, 'N·m/rad', 'Contact stiffness beyond an end stop (full P_s·D_m presses it in by '
        'about 0.4 mrad at the default).', 0.0, 1e12)
    end_stop_damping_nms_per_rad: float = spec(
        2e4, 'N·m·s/rad', 'Contact damping beyond an end stop (pushes out only).', 0.0, 1e12)
    initial_angle_rad: float = spec(0.0, 'rad', 'Initial angle θ(0).', -1e3, 1e3)
    initial_velocity_rad_s: float = spec(0.0, 'rad/s', 'Initial velocity θ̇(0).', -1e3, 1e3)
    initial_load_pressure_pa: float = spec(0.0, 'Pa', 'Initial load pressure P_L(0).',
                                           -1e9, 1e9)

    def validate(self) -> None:
        if abs(self.initial_load_pressure_pa) >= self.supply_pressure_pa:
            raise ConfigError("key 'initial_load_pressure_pa' of PlantParams must be "
                              "smaller in magnitude than 'supply_pressure_pa'")
        _require_less('PlantParams', 'end_stop_min_rad', self.end_stop_min_rad,
                      'end_stop_max_rad', self.end_stop_max_rad)


@dataclasses.dataclass(frozen=True)
class SensorParams(Params):
    """The measurement chain: quantisation and seeded Gaussian noise, off by default."""

    encoder_resolution_rad: float = spec(
        0.0, 'rad', 'Encoder quantum (angle rounded to whole counts); 0 = ideal.', 0.0, 1.0)
    angle_noise_std_rad: float = spec(0.0, 'rad', 'Angle noise standard deviation.',
                                      0.0, 1.0)
    velocity_noise_std_rad_s: float = spec(
        0.0, 'rad/s', 'Velocity noise standard deviation.', 0.0, 100.0)
    pressure_noise_std_pa: float = spec(
        0.0, 'Pa', 'Load-pressure transducer noise standard deviation.', 0.0, 1e8)
    noise_seed: int = spec(0, '', 'Seed of the sensor noise generator.', 0, 2**63 - 1)


@dataclasses.dataclass(frozen=True)
class ControllerParams(Params):
    """Gains, bounds and the design model of the ARC(v), DCARC and PID controllers.

    The adaptation runs in physical units (see docs/departures.md):
    ψ = [J (kg·m²), B = B_m + D_m²/C_sl (N·m·s/rad), T_ed (N·m)].
    """

    controller: str = spec('arcv', '', 'Control law.', choices=('arcv', 'dcarc', 'pid'),
                           read_only=True)
    sample_period_s: float = spec(0.0002, 's', 'Control sample period.', 1e-6, 1.0,
                                  read_only=True)
    command_limit_v: float = spec(10.0, 'V', 'Valve command saturation |u| ≤ limit.',
                                  0.0, 10.0)
    k1: float = spec(30.0, '1/s', 'Sliding-surface gain k_1 of (21), p = ė + k_1·e.',
                     1e-6, 1e5)
    ks1: float = spec(400.0, 'N·m·s/rad', 'Linear robust gain k_s1 of (25).', 0.0, 1e8)
    ks2: float = spec(0.0, 'N·m·s/rad', 'Extra linear robust gain ("k_s2", Section 4).',
                      0.0, 1e8)
    robust_epsilon_w: float = spec(
        0.0, 'N·m·rad/s', 'ε of the smooth robust term (29)-(30); 0 disables it.', 0.0, 1e12)
    uncertainty_bound_nm: float = spec(
        2.0, 'N·m', 'δ_d of (15): bound of the unmodelled torque, used by (29) and as the '
        'margin of the varying band (39).', 0.0, 1e6)
    gamma_j: float = spec(1e5, '', 'Adaptation rate Γ_11 for the inertia.', 0.0, 1e15)
    gamma_b: float = spec(1e5, '', 'Adaptation rate Γ_22 for the damping.', 0.0, 1e15)
    gamma_t: float = spec(1e8, '', 'Adaptation rate Γ_33 for the disturbance.', 0.0, 1e15)
    inertia_min_kgm2: float = spec(20.0, 'kg·m²', 'Lower bound of J in Ω_ψ (15).', 1e-6, 1e6)
    inertia_max_kgm2: float = spec(40.0, 'kg·m²', 'Upper bound of J in Ω_ψ (15).', 1e-6, 1e6)
    damping_min_nms_per_rad: float = spec(
        30.0, 'N·m·s/rad', 'Lower bound of B_m in Ω_ψ (15).', 0.0, 1e6)
    damping_max_nms_per_rad: float = spec(
        60.0, 'N·m·s/rad', 'Upper bound of B_m in Ω_ψ (15).', 0.0, 1e6)
    disturbance_min_nm: float = spec(-1000.0, 'N·m', 'Lower bound of T_ed in Ω_ψ (15).',
                                     -1e9, 1e9)
    disturbance_max_nm: float = spec(1000.0, 'N·m', 'Upper bound of T_ed in Ω_ψ (15).',
                                     -1e9, 1e9)
    inertia_init_kgm2: float = spec(20.0, 'kg·m²', 'Initial estimate of J.', 1e-6, 1e6)
    damping_init_nms_per_rad: float = spec(30.0, 'N·m·s/rad', 'Initial estimate of B_m.',
                                           0.0, 1e6)
    disturbance_init_nm: float = spec(0.0, 'N·m', 'Initial estimate of T_ed.', -1e9, 1e9)
    alpha_up: float = spec(1.1, '', 'α_up of the varying boundary (39), > 1.', 1.0, 100.0)
    alpha_down: float = spec(0.9, '', 'α_down of the varying boundary (39), in (0, 1).',
                             0.0, 1.0)
    accel_filter_hz: float = spec(
        300.0, 'Hz', 'Cut-off of the acceleration estimator used by (39).', 0.1, 1e5)
    kp: float = spec(100.0, 'V/rad', 'PID proportional gain.', 0.0, 1e9)
    ki: float = spec(10.0, 'V/(rad·s)', 'PID integral gain.', 0.0, 1e9)
    kd: float = spec(1.0, 'V·s/rad', 'PID derivative gain (on the measured velocity).',
                     0.0, 1e9)
    displacement_m3_per_rad: float = spec(
        1.9167e-4, 'm³/rad', 'Design-model D_m (known, Section 3.1).', 1e-9, 1.0)
    leakage_m5_per_ns: float = spec(
        9.5e-11, 'm⁵/(N·s)', 'Design-model C_sl (known, Section 3.1).', 1e-20, 1e-3)
    valve_flow_gain: float = spec(
        3.765e-8, 'm⁴/(s·V·√N)', 'Design-model k_to of (11).', 1e-15, 1.0)
    supply_pressure_pa: float = spec(21e6, 'Pa', 'Design-model supply pressure P_s.',
                                     1e3, 1e9)
    min_pressure_margin: float = spec(
        0.02, '', 'Guard of (11): g(P_L, u) ≥ margin·P_s before the square root.',
        1e-6, 1.0)
    valve_lag_compensation_s: float = spec(
        0.0, 's', 'Extension: design-model valve lag τ_v that a lead on u cancels; 0: off '
        '(the paper).', 0.0, 1.0)
    valve_lead_filter_s: float = spec(
        0.0005, 's', 'Extension: time constant of the lead on u (its high-frequency gain is '
        'τ_v/this).', 1e-6, 1.0)

    def validate(self) -> None:
        name = type(self).__name__
        if (self.valve_lag_compensation_s > 0.0
                and self.valve_lead_filter_s >= self.valve_lag_compensation_s):
            raise ConfigError(f"key 'valve_lead_filter_s' of {name} "
                              f'({self.valve_lead_filter_s:g}) must be below '
                              f"'valve_lag_compensation_s' ({self.valve_lag_compensation_s:g})")
        _require_less(name, 'inertia_min_kgm2', self.inertia_min_kgm2,
                      'inertia_max_kgm2', self.inertia_max_kgm2)
        _require_less(name, 'damping_min_nms_per_rad', self.damping_min_nms_per_rad,
                      'damping_max_nms_per_rad', self.damping_max_nms_per_rad)
        _require_less(name, 'disturbance_min_nm', self.disturbance_min_nm,
                      'disturbance_max_nm', self.disturbance_max_nm)
        for key, low, high in (
                ('inertia_init_kgm2', self.inertia_min_kgm2, self.inertia_max_kgm2),
                ('damping_init_nms_per_rad', self.damping_min_nms_per_rad,
                 self.damping_max_nms_per_rad),
                ('disturbance_init_nm', self.disturbance_min_nm, self.disturbance_max_nm)):
            value = getattr(self, key)
            if not low <= value <= high:
                raise ConfigError(f"key '{key}' of {name} ({value:g}) must lie within its "
                                  f'bounds [{low:g}, {high:g}]')
        if self.alpha_up <= 1.0:
            raise ConfigError(f"key 'alpha_up' of {name} must be > 1, got {self.alpha_up:g}")
        if not 0.0 < self.alpha_down < 1.0:
            raise ConfigError(f"key 'alpha_down' of {name} must lie in (0, 1), "
                              f'got {self.alpha_down:g}')
        nyquist = 0.5 / self.sample_period_s
        if self.accel_filter_hz >= nyquist:
            raise ConfigError(f"key 'accel_filter_hz' of {name} ({self.accel_filter_hz:g}) "
                              f'must be below the Nyquist frequency {nyquist:g} Hz')

    @property
    def leakage_damping_nms_per_rad(self) -> float:
        """Return D_m²/C_sl, the damping the leakage adds in the design model (11)."""
        return self.displacement_m3_per_rad ** 2 / self.leakage_m5_per_ns


@dataclasses.dataclass(frozen=True)
class ScenarioParams(Params):
    """One scenario of Section 4: reference trajectory, disturbance and duration."""

    reference: str = spec('sine', '', 'Reference kind (multisine, valve_prbs, valve_null: the '
                          'excitations of docs/commissioning.md).',
                          choices=('sine', 'p2p', 'multisine', 'valve_prbs', 'valve_null'))
    duration_s: float = spec(10.0, 's', 'Simulated time.', 1e-3, 1e5)
    amplitude_rad: float = spec(0.5, 'rad', 'Sine amplitude.', 0.0, 100.0)
    frequency_rad_s: float = spec(1.0, 'rad/s', 'Sine angular frequency (valve_null: of the '
                                  'sweep, period 2π/this).', 0.0, 1e4)
    init_rate_rad_s: float = spec(
        20.0, 'rad/s', 'Decay rate of the trajectory initialisation that satisfies (23).',
        1e-3, 1e4)
    move_start_s: float = spec(1.0, 's', 'Start time of the point-to-point move.', 0.0, 1e5)
    move_distance_rad: float = spec(0.4, 'rad', 'Point-to-point travel.', -100.0, 100.0)
    max_velocity_rad_s: float = spec(2.0, 'rad/s', 'Point-to-point |v| limit.', 1e-6, 1e4)
    max_acceleration_rad_s2: float = spec(20.0, 'rad/s²', 'Point-to-point |a| limit.',
                                          1e-6, 1e6)
    max_jerk_rad_s3: float = spec(400.0, 'rad/s³', 'Point-to-point |jerk| limit.',
                                  1e-6, 1e9)
    disturbance_amplitude_nm: float = spec(0.0, 'N·m', 'Amplitude of T_ed(t).', 0.0, 1e7)
    disturbance_frequency_rad_s: float = spec(31.4, 'rad/s', 'Angular frequency of T_ed(t).',
                                              0.0, 1e5)
    disturbance_phase_rad: float = spec(0.0, 'rad', 'Phase of T_ed(t).', -10.0, 10.0)
    disturbance_bias_nm: float = spec(0.0, 'N·m', 'Constant part of T_ed(t).', -1e7, 1e7)
    max_frequency_rad_s: float = spec(
        62.83185307179586, 'rad/s', 'Highest excited frequency: the multisine band top, and '
        'π/(PRBS bit time) of valve_prbs.', 1e-3, 1e5)
    valve_amplitude_v: float = spec(
        0.0, 'V', 'valve_prbs: PRBS command amplitude; valve_null: the sweep\'s amplitude '
        'across 0 V.', 0.0, 10.0)


for _cls in (PlantParams, SensorParams, ControllerParams, ScenarioParams):
    _register_kernel_type(_cls)


def read_params_file(path: str | pathlib.Path) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 params file: ``{node_name: {'ros__parameters': {...}}}``.

    Nested mappings are flattened to dotted names, as ROS 2 does.

    :param path: the YAML file.
    :return: node name to its flat parameter mapping.
    :raises ConfigError: when the file is missing, not YAML or not a params file.
    """
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {str(exc).splitlines()[0]}') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: a params file maps node names to ros__parameters')
    nodes = {}
    for node, body in data.items():
        if not isinstance(body, dict) or 'ros__parameters' not in body:
            raise ConfigError(f"{path}: node '{node}' has no 'ros__parameters' mapping")
        nodes[str(node)] = _flatten(body['ros__parameters'] or {})
    return nodes


def _flatten(mapping: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    flat = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


@dataclasses.dataclass(frozen=True)
class RealtimeOptions(Params):
    """Real-time settings of controller_node, named as ros2_control's controller_manager
    names them (``thread_priority``, ``lock_memory``, ``cpu_affinity``), plus the Python
    garbage collector. Applied once, at the first configure, to every thread of the process:
    the thread that spins the executor (the control thread) and the middleware's threads that
    receive the samples (they are on the control path too); a setting the system does not permit is one warning
    saying how to permit it, and the node runs without it (docs/realtime.md).
    """

    thread_priority: int = spec(
        0, '', 'SCHED_FIFO priority (1-99) of the control thread and the middleware threads '
        'that deliver its samples; 0: the normal scheduler. Needs CAP_SYS_NICE or an rtprio '
        'limit (limits.conf).', 0, 99, read_only=True)
    lock_memory: bool = spec(
        False, '', 'mlockall(MCL_CURRENT | MCL_FUTURE): no page faults in the loop. Needs '
        'CAP_IPC_LOCK or a memlock limit (limits.conf).', read_only=True)
    cpu_affinity: tuple[int, ...] = spec(
        (), '', 'CPU cores the control thread and the middleware threads may run on (e.g. '
        '[3] with isolcpus=3); empty: any.', 0, 4095, read_only=True)
    python_gc: str = spec(
        'between_samples', '', 'between_samples: gc.freeze() after configure and the '
        'collector disabled while active, its collections run by the watchdog between '
        'samples once a generation is due; automatic: Python\'s own collector.',
        choices=('between_samples', 'automatic'), read_only=True)


class DeprecatedConfigWarning(FutureWarning):
    """A params file uses a form that is still read but will not be (shown by default)."""


def applies_to(key: str, node: str) -> bool:
    """Return True when a params-file top-level key addresses ``node`` in some namespace.

    ``/**`` addresses every node; ``node``, ``/node``, ``/**/node`` and ``/ns/node`` (any
    namespace: the offline tools have none) address the node by name.
    """
    if key == '/**':
        return True
    return key.rsplit('/', 1)[-1] == node


def node_params(path: str | pathlib.Path, node: str) -> dict[str, Any]:
    """Return one node's parameters from a params file, '/**' entries merged first.

    The shipped files are keyed ``/**:`` so that they apply under any namespace, as ROS 2
    params files do. The old form ``node_name:`` is still read, with a
    :class:`DeprecatedConfigWarning`: under a namespace (``/axis/controller_node``) ROS 2
    silently ignores it.

    :raises ConfigError: when no key of the file addresses the node.
    """
    nodes = read_params_file(path)
    keys = [key for key in nodes if applies_to(key, node)]
    if not keys:
        raise ConfigError(f"{path}: no parameters for node '{node}' (key them '/**:')")
    merged: dict[str, Any] = {}
    # Wildcard entries first, the node's own name last (the more specific one wins).
    for key in sorted(keys, key=lambda k: '*' not in k):
        merged.update(nodes[key])
    if node in nodes and '*' not in node:
        warnings.warn(f"{path}: top-level key '{node}:' is deprecated: it does not apply "
                      f"under a namespace in ROS 2; key the file '/**:'",
                      DeprecatedConfigWarning, stacklevel=2)
    return merged


def node_section(doc: Mapping[str, Any], node: str) -> dict[str, Any]:
    """Return the ``ros__parameters`` mapping of a loaded params file that addresses ``node``.

    For editing a file in place (``identify`` writes a plant file from the nominal one): the
    first top-level key that :func:`applies_to` the node, ``/**`` included.

    :raises ConfigError: when no key addresses the node.
    """
    for key, body in doc.items():
        if applies_to(str(key), node) and isinstance(body, dict) and \
                isinstance(body.get('ros__parameters'), dict):
            return body['ros__parameters']
    raise ConfigError(f"no parameters for node '{node}' in the file (key them '/**:')")


def subtree(flat: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Return the entries under ``prefix.`` with the prefix removed."""
    cut = prefix + '.'
    return {k[len(cut):]: v for k, v in flat.items() if k.startswith(cut)}
