"""Identify the plant (1)-(6) from excitation bags; write a plant and a controller file.

``python -m hydraulic_arc identify BAG... [--null BAG] [--out DIR] [--json] [--plot DIR]`` reads
θ̇, P_L (``load_pressure``, or ``pressure_a`` − ``pressure_b``) and the sent command u
(``controller_state``'s ``u``) of each bag, fits the physical parameters with
:mod:`hydraulic_arc.core.identification` on the first ``--train`` share of every bag and scores
the fit on the rest (NRMSE of a free-run simulation). Bags of a sweep across the valve's null
(scenario ``excite_null``, as the bag records, or named with ``--null``) give the valve's
dead band and offset instead (:func:`hydraulic_arc.core.identification.valve_null`), with
the other parameters from the first kind of bag or, without one, from ``--plant``.
It writes, into ``--out``:

- ``identified_plant.yaml``: ``actuator_sim.yaml``'s format, the nominal file with the
  identified ``plant.*`` values, the valve's null included when determined (``simulate
  --plant`` runs it as the identified rig);
- ``identified_controller.yaml``: a ``controller_node`` params file whose design model
  (``control.leakage_m5_per_ns``, ``control.valve_flow_gain``,
  ``control.valve_lag_compensation_s``) is the estimate and whose
  bounds Ω_ψ of J and B_m are the confidence intervals widened by the documented margin
  (:data:`hydraulic_arc.core.identification.CI_SIGMAS`, ``DRIFT_FRACTION``), the initial
  estimates at the identified values; ``simulate --params`` and the node load it (written
  only when the bags identify the dynamics);
- ``identification.json``: what ``--json`` prints.

Too little excitation is a one-line error naming the parameters and why, never a guess.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
from typing import Any, Sequence

import numpy as np
import yaml

from hydraulic_arc.core import identification as idf
from hydraulic_arc.core.params import CONFIG_DIR, PlantParams, node_section
from hydraulic_arc.core.setup_config import load_plant_file

#: Default limit on the relative standard error of every identified parameter.
DEFAULT_MAX_RELATIVE_SE = 0.05
#: The scenario whose bags are sweeps across the valve's null.
NULL_SCENARIO = 'excite_null'


def _pressure_from_chambers(path: pathlib.Path, stamps: np.ndarray, ns: str) -> np.ndarray:
    """Return P_A − P_B at ``stamps`` from a bag's ``pressure_a``/``pressure_b`` topics."""
    from hydraulic_arc.tools import analysis

    raw = analysis.load_raw(path, lambda t: t in (ns + 'pressure_a', ns + 'pressure_b'))
    if ns + 'pressure_a' not in raw or ns + 'pressure_b' not in raw:
        raise idf.IdentificationError(f'{path}: no load_pressure, nor pressure_a and '
                                      'pressure_b: P_L is needed')
    sa, pa = analysis.decode_fluid_pressure(raw[ns + 'pressure_a'].data)
    sb, pb = analysis.decode_fluid_pressure(raw[ns + 'pressure_b'].data)
    return analysis._lookup(sa, pa, stamps) - analysis._lookup(sb, pb, stamps)


def load_record(path: 'str | pathlib.Path', namespace: str | None = None) -> idf.Record:
    """Read one bag into an identification :class:`~hydraulic_arc.core.identification.Record`.

    :raises hydraulic_arc.core.identification.IdentificationError: when a signal is missing
        or the samples are not uniform.
    """
    from hydraulic_arc.tools import analysis

    path = pathlib.Path(path)
    try:
        run = analysis.load_run(path, namespace)
    except analysis.AnalysisError as err:
        raise idf.IdentificationError(str(err)) from None
    if run.velocity_rad_s is None:
        raise idf.IdentificationError(f'{path}: no velocity topic: θ̇ is needed')
    pressure = run.load_pressure_pa
    if not np.isfinite(pressure).any():
        pressure = _pressure_from_chambers(path, run.stamps_ns, run.namespace)
    u = run.signal('u')
    good = np.isfinite(run.velocity_rad_s) & np.isfinite(pressure) & np.isfinite(u)
    if not good.all():
        raise idf.IdentificationError(
            f'{path}: {int((~good).sum())} of {good.size} samples lack θ̇, P_L or u '
            '(dropped messages): record again, or cut the bag to a gap-free part')
    t = (run.stamps_ns - run.stamps_ns[0]) / 1e9
    if t.size < 100:
        raise idf.IdentificationError(f'{path}: {t.size} samples are too few')
    steps = np.diff(run.stamps_ns)
    if np.any(np.abs(steps - np.median(steps)) > 0.01 * np.median(steps)):
        raise idf.IdentificationError(f'{path}: the sample stamps are not uniform '
                                      '(missing samples): identification needs a gap-free run')
    return idf.Record(t, run.angle_rad, run.velocity_rad_s, pressure, u, str(path),
                      run.scenario or '')


