"""The velocity estimate from the angle, for a rig without a velocity signal."""

from __future__ import annotations

import math


class VelocityEstimator:
    """θ̇ estimated from the angle samples (``velocity_source: estimate``).

    ``tracking``: a second-order tracking loop, ε = θ_k − θ̂, ω̂ += Δt·ω_n²·ε,
    θ̂ += Δt·(ω̂ + 2ω_n·ε) (critically damped, ω_n = 2π·``bandwidth_hz``): the estimate is
    the loop's integrator, so an encoder count is smoothed instead of differentiated, as
    drives do on encoders. ``lowpass``: ω_k = ω_{k−1} + (1 − e^(−2π·f_c·Δt))·((θ_k −
    θ_{k−1})/Δt − ω_{k−1}). The first sample gives 0; a non-finite θ (or no stamp) gives
    NaN, which the supervisor rejects, and restarts the estimate.

    :param kind: ``tracking`` or ``lowpass``.
    :param bandwidth_hz: the loop's natural frequency (tracking) or the cut-off (lowpass).
    """

    def __init__(self, kind: str, bandwidth_hz: float) -> None:
        if kind not in ('tracking', 'lowpass'):
            raise ValueError(f"velocity filter must be 'tracking' or 'lowpass', not {kind!r}")
        self.kind = kind
        self.bandwidth_hz = bandwidth_hz
        self.reset()

    def reset(self) -> None:
        """Forget the samples: the next one gives 0."""
        #: (stamp_ns, the loop's angle or the last angle, the estimate); None: no sample.
        self.last: tuple[int, float, float] | None = None

    @property
    def omega_rad_s(self) -> float:
        """The latest estimate (NaN before the first sample)."""
        return math.nan if self.last is None else self.last[2]

    def estimate(self, stamp_ns: int | None, theta: float) -> float:
        """Take the angle of the sample stamped ``stamp_ns``; return the θ̇ estimate."""
        last = self.last
        if stamp_ns is None or not math.isfinite(theta):
            self.last = None
            return math.nan
        if last is None or stamp_ns <= last[0]:
            self.last = (stamp_ns, theta, 0.0)
            return 0.0
        dt = (stamp_ns - last[0]) * 1e-9
        w_n = 2.0 * math.pi * self.bandwidth_hz
        if self.kind == 'tracking':
            error = theta - last[1]
            omega = last[2] + dt * w_n * w_n * error
            angle = last[1] + dt * (omega + 2.0 * w_n * error)
            self.last = (stamp_ns, angle, omega)
            return omega
        raw = (theta - last[1]) / dt
        omega = last[2] + (1.0 - math.exp(-w_n * dt)) * (raw - last[2])
        self.last = (stamp_ns, theta, omega)
        return omega
