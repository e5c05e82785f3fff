"""Tier 3: belt_replay on a bag written by an independent writer (rosbags), re-recorded."""

from belt_mcap import bagio
from harness import spin_until
from harness import wait_for
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000 * 10**9
N = 300  # JointState at 1 kHz bag time
JS = 'sensor_msgs/msg/JointState'
STR = 'std_msgs/msg/String'


def output(proc):
    with open(proc.out_path, errors='replace') as out:
        stdout = out.read()
    with open(proc.err_path, errors='replace') as err:
        return stdout, err.read()


def padded(data):
    """CDR as DDS carries it: Fast DDS pads the payload with zeros to a multiple of 4 bytes."""
    return bytes(data) + bytes(-len(data) % 4)


def rosbags_bag(path):
    """A rosbag2 (v9, mcap) bag written by rosbags; returns {topic: [bytes]}."""
    t = TS.types
    sent = {'/belt/joint_state': [], '/note': []}
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        js = w.add_connection('/belt/joint_state', JS, typestore=TS)
        note = w.add_connection('/note', STR, typestore=TS)
        for i in range(N):
            msg = t[JS](
                header=t['std_msgs/msg/Header'](
                    stamp=t['builtin_interfaces/msg/Time'](sec=5 + i // 1000,
                                                           nanosec=(i % 1000) * 10**6),
                    frame_id=''),
                name=['belt_torsion'], position=np.array([0.001 * i]),
                velocity=np.array([0.0]), effort=np.array([0.1 * i]))
            data = bytes(TS.serialize_cdr(msg, JS))
            w.write(js, T0 + i * 10**6, data)
            sent['/belt/joint_state'].append(data)
            if i % 100 == 50:
                data = bytes(TS.serialize_cdr(t[STR](data=f'note {i}'), STR))
                w.write(note, T0 + i * 10**6 + 1, data)
                sent['/note'].append(data)
    return sent


def readable_messages(path):
    """Messages a reader finds in the bag at ``path`` as it is on disk now (0 if none yet)."""
    try:
        with bagio.BagReader(path) as r:
            return sum(1 for _ in r.messages())
    except (bagio.BagError, OSError):
        return 0


# Found 2026-12-21 (both tests failed under load, quarantined until then): belt_replay exited
# right after its last publish, and a reliable writer destroyed first takes its unacknowledged
# samples with it; its history of 100 was 50 ms at 2 kHz for a stalled reader. belt_replay now
# waits for the acknowledgements and keeps 1000. The re-record test stopped the recorder as soon
# as the replay ended, before it had taken the last messages: it now waits until the bag on disk
# holds them all (bounded; a recorder that lost some still fails the comparison below).
def test_rosbags_bag_replays_and_rerecords_equal(procs, tmp_path):
    sent = rosbags_bag(tmp_path / 'orig')
    rerec = tmp_path / 'rerec'
    rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={rerec}',
                       '-p', "topics:=['/belt/joint_state', '/note']",
                       '-p', 'discovery_period:=0.2'])
    rep = procs.start(['belt_replay', '--ros-args', '-p', f'bag:={tmp_path / "orig"}',
                       '-p', 'wait_for_subscribers:=1', '-p', 'wait_timeout:=30.0'])
    assert rep.popen.wait(timeout=90.0) == 0, output(rep)
    stdout, stderr = output(rep)
    assert f'published {N + 3} messages' in stdout, stdout
    # The open chunk reaches the file within chunk_duration (1 s) of the last message: 30 s is
    # over 10x that (a recorder that lost messages never gets there: judged below).
    try:
        wait_for(lambda: readable_messages(rerec) >= N + 3, 30.0, what='every message on disk')
    except AssertionError:
        pass
    assert rec.stop(grace=15.0) == 0, output(rec)
    with bagio.BagReader(rerec) as r:
        got = {}
        for m in r.messages():
            got.setdefault(m.topic, []).append(m)
    assert {k: [m.data for m in v] for k, v in got.items()} == {
        k: [padded(d) for d in v] for k, v in sent.items()}
    # Original spacing kept (1 ms bag time): the re-recorded span (the recorder's receive
    # times) is near the original's 299 ms. A loaded recorder takes its first messages late and
    # in a burst, which shortens it (265 ms seen beside other jobs, 2026-12-21), so half of it
    # is the bound; a replay that ignored the spacing sends all 300 within tens of ms.
    js = got['/belt/joint_state']
    assert js[-1].log_time - js[0].log_time >= 0.5 * (N - 1) * 10**6


