"""Tier 3: belt_live serving a running graph (separate processes, real DDS, real WebSockets).

The Python side of issue 25: what a viewer sees is the CDR that DDS carried, byte for byte;
parameters and the reset service go through the nodes' own services; hostile clients (wrong
subprotocol, garbage, malformed and unmasked frames, a client that subscribes to everything and
never reads, a burst of connections) are refused or dropped and counted, and the server and the
graph go on. The client here is a WebSocket on a bare socket (tests/live_client/rawws.py): a
library client would not send these frames. Foxglove's own client is in test_live_client.py.
"""

import json
import os
import re
import socket
import struct
import sys
import threading

from belt_verify.probe import Probe
from belt_core import topics
import harness
import pytest
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), 'live_client'))
from rawws import channels_of  # noqa: E402
from rawws import messages  # noqa: E402
from rawws import RawWS  # noqa: E402
from rawws import subscribe  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

CONFIG = os.path.join(harness.REPO, 'config', 'paper.yaml')
LIVE_STATUS = 'belt_live: server'
OP_SERVICE_RESPONSE = 3  # server binary opcode (ws-protocol spec)
OP_SERVICE_REQUEST = 2  # client binary opcode


class Graph:
    """belt_plant, belt_mpc, belt_smc and belt_live on a domain of their own, and a probe."""

    def __init__(self, tmp):
        self.domain = harness.next_domain_id(keep=True)  # the module's tests share it
        env = harness.ros_environ(self.domain, tmp / 'roslog')
        self.procs = harness.ProcGroup(env, tmp / 'proc')
        self.children = [self.procs.start([exe, '--ros-args', '--params-file', CONFIG])
                         for exe in harness.GRAPH_EXES]
        self.live = self.procs.start(['belt_live', '--ros-args', '-p', 'port:=0',
                                      '-p', 'diagnostics_period:=0.5'])
        self.probe = Probe(domain_id=self.domain)
        self.probe.wait_graph(self.children + [self.live], timeout=60.0)
        match = harness.wait_for(
            lambda: re.search(r'serving \d+ topics on ws://([\d.]+):(\d+)', self.live.tail(50)),
            30.0, what='belt_live to log its url')
        self.host, self.port = match.group(1), int(match.group(2))

    def client(self, **kw):
        c = RawWS(self.host, self.port, **kw)
        assert c.accepted, c.status_line
        return c

    def live_values(self, timeout=10.0):
        """belt_live's newest /diagnostics values (waits for the next report)."""
        if not self.live.alive():
            raise AssertionError(f'belt_live exited ({self.live.popen.returncode}):\n'
                                 f'{self.live.tail(40)}')
        before = len(self.probe.diag_log)
        self.probe.spin_until(
            lambda: any(e[1] == LIVE_STATUS for e in self.probe.diag_log[before:]), timeout,
            'a belt_live diagnostics report')
        return self.probe.diag[LIVE_STATUS][2]

    def close(self):
        self.probe.close()
        try:
            return self.procs.stop_all()
        finally:
            harness.release_domain(self.domain)


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    g = Graph(tmp_path_factory.mktemp('live'))
    yield g
    codes = g.close()
    assert codes.get('belt_live') == 0, g.live.tail(30)
    _, err = g.live.output()
    assert 'Traceback' not in err, err[-3000:]


def test_subprotocols_foxglove_sdk_v1_only(graph):
    """The SDK server speaks foxglove.sdk.v1; a client offering only the older
    foxglove.websocket.v1 (ws-protocol 0.8.0's default, older Lichtblick) is refused, and one
    that offers both gets foxglove.sdk.v1."""
    before = int(graph.live_values()['handshakes_refused_total'])
    old = RawWS(graph.host, graph.port, protocols=('foxglove.websocket.v1',))
    assert old.status_line.split()[1] == '400', old.status_line
    old.close()
    both = RawWS(graph.host, graph.port,
                 protocols=('foxglove.websocket.v1', 'foxglove.sdk.v1'))
    assert both.accepted and both.protocol == 'foxglove.sdk.v1', both.status_line
    both.close()
    harness.wait_for(lambda: int(graph.live_values()['handshakes_refused_total']) > before,
                     20.0, what='the refused handshake counted')


