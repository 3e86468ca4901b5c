"""The paper's Section 4, reproduced: 6 scenarios × 3 controllers, figures and a report.

``run_paper(out_dir)`` runs the suite with the tuned gains (``out_dir``) and with the
paper's gains (``out_dir/paper_gains``), writes ``metrics.json`` and the figures in each,
and ``report.md``, which checks every claim of Section 4 for both gain sets side by side.
"""

from __future__ import annotations

import json
import pathlib
import time
from typing import Any

import numpy as np

from hydraulic_arc.tools import plotting
from hydraulic_arc.core.metrics import result_metrics
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import CONTROLLERS, SCENARIOS, load_setup
from hydraulic_arc.core.rundata import RunData
from hydraulic_arc.core.simulation import simulate

DISTURBED = ('sine_dist', 'fast_sine_dist', 'p2p_dist')

#: (figure number, scenarios, controllers, title) of the paper's error figures.
ERROR_FIGURES = (
    (2, 'sine', CONTROLLERS, 'Figure 2: tracking error, parametric uncertainty only'),
    (3, 'sine_dist', ('arcv', 'dcarc'), 'Figure 3: ARCs, with the 800 N·m disturbance'),
    (5, 'fast_sine', CONTROLLERS, 'Figure 5: fast sine, parametric uncertainty only'),
    (6, 'fast_sine_dist', CONTROLLERS, 'Figure 6: fast sine, with the disturbance'),
    (7, 'fast_sine_dist', ('arcv', 'dcarc'), 'Figure 7: fast sine, ARCs, with disturbance'),
    (9, 'p2p', CONTROLLERS, 'Figure 9: point to point, parametric uncertainty only'),
    (10, 'p2p', ('arcv', 'dcarc'), 'Figure 10: point to point, ARCs only'),
    (11, 'p2p_dist', CONTROLLERS, 'Figure 11: point to point, with the disturbance'),
    (12, 'p2p_dist', ('arcv', 'dcarc'), 'Figure 12: point to point, ARCs, with disturbance'),
)


def run_suite(gains: str, config_dir: pathlib.Path = CONFIG_DIR
              ) -> tuple[list[dict[str, Any]], dict[tuple[str, str], RunData]]:
    """Run the 18 (scenario, controller) simulations of one gain set.

    :return: the metrics objects (with ``gains`` added) and the results by key.
    """
    metrics, results = [], {}
    for scenario in SCENARIOS:
        for controller in CONTROLLERS:
            setup = load_setup(scenario, controller, gains, config_dir)
            result = simulate(setup.scenario, setup.controller, setup.plant, setup.sensor,
                              scenario)
            m = result_metrics(result, setup.controller.command_limit_v)
            m['gains'] = gains
            metrics.append(m)
            results[scenario, controller] = result
    return metrics, results


def write_figures(results: dict, out_dir: pathlib.Path, gains: str,
                  config_dir: pathlib.Path = CONFIG_DIR) -> list[str]:
    """Write the PNGs that mirror the paper's Figures 2-12; return their file names."""
    names = []
    for number, scenario, controllers, title in ERROR_FIGURES:
        name = f'fig{number:02d}_{scenario}_errors.png'
        plotting.tracking_errors([results[scenario, c] for c in controllers],
                                 f'{title} ({gains} gains)', out_dir / name)
        names.append(name)
    setup = load_setup('sine_dist', 'arcv', gains, config_dir)
    cp = setup.controller
    bounds = {'J': (cp.inertia_min_kgm2, cp.inertia_max_kgm2),
              'B': (cp.damping_min_nms_per_rad, cp.damping_max_nms_per_rad),
              'T': (cp.disturbance_min_nm, cp.disturbance_max_nm)}
    truth = {'J': setup.plant.inertia_kgm2, 'B': setup.plant.viscous_damping_nms_per_rad}
    arcv = results['sine_dist', 'arcv']
    plotting.estimates([arcv, results['sine_dist', 'dcarc']],
                       bounds, f'Figure 4: parameter estimates, sine_dist ({gains} gains)',
                       out_dir / 'fig04_sine_dist_estimates.png', truth, arcv.disturbance_nm)
    names.append('fig04_sine_dist_estimates.png')
    p2p = results['p2p', 'arcv']
    plotting.profile(p2p.t, p2p.signal('yd'), p2p.signal('yd_dot'), p2p.signal('yd_ddot'),
                     'Figure 8: point-to-point trajectory (ruckig, jerk-limited)',
                     out_dir / 'fig08_p2p_profile.png')
    names.append('fig08_p2p_profile.png')
    return sorted(names)


