"""The documentation: a short README whose commands CI runs, and a manual that cannot drift.

The parameter reference (docs/parameters.md) is rendered by the MkDocs hook
docs/hooks/parameters.py from the parameter dataclasses; here the rendered page is compared
with the dataclasses' own tables. The fault bits, the gains per sample period, the verbs and
their flags and the metrics keys are rendered by docs/hooks/reference.py from the code and
the shipped configuration; here each rendered table is checked against its source, and a
page that carries a hand-written copy of a generated table fails. ``mkdocs build --strict``
itself (broken links, missing pages) runs in .ci/run.
"""

from __future__ import annotations

import importlib
import importlib.util
import pathlib
import re

import pytest
import yaml

from hydraulic_arc.core.params import ControllerParams, PlantParams, SensorParams
from hydraulic_arc.core.safety import SafetyParams, markdown_table, parameter_table

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / 'README.md').read_text(encoding='utf-8')
DOCS = ROOT / 'docs'


def _load_hook(name: str):
    spec = importlib.util.spec_from_file_location(f'{name}_hook', DOCS / 'hooks' / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _hook():
    return _load_hook('parameters')


def _reference():
    return _load_hook('reference')


def _readme_command(comment: str) -> str:
    """Return the command line that follows a ``# comment`` line of the README's first block."""
    block = README.split('```bash\n', 1)[1].split('```', 1)[0].splitlines()
    starts = [i for i, line in enumerate(block) if line.startswith('# ' + comment)]
    assert len(starts) == 1, comment
    return next(line for line in block[starts[0]:] if not line.startswith('#'))


def test_readme_is_short():
    """A README a newcomer reads in five minutes (control_toolbox's is ~100 lines)."""
    assert len(README.splitlines()) <= 250


def test_ci_runs_the_readme_test_command():
    command = _readme_command('Install and run the tests')
    assert command.endswith('.venv/bin/python -m pytest -q test'), command
    ci = (ROOT / '.ci' / 'run').read_text(encoding='utf-8')
    # A failed install inside the && list would not stop a `set -e` script: CI exits on it.
    assert command + ' || exit 1' in ci.splitlines(), 'CI does not run the README command'
    assert re.search(r'^\S+ -m mkdocs build --strict', ci, re.MULTILINE), 'CI builds the docs'


def test_readme_links_exist():
    links = re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', README)
    assert len(links) >= 10, links
    missing = [link for link in links if not link.startswith('http')
               and not (ROOT / link).exists()]
    assert not missing, missing


def test_every_page_is_in_the_nav_and_every_figure_on_a_page():
    config = yaml.safe_load((ROOT / 'mkdocs.yml').read_text(encoding='utf-8'))

    def pages(nav):
        for item in nav:
            value = next(iter(item.values())) if isinstance(item, dict) else item
            if isinstance(value, list):
                yield from pages(value)
            else:
                yield value
    in_nav = set(pages(config['nav']))
    on_disk = {p.name for p in DOCS.glob('*.md')}
    assert on_disk <= in_nav, f'pages missing from the nav: {sorted(on_disk - in_nav)}'
    assert config['hooks'] == ['docs/hooks/parameters.py', 'docs/hooks/reference.py']
    text = ''.join(p.read_text(encoding='utf-8') for p in DOCS.glob('*.md'))
    unused = [p.name for p in (DOCS / 'img').glob('*.png') if f'img/{p.name}' not in text]
    assert not unused, f'figures on no page: {unused}'


@pytest.mark.parametrize('cls, prefix', [(ControllerParams, 'control.'),
                                         (SafetyParams, 'safety.'),
                                         (PlantParams, 'plant.'),
                                         (SensorParams, 'sensor.')])
def test_parameter_reference_is_the_dataclass_table(cls, prefix):
    source = (DOCS / 'parameters.md').read_text(encoding='utf-8')
    hook = _hook()
    assert (cls.__name__, prefix) in hook.markers(source)
    if importlib.util.find_spec('rclpy') is None:  # the node options need rclpy
        source = hook.MARKER.sub(lambda m: '' if m['cls'].endswith('Options') else m[0], source)
    rendered = hook.render(source)
    assert markdown_table(parameter_table(cls, prefix)) in rendered
    for name in (f.name for f in cls.__dataclass_fields__.values()):
        assert f'`{prefix}{name}`' in rendered


def test_node_option_tables_are_rendered():
    pytest.importorskip('rclpy')
    from hydraulic_arc.nodes.actuator_sim_node import ActuatorSimOptions
    from hydraulic_arc.nodes.controller_node import ControllerNodeOptions
    from hydraulic_arc.nodes.recorder_node import RecorderOptions

    rendered = _hook().render((DOCS / 'parameters.md').read_text(encoding='utf-8'))
    assert '<!-- parameter-table' not in rendered
    for cls in (ActuatorSimOptions, ControllerNodeOptions, RecorderOptions):
        assert markdown_table(parameter_table(cls)) in rendered


def test_no_parameter_table_is_written_by_hand():
    """Only the hook writes parameter rows: a pasted table would drift from the code."""
    hook = _hook()
    for page in DOCS.glob('*.md'):
        for line in page.read_text(encoding='utf-8').splitlines():
            assert not line.startswith('| parameter | unit | default | range |'), page.name
    with pytest.raises(hook.ParameterTableError, match='unknown class'):
        hook.render('<!-- parameter-table: NoSuchParams -->')


def _layout_section(title: str) -> str:
    page = (DOCS / 'layout.md').read_text(encoding='utf-8')
    return page.split(f'## {title}\n', 1)[1].split('\n## ', 1)[0]


def test_the_layout_page_names_every_module_and_no_other():
    named = re.findall(r'^\| `([\w/]+\.py)` \|', _layout_section('Who owns what'), re.MULTILINE)
    package = ROOT / 'hydraulic_arc'
    # The faces of the package and of its tiers hold no code of their own; a subpackage's
    # (tools/soak) does.
    modules = sorted(str(p.relative_to(package)) for p in package.rglob('*.py')
                     if len(p.relative_to(package).parts) > 1
                     and not (p.name == '__init__.py' and p.parent.parent == package))
    assert len(named) == len(set(named)), 'a module is named twice'
    assert sorted(named) == modules


def test_every_hop_of_the_path_exists():
    """The path of one sample names real functions; a renamed one fails here."""
    hops = re.findall(r'`(hydraulic_arc[\w.]*):([\w.]+)`', _layout_section('The path'))
    assert len(hops) >= 9, hops
    steps = re.findall(r'^(\d+)\. ', _layout_section('The path'), re.MULTILINE)
    assert len(steps) < 10, 'the path of one sample takes ten hops or more'
    for module_name, qualname in hops:
        if module_name.startswith('hydraulic_arc.nodes'):
            pytest.importorskip('rclpy')
        target = importlib.import_module(module_name)
        for part in qualname.split('.'):
            target = getattr(target, part)
        assert callable(target), f'{module_name}:{qualname}'


# -- the generated reference tables ------------------------------------------------------
#: Where each generated table must appear: page -> the markers it carries.
REFERENCE_PAGES = {
    'faults.md': ['fault-table', 'fault-reference'],
    'nodes.md': ['fault-table'],
    'gains.md': ['gains-table'],
    'cli.md': ['verb-table', 'metrics-table', 'verb-flags'],
}


def _page(name: str) -> str:
    return (DOCS / name).read_text(encoding='utf-8')


def _generated_rows(reference) -> set[str]:
    """Every data row of every generated table (header and separator rows left out)."""
    rows = set()
    for build in reference.TABLES.values():
        for line in build().splitlines():
            if line.startswith('| ') and not line.startswith(reference.HEADERS):
                rows.add(line)
    return rows


def hand_written_copies(reference, markdown: str) -> list[str]:
    """Return the lines of a page source that copy a generated table by hand."""
    rows = _generated_rows(reference)
    return [line for line in markdown.splitlines()
            if line.startswith(reference.HEADERS) or line in rows]


def test_reference_pages_carry_their_markers_and_render():
    reference = _reference()
    for page, expected in REFERENCE_PAGES.items():
        source = _page(page)
        assert reference.markers(source) == expected, page
        rendered = reference.render(source)
        assert '<!-- ' + expected[0] not in rendered, page


def test_no_generated_table_is_written_by_hand():
    """A pasted fault, gains, verb or metrics table would drift from the code: fail on it."""
    reference = _reference()
    # The check itself: a page with a fault row written out instead of the marker fails.
    row = next(line for line in reference.fault_table().splitlines()
               if line.startswith('| 512 |'))
    assert hand_written_copies(reference, '# A page\n\n' + row + '\n') == [row]
    header = reference.gains_table().splitlines()[0]
    assert hand_written_copies(reference, header + '\n') == [header]
    for page in DOCS.glob('*.md'):
        copies = hand_written_copies(reference, page.read_text(encoding='utf-8'))
        assert not copies, f'{page.name}: a generated table written by hand: {copies[:3]}'


def test_fault_reference_lists_every_bit_with_its_help():
    from hydraulic_arc.core.safety import FAULT_HELP, Fault

    bits = [f for f in Fault if f]
    assert set(FAULT_HELP) == set(bits), 'every fault bit needs its FAULT_HELP entry'
    for f in bits:
        help_ = FAULT_HELP[f]
        assert help_.cause and help_.check and help_.clears, f.name
    reference = _reference()
    rendered = reference.render(_page('faults.md'))
    for f in bits:
        name = f.name.lower()
        assert f'### {int(f)} `{name}` {{ #{name.replace("_", "-")} }}' in rendered, name
        assert f'| {int(f)} | `{name}` |' in rendered, name
        assert ' '.join(FAULT_HELP[f].cause.split()) in rendered, name
    assert f'| {int(Fault.OVERRUN)} | `overrun` | yes |' in reference.fault_table()
    assert '| 8 | `soft_limit` | no |' in reference.fault_table()


def test_gains_table_is_the_shipped_config():
    reference = _reference()
    table = reference.gains_table()

    def control(name):
        data = yaml.safe_load((ROOT / 'config' / name).read_text(encoding='utf-8'))
        return data['/**']['ros__parameters']['control']
    base = control('controller.yaml')
    rows = {line.split(' | ')[0][2:].strip('`'): line.split(' | ')[1:]
            for line in table.splitlines()[1:] if line.startswith('| `')}
    for column, overlay in enumerate((None, 'controller_1ms.yaml', 'controller_2ms.yaml')):
        values = dict(base, **(control(overlay) if overlay else {}))
        for key, cells in rows.items():
            cell = cells[column].strip(' |*')
            assert cell == f'{values[key]:g}', (overlay, key, cell)
    assert 'ks1' in rows and 'sample_period_s' in rows


def test_verb_tables_are_the_parser():
    import argparse

    from hydraulic_arc.tools.cli import build_parser

    reference = _reference()
    rendered = reference.render(_page('cli.md'))
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert len(sub.choices) >= 10
    for verb, parser in sub.choices.items():
        assert f'| [`{verb}`](#{verb}) |' in rendered, verb
        section = rendered.split(f'### `{verb}` {{ #{verb} }}', 1)[1].split('\n### ', 1)[0]
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ('-h', '--help'):
                    assert f'`{option}' in section, (verb, option)
    assert str(ROOT) not in rendered, 'a machine path in a default'


def test_metrics_table_is_what_tracking_metrics_returns(monkeypatch):
    reference = _reference()
    keys = reference.metric_keys()
    assert 'max_abs_error_after_1s_rad' in keys and 'estimates_final' in keys
    rendered = reference.render(_page('cli.md'))
    for key in keys:
        assert f'| `{key}` |' in rendered, key
    monkeypatch.delitem(reference.METRIC_MEANINGS, 'rms_error_rad')
    with pytest.raises(reference.ReferenceTableError, match='rms_error_rad'):
        reference.metrics_table()


def test_the_manual_is_no_lab_notebook():
    """Pages say what holds now; the history is in git."""
    machine = re.escape(str(ROOT.parent)) + '/'      # where this checkout lies
    banned = re.compile(r'done-when|moonshot|\bissue \d|DESIGN\.md|' + machine + r'|/tmp/|'
                        r'before this change', re.IGNORECASE)
    for page in DOCS.glob('*.md'):
        found = banned.findall(page.read_text(encoding='utf-8'))
        assert not found, f'{page.name}: {found}'
