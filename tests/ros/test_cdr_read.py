"""belt_core.cdr's readers decode exactly what rclpy's deserializer decodes.

rclpy's ``deserialize_message`` is the independent truth. For random messages (names of every
kind, arrays of unequal lengths, every stamp) and for hostile variants of them (flipped bits,
truncations, huge lengths, trailing bytes, foreign headers: ``belt_verify.inputs.mutate``, the
fuzz cases' own mutator), each reader must agree with rclpy: both decode to the same values,
bit for bit, or both reject. The one permitted difference is stricter: bytes that are not
plain CDR (encapsulation other than 0x0000 / 0x0001) are always rejected by belt_core.cdr.

rclpy serializes little endian only, so the big-endian cases come from a small CDR writer in
this file; rclpy decodes its output to the intended message first (the writer is checked by
the truth, then the reader is).
"""

import math
import random
import struct

from belt_core import cdr
from belt_verify.inputs import mutate
from geometry_msgs.msg import WrenchStamped
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.ros

NAMES = ['belt_torsion', '', 'wrist', 'ä-joint', 'x' * 37, 'belt_torsion\u00e9']
VALUES = [0.0, -0.0, 1.5, -2.5e-300, 7.3e300, math.inf, -math.inf, math.nan]


def _bits(values):
    """A float sequence as its IEEE bytes (NaN compares equal to itself)."""
    return struct.pack(f'<{len(values)}d', *values)


def random_joint_state(rng):
    m = JointState()
    m.header.stamp.sec = rng.choice((0, 1, 2**31 - 1, -1, -2**31, rng.randrange(2**31)))
    m.header.stamp.nanosec = rng.choice((0, 999_999_999, 1_000_000_000, 2**32 - 1,
                                         rng.randrange(2**32)))
    m.header.frame_id = rng.choice(['', 'base', 'f' * rng.randrange(1, 20)])
    m.name = [rng.choice(NAMES) for _ in range(rng.randrange(4))]
    for field in ('position', 'velocity', 'effort'):
        setattr(m, field, [rng.choice(VALUES + [rng.uniform(-9, 9)])
                           for _ in range(rng.randrange(4))])
    return m


def random_wrench(rng):
    m = WrenchStamped()
    m.header.stamp.sec = rng.choice((0, 2**31 - 1, -1, rng.randrange(2**31)))
    m.header.stamp.nanosec = rng.randrange(2**32)
    m.header.frame_id = rng.choice(['', 'belt_torsion', 'f' * rng.randrange(1, 12)])
    for v in (m.wrench.force, m.wrench.torque):
        v.x, v.y, v.z = (rng.choice(VALUES + [rng.uniform(-9, 9)]) for _ in range(3))
    return m


def js_truth(msg):
    """What rclpy decoded, in the reader's terms."""
    return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
            list(msg.name), _bits(msg.position), _bits(msg.velocity), _bits(msg.effort))


def js_read(f):
    return (f.sec, f.nanosec, f.frame_id, list(f.name), _bits(f.position),
            _bits(f.velocity), _bits(f.effort))


def wrench_truth(msg):
    w = msg.wrench
    return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
            _bits((w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)))


def wrench_read(f):
    return (f.sec, f.nanosec, f.frame_id, _bits(tuple(f.force) + tuple(f.torque)))


CASES = {
    'JointState': (JointState, random_joint_state, cdr.read_joint_state, js_truth, js_read),
    'WrenchStamped': (WrenchStamped, random_wrench, cdr.read_wrench_stamped, wrench_truth,
                      wrench_read),
}


def outcome(data, cls, reader, truth, read):
    """(rclpy's decoded values or 'rejected', the reader's)."""
    try:
        expected = truth(deserialize_message(data, cls))
    except Exception:  # noqa: B902 - RMWError (and whatever else rclpy raises on garbage)
        expected = 'rejected'
    try:
        got = read(reader(data))
    except cdr.CdrError:
        got = 'rejected'
    return expected, got


@pytest.mark.parametrize('case', sorted(CASES))
def test_serialized_messages_read_as_rclpy_decodes_them(case):
    cls, make, reader, truth, read = CASES[case]
    rng = random.Random(11)
    for _ in range(400):
        data = serialize_message(make(rng))
        expected, got = outcome(data, cls, reader, truth, read)
        assert expected != 'rejected'
        assert got == expected