def test_live_listens_on_loopback_only(graph):
    """belt_live's one TCP listener is bound to 127.0.0.1 (docs/security.md)."""
    listening = []
    for table in ('/proc/net/tcp', '/proc/net/tcp6'):
        if not os.path.exists(table):
            continue
        with open(table) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, port = local.rsplit(':', 1)
                if state == '0A' and int(port, 16) == graph.port:  # 0A: LISTEN
                    listening.append(addr)
    assert listening == ['0100007F'], listening  # 127.0.0.1, little-endian hex


def stamp_ns(payload):
    """The header stamp of a serialized JointState, ns."""
    stamp = deserialize_message(bytes(payload), JointState).header.stamp
    return stamp.sec * 10 ** 9 + stamp.nanosec


def test_cdr_passed_through_unchanged(graph):
    """Every joint-state payload a client gets is a CDR message DDS delivered, byte for byte
    (nothing deserialized and re-serialized): the test's own raw subscriber saw the same bytes."""
    wire = {}
    qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)

    newest = [0]  # the stamp of the newest state the raw subscriber got, ns

    def on_raw(data):
        wire[bytes(data[4:12])] = bytes(data)  # keyed by the header stamp
        newest[0] = max(newest[0], stamp_ns(data))
    sub = graph.probe.node.create_subscription(JointState, '/' + topics.JOINT_STATE, on_raw,
                                               qos, raw=True)
    try:
        # Created is not yet matched: on a loaded machine (the two platforms' suites side by
        # side) the subscriber matched the plant's writer after the client's 200 messages, and
        # held none of them. The client starts once the subscriber receives.
        graph.probe.spin_until(lambda: len(wire) > 10, 30.0, 'the raw subscriber receiving')
        c = graph.client()
        chans = channels_of(c)
        assert chans['/belt/joint_state']['encoding'] == 'cdr'
        assert chans['/belt/joint_state']['schemaEncoding'] == 'ros2msg'
        assert chans['/belt/joint_state']['schemaName'] == 'sensor_msgs/msg/JointState'
        subscribe(c, chans, ['/belt/joint_state'])
        got = messages(c, 200)
        c.close()
        # Until the subscriber is past the client's last state (its 5,000-sample history holds
        # 5 s of states: the client's 200 take well under that).
        last = max(stamp_ns(p) for _, _, p in got)
        graph.probe.spin_until(lambda: newest[0] >= last, 30.0,
                               "the raw subscriber reaching the client's last state")
        # The plant's writer keeps its newest sample only (KEEP_LAST 1), so on a loaded machine
        # either subscriber may miss a state the other got (the raw one missed 94 of the
        # client's 200 beside two busy loops). DDS never alters a sample, nor may belt_live:
        # every state both have is the same bytes.
        both = [p for _, _, p in got if bytes(p[4:12]) in wire]
        assert len(both) >= 20, f"only {len(both)} of the client's {len(got)} states seen raw"
        differ = [p for p in both if wire[bytes(p[4:12])] != p]
        assert not differ, f'{len(differ)} of {len(both)} payloads differ'
        msg = deserialize_message(got[-1][2], JointState)
        assert msg.name == [topics.JOINT_NAME]
    finally:
        graph.probe.node.destroy_subscription(sub)


