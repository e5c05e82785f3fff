"""Tier 3: belt_record as a process, real DDS; the bag read back by two independent readers."""

import signal
import time

from belt_mcap import bagio
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from harness import spin_until
from harness import wait_for
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

N = 200
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def make(kind, i):
    if kind == 'js':
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 2000 + i, 17
        m.name = ['belt_torsion']
        m.position, m.velocity, m.effort = [0.01 * i], [1.0], [0.5 * i]
        return m
    if kind == 'cmd':
        m = WrenchStamped()
        m.header.stamp.sec = 2000 + i
        m.wrench.torque.z = 0.25 * i
        return m
    m = DiagnosticArray()
    m.header.stamp.sec = 2000 + i
    m.status = [DiagnosticStatus(name=f'belt/{i}', level=DiagnosticStatus.OK, message='ok')]
    return m


class Peer:
    """In-process publishers and raw 'wire' subscribers (the bytes DDS really carried)."""

    TOPICS = {'/t/joint_state': (JointState, 'js'), '/t/cmd': (WrenchStamped, 'cmd'),
              '/t/diag': (DiagnosticArray, 'diag')}

    def __init__(self, context):
        self.node = Node('bag_tester', context=context)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.pubs = {}
        self.wire = {}
        for topic, (cls, _) in self.TOPICS.items():
            self.add(topic, cls, RELIABLE)

    def add(self, topic, cls, qos):
        self.pubs[topic] = self.node.create_publisher(cls, topic, qos)
        self.wire[topic] = []
        self.node.create_subscription(cls, topic, self.wire[topic].append, qos, raw=True)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)

    def wait_matched(self, topics, count, timeout=30.0):
        spin_until(self.ex, lambda: all(self.pubs[t].get_subscription_count() >= count
                                        for t in topics), timeout, what='recorder subscribed')

    def publish_all(self, n, period=0.002):
        for i in range(n):
            for topic, (_, kind) in self.TOPICS.items():
                self.pubs[topic].publish(make(kind, i))
            self.spin(period)

    def close(self):
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def output(proc):
    """(stdout, stderr) of a process, also after it was stopped."""
    with open(proc.out_path, errors='replace') as out:
        stdout = out.read()
    with open(proc.err_path, errors='replace') as err:
        return stdout, err.read()


def read_by_topic(path, topics=None):
    with bagio.BagReader(path) as r:
        out = {}
        for m in r.messages(topics=topics, decode=True):
            out.setdefault(m.topic, []).append(m)
        return out, list(r.problems), r.complete