@pytest.mark.parametrize('case', sorted(CASES))
def test_hostile_variants_are_rejected_or_read_as_rclpy_reads_them(case):
    cls, make, reader, truth, read = CASES[case]
    rng = random.Random(12)
    seen = {'both_read': 0, 'both_rejected': 0, 'not_plain_cdr': 0}
    for _ in range(3000):
        kind, data = mutate(serialize_message(make(rng)), rng)
        expected, got = outcome(data, cls, reader, truth, read)
        if len(data) < 2 or data[0] != 0 or data[1] > 1:  # only stricter than rclpy
            assert got == 'rejected', (kind, data.hex())
            seen['not_plain_cdr'] += 1
            continue
        assert got == expected, (kind, data.hex())
        seen['both_read' if got != 'rejected' else 'both_rejected'] += 1
    # Each way of agreeing was exercised (the mutator is random, not a fixed list).
    assert min(seen.values()) > 50, seen


@pytest.mark.parametrize('case', sorted(CASES))
def test_every_truncation_is_rejected_by_both(case):
    # rclpy's serialized buffer can hold bytes after the last field (padding and slack, 4 to
    # 12 seen): a prefix that cuts only those is still the whole message to both, every shorter
    # one is rejected by both.
    cls, make, reader, truth, read = CASES[case]
    rng = random.Random(13)
    for _ in range(40):
        data = serialize_message(make(rng))
        readable = []
        for n in range(len(data) + 1):
            expected, got = outcome(data[:n], cls, reader, truth, read)
            assert got == expected, n
            if got != 'rejected':
                readable.append(n)
        assert readable == list(range(readable[0], len(data) + 1)), readable


# -- big endian: a writer checked by rclpy first ----------------------------------------------

class _Writer:
    """Plain CDR, either byte order, the layout rules of the CDR specification."""

    def __init__(self, order):
        self.order = order
        self.buf = bytearray(b'\x00\x00\x00\x00' if order == '>' else b'\x00\x01\x00\x00')

    def align(self, n):
        self.buf += b'\0' * (-(len(self.buf) - 4) % n)

    def put(self, code, *values):
        self.align(struct.calcsize(code[-1]))
        self.buf += struct.pack(self.order + code, *values)

    def string(self, s):
        raw = s.encode() + b'\0'
        self.put('I', len(raw))
        self.buf += raw

    def doubles(self, values):
        self.put('I', len(values))
        if values:
            self.put(f'{len(values)}d', *values)

    def header(self, m):
        self.put('i', m.header.stamp.sec)
        self.put('I', m.header.stamp.nanosec)
        self.string(m.header.frame_id)


def write_joint_state(m, order):
    w = _Writer(order)
    w.header(m)
    w.put('I', len(m.name))
    for n in m.name:
        w.string(n)
    for values in (m.position, m.velocity, m.effort):
        w.doubles(list(values))
    return bytes(w.buf)


def write_wrench(m, order):
    w = _Writer(order)
    w.header(m)
    f, t = m.wrench.force, m.wrench.torque
    w.put('6d', f.x, f.y, f.z, t.x, t.y, t.z)
    return bytes(w.buf)


WRITERS = {'JointState': write_joint_state, 'WrenchStamped': write_wrench}


@pytest.mark.parametrize('case', sorted(CASES))
def test_big_endian_messages_read_as_rclpy_decodes_them(case):
    cls, make, reader, truth, read = CASES[case]
    rng = random.Random(14)
    for _ in range(300):
        m = make(rng)
        little = WRITERS[case](m, '<')
        assert truth(deserialize_message(little, cls)) == truth(m)  # the writer's layout
        assert len(little) <= len(serialize_message(m))  # rclpy's buffer adds padding only
        big = WRITERS[case](m, '>')
        assert truth(deserialize_message(big, cls)) == truth(m)  # and rclpy reads it back
        assert read(reader(big)) == truth(m)
        kind, bad = mutate(big, rng)
        if len(bad) >= 2 and bad[0] == 0 and bad[1] <= 1:
            expected, got = outcome(bad, cls, reader, truth, read)
            assert got == expected, (kind, bad.hex())


def test_header_stamp_reads_the_stamp_alone():
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = 1007, 7
    assert cdr.header_stamp(serialize_message(m)) == (1007, 7)
    assert cdr.header_stamp(write_joint_state(m, '>')) == (1007, 7)
    for bad in (b'', b'\x00\x01\x00\x00\x01', b'\x01\x01\x00\x00' + bytes(8),
                b'\x00\x06\x00\x00' + bytes(8)):
        with pytest.raises(cdr.CdrError):
            cdr.header_stamp(bad)