def test_decimated_channel_is_every_nth(graph):
    """/belt/joint_state/decimated_10 carries every 10th state: 1 ms apart at the plant's
    1 kHz, so consecutive decimated stamps are 10 ms apart (+- a lost best-effort sample)."""
    c = graph.client()
    chans = channels_of(c)
    subscribe(c, chans, ['/belt/joint_state/decimated_10'])
    got = messages(c, 30)
    c.close()
    stamps = [deserialize_message(p, JointState).header.stamp for _, _, p in got]
    ns = [s.sec * 10 ** 9 + s.nanosec for s in stamps]
    steps = sorted(b - a for a, b in zip(ns, ns[1:]))
    # The median step is 10 plant periods (1 ms each: config/paper.yaml's plant rate).
    assert steps[len(steps) // 2] == pytest.approx(10e6, abs=1e3), steps


def test_parameters_forwarded_with_the_nodes_reasons(graph):
    """getParameters/setParameters reach the plant's own parameter services: a valid swap takes
    effect in the node, an invalid one is refused with the reason ros2 param set shows."""
    c = graph.client()
    channels_of(c)
    c.send_json({'op': 'getParameters', 'id': 'g',
                 'parameterNames': ['belt_plant.active_controller', 'belt_mpc.preset']})
    values = {p['name']: p['value'] for p in c.recv_json('parameterValues')['parameters']}
    assert values == {'belt_plant.active_controller': 'mpc', 'belt_mpc.preset': 'paper'}

    c.send_json({'op': 'setParameters', 'id': 's', 'parameters': [
        {'name': 'belt_plant.active_controller', 'value': 'smc'}]})
    answer = c.recv_json('parameterValues')
    assert answer['parameters'] == [{'name': 'belt_plant.active_controller', 'value': 'smc'}]
    assert graph.probe.get_params(topics.PLANT_NODE, 'active_controller') == {
        'active_controller': 'smc'}

    (direct,) = graph.probe.set_params(topics.PLANT_NODE, active_controller='bogus')
    assert not direct.successful
    c.send_json({'op': 'setParameters', 'id': 'b', 'parameters': [
        {'name': 'belt_plant.active_controller', 'value': 'bogus'}]})
    status = c.recv_json('status')
    assert status['message'] == ('setting belt_plant.active_controller failed: '
                                 + direct.reason)
    assert c.recv_json('parameterValues')['parameters'][0]['value'] == 'smc'  # unchanged

    # A double parameter is sent with the float64 hint (JSON has no 2.0 apart from 2).
    c.send_json({'op': 'getParameters', 'id': 'd', 'parameterNames': ['belt_plant.rate_hz']})
    (rate,) = c.recv_json('parameterValues')['parameters']
    assert rate.get('type') == 'float64'
    graph.probe.swap('mpc')
    c.close()


def test_reset_service_forwarded(graph):
    """A service call on /belt_plant/reset resets the plant; the answer is the plant's Trigger
    response in CDR."""
    c = graph.client()
    channels_of(c)
    (svc,) = c.recv_json('advertiseServices')['services']
    assert svc['name'] == '/belt_plant/reset' and svc['type'] == 'std_srvs/srv/Trigger'
    assert 'bool success' in svc['response']['schema']
    request = b'\x00\x01\x00\x00\x00'  # CDR header + the empty request's placeholder byte
    c.send_frame(0x2, struct.pack('<BIII', OP_SERVICE_REQUEST, svc['id'], 77, 3) + b'cdr'
                 + request)
    for _ in range(100000):
        code, data = c.recv_frame()
        if code == 0x2 and data[0] == OP_SERVICE_RESPONSE:
            break
    else:
        raise AssertionError('no service response')
    sid, call_id, n = struct.unpack_from('<III', data, 1)
    assert (sid, call_id, bytes(data[13:13 + n])) == (svc['id'], 77, b'cdr')
    res = deserialize_message(bytes(data[13 + n:]), Trigger.Response)
    assert res.success, res.message
    c.close()


def test_hostile_clients_counted_and_survived(graph):
    """Garbage, malformed and unknown messages, an unmasked frame, a burst of connections that
    go away: each is refused or dropped and counted; a well-behaved client is served after."""
    before = graph.live_values()
    raw = RawWS(graph.host, graph.port, protocols=())  # no subprotocol at all
    assert not raw.accepted
    raw.close()
    for junk in (b'\x16\x03\x01\x02\x00' + os.urandom(200), b'GET / HTTP/1.0\r\n\r\n'):
        with socket.create_connection((graph.host, graph.port), timeout=10) as s:
            s.sendall(junk)
            try:
                s.recv(4096)
            except OSError:
                pass
    c = graph.client()
    channels_of(c)
    c.send_frame(0x1, b'{not json')
    c.send_frame(0x1, json.dumps({'op': 'frobnicate'}).encode())
    c.send_frame(0x2, b'\x99' + os.urandom(64))
    c.send_json({'op': 'subscribe', 'subscriptions': [{'id': 1, 'channelId': 999999}]})
    c.send_frame(0x1, b'{"op":"unsubscribe"}')
    c.send_json({'op': 'getParameters', 'id': 'x', 'parameterNames': ['no_dot', 'nope.x']})
    said = [c.recv_json('status')['message'] for _ in range(6)]  # one per bad message
    assert sum('Invalid message' in m for m in said) >= 4, said
    assert any('no_dot' in m and '<node>.<parameter>' in m for m in said), said
    c.close()
    # Frames that break the WebSocket protocol end that connection (and only that one).
    for frame in ({'opcode': 0x1, 'payload': b'x', 'mask': False},  # RFC 6455: must be masked
                  {'opcode': 0x1, 'payload': b'\xff\xfe not utf-8'},
                  {'opcode': 0x7, 'payload': b'reserved opcode'}):
        bad = graph.client()
        channels_of(bad)
        bad.send_frame(**frame)
        with pytest.raises((EOFError, OSError)):
            for _ in range(1000):
                bad.recv_frame()
        bad.close()
    burst = []
    for _ in range(50):
        b = RawWS(graph.host, graph.port)
        burst.append(b)
    for b in burst:
        b.close()
    # Still serving: a new client gets states.
    ok = graph.client()
    subscribe(ok, channels_of(ok), ['/belt/joint_state'])
    assert len(messages(ok, 20)) == 20
    ok.close()

    def grown(key):
        return int(graph.live_values()[key]) - int(before[key])
    harness.wait_for(lambda: grown('malformed_messages_total') >= 4, 20.0,
                     what='the malformed messages counted')
    assert grown('handshakes_refused_total') >= 3  # no subprotocol, TLS bytes, plain HTTP
    assert grown('protocol_errors_total') >= 3  # each connection ended by a bad frame
    assert grown('connections_total') >= 55
    harness.wait_for(lambda: int(graph.live_values()['clients']) == 0, 30.0,
                     what='every client gone')
    assert all(c.alive() for c in graph.children + [graph.live])


def test_stalled_client_loses_messages_not_the_stream(graph):
    """A client that subscribes to every channel and never reads: its outbox fills (counted),
    while another client keeps getting fresh states and the plant keeps publishing."""
    before = graph.live_values()
    stalled = RawWS(graph.host, graph.port, rcvbuf=4096)
    assert stalled.accepted
    chans = channels_of(stalled)
    subscribe(stalled, chans, sorted(chans))
    healthy = graph.client()
    subscribe(healthy, channels_of(healthy), ['/belt/joint_state'])
    newest = [0, 0]  # stamp (ns) of the newest state the healthy client read, states read

    def read():
        try:
            while True:
                (_, _, payload), = messages(healthy, 1)
                stamp = deserialize_message(payload, JointState).header.stamp
                newest[:] = [stamp.sec * 10 ** 9 + stamp.nanosec, newest[1] + 1]
        except (EOFError, OSError):
            pass
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    harness.wait_for(lambda: int(graph.live_values()['outbox_full_total'])
                     > int(before['outbox_full_total']), 60.0,
                     what="the stalled client's outbox to fill")
    # After the outbox filled, the healthy client still gets states the plant published
    # after that moment (its stream is not the stalled client's).
    graph.probe.spin_for(0.2)
    filled_at = graph.probe.states[-1][0]
    harness.wait_for(lambda: newest[0] > filled_at, 30.0,
                     what='the healthy client to read a state newer than the stall')
    assert all(c.alive() for c in graph.children)
    healthy.close()
    stalled.close()
    assert graph.live.alive()
