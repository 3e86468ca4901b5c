"""The soak's report: the summary per kind of event, the memory figures and the table."""

from __future__ import annotations

from typing import Any

import numpy as np

from hydraulic_arc.tools.soak.event import INJECTED_KINDS, RSS_WARMUP_S, Event


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarise(events: list[Event]) -> dict[str, dict[str, Any]]:
    """Return per kind: events, detected, time to 0 V p50/p99/max, recovered, failed."""
    out = {}
    for kind in list(INJECTED_KINDS) + sorted({e.kind for e in events} - set(INJECTED_KINDS)):
        chosen = [e for e in events if e.kind == kind]
        zeros = [e.time_to_zero_s for e in chosen if e.time_to_zero_s is not None]
        out[kind] = {'events': len(chosen), 'detected': sum(e.detected for e in chosen),
                     'zero_v_in_time': sum(bool(e.zero_in_time) for e in chosen
                                           if e.limit_s is not None),
                     'zero_v_expected': sum(e.limit_s is not None for e in chosen),
                     'time_to_zero_p50_s': _percentile(zeros, 50),
                     'time_to_zero_p99_s': _percentile(zeros, 99),
                     'time_to_zero_max_s': max(zeros) if zeros else None,
                     'recovered': sum(e.recovered for e in chosen),
                     'load_resets': sum(e.load_resets for e in chosen),
                     'failed': sum(not e.ok for e in chosen)}
    return out


def rss_report(rss: list[tuple[float, float]], run_s: float) -> dict[str, Any]:
    if not rss:
        return {'start': None, 'warm': None, 'end': None, 'samples': []}
    warm_at = min(RSS_WARMUP_S, run_s / 3.0)
    warm = next((v for t, v in rss if t >= warm_at), rss[-1][1])
    return {'start': rss[0][1], 'warm': warm, 'warm_at_s': warm_at, 'end': rss[-1][1],
            'growth_after_warm_mib': rss[-1][1] - warm,
            'samples': [[round(t, 1), round(v, 2)] for t, v in rss]}


def _fmt(value: Any, scale: float = 1.0, unit: str = '') -> str:
    return '–' if value is None else f'{value * scale:.0f}{unit}'


def table(report: dict[str, Any]) -> str:
    """Return the report as a Markdown table (events by kind, then RSS and the checks)."""
    lines = ['| kind | events | detected | 0 V in time | time to 0 V p50 / p99 | recovered |',
             '|---|---|---|---|---|---|']
    for kind, row in report['by_kind'].items():
        if not row['events'] and kind not in INJECTED_KINDS:
            continue
        zero = (f"{row['zero_v_in_time']}/{row['zero_v_expected']}"
                if row['zero_v_expected'] else '–')
        lines.append(f"| {kind} | {row['events']} | {row['detected']}/{row['events']} | "
                     f"{zero} | {_fmt(row['time_to_zero_p50_s'], 1e3, ' ms')} / "
                     f"{_fmt(row['time_to_zero_p99_s'], 1e3, ' ms')} | "
                     f"{row['recovered']}/{row['events']} |")
    rss = report['rss_mib']
    lines.append('')
    if rss['start'] is not None:
        lines.append(f"controller RSS: {rss['start']:.1f} MiB at start, {rss['warm']:.1f} MiB "
                     f"at {rss['warm_at_s']:.0f} s, {rss['end']:.1f} MiB at the end")
    unexpected = report['by_kind'].get('unexpected', {}).get('events', 0)
    resets = sum(row['load_resets'] for row in report['by_kind'].values())
    faults = report['checks'].get('no_unexpected_fault', {})
    load = faults.get('load_faults', [])
    lines.append(f'faults without an injection: {unexpected}, of them load faults the '
                 f'supervisor caught (no failure): {len(load)}; load faults reset again on '
                 f'the way back from an event: {resets}')
    for line in load:
        lines.append(f'  load fault at {line}')
    for line in faults.get('faults', []):
        lines.append(f'  FAULT WITHOUT LOAD at {line}')
    lines.append('checks: ' + ', '.join(f"{name} {'ok' if c['ok'] else 'FAILED'}"
                                        for name, c in report['checks'].items()))
    return '\n'.join(lines)