def _by_key(metrics: list[dict]) -> dict[tuple[str, str], dict]:
    return {(m['scenario'], m['controller']): m for m in metrics}


def evaluate_claims(metrics: list[dict]) -> list[dict[str, Any]]:
    """Check each claim of Section 4 on one gain set's metrics.

    :return: one row per claim: ``claim``, ``aim``, ``measured`` (text), ``holds`` (bool).
    """
    m = _by_key(metrics)
    rows = []
    ratios = {s: min(m[s, 'pid']['rms_error_rad'] / m[s, c]['rms_error_rad']
                     for c in ('arcv', 'dcarc')) for s in SCENARIOS}
    worst = min(ratios, key=ratios.get)
    rows.append({'claim': 'All ARC controllers track far better than PID (Figs. 2, 5, 6, 9, 11)',
                 'aim': 'rms error ≥ 10× smaller than PID in every scenario',
                 'measured': f'smallest PID/ARC rms ratio {ratios[worst]:.1f} ({worst})',
                 'holds': ratios[worst] >= 10.0})
    undisturbed = ('sine', 'fast_sine', 'p2p')
    rel = {s: m[s, 'arcv']['max_abs_error_after_1s_rad'] /
           m[s, 'dcarc']['max_abs_error_after_1s_rad'] for s in undisturbed}
    text = ', '.join(f'{s} {rel[s]:.2f}' for s in undisturbed)
    rows.append({'claim': 'Without disturbance, ARC(v) performs like DCARC after the '
                          'first moments (Fig. 2)',
                 'aim': 'ARC(v)/DCARC max |e| after 1 s within [0.5, 2] and both < 1e-3 rad',
                 'measured': f'ratio {text}',
                 'holds': all(0.5 <= r <= 2.0 for r in rel.values()) and all(
                     m[s, c]['max_abs_error_after_1s_rad'] < 1e-3
                     for s in undisturbed for c in ('arcv', 'dcarc'))})
    wins = {s: (m[s, 'arcv']['max_abs_error_after_1s_rad'],
                m[s, 'dcarc']['max_abs_error_after_1s_rad']) for s in DISTURBED}
    text = ', '.join(f'{s} {a:.2e} vs {d:.2e}' for s, (a, d) in wins.items())
    rows.append({'claim': 'With the 800 N·m disturbance, ARC(v) has a shorter recovery and '
                          'smaller transient error than DCARC (Figs. 3, 7, 12)',
                 'aim': 'ARC(v) max |e| after 1 s < DCARC in all three disturbed scenarios',
                 'measured': text,
                 'holds': all(a < d for a, d in wins.values())})
    inb = {s: m[s, 'arcv']['estimate_in_bounds_fraction'] for s in SCENARIOS}
    rows.append({'claim': "ARC(v)'s estimates stay inside the varying boundary all the time "
                          '(Fig. 4)',
                 'aim': '100 % of samples in every scenario',
                 'measured': f'min {100 * min(inb.values()):.2f} %: by construction (T̂ is '
                             'projected into this very band, so this cannot fail)',
                 'holds': min(inb.values()) == 1.0, 'basis': 'by construction'})
    dib = {s: m[s, 'arcv']['disturbance_in_band_fraction'] for s in SCENARIOS}
    rows.append({'claim': 'The true T_ed lies inside the varying boundary, as (P3) of (19) '
                          'needs (Fig. 4; premise of (39))',
                 'aim': '≥ 99 % of samples in every scenario',
                 'measured': ', '.join(f'{s} {100 * v:.1f} %' for s, v in dib.items()),
                 'holds': min(dib.values()) >= 0.99})
    clipped = {s: m[s, 'arcv']['estimate_clipped_fraction'] for s in SCENARIOS}
    rows.append({'claim': "ARC(v)'s T̂ is the adaptation law's (18), the band only bounds it "
                          '(Fig. 4 shows T̂ inside the band)',
                 'aim': 'a bound sets T̂ in ≤ 50 % of samples in every scenario',
                 'measured': 'band set T̂ in ' + ', '.join(
                     f'{s} {100 * v:.1f} %' for s, v in clipped.items()),
                 'holds': max(clipped.values()) <= 0.5})
    t_final = m['sine_dist', 'dcarc']['estimates_final']['T']
    frac = m['sine_dist', 'dcarc']['estimate_in_bounds_fraction']
    pinned = abs(abs(t_final) - 1000.0) < 1e-6
    rows.append({'claim': "DCARC's T_ed estimate drifts to its fixed bound (Fig. 4)",
                 'aim': 'final T̂ at ±1000 N·m in sine_dist',
                 'measured': f'final T̂ = {t_final:.1f} N·m; inside the band '
                             f'{100 * frac:.1f} % of samples',
                 'holds': pinned})
    return rows


