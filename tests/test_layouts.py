"""The viewer layouts installed in share/rwbike_bringup/layouts (rwbike_bringup.layouts)."""

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rwbike_bag.reader import read_messages
from rwbike_bringup import layouts
from rwbike_msgs_py import contract

REFERENCE_BAG = Path(__file__).resolve().parent.parent / 'bags' / 'reference' / 'lqr-ideal-1deg'
#: Panel types of Foxglove / Lichtblick the layout uses (their ``panelType`` names).
FOXGLOVE_PANELS = {'Plot', 'StateTransitions', 'DiagnosticSummary', 'DiagnosticStatusPanel',
                   'Parameters', 'RawMessages'}
MUST_SHOW = {'/' + contract.TRUE_STATE_TOPIC, '/' + contract.VOLTAGE_TOPIC}
# '/topic.field[i]' and nothing more: paths that can be evaluated on a recorded message.
SIMPLE_PATH = re.compile(r'^(/[\w/]+)\.(\w+)(?:\[(\d+)\])?$')


@pytest.fixture(scope='module')
def foxglove():
    return json.loads(layouts.layout_path('foxglove').read_text(encoding='utf-8'))


@pytest.fixture(scope='module')
def plotjuggler():
    return ET.parse(layouts.layout_path('plotjuggler')).getroot()


def leaves(node):
    """Panel ids of a Foxglove layout tree."""
    if isinstance(node, str):
        return [node]
    assert node['direction'] in ('row', 'column'), node
    assert 0 < node.get('splitPercentage', 50) < 100, node
    return leaves(node['first']) + leaves(node['second'])


def plotjuggler_topics(root):
    names, custom = layouts.plotjuggler_series(root)
    topics = layouts.contract_topics()
    owners = {n: layouts.topic_of_series(n, topics) for n in names - custom}
    return owners, custom


# --- both name the contract's topics -------------------------------------------------------

def test_the_foxglove_layout_names_the_state_and_the_command_and_only_contract_topics(
        foxglove):
    topics = layouts.foxglove_topics(foxglove)
    assert MUST_SHOW <= topics
    assert topics <= layouts.contract_topics(), topics - layouts.contract_topics()


def test_the_plotjuggler_layout_names_the_state_and_the_command_and_only_contract_topics(
        plotjuggler):
    owners, _ = plotjuggler_topics(plotjuggler)
    unknown = sorted(n for n, t in owners.items() if t is None)
    assert not unknown, f'series of topics outside the contract: {unknown}'
    assert MUST_SHOW <= set(owners.values())


@pytest.mark.parametrize('path, topic', [
    ('/state/true.position[0]', '/state/true'),
    ('/diagnostics.status[:]{name=="x"}.values[:]{key=="y"}.value', '/diagnostics'),
    ('/parameter_events{node=="/controller"}', '/parameter_events'),
])
def test_the_topic_of_a_message_path_is_found(path, topic):
    layout = {'configById': {'Plot!a': {'paths': [{'value': path}, {'value': '12'}]}}}
    assert layouts.foxglove_topics(layout) == {topic}


@pytest.mark.parametrize('layout, message', [
    ({}, 'needs a "configById"'),
    ({'configById': {'Plot!a': {'paths': [{'value': 'state/true.x'}]}}},
     "'state/true.x' does not start with a topic"),
])
def test_a_malformed_foxglove_layout_is_refused(layout, message):
    with pytest.raises(ValueError, match=message):
        layouts.foxglove_topics(layout)


# --- the formats the viewers read -------------------------------------------------------------

def test_the_foxglove_layout_is_a_complete_panel_tree(foxglove):
    assert set(foxglove) >= {'configById', 'layout', 'globalVariables', 'userNodes',
                             'playbackConfig'}
    ids = leaves(foxglove['layout'])
    assert sorted(ids) == sorted(foxglove['configById']), 'every panel placed exactly once'
    assert {i.split('!')[0] for i in ids} <= FOXGLOVE_PANELS
    for panel_id, config in foxglove['configById'].items():
        for path in config.get('paths', []):
            assert path['timestampMethod'] in ('receiveTime', 'headerStamp'), panel_id
            assert isinstance(path['value'], str) and path['value'], panel_id
        if panel_id.startswith('Plot!'):
            assert config['xAxisVal'] == 'timestamp' and config['paths'], panel_id


def test_the_plotjuggler_layout_is_a_complete_dock_tree(plotjuggler):
    assert plotjuggler.tag == 'root'
    (tabs,) = plotjuggler.findall('tabbed_widget')
    assert tabs.get('parent') == 'main_window' and tabs.findall('Tab')
    for splitter in plotjuggler.iter('DockSplitter'):
        children = [c for c in splitter if c.tag in ('DockSplitter', 'DockArea')]
        sizes = [float(s) for s in splitter.get('sizes').split(';')]
        assert int(splitter.get('count')) == len(children) == len(sizes)
        assert splitter.get('orientation') in ('-', '|')
        assert sum(sizes) == pytest.approx(1.0, abs=0.01)
    names, custom = layouts.plotjuggler_series(plotjuggler)
    for area in plotjuggler.iter('DockArea'):
        (plot,) = area.findall('plot')
        assert plot.get('mode') == 'TimeSeries' and plot.findall('curve'), area.get('name')
    used = {c.get('name') for c in plotjuggler.iter('curve')}
    assert custom <= used and all(s.find('function').text for s in plotjuggler.iter('snippet'))


