"""MkDocs hook: fill the parameter reference from the parameter dataclasses.

A page marks where a table goes with ``<!-- parameter-table: CLASS [PREFIX] -->``; the build
replaces the marker with :func:`hydraulic_arc.core.safety.markdown_table` of that class's
fields (name, unit, default, range, description: the metadata the ROS descriptors and the
command line use too). So the reference is never written by hand and cannot drift.
``mkdocs.yml`` names this file under ``hooks:``; ``test/test_docs.py`` renders the page with
it and checks the result against the dataclasses.
"""

from __future__ import annotations

import importlib
import pathlib
import re
import sys
from typing import Dict, Tuple

# The manual documents the tree it is built from, not another install of the package.
_ROOT = str(pathlib.Path(__file__).resolve().parents[2])
def _use_this_tree() -> None:
    if sys.path[:1] != [_ROOT]:
        sys.path.insert(0, _ROOT)


_use_this_tree()


def on_config(config):  # noqa: D401 - hook API
    """Import the package from this tree (MkDocs restores sys.path after loading a hook)."""
    _use_this_tree()
    return config

#: The parameter dataclasses a page may name, with the module that defines each. The node
#: options live in the node modules, which import rclpy (installed with the ROS wheels of
#: requirements-ros.txt, or the rig's Jazzy).
CLASSES: Dict[str, str] = {
    'ControllerParams': 'hydraulic_arc.core.params',
    'PlantParams': 'hydraulic_arc.core.params',
    'SensorParams': 'hydraulic_arc.core.params',
    'RealtimeOptions': 'hydraulic_arc.core.params',
    'SafetyParams': 'hydraulic_arc.core.safety',
    'ControllerNodeOptions': 'hydraulic_arc.nodes.controller_node',
    'ActuatorSimOptions': 'hydraulic_arc.nodes.actuator_sim_node',
    'RecorderOptions': 'hydraulic_arc.nodes.recorder_node',
}

MARKER = re.compile(r'^<!-- parameter-table: (?P<cls>\w+)(?: (?P<prefix>[\w.]+))? -->$',
                    re.MULTILINE)


class ParameterTableError(Exception):
    """A marker names no known class, or its class cannot be imported."""


def _load(name: str) -> type:
    if name not in CLASSES:
        raise ParameterTableError(f'parameter-table: unknown class {name!r} '
                                  f'(known: {", ".join(sorted(CLASSES))})')
    try:
        return getattr(importlib.import_module(CLASSES[name]), name)
    except ImportError as err:
        raise ParameterTableError(
            f'parameter-table: cannot import {CLASSES[name]}.{name} ({err}); the node '
            'options need rclpy: pip install -r requirements-ros.txt') from None


def table(name: str, prefix: str = '') -> str:
    """Return the Markdown table of one parameter dataclass."""
    from hydraulic_arc.core.safety import markdown_table, parameter_table

    return markdown_table(parameter_table(_load(name), prefix))


def markers(markdown: str) -> list[Tuple[str, str]]:
    """Return the (class, prefix) of every marker in a page, in order."""
    return [(m['cls'], m['prefix'] or '') for m in MARKER.finditer(markdown)]


def render(markdown: str) -> str:
    """Return the page with every marker replaced by its generated table."""
    return MARKER.sub(lambda m: table(m['cls'], m['prefix'] or ''), markdown)


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 - hook API
    """Fill the parameter tables of a page (MkDocs ``on_page_markdown`` event)."""
    if not MARKER.search(markdown):
        return markdown
    try:
        return render(markdown)
    except ParameterTableError as err:
        from mkdocs.exceptions import PluginError

        raise PluginError(f'{page.file.src_path}: {err}') from None
