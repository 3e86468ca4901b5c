"""MkDocs hook: fill the reference tables that repeat code or configuration.

A page marks where a table goes with one of these markers, alone on a line; the build
replaces it with the table generated from the package itself, so none is written by hand:

- ``<!-- fault-table -->``: every bit of ``hydraulic_arc.core.safety.Fault`` (bit, name,
  latched, parameters), linked to the fault reference;
- ``<!-- fault-reference -->``: one section per bit with the cause, what to check, how it
  clears and its parameters, from ``hydraulic_arc.core.safety.FAULT_HELP``;
- ``<!-- gains-table -->``: the ``control.*`` gains per sample period from the shipped
  ``config/controller.yaml`` and the overlays ``config/controller_1ms.yaml``,
  ``config/controller_2ms.yaml``;
- ``<!-- verb-table -->`` and ``<!-- verb-flags -->``: the verbs of ``python -m
  hydraulic_arc`` and every flag of each, from the parser the command line builds
  (``hydraulic_arc.tools.cli.build_parser``);
- ``<!-- metrics-table -->``: the keys of the metrics object, from what
  ``hydraulic_arc.core.metrics.tracking_metrics`` returns, each with its meaning
  (:data:`METRIC_MEANINGS`; a key of the code without a meaning here, or a meaning without
  its key, fails the build).

``mkdocs.yml`` names this file under ``hooks:``; ``test/test_docs.py`` renders the pages
with it and fails on a hand-written copy of a generated table.
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys
from typing import Callable, Dict

ROOT = pathlib.Path(__file__).resolve().parents[2]
# The manual documents the tree it is built from, not another install of the package.
def _use_this_tree() -> None:
    if sys.path[:1] != [str(ROOT)]:
        sys.path.insert(0, str(ROOT))


_use_this_tree()


def on_config(config):  # noqa: D401 - hook API
    """Import the package from this tree (MkDocs restores sys.path after loading a hook)."""
    _use_this_tree()
    return config

MARKER = re.compile(r'^<!-- (?P<name>fault-table|fault-reference|gains-table|verb-table|'
                    r'verb-flags|metrics-table) -->$', re.MULTILINE)

#: The meaning of every key of the metrics object (``tracking_metrics``); ``estimates_final``
#: holds the nested keys ``J``, ``B`` and ``T``.
METRIC_MEANINGS: Dict[str, str] = {
    'scenario': 'the scenario name (`config/scenarios.yaml`)',
    'controller': 'the control law: `arcv`, `dcarc` or `pid`',
    'duration_s': 'the run length (s): last sample minus first, plus one sample period',
    'steps': 'the number of samples',
    'max_abs_error_rad': 'max |e| over the whole run (rad), e = θ − y_d',
    'rms_error_rad': 'root mean square of e over the run (rad)',
    'max_abs_error_after_1s_rad': 'max |e| from 1 s after the start on (rad): the figure '
                                  'the paper\'s claims are checked on; null for a run shorter '
                                  'than 1 s',
    'max_abs_command_v': 'max |u| (V), u the command sent',
    'command_saturated_fraction': 'share of samples with |u| at `control.command_limit_v`',
    'estimates_final': '`{"J", "B", "T"}`: Ĵ (kg·m²), B̂_m (N·m·s/rad, the physical '
                       'B_m: the adapted B minus D_m²/C_sl) and T̂ (N·m) at the last sample; '
                       'null for `pid`',
    'estimate_in_bounds_fraction': 'share of samples with T̂ inside the varying band '
                                   '[T_low, T_high] of (39) (1 for `arcv` by construction); '
                                   'null for `pid`',
    'estimate_clipped_fraction': 'share of samples with T̂ on a bound it was projected '
                                 'into (a bound, not the adaptation law, set it); null for '
                                 '`pid` and for bags recorded before the bounds were',
    'disturbance_in_band_fraction': 'share of samples with the true T_ed inside the '
                                    'projection bounds (simulation only, else null)',
    'T_estimate_rms_error_nm': 'rms of T̂ − T_ed (N·m), where the true disturbance is '
                               'known (simulation only, else null)',
    'samples_without_error': 'samples that carry no finite error (a live controller '
                             'refused them: a non-finite or implausible measurement); '
                             'left out of the error figures',
}


class ReferenceTableError(Exception):
    """A generated table cannot be built (an import failed, the code and its text differ)."""


def _cell(text: str) -> str:
    return ' '.join(str(text).split()).replace('|', '\\|') or ' '


# -- faults --------------------------------------------------------------------------------
def _faults():
    from hydraulic_arc.core.safety import FAULT_HELP, LATCHING, Fault

    bits = [f for f in Fault if f]
    missing = [f.name for f in bits if f not in FAULT_HELP]
    if missing:
        raise ReferenceTableError(f'FAULT_HELP has no entry for {", ".join(missing)}')
    return bits, FAULT_HELP, LATCHING


def _params_text(parameters: str) -> str:
    names = [p.strip() for p in parameters.split(',') if p.strip()]
    return ', '.join(f'`{n}`' for n in names) if names else '—'


def fault_table(link: str = 'faults.md') -> str:
    """Return the table of every fault bit: bit, name, latched, parameters."""
    bits, help_, latching = _faults()
    lines = ['| bit | fault | latched | parameters | cause, check, clearing |',
             '|---|---|---|---|---|']
    for f in bits:
        name = f.name.lower()
        lines.append(f'| {int(f)} | `{name}` | {"yes" if f & latching else "no"} | '
                     f'{_cell(_params_text(help_[f].parameters))} | '
                     f'[{name}]({link}#{name.replace("_", "-")}) |')
    return '\n'.join(lines)


def fault_reference() -> str:
    """Return one section per fault bit: cause, what to check, how it clears, parameters."""
    bits, help_, latching = _faults()
    parts = []
    for f in bits:
        name, h = f.name.lower(), help_[f]
        anchor = name.replace('_', '-')
        parts.append(
            f'### {int(f)} `{name}` {{ #{anchor} }}\n\n'
            f'{"Latched: 0 V until cleared." if f & latching else "Not latched."}\n\n'
            f'- **Cause on a rig**: {h.cause}\n'
            f'- **What to check**: {h.check}\n'
            f'- **How it clears**: {h.clears}\n'
            f'- **Parameters**: {_params_text(h.parameters)}\n')
    return '\n'.join(parts)


# -- gains ---------------------------------------------------------------------------------
#: The shipped gain files per sample period: controller.yaml, then the overlay.
PERIOD_FILES = (('0.2 ms', ()), ('1 ms', ('controller_1ms.yaml',)),
                ('2 ms', ('controller_2ms.yaml',)))
#: The control.* gains shown besides every key an overlay sets.
GAIN_KEYS = ('sample_period_s', 'k1', 'ks1', 'gamma_j', 'gamma_b', 'gamma_t',
             'accel_filter_hz', 'alpha_up', 'alpha_down', 'valve_lag_compensation_s',
             'valve_lead_filter_s')


def _control(path: pathlib.Path) -> dict:
    import yaml

    data = yaml.safe_load(path.read_text(encoding='utf-8'))
    return data['/**']['ros__parameters'].get('control', {})


def gains_table(config: pathlib.Path | None = None) -> str:
    """Return the control.* gains of each shipped sample period (base file plus overlay)."""
    config = config or ROOT / 'config'
    base = _control(config / 'controller.yaml')
    columns, overlaid = [], set()
    for label, overlays in PERIOD_FILES:
        values = dict(base)
        for name in overlays:
            extra = _control(config / name)
            overlaid |= set(extra)
            values.update(extra)
        columns.append((label, ' + '.join(('controller.yaml',) + overlays), values))
    keys = list(GAIN_KEYS) + sorted(overlaid - set(GAIN_KEYS))
    lines = ['| `control.*` | ' + ' | '.join(f'T_s = {c[0]}' for c in columns) + ' |',
             '|---|' + '---|' * len(columns),
             '| file | ' + ' | '.join(f'`{c[1]}`' for c in columns) + ' |']
    for key in keys:
        cells = []
        for _, _, values in columns:
            value = values.get(key)
            text = '—' if value is None else f'{value:g}' if isinstance(value, float) \
                else str(value)
            cells.append(f'**{text}**' if key in overlaid and value != base.get(key) else text)
        lines.append(f'| `{key}` | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


# -- verbs ---------------------------------------------------------------------------------
def _verbs():
    try:
        from hydraulic_arc.tools.cli import build_parser
    except ImportError as err:
        raise ReferenceTableError(f'cannot import the command line ({err})') from None
    parser = build_parser('*')      # every verb complete (the command line builds one)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help or '' for c in sub._choices_actions}
    return [(name, helps.get(name, ''), p) for name, p in sub.choices.items()]


def _flag(action: argparse.Action) -> str:
    if action.option_strings:
        text = ', '.join(action.option_strings)
        if action.nargs != 0:
            metavar = action.metavar or (
                '{' + ','.join(map(str, action.choices)) + '}' if action.choices
                else action.dest.upper())
            text += f' {metavar}'
            if action.nargs in ('*', '+'):
                text += ' ...'
        return text
    metavar = action.metavar or action.dest
    return f'{metavar} ...' if action.nargs in ('*', '+') else str(metavar)


def _default(action: argparse.Action) -> str:
    default = action.default
    if default in (None, False, argparse.SUPPRESS) or action.nargs == 0:
        return ''
    if isinstance(default, pathlib.PurePath) and default.is_absolute():
        # A folder of the installed package (its config/): named as the package names it.
        try:
            default = default.relative_to(ROOT)
        except ValueError:
            default = f'<package>/{default.name}'
    return f'`{default}`'


def _help(action: argparse.Action, prog: str) -> str:
    if not action.help or action.help == argparse.SUPPRESS:
        return ''
    return argparse.HelpFormatter(prog)._expand_help(action)


def verb_table() -> str:
    """Return the table of the verbs and what each does."""
    lines = ['| verb | what it does |', '|---|---|']
    lines += [f'| [`{name}`](#{name}) | {_cell(text)} |' for name, text, _ in _verbs()]
    return '\n'.join(lines)


def verb_flags() -> str:
    """Return one section per verb with the table of its arguments."""
    parts = []
    for name, text, parser in _verbs():
        rows = ['| argument | default | meaning |', '|---|---|---|']
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            shown = _default(action)
            rows.append(f'| `{_cell(_flag(action))}` | {_cell(shown)} | '
                        f'{_cell(_help(action, parser.prog))} |')
        description = ' '.join((parser.description or text).split())
        parts.append(f'### `{name}` {{ #{name} }}\n\n{description}\n\n' + '\n'.join(rows) + '\n')
    return '\n'.join(parts)


# -- metrics -------------------------------------------------------------------------------
def metric_keys() -> list[str]:
    """Return the keys of the metrics object, as tracking_metrics returns them."""
    import numpy as np

    from hydraulic_arc.core.controllers import INTERNALS
    from hydraulic_arc.core.metrics import tracking_metrics

    t = np.arange(2000) * 1e-3
    internals = np.zeros((t.size, len(INTERNALS)))
    metrics = tracking_metrics('sine', 'arcv', t, np.full(t.size, 1e-4), internals, 10.0,
                               np.zeros(t.size))
    return list(metrics)


def metrics_table() -> str:
    """Return the table of the metrics keys and their meanings."""
    keys = metric_keys()
    unknown = [k for k in keys if k not in METRIC_MEANINGS]
    stale = [k for k in METRIC_MEANINGS if k not in keys]
    if unknown or stale:
        raise ReferenceTableError(
            f'metrics keys and METRIC_MEANINGS differ: without a meaning {unknown}, '
            f'meaning without a key {stale} (docs/hooks/reference.py)')
    lines = ['| key | meaning |', '|---|---|']
    lines += [f'| `{k}` | {_cell(METRIC_MEANINGS[k])} |' for k in keys]
    return '\n'.join(lines)


TABLES: Dict[str, Callable[[], str]] = {
    'fault-table': fault_table,
    'fault-reference': fault_reference,
    'gains-table': gains_table,
    'verb-table': verb_table,
    'verb-flags': verb_flags,
    'metrics-table': metrics_table,
}

#: The first line of each generated table: a page must not carry one written by hand.
HEADERS = ('| bit | fault | latched |', '| `control.*` | T_s =', '| verb | what it does |',
           '| argument | default | meaning |', '| key | meaning |')


def markers(markdown: str) -> list[str]:
    """Return the names of the markers of a page, in order."""
    return [m['name'] for m in MARKER.finditer(markdown)]


def render(markdown: str) -> str:
    """Return the page with every marker replaced by its generated table."""
    return MARKER.sub(lambda m: TABLES[m['name']](), markdown)


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 - hook API
    """Fill the reference tables of a page (MkDocs ``on_page_markdown`` event)."""
    if not MARKER.search(markdown):
        return markdown
    try:
        return render(markdown)
    except (ReferenceTableError, ImportError) as err:
        from mkdocs.exceptions import PluginError

        raise PluginError(f'{page.file.src_path}: {err}') from None
