"""Tier 1: the viewer layouts in config/viewers are valid and name only real topics/fields.

Every Foxglove/Lichtblick message path and every PlotJuggler curve is resolved against the
message definitions of our topics (rosbags' Jazzy typestore): topic names from
belt_core.topics, the field path walked through the message classes, array indices within the
one-joint layout.
"""

import json
import os
import re
import xml.etree.ElementTree as ET

from belt_core import topics
import pytest
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

HERE = os.path.dirname(os.path.abspath(__file__))
VIEWERS = os.path.normpath(os.path.join(HERE, '..', '..', 'config', 'viewers'))
TS = get_typestore(Stores.ROS2_JAZZY)
TOPIC_TYPES = {
    '/' + topics.JOINT_STATE: 'sensor_msgs/msg/JointState',
    topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    '/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
}
for _c in topics.CONTROLLERS:
    TOPIC_TYPES['/' + topics.torque_cmd(_c)] = 'geometry_msgs/msg/WrenchStamped'
    TOPIC_TYPES['/' + topics.controller_status(_c)] = 'std_msgs/msg/String'
JOINT_ARRAYS = ('position', 'velocity', 'effort')  # one entry each: index 0 only


def resolve(msgtype, fields):
    """Walk ``fields`` (names with optional [i]) through msgtype; return the leaf type."""
    cur = msgtype
    for f in fields:
        m = re.fullmatch(r'(\w+)(?:\[(\d+)\])?', f)
        assert m, f'bad path element {f!r}'
        name, index = m.group(1), m.group(2)
        fdefs = dict(TS.fielddefs[cur][1])
        assert name in fdefs, f'{cur} has no field {name!r} (fields: {sorted(fdefs)})'
        kind, sub = fdefs[name]
        if index is not None:
            one_joint = name in JOINT_ARRAYS and index == '0'
            assert cur != 'sensor_msgs/msg/JointState' or one_joint, f
            assert kind.name in ('SEQUENCE', 'ARRAY'), f'{cur}.{name} is not an array'
            kind, sub = sub[0]
        if kind.name == 'NAME':
            cur = sub
        elif kind.name == 'BASE':
            cur = sub[0]
        else:
            cur = kind.name
    return cur


def split_topic(path):
    """'/belt/mpc/torque_cmd.wrench.torque.z' -> ('/belt/mpc/torque_cmd', [...])."""
    topic, _, rest = path.partition('.')
    return topic, [p for p in rest.split('.') if p]


def test_foxglove_layout():
    path = os.path.join(VIEWERS, 'belt_foxglove_layout.json')
    with open(path) as f:
        doc = json.load(f)
    assert {'configById', 'layout', 'globalVariables', 'userNodes'} <= set(doc)
    ids = set(doc['configById'])

    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node['first']) + leaves(node['second'])
    assert sorted(leaves(doc['layout'])) == sorted(ids)  # every panel placed once
    paths = []
    for pid, cfg in doc['configById'].items():
        if pid.startswith('Plot!'):
            paths += [p['value'] for p in cfg['paths']]
            assert all(p['timestampMethod'] in ('headerStamp', 'receiveTime')
                       for p in cfg['paths'])
        elif 'topicPath' in cfg:
            paths.append(cfg['topicPath'])
        elif 'topicToRender' in cfg:
            paths.append(cfg['topicToRender'])
    seen = set()
    for p in paths:
        topic, fields = split_topic(p)
        assert topic in TOPIC_TYPES, f'{p}: unknown topic {topic}'
        leaf = resolve(TOPIC_TYPES[topic], fields)
        if fields and any('Plot' in k for k in ids):
            assert leaf in TS.types or leaf in ('float64', 'string', 'float32'), (p, leaf)
        seen.add(topic)
    for needed in ('/belt/joint_state', '/belt/mpc/torque_cmd', '/belt/smc/torque_cmd',
                   '/diagnostics'):
        assert needed in seen, needed
    plotted = {p['value'] for c in doc['configById'].values() for p in c.get('paths', [])}
    assert {'/belt/joint_state.position[0]', '/belt/joint_state.velocity[0]',
            '/belt/joint_state.effort[0]'} <= plotted


def pj_resolve(name):
    """PlotJuggler series name -> checked (topic, fields)."""
    for topic in sorted(TOPIC_TYPES, key=len, reverse=True):
        if name.startswith(topic + '/'):
            rest = name[len(topic) + 1:].split('/')
            if TOPIC_TYPES[topic] == 'sensor_msgs/msg/JointState':
                # PlotJuggler's JointState parser: /topic/<joint name>/<position|velocity|effort>
                assert len(rest) == 2 and rest[0] == topics.JOINT_NAME, name
                assert rest[1] in JOINT_ARRAYS, name
                return topic, [f'{rest[1]}[0]']
            resolve(TOPIC_TYPES[topic], rest)
            return topic, rest
    raise AssertionError(f'{name}: no known topic')


def test_plotjuggler_layout():
    path = os.path.join(VIEWERS, 'belt_plotjuggler_layout.xml')
    root = ET.parse(path).getroot()
    assert root.tag == 'root'
    curves = [c.get('name') for c in root.iter('curve')]
    assert len(curves) == 5
    seen = {pj_resolve(c)[0] for c in curves}
    assert seen == {'/belt/joint_state', '/belt/mpc/torque_cmd', '/belt/smc/torque_cmd'}
    for split in root.iter('DockSplitter'):
        sizes = [float(s) for s in split.get('sizes').split(';')]
        assert len(sizes) == int(split.get('count')) and sum(sizes) == pytest.approx(1.0)


def test_resolver_rejects_unknown_fields():
    with pytest.raises(AssertionError, match='no field'):
        resolve('geometry_msgs/msg/WrenchStamped', ['wrench', 'torque', 'w'])
    with pytest.raises(AssertionError):
        pj_resolve('/belt/joint_state/other_joint/position')