def identify(records: Sequence[idf.Record], nominal: PlantParams, train: float = 0.7,
             max_relative_se: float = DEFAULT_MAX_RELATIVE_SE,
             null_records: Sequence[idf.Record] = (),
             valve_offset_v: float | None = None) -> dict[str, Any]:
    """Identify the plant from ``records``; return the result object (``--json``'s).

    Records of scenario ``excite_null`` and ``null_records`` are sweeps across the valve's
    null: they give the valve's dead band and offset (:func:`identify_valve_null`), the
    others the dynamics (:func:`identify_dynamics`). ``parameters`` carries the valve's
    names of :data:`hydraulic_arc.core.identification.VALVE_NULL` too, None where no sweep
    determines them, with the reason in ``warnings``.

    :param nominal: the data-sheet plant: D_m and P_s are taken from it, and all of the
        dynamics when no record excites them.
    :param train: share of each record fitted; the rest scores the fit.
    :param valve_offset_v: the valve's offset when known (it splits the dead band's edges);
        None: the band's centre.
    :raises hydraulic_arc.core.identification.IdentificationError: too little excitation.
    """
    if not 0.2 <= train <= 1.0:
        raise idf.IdentificationError(f'--train must lie in [0.2, 1], got {train}')
    sweeps = list(null_records) + [r for r in records if r.scenario == NULL_SCENARIO]
    dynamic = [r for r in records if r.scenario != NULL_SCENARIO]
    warnings: list[str] = []
    if dynamic:
        result = identify_dynamics(dynamic, nominal, train, max_relative_se)
        plant = nominal.replace(**result['parameters'])
    else:
        plant = nominal
        result = {
            'parameters': {k: float(getattr(nominal, k)) for k in idf.IDENTIFIED},
            'standard_errors': {k: None for k in idf.IDENTIFIED},
            'relative_standard_errors': {k: None for k in idf.IDENTIFIED},
            'known': {'displacement_m3_per_rad': nominal.displacement_m3_per_rad,
                      'supply_pressure_pa': nominal.supply_pressure_pa},
            'fit': {'method': 'none', 'train_fraction': train}, 'quality': []}
        warnings.append('no bag excites the dynamics: the six dynamic parameters are the '
                        '--plant file\'s, not identified')
    null, why = identify_valve_null(sweeps, plant, valve_offset_v)
    if null is None:
        warnings.append(f'valve null not identified: {why}')
    values = null.parameters() if null is not None else {k: None for k in idf.VALVE_NULL}
    result['parameters'].update(values)
    result['valve_null'] = None if null is None else {
        'edge_pos_v': null.edge_pos_v, 'edge_neg_v': null.edge_neg_v,
        'gain_neg_ratio': null.gain_neg_ratio, 'flow_gain_ratio': null.flow_gain_ratio,
        'ci95': null.ci95, 'residual_rms_relative': null.residual_rms,
        'samples': null.samples, 'offset_source': null.offset_source,
        'bags': [r.label for r in sweeps]}
    result['warnings'] = warnings
    return result


def identify_valve_null(sweeps: Sequence[idf.Record], plant: PlantParams,
                        valve_offset_v: float | None = None
                        ) -> tuple['idf.ValveNull | None', str]:
    """Return the valve's null from the sweeps, or None and why not (a one-line reason)."""
    if not sweeps:
        return None, ('no sweep across the valve null among the bags (scenario excite_null, '
                      'or --null BAG)')
    try:
        return idf.valve_null(sweeps, plant, valve_offset_v), ''
    except idf.IdentificationError as err:
        return None, str(err)


