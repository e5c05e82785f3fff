"""Pre-serialized messages for the loops' fixed-layout topics: patch the numbers into the CDR.

Every tick the plant publishes a ``JointState`` whose layout never changes (one joint, the same
name and frame), and each control step publishes one ``WrenchStamped``; only the stamp and a few
float64 values differ. ``rclpy``'s ``publish(msg)`` converts the Python message to C and
serializes it each time; ``publish(bytes)`` hands already serialized CDR to the middleware.
``CdrPatcher`` serializes a template message once (through rclpy, so the layout is exactly
the one ``publish(msg)`` sends; rclpy leaves alignment padding uninitialised, here it is
whatever the template got), finds where each chosen field lives by giving it a
sentinel value, and afterwards writes values in place with ``struct.pack_into``.

On the 2-core machine of 2026-12-17 a ``JointState`` publish took 75 us as a message and 41 us
as bytes (thread CPU, no subscriber; docs/benchmarks_nodes.md). The tests check that the
patched bytes deserialize to the message with the same values, for every field.
"""

import struct

from rclpy.serialization import serialize_message

# One sentinel per struct code and slot: values that cannot come from the template's other
# bytes by accident (each is checked to occur exactly once).
_SENTINELS = {
    'i': lambda k: 0x5A3C0000 + 0x0101 * (k + 1),
    'I': lambda k: 0x3B2A0000 + 0x0101 * (k + 1),  # < 1e9: a valid nanosec too
    'd': lambda k: float.fromhex('0x1.3579bdf02468ap-700') * (k + 3),
}


class CdrPatcher:
    """Serialize ``msg`` once; ``bytes_for(*values)`` gives its CDR with ``values`` patched in.

    ``slots``: a sequence of ``(setter, code)``: ``setter(msg, value)`` puts a value into the
    message, ``code`` is its struct code ('i' int32, 'I' uint32, 'd' float64). The rest of the
    message (names, frame, array lengths) is fixed at construction.
    """

    def __init__(self, msg, slots):
        slots = list(slots)
        for k, (setter, code) in enumerate(slots):
            if code not in _SENTINELS:
                raise ValueError(f'struct code {code!r} is not one of {sorted(_SENTINELS)}')
            setter(msg, _SENTINELS[code](k))
        data = serialize_message(msg)
        order = '<' if data[1] == 1 else '>'  # CDR encapsulation: 0x0001 little endian
        self._structs, self._offsets = [], []
        for k, (_, code) in enumerate(slots):
            s = struct.Struct(order + code)
            packed = s.pack(_SENTINELS[code](k))
            at = data.find(packed)
            if at < 0 or data.find(packed, at + 1) >= 0:
                raise ValueError(f'slot {k} ({code}) not found exactly once in the CDR')
            self._structs.append(s)
            self._offsets.append(at)
        self._buf = bytearray(data)
        self._slots = list(zip(self._structs, self._offsets))

    def bytes_for(self, *values):
        buf = self._buf
        for (s, at), v in zip(self._slots, values):
            s.pack_into(buf, at, v)
        return bytes(buf)


def _set_stamp_sec(m, v):
    m.header.stamp.sec = v


def _set_stamp_nanosec(m, v):
    m.header.stamp.nanosec = v


def joint_state_patcher(joint_name, frame_id=''):
    """JointState of one joint: ``bytes_for(sec, nanosec, position, velocity, effort)``."""
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.frame_id = frame_id
    msg.name = [joint_name]
    msg.position, msg.velocity, msg.effort = [0.0], [0.0], [0.0]

    def setter(field):
        return lambda m, v: getattr(m, field).__setitem__(0, v)
    return CdrPatcher(msg, [(_set_stamp_sec, 'i'), (_set_stamp_nanosec, 'I'),
                            (setter('position'), 'd'), (setter('velocity'), 'd'),
                            (setter('effort'), 'd')])


def wrench_torque_z_patcher(frame_id):
    """WrenchStamped with only torque.z set: ``bytes_for(sec, nanosec, torque_z)``."""
    from geometry_msgs.msg import WrenchStamped
    msg = WrenchStamped()
    msg.header.frame_id = frame_id

    def set_z(m, v):
        m.wrench.torque.z = v
    return CdrPatcher(msg, [(_set_stamp_sec, 'i'), (_set_stamp_nanosec, 'I'), (set_z, 'd')])
