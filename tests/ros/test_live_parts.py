"""Tier 2 (rclpy imported, no DDS peer): belt_live's pure parts: parameter names and values,
the SDK log sorting, --help."""

import logging

from belt_live import forward
from belt_live import sdk_events
from belt_live.live_node import _srv_parts
from belt_live.live_node import decimated_topic
from belt_live.live_node import SPECS
from belt_live.live_node import usage
import pytest
from rcl_interfaces.msg import ParameterType as T

pytestmark = pytest.mark.ros


def test_names_split_at_the_first_dot():
    assert forward.split_name('belt_plant.active_controller') == (
        'belt_plant', 'active_controller')
    assert forward.split_name('/belt_mpc.physical.k_s') == ('belt_mpc', 'physical.k_s')
    for bad in ('active_controller', '.x', 'belt_plant.', ''):
        with pytest.raises(forward.ForwardError, match='<node>.<parameter>'):
            forward.split_name(bad)


@pytest.mark.parametrize('value,current,want_type,field,want', [
    (True, T.PARAMETER_BOOL, T.PARAMETER_BOOL, 'bool_value', True),
    (2, T.PARAMETER_DOUBLE, T.PARAMETER_DOUBLE, 'double_value', 2.0),  # JSON's 2 for 2.0
    (2, T.PARAMETER_INTEGER, T.PARAMETER_INTEGER, 'integer_value', 2),
    (2, T.PARAMETER_STRING, T.PARAMETER_INTEGER, 'integer_value', 2),  # the node refuses it
    (0.5, T.PARAMETER_DOUBLE, T.PARAMETER_DOUBLE, 'double_value', 0.5),
    ('smc', T.PARAMETER_STRING, T.PARAMETER_STRING, 'string_value', 'smc'),
    ([1, 2], T.PARAMETER_DOUBLE_ARRAY, T.PARAMETER_DOUBLE_ARRAY, 'double_array_value',
     [1.0, 2.0]),
    ([1, 2], T.PARAMETER_INTEGER_ARRAY, T.PARAMETER_INTEGER_ARRAY, 'integer_array_value',
     [1, 2]),
    (['a'], T.PARAMETER_STRING_ARRAY, T.PARAMETER_STRING_ARRAY, 'string_array_value', ['a']),
])
def test_values_are_forwarded_as_sent_but_whole_doubles(value, current, want_type, field,
                                                        want):
    v = forward.ros_value(value, current)
    assert v.type == want_type
    got = getattr(v, field)
    assert (list(got) if not isinstance(got, (bool, int, float, str)) else got) == want


def test_values_that_are_no_ros_parameter_are_refused():
    with pytest.raises(forward.ForwardError, match='mixed'):
        forward.ros_value([1, 'a'], None)
    with pytest.raises(forward.ForwardError, match='dict'):
        forward.ros_value({'a': 1}, None)


@pytest.mark.parametrize('name,level,text,key', [
    ('foxglove.websocket.server', logging.INFO, 'Registered client 127.0.0.1:5', 'connections'),
    ('foxglove.websocket.server', logging.INFO, 'Unregistered client 127.0.0.1:5',
     'disconnections'),
    ('foxglove.websocket.server', logging.ERROR, 'Dropping client 127.0.0.1:5: handshake failed',
     'handshakes_refused'),
    ('foxglove.websocket.connected_client', logging.ERROR,
     'Invalid message from 127.0.0.1:5: unknown variant', 'malformed_messages'),
    ('foxglove.websocket.connected_client.poller', logging.ERROR,
     'Error receiving from client 127.0.0.1:5: WebSocket protocol error', 'protocol_errors'),
    ('foxglove.websocket.connected_client.send_lossy', logging.INFO,
     'outbox for client 127.0.0.1:5 full', 'outbox_full'),
    ('foxglove.websocket.server', logging.WARNING, 'something new', 'sdk_other'),
    ('foxglove.websocket.server', logging.INFO, 'Started server on 127.0.0.1:8765', None),
])
def test_sdk_records_sorted(name, level, text, key):
    assert sdk_events.classify(name, level, text) == key


def test_sdk_events_count_every_record_and_forward_the_warnings():
    said = []
    h = sdk_events.SdkEvents(lambda key, level, text: said.append((key, level, text)))
    log = logging.getLogger('belt_live_test.foxglove.websocket.server')
    for _ in range(3):
        h.emit(log.makeRecord('foxglove.websocket.server', logging.ERROR, __file__, 1,
                              'Dropping client %s: handshake failed', ('1.2.3.4:5',), None))
    h.emit(log.makeRecord('foxglove.websocket.server', logging.INFO, __file__, 1,
                          'Registered client 1.2.3.4:6', (), None))
    counts = h.snapshot()
    assert counts['handshakes_refused'] == 3 and counts['connections'] == 1
    assert [k for k, _, _ in said] == ['sdk:handshakes_refused'] * 3  # the log throttles
    assert 'Dropping client 1.2.3.4:5' in said[0][2]


def test_decimated_names_and_the_trigger_schema():
    assert decimated_topic('/belt/joint_state', 10) == '/belt/joint_state/decimated_10'
    req, res = _srv_parts('std_srvs/srv/Trigger')
    assert req.strip() == ''
    assert 'bool success' in res and 'string message' in res


def test_help_names_units_and_the_risk():
    text = usage()
    assert text.startswith('usage: belt_live')
    for s in SPECS:
        assert s.name in text
    assert 'no authentication' in text and '(s)' in text and '(count)' in text