def identify_dynamics(records: Sequence[idf.Record], nominal: PlantParams, train: float = 0.7,
                      max_relative_se: float = DEFAULT_MAX_RELATIVE_SE) -> dict[str, Any]:
    """Run both stages of the dynamics' fit on ``records``; return their part of the result.

    :raises hydraulic_arc.core.identification.IdentificationError: too little excitation.
    """
    parts = [r.split(train) for r in records]
    fit_on = [p[0] for p in parts]
    start = idf.equation_error(fit_on, nominal)
    estimate = idf.output_error(fit_on, nominal, start)
    # Undetermined parameters first (the more specific message), then the lag swap, whose
    # kept optimum must pass the same test.
    idf.check_determined(estimate, max_relative_se)
    estimate, swap = idf.check_lag_swap(fit_on, nominal, estimate)
    idf.check_determined(estimate, max_relative_se)
    plant = estimate.plant(nominal)
    offset = estimate.values[idf.TORQUE_OFFSET]
    quality = []
    for rec, (head, tail) in zip(records, parts):
        sim = idf.simulate_record(plant, offset, rec)
        k = head.t.size
        entry = {'bag': rec.label, 'samples': int(rec.t.size), 'train_samples': int(k)}
        for name, j, meas in (('velocity', 0, rec.omega), ('load_pressure', 1, rec.p_l)):
            entry[f'nrmse_train_{name}'] = idf.nrmse(meas[:k], sim[:k, j])
            entry[f'nrmse_heldout_{name}'] = (idf.nrmse(meas[k:], sim[k:, j])
                                              if k < rec.t.size else None)
        quality.append(entry)
    return {
        'parameters': {k: estimate.values[k] for k in idf.IDENTIFIED},
        'standard_errors': {k: estimate.standard_errors[k] for k in idf.IDENTIFIED},
        'relative_standard_errors': estimate.relative_errors(),
        'equation_error_start': {k: start.values[k] for k in idf.IDENTIFIED},
        'nuisance': {idf.TORQUE_OFFSET: offset,
                     f'{idf.TORQUE_OFFSET}_standard_error':
                         estimate.standard_errors[idf.TORQUE_OFFSET]},
        'known': {'displacement_m3_per_rad': nominal.displacement_m3_per_rad,
                  'supply_pressure_pa': nominal.supply_pressure_pa},
        'fit': {'method': 'output_error', 'cost': estimate.cost, 'nfev': estimate.nfev,
                'condition_number': estimate.condition_number, 'train_fraction': train,
                **swap},
        'quality': quality,
        'bounds_margin': {'sigmas': idf.CI_SIGMAS, 'drift_fraction': idf.DRIFT_FRACTION},
    }


def plant_file_text(nominal_file: pathlib.Path, parameters: dict[str, float]) -> str:
    """Return ``nominal_file`` (actuator_sim.yaml format) with the plant values replaced."""
    doc = yaml.safe_load(nominal_file.read_text())
    plant = node_section(doc, 'actuator_sim_node')['plant']
    for key, value in parameters.items():
        if value is not None:  # not determined: the nominal file's value stays
            plant[key] = float(value)
    head = ('# Identified plant (python -m hydraulic_arc identify): actuator_sim.yaml with the\n'
            '# identified plant.* values; the rest is the nominal file '
            f'{nominal_file.name}.\n')
    return head + yaml.safe_dump(doc, sort_keys=False)


