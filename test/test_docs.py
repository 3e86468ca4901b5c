"""The documentation: a short README whose commands CI runs, and a manual that cannot drift.

The parameter reference (docs/parameters.md) is rendered by the MkDocs hook
docs/hooks/parameters.py from the parameter dataclasses; here the rendered page is compared
with the dataclasses' own tables. ``mkdocs build --strict`` itself (broken links, missing
pages) runs in .ci/run.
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


def _hook():
    spec = importlib.util.spec_from_file_location('parameters_hook',
                                                  DOCS / 'hooks' / 'parameters.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    assert config['hooks'] == ['docs/hooks/parameters.py']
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