def ablations(config_dir: pathlib.Path = CONFIG_DIR) -> list[dict[str, Any]]:
    """Measure what the design choices cost or buy ARC(v) in ``sine_dist`` (tuned gains).

    Rows: the acceleration estimator's cut-off with ideal and with noisy velocity (the lag
    of the varying boundary (39)), the band without its δ_d margin, and the full-order plant
    against the ideal valve that the design model (7) assumes.
    """
    rows = []
    base = load_setup('sine_dist', 'arcv', 'tuned', config_dir)

    def one(label: str, controller=None, plant=None, sensor=None) -> None:
        result = simulate(base.scenario, controller or base.controller, plant or base.plant,
                          sensor or base.sensor, 'sine_dist')
        m = result_metrics(result, base.controller.command_limit_v)
        rows.append({'variant': label,
                     'max_abs_error_after_1s_rad': m['max_abs_error_after_1s_rad'],
                     'T_estimate_rms_error_nm': m['T_estimate_rms_error_nm']})

    noisy = base.sensor.replace(velocity_noise_std_rad_s=1e-3, noise_seed=1)
    for hz in (10.0, 30.0, 100.0, 300.0, 1000.0, 2000.0):
        one(f'acceleration filter {hz:g} Hz, ideal sensors',
            base.controller.replace(accel_filter_hz=hz))
    for hz in (30.0, 100.0, 300.0, 1000.0, 2000.0):
        one(f'acceleration filter {hz:g} Hz, velocity noise 1e-3 rad/s',
            base.controller.replace(accel_filter_hz=hz), sensor=noisy)
    one('varying band (39) as printed: no δ_d margin',
        base.controller.replace(uncertainty_bound_nm=0.0))
    one('ideal valve (τ_v = 0, as (7) assumes)', plant=base.plant.replace(
        valve_time_constant_s=0.0))
    one('full-order plant (τ_v = 5 ms), the default')
    return rows


#: One-at-a-time changes from the tuned gains that the gain study runs.
GAIN_VARIANTS = (
    {}, {'ks1': 400.0}, {'ks1': 2000.0}, {'ks1': 4000.0}, {'ks1': 8000.0}, {'ks1': 10000.0},
    {'ks1': 15000.0}, {'k1': 60.0}, {'k1': 120.0}, {'gamma_t': 1e8},
    {'gamma_j': 1e2, 'gamma_b': 1e2}, {'gamma_j': 1e5, 'gamma_b': 1e5})