def controller_file_text(result: dict[str, Any]) -> str:
    """Return a ``controller_node`` params file: design model and Ω_ψ from the estimates."""
    p, se = result['parameters'], result['standard_errors']
    j_lo, j_hi = idf.bounds(p['inertia_kgm2'], se['inertia_kgm2'])
    b_lo, b_hi = idf.bounds(p['viscous_damping_nms_per_rad'],
                            se['viscous_damping_nms_per_rad'])
    control = {
        'leakage_m5_per_ns': p['leakage_m5_per_ns'],
        'valve_flow_gain': p['valve_flow_gain'],
        # The lead on u that cancels the valve lag (docs/paper.md, "A robust ARC(v)"): the identified
        # τ_v, not the data sheet's.
        'valve_lag_compensation_s': p['valve_time_constant_s'],
        'displacement_m3_per_rad': result['known']['displacement_m3_per_rad'],
        'supply_pressure_pa': result['known']['supply_pressure_pa'],
        'inertia_min_kgm2': max(j_lo, 1e-6), 'inertia_max_kgm2': j_hi,
        'damping_min_nms_per_rad': max(b_lo, 0.0), 'damping_max_nms_per_rad': b_hi,
        'inertia_init_kgm2': p['inertia_kgm2'],
        'damping_init_nms_per_rad': p['viscous_damping_nms_per_rad'],
    }
    head = ('# Controller design model from identification (python -m hydraulic_arc identify).\n'
            f'# Bounds: estimate -/+ ({idf.CI_SIGMAS:g} standard errors + '
            f'{100 * idf.DRIFT_FRACTION:g} % of the estimate).\n'
            '# A partial controller params file (keyed /**, as the shipped ones): it overlays a\n'
            '# gain set (simulate --params, or the controller node).\n')
    doc = {'/**': {'ros__parameters': {'control': {k: float(v) for k, v in
                                                                control.items()}}}}
    return head + yaml.safe_dump(doc, sort_keys=False)