def test_filter_remap_offset_rate_clock(procs, rclpy_context, tmp_path):
    sent = rosbags_bag(tmp_path / 'orig')
    node = Node('replay_listener', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    got, clock, other = [], [], []
    node.create_subscription(JointState, '/replayed/joint_state', got.append,
                             QoSProfile(depth=1000), raw=True)
    node.create_subscription(Clock, '/clock', clock.append, QoSProfile(depth=1000))
    node.create_subscription(JointState, '/belt/joint_state', other.append, 10, raw=True)
    rep = procs.start([
        'belt_replay', '--ros-args', '-p', f'bag:={tmp_path / "orig" / "orig.mcap"}',
        '-p', "topics:=['/belt/joint_state']",
        '-p', "remap:=['/belt/joint_state:=/replayed/joint_state']",
        '-p', 'start_offset:=0.1', '-p', 'rate:=2.0', '-p', 'clock:=200.0',
        '-p', 'wait_for_subscribers:=1', '-p', 'delay:=0.5'])
    try:
        spin_until(ex, lambda: not rep.alive(), 90.0, what='replay to finish')
        spin_until(ex, lambda: len(got) >= N - 100, 10.0, what='replayed messages')
        ex.spin_once(timeout_sec=0.2)
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
    assert rep.popen.returncode == 0, output(rep)
    # start_offset 0.1 s of a 1 kHz stream skips exactly the first 100 messages.
    assert got == [padded(d) for d in sent['/belt/joint_state'][100:]]
    assert not other  # remapped away
    stamps = [c.clock.sec * 10**9 + c.clock.nanosec for c in clock]
    assert stamps and all(a <= b for a, b in zip(stamps, stamps[1:]))
    assert T0 + 99 * 10**6 <= stamps[0] and stamps[-1] <= T0 + N * 10**6


@pytest.mark.parametrize('case', ['missing', 'garbage', 'truncated', 'empty_dir'])
def test_bad_bag_is_a_clear_error(procs, tmp_path, case):
    path = tmp_path / 'bag.mcap'
    want_rc, want = 2, None
    if case == 'missing':
        want = f'{path}: no such file or directory'
    elif case == 'garbage':
        path.write_bytes(b'this is not an mcap file at all')
        want = f'{path}: not an MCAP file (bad magic)'
    elif case == 'empty_dir':
        path = tmp_path / 'dir'
        path.mkdir()
        want = f'{path}: directory holds no .mcap file'
    else:
        w = bagio.BagWriter(tmp_path / 'full.mcap', chunk_size=2048)
        w.add_topic('/belt/joint_state', JS)
        for data in rosbags_bag(tmp_path / 'src')['/belt/joint_state']:
            w.write('/belt/joint_state', data, T0)
        w.close()
        full = (tmp_path / 'full.mcap').read_bytes()
        path.write_bytes(full[:len(full) // 2])  # cut inside a chunk, no summary
        want_rc, want = 3, f'{path}: truncated at byte'
    rep = procs.start(['belt_replay', '--ros-args', '-p', f'bag:={path}', '-p', 'rate:=50.0'])
    assert rep.popen.wait(timeout=60.0) == want_rc
    stdout, stderr = output(rep)
    assert f'belt_replay: error: {want}' in stderr, stderr
    assert 'Traceback' not in stderr
