"""Tier 1: belt_mcap.bagio without ROS (rosbags serializes, mcap / rosbags read back)."""

import os
import shutil

from belt_mcap import bagio
import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

TS = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
WS = 'geometry_msgs/msg/WrenchStamped'
STR = 'std_msgs/msg/String'
T0 = 1_700_000_000 * 10**9


def joint_state(i):
    t = TS.types
    return t[JS](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=1000 + i, nanosec=i), frame_id=''),
        name=['belt_torsion'], position=np.array([0.001 * i]), velocity=np.array([0.5]),
        effort=np.array([float(i)]))


def wrench(i):
    t = TS.types
    v3 = t['geometry_msgs/msg/Vector3']
    return t[WS](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=1000 + i, nanosec=0), frame_id='b'),
        wrench=t['geometry_msgs/msg/Wrench'](
            force=v3(x=0.0, y=0.0, z=0.0), torque=v3(x=0.0, y=0.0, z=0.1 * i)))


def cdr(msg, msgtype):
    return bytes(TS.serialize_cdr(msg, msgtype))


def write_bag(path, n=300, **kwargs):
    """n JointState + n WrenchStamped + 3 String; returns {topic: [bytes]}."""
    sent = {'/belt/joint_state': [], '/belt/mpc/torque_cmd': [], '/note': []}
    with bagio.BagWriter(path, **kwargs) as w:
        w.add_topic('/belt/joint_state', JS, [bagio.qos_profile('keep_last', 1)])
        w.add_topic('/belt/mpc/torque_cmd', WS, [bagio.qos_profile('keep_last', 1)])
        w.add_topic('/note', STR, [bagio.qos_profile('keep_last', 1,
                                                     durability='transient_local')])
        for i in range(n):
            for topic, data in (('/belt/joint_state', cdr(joint_state(i), JS)),
                                ('/belt/mpc/torque_cmd', cdr(wrench(i), WS))):
                w.write(topic, data, T0 + i * 10**6)
                sent[topic].append(data)
            if i % 100 == 0:
                data = cdr(TS.types[STR](data=f'note {i}'), STR)
                w.write('/note', data, T0 + i * 10**6 + 1)
                sent['/note'].append(data)
    return sent


def by_topic(messages):
    out = {}
    for m in messages:
        out.setdefault(m.topic, []).append(m.data)
    return out


def test_schema_expands_dependencies_once():
    text = bagio.MsgDefs().full_text(WS)
    sep = '=' * 80 + '\n'
    blocks = text.split(sep)
    names = [b.split('\n', 1)[0] for b in blocks[1:]]
    assert names == ['MSG: std_msgs/msg/Header', 'MSG: builtin_interfaces/msg/Time',
                     'MSG: geometry_msgs/msg/Wrench', 'MSG: geometry_msgs/msg/Vector3']
    assert blocks[0].rstrip().endswith('Wrench wrench')
    assert bagio.MsgDefs().header_first(JS)
    assert not bagio.MsgDefs().header_first(STR)
    with pytest.raises(bagio.BagError, match='no message definition for nope_msgs/msg/X'):
        bagio.MsgDefs().full_text('nope_msgs/msg/X')


def test_header_stamp_peek():
    data = cdr(joint_state(7), JS)
    assert bagio.header_stamp_ns(data) == 1007 * 10**9 + 7
    assert bagio.header_stamp_ns(b'\x00\x01\x00\x00') is None


def test_qos_yaml_v9_and_v8():
    prof = bagio.qos_profile('keep_last', 5, 'best_effort', 'transient_local')
    text = bagio.qos_profiles_to_yaml([prof])
    assert '&' not in text and '*' not in text  # no YAML aliases
    assert bagio.qos_profiles_from_yaml(text) == [prof]
    v8 = '- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n'
    got = bagio.qos_profiles_from_yaml(v8)[0]
    assert (got['history'], got['reliability'], got['durability']) == (
        'keep_last', 'best_effort', 'transient_local')


def test_round_trip_and_rosbags_agrees(tmp_path):
    bag = tmp_path / 'bag'
    sent = write_bag(bag)
    with bagio.BagReader(bag) as r:
        assert r.complete and not r.problems
        assert {t: i.count for t, i in r.topics.items()} == {t: len(v) for t, v in sent.items()}
        assert r.topics['/note'].qos[0]['durability'] == 'transient_local'
        msgs = list(r.messages(decode=True))
        meta = r.metadata()
    assert by_topic(msgs) == sent
    js = [m for m in msgs if m.topic == '/belt/joint_state']
    assert js[5].publish_time == 1005 * 10**9 + 5  # header stamp
    assert js[5].log_time == T0 + 5 * 10**6
    assert js[5].decoded.effort == [5.0]
    assert meta[0]['topics_with_message_count'][0]['message_count'] == 300
    # rosbags reads the directory (metadata.yaml) and the file alone, and decodes the same.
    for path in (bag, bag / 'bag_0.mcap'):
        with RosbagsReader(path) as rb:
            got = {}
            for conn, ts, raw in rb.messages():
                got.setdefault(conn.topic, []).append(bytes(raw))
                if conn.topic == '/belt/mpc/torque_cmd':
                    i = len(got[conn.topic]) - 1
                    assert TS.deserialize_cdr(raw, conn.msgtype).wrench.torque.z == 0.1 * i
            assert got == sent
            if path == bag:  # the type hash rosbags takes from metadata.yaml
                assert rb.connections[0].digest.startswith('RIHS01_')