def gain_study(config_dir: pathlib.Path = CONFIG_DIR) -> list[dict[str, Any]]:
    """Measure how the tuned gains were chosen: one change at a time, ARC(v) and DCARC.

    :return: rows with the change, and max |e| after 1 s in ``sine`` and ``sine_dist`` for
        both laws.
    """
    rows = []
    for change in GAIN_VARIANTS:
        row: dict[str, Any] = {'change': ', '.join(f'{k} = {v:g}' for k, v in change.items())
                               or 'tuned gains'}
        for scenario in ('sine', 'sine_dist'):
            for law in ('arcv', 'dcarc'):
                setup = load_setup(scenario, law, 'tuned', config_dir)
                ctrl = setup.controller.replace(**change)
                result = simulate(setup.scenario, ctrl, setup.plant, setup.sensor, scenario)
                row[f'{scenario}/{law}'] = result_metrics(
                    result, ctrl.command_limit_v)['max_abs_error_after_1s_rad']
        rows.append(row)
    return rows


LEAKAGE_SCALES = (0.7, 0.85, 1.0, 1.3)


def leakage_robustness(config_dir: pathlib.Path = CONFIG_DIR) -> list[dict[str, Any]]:
    """Measure ARC(v) and DCARC when the true leakage C_tm differs from the design C_sl.

    A smaller true leakage raises the plant's torque per volt above what the design model
    (11)-(12) assumes, eating the loop's gain margin; this is where the Monte Carlo study
    finds ARC(v) breaking. Rows: law and design C_sl, then max |e| after 1 s in ``sine``
    and ``sine_dist`` for each true-leakage scale in :data:`LEAKAGE_SCALES`.
    """
    rows = []
    for law, design_scale in (('arcv', 1.0), ('dcarc', 1.0), ('arcv', 0.75)):
        row: dict[str, Any] = {'controller': law, 'design_leakage_scale': design_scale}
        for scenario in ('sine', 'sine_dist'):
            setup = load_setup(scenario, law, 'tuned', config_dir)
            ctrl = setup.controller.replace(
                leakage_m5_per_ns=setup.controller.leakage_m5_per_ns * design_scale)
            for scale in LEAKAGE_SCALES:
                plant = setup.plant.replace(
                    leakage_m5_per_ns=setup.plant.leakage_m5_per_ns * scale)
                result = simulate(setup.scenario, ctrl, plant, setup.sensor, scenario)
                m = result_metrics(result, ctrl.command_limit_v)
                row[f'{scenario}@{scale:g}'] = m['max_abs_error_after_1s_rad']
        rows.append(row)
    return rows


#: The robust-ARC(v) variants tried (docs/paper.md, "A robust ARC(v)"): (label, changes to the
#: tuned controller, changes to the true plant). The tuned configuration is the chosen one.
ROBUST_VARIANTS: tuple[tuple[str, dict[str, float], dict[str, float]], ...] = (
    ('paper law, k_s1 = 6000 (the tuned gains before the extension)',
     {'valve_lag_compensation_s': 0.0, 'ks1': 6000.0}, {}),
    ('paper law, k_s1 = 3000 (loop-analysis margin ≥ 1 down to C_tm ×0.7)',
     {'valve_lag_compensation_s': 0.0, 'ks1': 3000.0}, {}),
    ('paper law, k_s1 = 6000, design C_sl ×0.75 (err low)',
     {'valve_lag_compensation_s': 0.0, 'ks1': 6000.0, 'leakage_scale': 0.75}, {}),
    ('valve-lag lead 5 ms / 0.5 ms, k_s1 = 6000', {'ks1': 6000.0}, {}),
    ('valve-lag lead 5 ms / 0.5 ms, k_s1 = 8000 (chosen: config/controller.yaml)', {}, {}),
    ('valve-lag lead 5 ms / 0.5 ms, k_s1 = 10000', {'ks1': 10000.0}, {}),
    ('valve-lag lead 5 ms / 1 ms, k_s1 = 8000', {'valve_lead_filter_s': 0.001}, {}),
    ('valve-lag lead 5 ms / 0.5 ms, k_s1 = 15000', {'ks1': 15000.0}, {}),
    ('valve-lag lead 5 ms / 0.5 ms, k_s1 = 8000, k1 = 120', {'k1': 120.0}, {}),
    ('chosen, true valve τ_v = 3.5 ms (lead 30 % too slow)', {},
     {'valve_time_constant_s': 0.0035}),
    ('chosen, true valve τ_v = 7 ms (lead 29 % too fast)', {},
     {'valve_time_constant_s': 0.007}),
)


