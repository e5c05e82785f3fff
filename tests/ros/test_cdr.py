"""belt_ros.cdr: patched CDR is what rclpy would have serialized for the same message.

rclpy's deserializer is the independent truth: for random stamps and values (negative, tiny,
huge, infinite, NaN, the stamp's extremes) the patched bytes must deserialize to exactly those
values and be as long as rclpy's serialization of that message. (Byte equality cannot be asked:
rclpy leaves the CDR's alignment padding uninitialised, so two serializations of one message
may differ in their padding bytes.)
"""

import math
import random
import struct

from belt_ros.cdr import CdrPatcher
from belt_ros.cdr import joint_state_patcher
from belt_ros.cdr import wrench_torque_z_patcher
from geometry_msgs.msg import WrenchStamped
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

VALUES = [0.0, -0.0, 1.0, -2.5e-300, 7.3e300, math.pi, float('inf'), -float('inf')]


def stamps(rng, n):
    yield 0, 0
    yield 2**31 - 1, 999_999_999
    for _ in range(n):
        yield rng.randrange(2**31), rng.randrange(1_000_000_000)


def test_joint_state_bytes_deserialize_to_the_values():
    rng = random.Random(7)
    patcher = joint_state_patcher('belt_torsion')
    for sec, nsec in stamps(rng, 200):
        vals = [rng.choice(VALUES + [rng.uniform(-1e3, 1e3)]) for _ in range(3)]
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.name = ['belt_torsion']
        m.position, m.velocity, m.effort = [vals[0]], [vals[1]], [vals[2]]
        data = patcher.bytes_for(sec, nsec, *vals)
        assert len(data) == len(serialize_message(m))
        back = deserialize_message(data, JointState)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nsec)
        assert list(back.position) + list(back.velocity) + list(back.effort) == vals
        assert list(back.name) == ['belt_torsion']


def test_nan_survives_the_patch():
    data = joint_state_patcher('belt_torsion').bytes_for(1, 2, float('nan'), 0.0, 0.0)
    assert math.isnan(deserialize_message(data, JointState).position[0])


def test_wrench_bytes_deserialize_to_the_values():
    rng = random.Random(8)
    patcher = wrench_torque_z_patcher('belt_torsion')
    for sec, nsec in stamps(rng, 200):
        u = rng.choice(VALUES + [rng.uniform(-5, 5)])
        m = WrenchStamped()
        m.header.frame_id = 'belt_torsion'
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        m.wrench.torque.z = u
        data = patcher.bytes_for(sec, nsec, u)
        assert len(data) == len(serialize_message(m))
        back = deserialize_message(data, WrenchStamped)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nsec)
        assert back.header.frame_id == 'belt_torsion'
        assert back.wrench.torque.z == u and back.wrench.force.x == 0.0


def test_out_of_range_values_raise_instead_of_wrapping():
    patcher = wrench_torque_z_patcher('belt_torsion')
    # builtin_interfaces/Time: sec is an int32, nanosec a uint32; struct's range check, not a
    # wrapped stamp (any other exception, or none, fails here).
    with pytest.raises(struct.error, match='-2147483648 <= number <= 2147483647'):
        patcher.bytes_for(2**31, 0, 0.0)
    with pytest.raises(struct.error, match='-2147483648 <= number <= 2147483647'):
        patcher.bytes_for(-2**31 - 1, 0, 0.0)
    # (the message of a negative uint32 differs: 'argument out of range' on Python 3.11,
    # the range on 3.12)
    with pytest.raises(struct.error, match='argument out of range|0 <= number <= 4294967295'):
        patcher.bytes_for(0, -1, 0.0)
    with pytest.raises(struct.error, match='0 <= number <= 4294967295'):
        patcher.bytes_for(0, 2**32, 0.0)
    # The extremes of each range are exact, also right after a refused value.
    back = deserialize_message(patcher.bytes_for(2**31 - 1, 2**32 - 1, -1.5), WrenchStamped)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (2**31 - 1, 2**32 - 1)
    assert back.wrench.torque.z == -1.5
    back = deserialize_message(patcher.bytes_for(-2**31, 0, 0.0), WrenchStamped)
    assert back.header.stamp.sec == -2**31


def test_a_slot_the_patcher_cannot_find_is_refused():
    with pytest.raises(ValueError):
        CdrPatcher(WrenchStamped(), [(lambda m, v: None, 'd')])  # the setter sets nothing
    with pytest.raises(ValueError):
        CdrPatcher(WrenchStamped(), [(lambda m, v: None, 'q')])
