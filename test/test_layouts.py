"""The Foxglove and PlotJuggler layouts of config/ name only what the package records.

A layout that names a topic or field the bag lacks shows an empty panel without an error, so
each signal is resolved here against a bag the package writes (a short simulated run, the
same messages a lock-step run through the nodes records) or, for the topics only the
recorder node adds (``valve_enable``), against the recorded type's message definition. No
ROS needed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
import xml.etree.ElementTree as ET

import pytest

from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.core.axis import STATE_NAMES
from hydraulic_arc.core.errors import BagError
from hydraulic_arc.core.setup_config import load_setup
from hydraulic_arc.core.simulation import simulate

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config'
FOXGLOVE = CONFIG / 'hydraulic_arc.foxglove.json'
PLOTJUGGLER = CONFIG / 'hydraulic_arc.plotjuggler.xml'
JOINT_STATE = 'sensor_msgs/msg/JointState'
PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'}


def recorded_types() -> dict[str, str]:
    """Return ``{topic: type}`` of everything the package records (root namespace)."""
    types = {rb.resolve_topic(topic): msg_type for topic, msg_type in recording.SAMPLE_TOPICS}
    for entry in recording.RECORDER_TOPICS:
        topic, _, msg_type = entry.partition(':')
        types.setdefault(rb.resolve_topic(topic), msg_type or rb.TOPIC_TYPES[topic])
    return types


def msg_fields(msg_type: str) -> dict[str, str] | None:
    """Return ``{field: type}`` of a message type's own fields (``float64[]`` for an array).

    The definitions come from the installed ROS messages, else the package's vendored copies;
    ``std_msgs/Bool`` (``valve_enable``, recorder only) has no vendored copy: without ROS
    messages installed this returns None and its signals go unchecked on that machine.
    """
    try:
        text = rb.message_definition(msg_type)
    except BagError:
        return None
    fields = {}
    for line in text.split('\n' + '=' * 80)[0].splitlines():
        match = re.match(r'^([\w/]+)(\[\d*\])?\s+(\w+)$', line.split('#')[0].strip())
        if match:  # constants (NAME=value) do not match
            field_type, array, name = match.groups()
            if field_type not in PRIMITIVES and '/' not in field_type:
                field_type = f'{msg_type.split("/")[0]}/{field_type}'
            fields[name] = field_type + ('[]' if array else '')
    return fields


def plotjuggler_series(topic: str, msg_type: str, first_message) -> set[str]:
    """Return the series PlotJuggler's ROS 2 parsers make of a topic.

    JointState has a parser of its own (plotjuggler-ros-plugins ``jointstates_msg.h``):
    ``<topic>/<name[i]>/position`` (and velocity, effort) where that array is as long as
    ``name``; every other type is flattened field by field, ``<topic>/a/b``.
    """
    if msg_type == JOINT_STATE and first_message is not None:
        series = {f'{topic}/header/stamp'}
        for array in ('position', 'velocity', 'effort'):
            values = getattr(first_message, array)
            if len(values) == len(first_message.name):
                series |= {f'{topic}/{name}/{array}' for name in first_message.name}
        return series

    def flatten(prefix: str, of_type: str) -> set[str]:
        out = set()
        for name, field_type in (msg_fields(of_type) or {}).items():
            if field_type.endswith('[]'):
                continue  # arrays become name.0, name.1, ...: none is plotted here
            if field_type in PRIMITIVES:
                out.add(f'{prefix}/{name}')
            else:
                out |= flatten(f'{prefix}/{name}', field_type)
        return out
    return flatten(topic, msg_type)


@pytest.fixture(scope='module')
def bag_messages(tmp_path_factory):
    """Return ``{topic: first message}`` of a short simulated ARC(v) run written as a bag."""
    setup = load_setup('sine_dist', 'arcv')
    setup = dataclasses.replace(setup, scenario=setup.scenario.replace(duration_s=0.05))
    result = simulate(setup.scenario, setup.controller, setup.plant, setup.sensor, 'sine_dist')
    path = tmp_path_factory.mktemp('layouts') / 'run.mcap'
    recording.write_simulation_bag(path, result, setup)
    first = {}
    for topic, _, msg in rb.read_bag(path):
        first.setdefault(topic, msg)
    return first


def foxglove_signals() -> list[tuple[str, str, str]]:
    """Return (panel, message path, label) of every plotted signal of the Foxglove layout."""
    layout = json.loads(FOXGLOVE.read_text(encoding='utf-8'))
    return [(panel, path['value'], path['label'])
            for panel, config in layout['configById'].items()
            for path in config.get('paths', [])]


def plotjuggler_curves() -> list[str]:
    root = ET.parse(PLOTJUGGLER).getroot()
    return [curve.get('name') for curve in root.iter('curve')]


def test_foxglove_layout_is_one_tree_of_its_panels():
    layout = json.loads(FOXGLOVE.read_text(encoding='utf-8'))
    leaves = []

    def walk(node):
        if isinstance(node, str):
            leaves.append(node)
            return
        assert node['direction'] in ('row', 'column'), node
        assert 0 < node['splitPercentage'] < 100, node
        walk(node['first'])
        walk(node['second'])
    walk(layout['layout'])
    assert sorted(leaves) == sorted(layout['configById']), 'every panel placed exactly once'
    kinds = {panel.split('!')[0] for panel in leaves}
    assert {'Plot', 'StateTransitions', 'DiagnosticSummary'} <= kinds
    diagnostics = [c for p, c in layout['configById'].items() if p.startswith('Diagnostic')]
    assert [c['topicToRender'] for c in diagnostics] == ['/diagnostics']
    assert '/diagnostics' in recorded_types()


def test_foxglove_paths_resolve_in_a_recorded_bag(bag_messages):
    types = recorded_types()
    signals = foxglove_signals()
    assert len(signals) >= 14, signals
    for panel, path, label in signals:
        match = re.fullmatch(r'(/[\w/]+)\.(\w+)(?:\[(\d+)\])?', path)
        assert match, f'{panel}: not a message path: {path}'
        topic, field, index = match[1], match[2], match[3]
        assert topic in types, f'{panel}: {topic} is not recorded'
        fields = msg_fields(types[topic])
        if fields is None:
            assert topic == '/valve_enable', f'{panel}: no definition of {types[topic]}'
            continue
        assert field in fields, f'{panel}: {types[topic]} has no {field}'
        assert fields[field].endswith('[]') == (index is not None), f'{panel}: {path}'
        if topic == '/controller_state':
            # The label is the name[] entry the index points at: a shifted index would plot
            # another internal under this name.
            assert STATE_NAMES[int(index)] == label, f'{panel}: {path} is not {label}'
        if topic not in bag_messages:  # only the recorder node records it
            assert topic == '/valve_enable', f'{panel}: {topic} missing from a simulated bag'
            continue
        value = getattr(bag_messages[topic], field)
        if index is not None:
            value = value[int(index)]
        assert isinstance(value, float) and math.isfinite(value), f'{panel}: {path} = {value!r}'


def test_plotjuggler_curves_are_series_of_a_recorded_bag(bag_messages):
    types = recorded_types()
    series = set()
    for topic, msg_type in types.items():
        series |= plotjuggler_series(topic, msg_type, bag_messages.get(topic))
    curves = plotjuggler_curves()
    assert len(curves) >= 14, curves
    unchecked = {t for t, m in types.items() if msg_fields(m) is None}
    missing = [curve for curve in curves
               if curve not in series and curve.rpartition('/')[0] not in unchecked]
    assert not missing, f'no such PlotJuggler series in our bags: {missing}'
    # The controller_state series come from the bag's own name[], the package's names.
    assert {f'/controller_state/{n}/position' for n in STATE_NAMES} <= series


def test_plotjuggler_layout_is_well_formed():
    root = ET.parse(PLOTJUGGLER).getroot()
    assert root.tag == 'root'
    (widget,) = root.findall('tabbed_widget')
    assert widget.get('parent') == 'main_window'
    for splitter in root.iter('DockSplitter'):
        children = [c for c in splitter if c.tag in ('DockSplitter', 'DockArea')]
        assert int(splitter.get('count')) == len(children)
        sizes = [float(s) for s in splitter.get('sizes').split(';')]
        assert len(sizes) == len(children) and math.isclose(sum(sizes), 1.0, abs_tol=1e-6)
        assert splitter.get('orientation') in ('-', '|')
    for plot in root.iter('plot'):
        assert plot.get('mode') == 'TimeSeries'
        assert plot.get('style') in ('Lines', 'Dots', 'LinesAndDots', 'Sticks', 'Steps')


def test_both_layouts_show_the_same_signals():
    """One run, two tools: the same topic and field in each (the names differ by tool)."""
    def fox(path):
        topic, _, rest = path.partition('.')
        match = re.fullmatch(r'(\w+)(?:\[(\d+)\])?', rest)
        return (topic, match[1]) if match[2] is None else (topic, STATE_NAMES[int(match[2])]
                                                           if topic == '/controller_state'
                                                           else match[1])

    def pj(curve):
        parts = curve.rsplit('/', 2)
        if parts[0] in ('/controller_state',):
            return parts[0], parts[1]
        if parts[0] == '/angle':
            return '/angle', parts[2]
        topic, _, field = curve.rpartition('/')
        return topic, field

    assert {fox(p) for _, p, _ in foxglove_signals()} == {pj(c) for c in plotjuggler_curves()}