def plot_identification(records: Sequence[idf.Record], result: dict[str, Any],
                        nominal: PlantParams, folder: pathlib.Path) -> list[pathlib.Path]:
    """Write ``identify_fit.png`` (predicted against measured) and ``identify_residuals.png``."""
    from hydraulic_arc.tools.plotting import plt

    folder.mkdir(parents=True, exist_ok=True)
    plant = nominal.replace(**{k: v for k, v in result['parameters'].items() if v is not None})
    offset = result['nuisance'][idf.TORQUE_OFFSET]
    fit_fig, fit_ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    res_fig, res_ax = plt.subplots(2, 2, figsize=(10, 6))
    for i, rec in enumerate(records):
        sim = idf.simulate_record(plant, offset, rec)
        k = int(round(result['fit']['train_fraction'] * rec.t.size))
        for row, (meas, unit, scale, name) in enumerate(
                ((rec.omega, 'rad/s', 1.0, 'θ̇'), (rec.p_l, 'MPa', 1e-6, 'P_L'))):
            ax = fit_ax[row]
            ax.plot(rec.t, meas * scale, color='0.6', lw=0.6,
                    label=f'measured {name}' if i == 0 else None)
            ax.plot(rec.t, sim[:, row] * scale, color='tab:red', lw=0.8,
                    label=f'simulated {name} (identified)' if i == 0 else None)
            if k < rec.t.size:
                ax.axvline(rec.t[k], color='k', ls='--', lw=0.8)
            ax.set_ylabel(f'{name} ({unit})')
            ax.legend(loc='upper right', fontsize=8)
            resid = (meas - sim[:, row]) * scale
            res_ax[row, 0].plot(rec.t, resid, lw=0.5)
            res_ax[row, 0].set_ylabel(f'{name} residual ({unit})')
            res_ax[row, 1].hist(resid[k:] if k < rec.t.size else resid, bins=80,
                                histtype='step')
            res_ax[row, 1].set_xlabel(f'held-out {name} residual ({unit})')
    fit_ax[0].set_title('Output-error fit: training left of the dashed line, held out right')
    fit_ax[1].set_xlabel('t (s)')
    res_ax[1, 0].set_xlabel('t (s)')
    paths = [folder / 'identify_fit.png', folder / 'identify_residuals.png']
    for fig, path in zip((fit_fig, res_fig), paths):
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return paths


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``identify`` arguments."""
    parser.add_argument('bags', nargs='*', type=pathlib.Path, metavar='BAG',
                        help='.mcap files or rosbag2 folders of excitation runs (those of '
                             'scenario excite_null give the valve null)')
    parser.add_argument('--null', type=pathlib.Path, action='append', default=[],
                        metavar='BAG', help='a bag of a sweep across the valve null that does '
                                            'not record its scenario (repeatable)')
    parser.add_argument('--valve-offset', type=float, default=None, metavar='V',
                        help='the valve offset when known (data sheet, spool position): it '
                             'splits the dead band into its two sides; default: the centre '
                             'of the band')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/identify'),
                        help='folder for identified_plant.yaml, identified_controller.yaml '
                             'and identification.json (default %(default)s)')
    parser.add_argument('--json', action='store_true', help='print the result as one JSON '
                                                            'object')
    parser.add_argument('--plot', type=pathlib.Path, default=None, metavar='DIR',
                        help='write identify_fit.png and identify_residuals.png')
    parser.add_argument('--plant', type=pathlib.Path, default=CONFIG_DIR / 'actuator_sim.yaml',
                        help='nominal (data-sheet) plant file: D_m and P_s come from it (all '
                             'the dynamics for --null bags alone, e.g. an identified plant), '
                             'and the written plant file starts from it (default: the shipped '
                             'one)')
    parser.add_argument('--namespace', default=None, help='axis namespace of the topics')
    parser.add_argument('--train', type=float, default=0.7,
                        help='share of each bag fitted; the rest is held out (default 0.7)')
    parser.add_argument('--max-relative-se', type=float, default=DEFAULT_MAX_RELATIVE_SE,
                        help='refuse when a relative standard error exceeds this '
                             '(default %(default)s)')


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def run(args: argparse.Namespace) -> int:
    """Run ``identify``; exit status 0, or 2 with a one-line error."""
    from hydraulic_arc.core.errors import CliError

    try:
        if not args.bags and not args.null:
            raise idf.IdentificationError('no bag given (BAG..., or --null BAG)')
        nominal = load_plant_file(args.plant)[0]
        records = [load_record(b, args.namespace) for b in args.bags]
        sweeps = [load_record(b, args.namespace) for b in args.null]
        result = identify(records, nominal, args.train, args.max_relative_se, sweeps,
                          args.valve_offset)
    except idf.IdentificationError as err:
        raise CliError(str(err)) from None
    result = _json_safe(result)
    dynamic = result['fit']['method'] != 'none'
    for line in result['warnings']:
        print(f'hydraulic_arc: warning: {line}', file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    written = [args.out / 'identified_plant.yaml']
    written[0].write_text(plant_file_text(args.plant, result['parameters']))
    if dynamic:
        written.append(args.out / 'identified_controller.yaml')
        written[1].write_text(controller_file_text(result))
    (args.out / 'identification.json').write_text(json.dumps(result, indent=1))
    fitted = [r for r in records if r.scenario != NULL_SCENARIO]
    paths = (plot_identification(fitted, result, nominal, args.plot)
             if args.plot and dynamic else [])
    if args.json:
        print(json.dumps(result))
        return 0
    if dynamic:
        print(f"{'parameter':32s} {'estimate':>12s} {'std error':>10s} {'rel':>8s}")
        for k in idf.IDENTIFIED:
            print(f"{k:32s} {result['parameters'][k]:12.5g} "
                  f"{result['standard_errors'][k]:10.3g} "
                  f"{100 * result['relative_standard_errors'][k]:7.3f}%")
    null = result['valve_null']
    if null is not None:
        ci = null['ci95']
        print(f"{'valve dead band edges (V)':32s} {null['edge_neg_v']:+.4f} "
              f"±{ci['edge_neg_v']:.2g} .. {null['edge_pos_v']:+.4f} "
              f"±{ci['edge_pos_v']:.2g} (95 %)")
        for k in idf.VALVE_NULL:
            print(f"{k:32s} {result['parameters'][k]:12.5g}")
        print(f"valve offset: {null['offset_source']}; flow residual "
              f"{100 * null['residual_rms_relative']:.2f} % of the flow rms")
    for q in result['quality']:
        print(f"{q['bag']}: held-out NRMSE θ̇ {q['nrmse_heldout_velocity']}, "
              f"P_L {q['nrmse_heldout_load_pressure']}")
    for path in [*written, *paths]:
        print(f'wrote {path}')
    return 0


__all__ = ['load_record', 'identify', 'identify_dynamics', 'identify_valve_null',
           'plant_file_text', 'controller_file_text',
           'plot_identification', 'add_arguments', 'run']


def accuracy_study(runs: int, seed: int, folder: pathlib.Path,
                   controller: str = 'pid') -> list[dict[str, Any]]:
    """Identify ``runs`` plants of the montecarlo uncertainty set, each from one excite bag.

    Each plant: J, B_m, P_s and C_tm drawn by
    :func:`hydraulic_arc.tools.montecarlo.sample_uncertainty` (seed ``seed``), and k_to,
    τ_v, 4β_e/V_m scaled by U(0.8, 1.2) from a second generator (seed ``seed + 1``), so that
    no parameter sits at its nominal value; sensor noise at the set's drawn levels and a
    20-bit encoder. The scenario ``excite`` runs under ``controller``, is written to a bag,
    read back and identified with D_m and the drawn P_s as the known values.

    :return: one row per plant: the true values, the estimates and their errors (%).
    """
    from hydraulic_arc.bags.recording import write_simulation_bag
    from hydraulic_arc.core.setup_config import load_setup
    from hydraulic_arc.core.simulation import simulate
    from hydraulic_arc.tools.montecarlo import sample_uncertainty

    setup = load_setup('excite', controller)
    _, plants, _, sensors = sample_uncertainty(runs, seed, setup.plant, setup.scenario,
                                               setup.sensor, disturbed=False)
    rng = np.random.default_rng(seed + 1)
    scales = rng.uniform(0.8, 1.2, (runs, 3))
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(runs):
        truth = plants[i].replace(
            valve_flow_gain=plants[i].valve_flow_gain * float(scales[i, 0]),
            valve_time_constant_s=plants[i].valve_time_constant_s * float(scales[i, 1]),
            hydraulic_stiffness_n_per_m5=plants[i].hydraulic_stiffness_n_per_m5 * float(
                scales[i, 2]))
        sensor = sensors[i].replace(encoder_resolution_rad=2 * math.pi / 2 ** 20)
        result = simulate(setup.scenario, setup.controller, truth, sensor, 'excite')
        bag = folder / f'excite_{i:02d}.mcap'
        write_simulation_bag(bag, result, dataclasses.replace(setup, plant=truth,
                                                              sensor=sensor))
        nominal = setup.plant.replace(supply_pressure_pa=truth.supply_pressure_pa)
        found = identify([load_record(bag)], nominal)
        row: dict[str, Any] = {'plant': i}
        for k in idf.IDENTIFIED:
            row[f'{k}_true'] = float(getattr(truth, k))
            row[f'{k}_estimate'] = found['parameters'][k]
            row[f'{k}_error_pct'] = 100.0 * (found['parameters'][k] / getattr(truth, k) - 1)
        row['nrmse_heldout_velocity'] = found['quality'][0]['nrmse_heldout_velocity']
        row['nrmse_heldout_load_pressure'] = found['quality'][0][
            'nrmse_heldout_load_pressure']
        rows.append(row)
        bag.unlink()
    return rows


def _study_main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m hydraulic_arc.tools.identify',
        description='Accuracy of identify over plants of the montecarlo uncertainty set.')
    parser.add_argument('--study', type=int, default=20, help='number of plants')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--controller', default='pid')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/identify_study'))
    args = parser.parse_args(argv)
    rows = accuracy_study(args.study, args.seed, args.out, args.controller)
    (args.out / 'identify_study.json').write_text(json.dumps(rows, indent=1))
    print('| parameter | max abs error (%) | mean abs error (%) | worst plant |')
    print('|---|---|---|---|')
    for k in idf.IDENTIFIED:
        errs = np.array([abs(r[f'{k}_error_pct']) for r in rows])
        print(f'| `{k}` | {errs.max():.3f} | {errs.mean():.3f} | {int(errs.argmax())} |')
    worst_v = max(r['nrmse_heldout_velocity'] for r in rows)
    worst_p = max(r['nrmse_heldout_load_pressure'] for r in rows)
    print(f'\nworst held-out NRMSE: velocity {worst_v:.4f}, load pressure {worst_p:.4f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(_study_main())
