"""The metrics object (docs/cli.md, "The metrics object"), computed from logged signals."""

from __future__ import annotations

from typing import Any

import numpy as np

from hydraulic_arc.core.controllers import INTERNALS

_I = {name: i for i, name in enumerate(INTERNALS)}


def tracking_metrics(scenario: str, controller: str, t: np.ndarray, error: np.ndarray,
                     internals: np.ndarray, command_limit_v: float,
                     true_disturbance_nm: np.ndarray | None) -> dict[str, Any]:
    """Return the metrics object of one run.

    :param t: sample instants (s), starting at the run's start.
    :param error: tracking error θ − y_d (rad) at those instants.
    :param internals: (n, len(INTERNALS)) controller internals.
    :param command_limit_v: the saturation limit in force.
    :param true_disturbance_nm: T_ed at the samples where it is known (simulation), or None.
    """
    u = internals[:, _I['u']]
    t_hat = internals[:, _I['t_hat']]
    estimates = not np.all(np.isnan(t_hat))
    # Samples a live controller refused (a non-finite or implausible measurement) carry no
    # error: they are left out of the error figures and counted instead.
    valid = np.isfinite(error)
    if not valid.any():
        raise ValueError('no sample with a finite tracking error')
    after = ((t - t[0]) >= 1.0) & valid
    err = error[valid]
    metrics: dict[str, Any] = {
        'scenario': scenario,
        'controller': controller,
        'duration_s': float(t[-1] - t[0] + (t[1] - t[0] if t.size > 1 else 0.0)),
        'steps': int(t.size),
        'max_abs_error_rad': float(np.max(np.abs(err))),
        'rms_error_rad': float(np.sqrt(np.mean(err ** 2))),
        'max_abs_error_after_1s_rad': (float(np.max(np.abs(error[after])))
                                       if after.any() else None),
        'max_abs_command_v': float(np.max(np.abs(u))),
        'command_saturated_fraction': float(np.mean(np.abs(u) >= command_limit_v * (1 - 1e-12))),
        'estimates_final': None,
        'estimate_in_bounds_fraction': None,
        'estimate_clipped_fraction': None,
        'disturbance_in_band_fraction': None,
        'T_estimate_rms_error_nm': None,
        'samples_without_error': int(t.size - valid.sum()),
    }
    if estimates:
        has = np.isfinite(t_hat)
        last = internals[np.flatnonzero(has)[-1]]
        metrics['estimates_final'] = {'J': float(last[_I['j_hat']]),
                                      'B': float(last[_I['b_hat']]),
                                      'T': float(last[_I['t_hat']])}
        inside = ((t_hat[has] >= internals[has, _I['t_low']])
                  & (t_hat[has] <= internals[has, _I['t_high']]))
        # By construction 1 for arcv (T̂ is projected into this very band); see docs/departures.md.
        metrics['estimate_in_bounds_fraction'] = float(np.mean(inside))
        truth = true_disturbance_nm[has] if true_disturbance_nm is not None else None
        if truth is not None:
            metrics['T_estimate_rms_error_nm'] = float(
                np.sqrt(np.mean((t_hat[has] - truth) ** 2)))
        low, high = internals[has, _I['t_proj_low']], internals[has, _I['t_proj_high']]
        if not np.all(np.isnan(low)):  # absent from recordings made before they existed
            # A bound, not the adaptation law (18), set T̂: it sits on the bound it was
            # projected into (the clip moved it there, or (16) held it there).
            metrics['estimate_clipped_fraction'] = float(
                np.mean((t_hat[has] <= low) | (t_hat[has] >= high)))
            if truth is not None:
                metrics['disturbance_in_band_fraction'] = float(
                    np.mean((truth >= low) & (truth <= high)))
    return metrics


def result_metrics(result, command_limit_v: float) -> dict[str, Any]:
    """Return the metrics of a simulated :class:`hydraulic_arc.core.rundata.RunData`."""
    return tracking_metrics(result.scenario, result.controller, result.t, result.error,
                            result.internals, command_limit_v, result.disturbance_nm)