def test_reads_rosbags_writer_bag(tmp_path):
    path = tmp_path / 'rb'
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/belt/joint_state', JS, typestore=TS)
        for i in range(50):
            w.write(conn, T0 + i * 10**6, cdr(joint_state(i), JS))
    with bagio.BagReader(path) as r:
        msgs = list(r.messages(decode=True))
    assert len(msgs) == 50
    assert msgs[3].decoded.position == [0.003]


def test_split_by_size(tmp_path):
    sent = write_bag(tmp_path / 'split', n=2000, chunk_size=16 << 10, split_size=40 << 10)
    with bagio.BagReader(tmp_path / 'split') as r:
        assert len(r.files) > 1
        assert by_topic(r.messages()) == sent
    with RosbagsReader(tmp_path / 'split') as rb:
        assert rb.message_count == sum(len(v) for v in sent.values())


def test_unfinished_file_reads_complete_chunks(tmp_path):
    """A writer that never closes (as if SIGKILLed): every written chunk is readable."""
    w = bagio.BagWriter(tmp_path / 'k.mcap', chunk_size=4 << 10)
    w.add_topic('/belt/joint_state', JS)
    sent = [cdr(joint_state(i), JS) for i in range(500)]
    for i, data in enumerate(sent):
        w.write('/belt/joint_state', data, T0 + i)
    size = os.path.getsize(tmp_path / 'k.mcap')  # what is on disk now (open chunk not)
    shutil.copy(tmp_path / 'k.mcap', tmp_path / 'copy.mcap')
    w.close()
    assert 0 < size < os.path.getsize(tmp_path / 'k.mcap')
    with bagio.BagReader(tmp_path / 'copy.mcap') as r:
        assert not r.complete
        got = [m.data for m in r.messages()]
        assert r.problems and 'without summary' in r.problems[0]
    assert 400 < len(got) < 500 and got == sent[:len(got)]
    # Truncated inside a chunk: the complete chunks before it still come out.
    with open(tmp_path / 'copy.mcap', 'rb') as f:
        head = f.read(int(size * 0.8))
    (tmp_path / 'cut.mcap').write_bytes(head)
    with bagio.BagReader(tmp_path / 'cut.mcap') as r:
        cut = [m.data for m in r.messages()]
        assert 'truncated at byte' in r.problems[0]
    assert 0 < len(cut) < len(got) and cut == sent[:len(cut)]


def test_chunk_duration_flushes(tmp_path):
    w = bagio.BagWriter(tmp_path / 'd.mcap', chunk_duration=0.01)
    w.add_topic('/x', STR)
    w.write('/x', cdr(TS.types[STR](data='a'), STR), T0)
    before = os.path.getsize(tmp_path / 'd.mcap')
    import time
    time.sleep(0.02)
    w.tick()
    assert os.path.getsize(tmp_path / 'd.mcap') > before
    with bagio.BagReader(tmp_path / 'd.mcap') as r:
        assert [m.topic for m in r.messages()] == ['/x']
    w.close()


def test_errors_name_file_and_place(tmp_path):
    with pytest.raises(bagio.BagError, match='no such file'):
        bagio.BagReader(tmp_path / 'missing.mcap')
    (tmp_path / 'empty.mcap').write_bytes(b'')
    with pytest.raises(bagio.BagError, match='empty file'):
        bagio.BagReader(tmp_path / 'empty.mcap')
    (tmp_path / 'text.mcap').write_bytes(b'hello world, not mcap')
    with pytest.raises(bagio.BagError, match='bad magic'):
        bagio.BagReader(tmp_path / 'text.mcap')
    os.mkdir(tmp_path / 'emptydir')
    with pytest.raises(bagio.BagError, match='no .mcap file'):
        bagio.BagReader(tmp_path / 'emptydir')
    # Corrupt bytes inside a compressed chunk of a complete file.
    write_bag(tmp_path / 'c', n=300, chunk_size=4 << 10)
    path = tmp_path / 'c' / 'c_0.mcap'
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2  # inside compressed data
    data[mid:mid + 64] = bytes(64)
    path.write_bytes(bytes(data))
    with pytest.raises(bagio.BagError, match='c_0.mcap: corrupt'):
        with bagio.BagReader(tmp_path / 'c') as r:
            list(r.messages())
    with pytest.raises(bagio.BagError, match='cannot create bag at /proc/'):
        bagio.BagWriter('/proc/belt_no_such/bag')
    with pytest.raises(bagio.BagError, match='exists already'):
        bagio.BagWriter(tmp_path / 'c')