def robust_variants(config_dir: pathlib.Path = CONFIG_DIR, runs: int = 200,
                    seed: int = 0) -> list[dict[str, Any]]:
    """Measure every robust-ARC(v) variant tried: nominal figures and Monte Carlo shares.

    Each variant runs the nominal ``sine`` and ``sine_dist`` (ideal sensors) and ``runs``
    plants of the montecarlo uncertainty set (same draws for every variant) in both.

    :return: rows with ``variant``, and per scenario ``<scenario>/nominal`` (max |e| after
        1 s, rad), ``<scenario>/within`` (share within 2 mrad) and ``<scenario>/oscillating``
        (runs whose last 2 s oscillate with > 10× the nominal run's amplitude).
    """
    from hydraulic_arc.core.batch import simulate_batch
    from hydraulic_arc.tools import montecarlo as mc

    rows = []
    for label, change, plant_change in ROBUST_VARIANTS:
        row: dict[str, Any] = {'variant': label}
        change = dict(change)
        scale = change.pop('leakage_scale', 1.0)
        for scenario in ('sine', 'sine_dist'):
            setup = load_setup(scenario, 'arcv', 'tuned', config_dir)
            ctrl = setup.controller.replace(
                leakage_m5_per_ns=setup.controller.leakage_m5_per_ns * scale, **change)
            plant = setup.plant.replace(**plant_change)
            nominal = result_metrics(simulate(setup.scenario, ctrl, plant, setup.sensor,
                                              scenario), ctrl.command_limit_v)
            disturbed = setup.scenario.disturbance_amplitude_nm > 0.0
            _, plants, scenarios, sensors = mc.sample_uncertainty(
                runs, seed, plant, setup.scenario, setup.sensor, disturbed)
            batch = simulate_batch(scenarios, ctrl, plants, sensors)
            reference = simulate_batch([setup.scenario], ctrl, [plant],
                                       [mc.nominal_noisy_sensor(setup.sensor)])
            err = batch.field('max_abs_error_after_1s_rad')
            osc = batch.field('oscillation_rms_last_2s_rad')
            limit = mc.OSCILLATION_FACTOR * reference.field('oscillation_rms_last_2s_rad')[0]
            row[f'{scenario}/nominal'] = nominal['max_abs_error_after_1s_rad']
            row[f'{scenario}/within'] = float(np.mean(err <= mc.DEFAULT_TARGET_RAD))
            row[f'{scenario}/oscillating'] = int(np.sum(osc > limit))
        rows.append(row)
    return rows


#: True-leakage ratios C_tm/C_sl of the loop-analysis plot.
MARGIN_RATIOS = tuple(np.round(np.linspace(0.5, 1.5, 41), 3))


def loop_margins(config_dir: pathlib.Path = CONFIG_DIR) -> dict[str, list[dict[str, Any]]]:
    """Return the loop analysis's gain margin against C_tm/C_sl for four loops.

    The paper's law (tuned gains without the extension) and the chosen extension, each with
    T̂ on the band (the band-as-observer path, α = 1) and with T̂ by the adaptation law
    (DCARC's path); see :mod:`hydraulic_arc.core.loop_analysis`.
    """
    from hydraulic_arc.core.loop_analysis import margin_sweep

    setup = load_setup('sine', 'arcv', 'tuned', config_dir)
    paper_law = setup.controller.replace(valve_lag_compensation_s=0.0, ks1=6000.0)
    out = {}
    for name, ctrl in (('paper law, k_s1 = 6000', paper_law),
                       ('lead 5 ms, k_s1 = 8000 (chosen)', setup.controller)):
        for path, what in (('band', 'T̂ on the band (ARC(v))'),
                           ('adaptation', 'T̂ by (18) (DCARC)')):
            out[f'{name}, {what}'] = margin_sweep(ctrl, setup.plant, MARGIN_RATIOS, path)
    return out