# --- the paths read what the messages hold ----------------------------------------------------

def first_messages():
    seen = {}
    for m in read_messages(REFERENCE_BAG, decode=True):
        seen.setdefault(m.topic, m.message)
    return seen


def test_foxglove_paths_read_numbers_of_the_right_joints_from_a_recorded_run(foxglove):
    messages = first_messages()
    checked = 0
    for config in foxglove['configById'].values():
        for path in config.get('paths', []):
            match = SIMPLE_PATH.match(path['value'])
            if match is None or match.group(1) not in messages:
                continue
            topic, field, index = match.groups()
            msg = messages[topic]
            value = getattr(msg, field)
            if index is not None:
                value = value[int(index)]
                joint = msg.name[int(index)]
                # The label says which joint: tilt for the tilt joint, wheel for the wheel's.
                assert ('tilt' in path['label']) == (joint == contract.TILT_JOINT), path
            assert isinstance(float(value), float)
            checked += 1
    assert checked >= 5


def test_plotjuggler_joint_curves_name_the_joints_the_nodes_publish(plotjuggler):
    owners, _ = plotjuggler_topics(plotjuggler)
    joints = {'/' + contract.TRUE_STATE_TOPIC: set(contract.STATE_JOINTS),
              '/' + contract.ESTIMATE_TOPIC: set(contract.STATE_JOINTS),
              '/' + contract.WHEEL_TOPIC: {contract.WHEEL_JOINT}}
    for name, topic in owners.items():
        if topic in joints:
            joint, field = name[len(topic) + 1:].split('/')
            assert joint in joints[topic] and field in ('position', 'velocity'), name


def test_the_controller_keys_are_the_contracts(foxglove):
    text = json.dumps(foxglove)
    for key in (contract.DIAG_KEY_STRATEGY, contract.DIAG_KEY_FAULT):
        assert f'{{key==\\"{key}\\"}}' in text


# --- a namespaced graph ------------------------------------------------------------------------

@pytest.mark.parametrize('namespace', ['/bike1', '/lab/bike_2'])
def test_a_namespaced_layout_reads_the_namespaced_topics(namespace, foxglove, plotjuggler):
    global_topics = (contract.DIAGNOSTICS_TOPIC, contract.PARAMETER_EVENTS_TOPIC,
                     contract.CLOCK_TOPIC)
    fox = json.loads(layouts.namespaced(json.dumps(foxglove), namespace))
    moved = {t if t in global_topics else namespace + t for t in layouts.foxglove_topics(foxglove)}
    assert layouts.foxglove_topics(fox) == moved
    assert fox['configById']['DiagnosticStatusPanel!controller']['selectedHardwareId'] == \
        f'{namespace}/{contract.CONTROLLER_NODE}'
    assert f'node==\\"{namespace}/controller\\"' in json.dumps(fox)

    pj = ET.fromstring(layouts.namespaced(ET.tostring(plotjuggler, encoding='unicode'),
                                          namespace))
    names, custom = layouts.plotjuggler_series(pj)
    for name in names - custom:
        if name.startswith(contract.DIAGNOSTICS_TOPIC + '//'):   # the controller's, by FQN
            assert name.startswith(f'{contract.DIAGNOSTICS_TOPIC}/{namespace}/controller/')
        elif not name.startswith(contract.DIAGNOSTICS_TOPIC + '/'):
            assert name.startswith(namespace + '/'), name


@pytest.mark.parametrize('namespace', ['bike1', '/bike1/', '/1bike', '', '/bi ke', None])
def test_a_bad_namespace_is_refused_with_what_is_allowed(namespace):
    with pytest.raises(ValueError, match='namespace must be absolute, like /bike1'):
        layouts.namespaced('{}', namespace)


def test_rwbike_layout_prints_writes_and_moves_the_layouts(tmp_path):
    def rwbike(*argv):
        return subprocess.run([sys.executable, '-m', 'rwbike_bringup.cli', 'layout', *argv],
                              capture_output=True, text=True, timeout=60)
    printed = rwbike('foxglove')
    assert printed.returncode == 0
    assert printed.stdout == layouts.layout_path('foxglove').read_text(encoding='utf-8')
    target = tmp_path / 'bike1.xml'
    wrote = rwbike('plotjuggler', '--namespace', '/bike1', '-o', str(target))
    assert wrote.returncode == 0 and 'written to' in wrote.stdout
    assert '/bike1/state/true/tilt_joint/position' in target.read_text(encoding='utf-8')
    again = rwbike('plotjuggler', '-o', str(target))
    assert again.returncode == 2 and 'exists; pass --force' in again.stderr
    assert rwbike('plotjuggler', '-o', str(target), '--force').returncode == 0
    bad = rwbike('foxglove', '--namespace', 'bike1')
    assert bad.returncode == 2 and "got 'bike1'" in bad.stderr.strip().splitlines()[-1]