def test_round_trip_two_readers(procs, rclpy_context, tmp_path):
    """N of 3 types + a latched topic published before the recorder: all, byte-identical."""
    t = Peer(rclpy_context)
    try:
        t.add('/t/latched', String, LATCHED)
        t.pubs['/t/latched'].publish(String(data='set before the recorder started'))
        out = tmp_path / 'bag'
        rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={out}',
                           '-p', 'regex:=^/t/', '-p', 'discovery_period:=0.2'])
        t.wait_matched(list(t.pubs), 2)  # ours + the recorder (found by graph polling)
        t.publish_all(N)
        spin_until(t.ex, lambda: all(len(t.wire[k]) == N for k in Peer.TOPICS), 30.0,
                   what='all messages on the wire')
        t.spin(1.0)  # the recorder gets its copies over the same reliable link
        assert rec.stop(grace=15.0) == 0, output(rec)
    finally:
        t.close()
    stdout, stderr = output(rec)
    assert 'Traceback' not in stderr
    for topic in Peer.TOPICS:
        assert f'{topic}: {N} recorded, 0 dropped' in stdout, stdout
    # The default EventsExecutor gives no publication sequence numbers: not counted, said so.
    assert 'sequence gaps n/a' in stdout and 'counted with executor:=single_threaded' in stdout
    got, problems, complete = read_by_topic(out)
    assert complete and not problems
    assert set(got) == set(t.wire), got.keys()
    for topic, wire in t.wire.items():
        assert [m.data for m in got[topic]] == wire, topic  # byte-identical CDR
    js = got['/t/joint_state']
    assert js[3].publish_time == 2003 * 10**9 + 17  # header stamp; log_time = receive time
    assert all(a.log_time <= b.log_time for a, b in zip(js, js[1:]))
    with bagio.BagReader(out) as r:
        assert r.topics['/t/latched'].qos[0]['durability'] == 'transient_local'
        assert r.topics['/t/joint_state'].qos[0]['reliability'] == 'reliable'
    # Second, independent reader: rosbags (own MCAP parser and CDR deserializer).
    ts = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(out) as rb:
        seen = {}
        for conn, stamp, raw in rb.messages():
            i = len(seen.setdefault(conn.topic, []))
            mine = got[conn.topic][i]
            assert stamp == mine.log_time
            theirs = ts.deserialize_cdr(raw, conn.msgtype)
            seen[conn.topic].append(theirs)
            if conn.topic == '/t/joint_state':
                assert list(theirs.position) == list(mine.decoded.position) == [0.01 * i]
                assert theirs.name == mine.decoded.name == ['belt_torsion']
            elif conn.topic == '/t/cmd':
                assert theirs.wrench.torque.z == mine.decoded.wrench.torque.z == 0.25 * i
            elif conn.topic == '/t/diag':
                assert theirs.status[0].name == mine.decoded.status[0].name == f'belt/{i}'
            else:
                assert theirs.data == mine.decoded.data
        assert {k: len(v) for k, v in seen.items()} == {k: len(v) for k, v in got.items()}


def test_sigkill_keeps_complete_chunks(procs, rclpy_context, tmp_path):
    """Killed mid-run: every message up to the last written chunk is there, and replays."""
    t = Peer(rclpy_context)
    out = tmp_path / 'killed'
    try:
        rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={out}',
                           '-p', "topics:=['/t/joint_state']", '-p', 'chunk_duration:=0.2',
                           '-p', 'discovery_period:=0.2'])
        t.wait_matched(['/t/joint_state'], 2)
        sent_at = []
        end = time.monotonic() + 3.0
        i = 0
        while time.monotonic() < end:
            t.pubs['/t/joint_state'].publish(make('js', i))
            sent_at.append(time.monotonic())
            i += 1
            t.spin(0.004)
        rec.signal(signal.SIGKILL)
        killed_at = time.monotonic()
        rec.popen.wait(timeout=10.0)
        t.spin(0.5)
    finally:
        t.close()
    wire = t.wire['/t/joint_state']
    got, problems, complete = read_by_topic(out)
    data = [m.data for m in got.get('/t/joint_state', [])]
    assert not complete and problems and 'without summary' in problems[0]
    assert data == wire[:len(data)]  # nothing reordered, altered or invented
    # Loss bound: chunk_duration (0.2 s) plus the writer's latency; 1.0 s is a wide margin.
    must_have = sum(1 for s in sent_at if s < killed_at - 1.0)
    assert len(data) >= must_have, (len(data), must_have, len(wire))
    rep = procs.start(['belt_replay', '--ros-args', '-p', f'bag:={out}', '-p', 'rate:=20.0'])
    assert rep.popen.wait(timeout=60.0) == 3
    stdout, stderr = output(rep)
    assert f'published {len(data)} messages' in stdout, stdout
    assert 'belt_replay: error:' in stderr and 'without summary' in stderr
    assert 'Traceback' not in stderr


def test_unwritable_output_is_one_line_error(procs, tmp_path):
    rec = procs.start(['belt_record', '--ros-args', '-p', 'output:=/proc/belt_forbidden/bag'])
    assert rec.popen.wait(timeout=60.0) == 2
    stdout, stderr = output(rec)
    lines = [ln for ln in stderr.splitlines() if 'belt_record' in ln]
    assert len(lines) == 1, stderr
    assert lines[0].startswith('belt_record: error: cannot create bag at /proc/belt_forbidden/bag')
    assert 'Traceback' not in stderr
    wait_for(lambda: not rec.alive(), 5.0, what='recorder exit')
