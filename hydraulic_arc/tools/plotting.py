"""Figures; the only module that imports matplotlib (with the file-only Agg backend)."""

from __future__ import annotations

import pathlib
from typing import Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from hydraulic_arc.core.rundata import RunData  # noqa: E402

COLOURS = {'arcv': 'tab:red', 'dcarc': 'tab:blue', 'pid': 'tab:green'}
LABELS = {'arcv': 'ARC(v)', 'dcarc': 'DCARC', 'pid': 'PID'}


def _style(run: RunData, index: int) -> dict:
    """Return line colour and label of a run: its controller's colour, its label or name."""
    return {'color': COLOURS.get(run.controller, f'C{index}'),
            'label': run.label or LABELS.get(run.controller, run.controller)}


def tracking_errors(traces: Sequence[RunData], title: str, path: pathlib.Path) -> None:
    """Plot tracking error against time for several runs, like Figures 2-12.

    When PID is among the runs, a second panel shows the ARC controllers alone, whose
    errors are invisible on PID's scale (the paper's "scaled ARCs" figures).
    """
    zoom = [tr for tr in traces if tr.controller != 'pid']
    panels = [list(traces)] + ([zoom] if zoom and len(zoom) < len(traces) else [])
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 3.4 * len(panels)), sharex=True,
                             constrained_layout=True, squeeze=False)
    for ax, group in zip(axes[:, 0], panels):
        for i, tr in enumerate(group):
            ax.plot(tr.t, tr.error * 1e3, lw=0.8, **_style(tr, i))
        ax.set_ylabel('tracking error e (mrad)')
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right')
    if len(panels) > 1:
        axes[1, 0].set_title('ARC controllers only', fontsize=9)
    axes[-1, 0].set_xlabel('time (s)')
    axes[0, 0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def estimates(traces: Sequence[RunData], bounds: dict, title: str, path: pathlib.Path,
              true_values: dict | None = None, true_disturbance=None) -> None:
    """Plot Ĵ, B̂ and T̂ with the fixed bounds and ARC(v)'s varying band, like Figure 4."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, constrained_layout=True)
    rows = (('j_hat', 'J (kg·m²)', 'J'), ('b_hat', 'B_m (N·m·s/rad)', 'B'),
            ('t_hat', 'T_ed (N·m)', 'T'))
    for ax, (name, ylabel, key) in zip(axes, rows):
        for i, tr in enumerate(traces):
            ax.plot(tr.t, tr.signal(name), lw=0.8, **_style(tr, i))
        low, high = bounds[key]
        ax.axhline(low, color='k', ls='--', lw=0.7, label='fixed bounds (15)')
        ax.axhline(high, color='k', ls='--', lw=0.7)
        if true_values and key in true_values:
            ax.axhline(true_values[key], color='0.5', ls=':', lw=1.0, label='true')
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    band = [tr for tr in traces if tr.controller == 'arcv'] or list(traces)[:1]
    if band:
        tr = band[0]
        axes[2].fill_between(tr.t, tr.signal('t_low'), tr.signal('t_high'), color='tab:red',
                             alpha=0.2, lw=0, label='varying band (39)')
    if true_disturbance is not None:
        axes[2].plot(traces[0].t, true_disturbance, color='0.4', lw=0.6, label='true T_ed')
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles))
        ax.legend(unique.values(), unique.keys(), loc='upper right', fontsize=7)
    axes[-1].set_xlabel('time (s)')
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def profile(t, y, v, a, title: str, path: pathlib.Path) -> None:
    """Plot a reference's position, velocity and acceleration, like Figure 8."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    labels = ('position (rad)', 'velocity (rad/s)', 'acceleration (rad/s²)')
    for ax, data, label in zip(axes, (y, v, a), labels):
        ax.plot(t, data, color='k', lw=1.0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time (s)')
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def overview(traces: Sequence[RunData], title: str, path: pathlib.Path) -> None:
    """Plot error, valve command, load pressure and T̂ with its band, runs overlaid."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True, constrained_layout=True)
    for i, tr in enumerate(traces):
        st = _style(tr, i)
        axes[0].plot(tr.t, tr.error * 1e3, lw=0.8, **st)
        axes[1].plot(tr.t, tr.signal('u'), lw=0.8, **st)
        axes[2].plot(tr.t, tr.load_pressure_pa * 1e-6, lw=0.8, **st)
        axes[3].plot(tr.t, tr.signal('t_hat'), lw=0.8, **st)
        if tr.controller == 'arcv' or len(traces) == 1:
            axes[3].fill_between(tr.t, tr.signal('t_low'), tr.signal('t_high'),
                                 color=st['color'], alpha=0.15, lw=0)
    for ax, label in zip(axes, ('error (mrad)', 'valve command (V)', 'load pressure (MPa)',
                                'T̂ and band (N·m)')):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time (s)')
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _spans(t, mask):
    """Return (start, end) of the runs of True in ``mask`` over times ``t``."""
    spans, start = [], None
    for time, flag in zip(t, mask):
        if flag and start is None:
            start = time
        elif not flag and start is not None:
            spans.append((start, time))
            start = None
    if start is not None:
        spans.append((start, t[-1]))
    return spans


def _shade(ax, t, dec: dict, first: bool) -> None:
    """Shade a run's faulted (red) and not-active (grey) time on one axis."""
    for i, (a, b) in enumerate(dec.get('inactive', ())):
        ax.axvspan(a, b, color='0.6', alpha=0.25, lw=0,
                   label='not active (no control)' if first and i == 0 else None)
    faulted = dec.get('faulted')
    if faulted is not None and faulted.any():
        for i, (a, b) in enumerate(_spans(t, faulted)):
            ax.axvspan(a, b, color='tab:red', alpha=0.18, lw=0,
                       label='fault latched (0 V)' if first and i == 0 else None)


def signals(traces: Sequence[RunData], decor: Sequence[dict], title: str,
            path: pathlib.Path) -> None:
    """Plot what an engineer checks on a run, runs overlaid from their first sample.

    θ with y_d; θ̇ with ẏ_d; the error; the valve command; Ĵ, B̂ and T̂ with the bounds
    of Ω_ψ (15) (and ARC(v)'s varying band (39) for T̂). Time with a latched fault is
    shaded red, time without control (lifecycle not active) grey; the controller's
    lifecycle changes are written along the top.

    :param decor: per run, ``t`` (time from its first sensor sample, s), ``faulted`` (mask),
        ``inactive`` ((start, end) spans, s), ``bounds`` (``{'J': (low, high), ...}``) and
        ``lifecycle`` ((time s, state) changes), from
        :func:`hydraulic_arc.tools.analysis.decorations`.
    """
    rows = [('angle', 'θ, y_d (rad)'), ('velocity', 'θ̇, ẏ_d (rad/s)'),
            ('error', 'error e (mrad)'), ('u', 'valve command u (V)'),
            ('j_hat', 'Ĵ (kg·m²)'), ('b_hat', 'B̂_m (N·m·s/rad)'), ('t_hat', 'T̂_ed (N·m)')]
    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 2.0 * len(rows)), sharex=True,
                             constrained_layout=True)
    keys = {'j_hat': 'J', 'b_hat': 'B', 't_hat': 'T'}
    for i, (tr, dec) in enumerate(zip(traces, decor)):
        st = _style(tr, i)
        t = dec['t']
        for ax, (name, _) in zip(axes, rows):
            _shade(ax, t, dec, i == 0 and name == 'angle')   # the shading's legend: once
            if name == 'angle':
                ax.plot(t, tr.angle_rad, lw=0.9, **st)
                ax.plot(t, tr.signal('yd'), lw=0.8, ls='--', color=st['color'],
                        alpha=0.7, label=f"y_d ({st['label']})")
            elif name == 'velocity':
                ax.plot(t, tr.velocity_rad_s, lw=0.9, **st)
                ax.plot(t, tr.signal('yd_dot'), lw=0.8, ls='--', color=st['color'],
                        alpha=0.7)
            elif name == 'error':
                ax.plot(t, tr.error * 1e3, lw=0.8, **st)
            else:
                ax.plot(t, tr.signal(name), lw=0.8, **st)
            if name in keys and dec.get('bounds') and i == 0:
                low, high = dec['bounds'][keys[name]]
                ax.axhline(low, color='k', ls=':', lw=0.8, label='bounds of Ω_ψ (15)')
                ax.axhline(high, color='k', ls=':', lw=0.8)
            if name == 't_hat' and tr.controller == 'arcv':
                ax.fill_between(t, tr.signal('t_low'), tr.signal('t_high'),
                                color=st['color'], alpha=0.15, lw=0,
                                label='varying band (39)' if i == 0 else None)
        for when, state in dec.get('lifecycle', ()) if i == 0 else ():
            axes[0].annotate(state, (when, 1.0), xycoords=('data', 'axes fraction'),
                             fontsize=7, rotation=90, va='top', ha='right', color='0.3')
    for ax, (_, label) in zip(axes, rows):
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles))
        if unique:
            ax.legend(unique.values(), unique.keys(), loc='upper right', fontsize=7)
    axes[-1].set_xlabel('time from the first sample (s)')
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
