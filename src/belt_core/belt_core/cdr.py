"""Reading the CDR of the messages a loop receives at its rate, without rclpy.

A controller takes one ``sensor_msgs/JointState`` per control period and the plant one
``geometry_msgs/WrenchStamped`` per command; rclpy's ``deserialize_message`` builds a Python
message for each (its constructor and every field setter run, type checks included), which
cost 31 us hot and up to 165 us on the first message after a controller slept through a
250 Hz period (docs/benchmarks_nodes.md). The readers here take the few numbers a loop needs
straight from the bytes with ``struct``, and nothing else.

What they accept is what rclpy's deserializer accepts, within plain CDR (XCDR1, encapsulation
``CDR_BE`` 0x0000 or ``CDR_LE`` 0x0001, the encoding Fast DDS and Cyclone DDS use for these
types): the same layout rules (alignment counted from the end of the 4-byte encapsulation
header, an 8-byte value aligned to 8, no alignment before the elements of an empty sequence),
the same rejection of bytes that end inside a field, trailing bytes ignored, a string cut at its
first NUL and decoded as UTF-8 with replacement (as rclpy's C-to-Python conversion does). Any
other encapsulation (XCDR2, parameter lists) raises :class:`CdrError`, though rclpy might decode
it: stricter, never looser. ``tests/ros/test_cdr_read.py`` holds both readers to rclpy's
deserializer on serialized and mutated messages.

Anything that is not such a message raises :class:`CdrError` (a ``ValueError``); what the values
mean (a negative stamp, a missing joint) is for the caller to judge.
"""

from collections import namedtuple
import struct

#: header.stamp, header.frame_id and the four arrays of a sensor_msgs/JointState.
JointStateFields = namedtuple('JointStateFields',
                              'sec nanosec frame_id name position velocity effort')
#: header.stamp, header.frame_id, wrench.force and wrench.torque (x, y, z) of a WrenchStamped.
WrenchStampedFields = namedtuple('WrenchStampedFields', 'sec nanosec frame_id force torque')

_ORIGIN = 4  # alignment is counted from the end of the encapsulation header
_STAMP = (struct.Struct('>iI').unpack_from, struct.Struct('<iI').unpack_from)
_U32 = (struct.Struct('>I').unpack_from, struct.Struct('<I').unpack_from)
_VEC6 = (struct.Struct('>6d').unpack_from, struct.Struct('<6d').unpack_from)
_ORDER = '><'


class CdrError(ValueError):
    """The bytes are not a plain-CDR serialization of the expected message."""


def _encapsulation(data):
    """0 (big endian) or 1 (little endian); CdrError for anything else."""
    if len(data) < 4 or data[0] != 0 or data[1] > 1:
        raise CdrError(f'not plain CDR (encapsulation {bytes(data[:2]).hex() or "missing"})')
    return data[1]


def _string(data, at, u32):
    """(the string at byte ``at``, the offset after it); ``at`` is 4-aligned."""
    (n,) = u32(data, at)
    at += 4
    end = at + n
    if end > len(data):
        raise CdrError(f'a string of {n} bytes runs past the end ({len(data)} bytes)')
    raw = data[at:end]  # a slice of bytes is bytes: no second copy
    cut = raw.find(b'\0')
    if cut >= 0:
        raw = raw[:cut]
    return raw.decode('utf-8', 'replace'), end


def _align(at, size):
    """``at`` moved to the next multiple of ``size`` counted from the CDR origin."""
    return at + (-(at - _ORIGIN) % size)


def _doubles(data, at, order, u32):
    """(a float64 sequence at byte ``at``, the offset after it)."""
    at = _align(at, 4)
    (n,) = u32(data, at)
    at += 4
    if not n:
        return (), at
    at = _align(at, 8)
    end = at + 8 * n
    if end > len(data):
        raise CdrError(f'a sequence of {n} float64 runs past the end ({len(data)} bytes)')
    return struct.unpack_from(f'{order}{n}d', data, at), end


def _header(data):
    """(order index, sec, nanosec, frame_id, offset after the header)."""
    e = _encapsulation(data)
    try:
        sec, nanosec = _STAMP[e](data, 4)
    except struct.error:
        raise CdrError(f'{len(data)} bytes end inside the header stamp') from None
    frame_id, at = _string(data, 12, _U32[e])
    return e, sec, nanosec, frame_id, at


def read_joint_state(data):
    """The :data:`JointStateFields` of a serialized ``sensor_msgs/msg/JointState``."""
    try:
        e, sec, nanosec, frame_id, at = _header(data)
        u32, order = _U32[e], _ORDER[e]
        at = _align(at, 4)
        (count,) = u32(data, at)
        at += 4
        if 4 * count > len(data) - at:  # each name takes at least its 4-byte length
            raise CdrError(f'{count} joint names cannot fit in {len(data)} bytes')
        names = []
        for _ in range(count):
            name, at = _string(data, _align(at, 4), u32)
            names.append(name)
        position, at = _doubles(data, at, order, u32)
        velocity, at = _doubles(data, at, order, u32)
        effort, at = _doubles(data, at, order, u32)
    except struct.error as exc:
        raise CdrError(f'{len(data)} bytes end inside a field ({exc})') from None
    return JointStateFields(sec, nanosec, frame_id, names, position, velocity, effort)


read_joint_state.type_name = 'JointState'  # for the rejection's log line (belt_ros.guard)


def read_wrench_stamped(data):
    """The :data:`WrenchStampedFields` of a serialized ``geometry_msgs/msg/WrenchStamped``."""
    try:
        e, sec, nanosec, frame_id, at = _header(data)
        v = _VEC6[e](data, _align(at, 8))
    except struct.error as exc:
        raise CdrError(f'{len(data)} bytes end inside a field ({exc})') from None
    return WrenchStampedFields(sec, nanosec, frame_id, v[:3], v[3:])


read_wrench_stamped.type_name = 'WrenchStamped'


def header_stamp(data):
    """(sec, nanosec) of a serialized message whose first field is a ``std_msgs/Header``,
    read without decoding the rest; CdrError when the bytes cannot be one."""
    e = _encapsulation(data)
    try:
        return _STAMP[e](data, 4)
    except struct.error:
        raise CdrError(f'{len(data)} bytes end inside the header stamp') from None