def plot_loop_margins(margins: dict[str, list[dict[str, Any]]], path: pathlib.Path) -> None:
    """Plot the gain margins of :func:`loop_margins` against C_tm/C_sl."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (ax, ax_f) = plt.subplots(2, 1, figsize=(8, 7), sharex=True,
                                   gridspec_kw={'height_ratios': [3, 1.3]})
    styles = ('-', '--', '-', '--')
    colours = ('tab:red', 'tab:red', 'tab:blue', 'tab:blue')
    for (name, rows), ls, colour in zip(margins.items(), styles, colours):
        r = [x['leakage_ratio'] for x in rows]
        ax.plot(r, [x['gain_margin'] for x in rows], ls, color=colour, label=name)
        if ls == '-':
            ax_f.plot(r, [x['critical_hz'] for x in rows], ls, color=colour, label=name)
    ax.axhline(1.0, color='k', lw=0.8)
    ax.text(0.505, 1.03, 'unstable below 1', fontsize=8)
    for a in (ax, ax_f):
        a.axvspan(0.7, 1.3, color='0.9', zorder=0)
        a.grid(True, alpha=0.3)
    ax.set_ylim(0.0, 4.0)
    ax.set_ylabel('gain margin at the valve input')
    ax.set_title('Loop analysis: linearised sampled loop with valve lag (5) and pressure '
                 'dynamics (2)\n(grey: the Monte Carlo leakage range)', fontsize=10)
    ax.legend(fontsize=8, loc='lower right')
    ax_f.set_ylabel('goes unstable at (Hz)')
    ax_f.set_xlabel('true leakage / design leakage, C_tm / C_sl')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v: Any) -> str:
    if v is None:
        return '–'
    if isinstance(v, float):
        return f'{v:.3g}'
    return str(v)


def metrics_table(metrics: list[dict]) -> str:
    """Return a Markdown table of the main figures of each run."""
    head = ('| scenario | controller | max \\|e\\| (rad) | rms e (rad) | max \\|e\\| after 1 s '
            '(rad) | max \\|u\\| (V) | T̂ in band (39) (arcv: by construction) | '
            'T̂ set by a bound | true T_ed inside the bounds used | final Ĵ, B̂, T̂ |\n'
            '|---|---|---|---|---|---|---|---|---|---|')

    def pct(v: float | None) -> str:
        return '–' if v is None else f'{100 * v:.1f} %'
    lines = [head]
    for x in metrics:
        est = x['estimates_final']
        est_text = (f"{est['J']:.1f}, {est['B']:.1f}, {est['T']:.0f}" if est else '–')
        lines.append(f"| {x['scenario']} | {x['controller']} | {_fmt(x['max_abs_error_rad'])} | "
                     f"{_fmt(x['rms_error_rad'])} | {_fmt(x['max_abs_error_after_1s_rad'])} | "
                     f"{_fmt(x['max_abs_command_v'])} | "
                     f"{pct(x['estimate_in_bounds_fraction'])} | "
                     f"{pct(x['estimate_clipped_fraction'])} | "
                     f"{pct(x['disturbance_in_band_fraction'])} | {est_text} |")
    return '\n'.join(lines)


def _holds(row: dict[str, Any]) -> str:
    if row.get('basis') == 'by construction':
        return 'by construction' if row['holds'] else '**no** (a bug)'
    return 'yes' if row['holds'] else '**no**'


def write_report(out_dir: pathlib.Path, tuned: list[dict], paper: list[dict],
                 wall_s: float, figures: list[str],
                 ablation_rows: list[dict] | None = None,
                 leakage_rows: list[dict] | None = None,
                 gain_rows: list[dict] | None = None,
                 robust_rows: list[dict] | None = None,
                 margins: dict[str, list[dict]] | None = None,
                 robust_runs: int = 0) -> str:
    """Write ``report.md``: the claims for both gain sets side by side, then the tables."""
    claims_t, claims_p = evaluate_claims(tuned), evaluate_claims(paper)
    lines = ['# Section 4 of Yu & Qi (2014), reproduced', '',
             f'Generated by `python -m hydraulic_arc paper` in {wall_s:.1f} s '
             '(36 closed-loop runs on the full-order plant, 0.2 ms sample period).', '',
             '## Claims', '',
             '| claim | aim | tuned gains | holds | paper gains | holds |',
             '|---|---|---|---|---|---|']
    for ct, cp in zip(claims_t, claims_p):
        cells = [ct['claim'], ct['aim'], ct['measured'], _holds(ct), cp['measured'],
                 _holds(cp)]
        lines.append('| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |')
    m = _by_key(tuned)
    lines += ['', '## Targets (tuned gains)', '',
              f"- `sine`, ARC(v), max |e| after 1 s: "
              f"{m['sine', 'arcv']['max_abs_error_after_1s_rad']:.2e} rad (target ≤ 1e-4)",
              f"- `sine_dist`, ARC(v), max |e| after 1 s: "
              f"{m['sine_dist', 'arcv']['max_abs_error_after_1s_rad']:.2e} rad (target ≤ 2e-3)",
              '', '## Tuned gains', '', metrics_table(tuned), '',
              '## Paper gains (k1 = 30, ks1 = 400, Γ = diag{1e5, 1e5, 1e8})', '',
              metrics_table(paper), '']
    if ablation_rows:
        lines += ['## Design choices, measured (ARC(v), sine_dist, tuned gains)', '',
                  '| variant | max \\|e\\| after 1 s (rad) | rms T̂ − T_ed (N·m) |',
                  '|---|---|---|']
        lines += [f"| {r['variant']} | {r['max_abs_error_after_1s_rad']:.3g} | "
                  f"{r['T_estimate_rms_error_nm']:.3g} |" for r in ablation_rows]
        lines.append('')
    if gain_rows:
        keys = ('sine/arcv', 'sine/dcarc', 'sine_dist/arcv', 'sine_dist/dcarc')
        lines += ['## Gain study: one change at a time from the tuned gains '
                  '(max |e| after 1 s, rad)', '',
                  '| change | ' + ' | '.join(keys) + ' |', '|---|' + '---|' * len(keys)]
        lines += [f"| {r['change']} | " + ' | '.join(f'{r[k]:.2g}' for k in keys) + ' |'
                  for r in gain_rows]
        lines.append('')
    if leakage_rows:
        heads = [f'{sc} C_tm ×{k:g}' for sc in ('sine', 'sine_dist') for k in LEAKAGE_SCALES]
        lines += ['## True leakage against the design model (max |e| after 1 s, rad)', '',
                  '| controller | design C_sl | ' + ' | '.join(heads) + ' |',
                  '|---|---|' + '---|' * len(heads)]
        for r in leakage_rows:
            values = [r[f'{sc}@{k:g}'] for sc in ('sine', 'sine_dist') for k in LEAKAGE_SCALES]
            lines.append(f"| {r['controller']} | ×{r['design_leakage_scale']:g} | "
                         + ' | '.join(f'{v:.2g}' for v in values) + ' |')
        lines.append('')
    if margins:
        picks = (0.7, 0.85, 1.0, 1.3)
        lines += ['## Loop analysis: gain margin against the true leakage', '',
                  'The sampled loop linearised about rest with the valve lag (5), the pressure '
                  'dynamics (2) and the T_ed path (core/loop_analysis.py); margin = largest '
                  'factor on the controller output that keeps it stable; in brackets the '
                  'frequency at which it then goes unstable.', '',
                  '| loop | ' + ' | '.join(f'C_tm ×{r:g}' for r in picks)
                  + ' | stable down to C_tm/C_sl |',
                  '|---|' + '---|' * (len(picks) + 1)]
        for name, rows in margins.items():
            by = {x['leakage_ratio']: x for x in rows}
            stable = [x['leakage_ratio'] for x in rows if x['gain_margin'] > 1.0]
            lines.append(f'| {name} | ' + ' | '.join(
                f"{by[r]['gain_margin']:.2f} ({by[r]['critical_hz']:.0f} Hz)" for r in picks)
                + f" | {min(stable) if stable else '–'} |")
        lines += ['', '![loop margin](loop_margin.png)', '']
    if robust_rows:
        lines += [f'## Robust ARC(v): every variant tried ({robust_runs} Monte Carlo runs per '
                  'scenario, seed 0)', '',
                  'Nominal: max |e| after 1 s on the nominal plant, ideal sensors. Within: '
                  'share of the montecarlo uncertainty set within 2 mrad after 1 s. '
                  'Oscillating: runs whose last 2 s oscillate (20 Hz high-passed error rms) '
                  'with > 10× the nominal run\'s amplitude.', '',
                  '| variant | sine nominal (rad) | sine within | sine oscillating | '
                  'sine_dist nominal (rad) | sine_dist within | sine_dist oscillating |',
                  '|---|---|---|---|---|---|---|']
        for r in robust_rows:
            lines.append(f"| {r['variant']} | " + ' | '.join(
                f"{r[f'{sc}/nominal']:.2e} | {100 * r[f'{sc}/within']:.1f} % | "
                f"{r[f'{sc}/oscillating']}" for sc in ('sine', 'sine_dist')) + ' |')
        lines.append('')
    lines += ['## Figures', '']
    for name in figures:
        lines.append(f'![{name}]({name})')
    lines += ['', 'Paper-gain figures: `paper_gains/`.', '']
    text = '\n'.join(lines)
    (out_dir / 'report.md').write_text(text)
    return text


def run_paper(out_dir: pathlib.Path, config_dir: pathlib.Path = CONFIG_DIR,
              figures: bool = True, robust_runs: int = 200) -> dict[str, Any]:
    """Run both gain sets, write metrics, figures and the report; return a summary.

    :param robust_runs: Monte Carlo runs per scenario and variant of the robust-ARC(v)
        study (:func:`robust_variants`); 0 skips it.
    """
    start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    paper_dir = out_dir / 'paper_gains'
    paper_dir.mkdir(exist_ok=True)
    tuned, tuned_results = run_suite('tuned', config_dir)
    paper, paper_results = run_suite('paper', config_dir)
    sim_s = time.perf_counter() - start
    names: list[str] = []
    if figures:
        names = write_figures(tuned_results, out_dir, 'tuned', config_dir)
        write_figures(paper_results, paper_dir, 'paper', config_dir)
    (out_dir / 'metrics.json').write_text(json.dumps(tuned, indent=1))
    (paper_dir / 'metrics.json').write_text(json.dumps(paper, indent=1))
    ablation_rows = ablations(config_dir)
    leakage_rows = leakage_robustness(config_dir)
    gain_rows = gain_study(config_dir)
    margins = loop_margins(config_dir)
    if figures:
        plot_loop_margins(margins, out_dir / 'loop_margin.png')
    robust_rows = robust_variants(config_dir, robust_runs) if robust_runs > 0 else []
    wall_s = time.perf_counter() - start
    write_report(out_dir, tuned, paper, wall_s, names, ablation_rows, leakage_rows, gain_rows,
                 robust_rows, margins, robust_runs)
    return {'wall_s': wall_s, 'simulation_s': sim_s, 'runs': len(tuned) + len(paper),
            'claims_tuned': evaluate_claims(tuned), 'claims_paper': evaluate_claims(paper),
            'ablations': ablation_rows, 'leakage': leakage_rows, 'gains': gain_rows,
            'loop_margins': margins, 'robust_variants': robust_rows}
