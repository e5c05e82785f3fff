"""Instructions per decoded message, for valgrind's callgrind (load-independent; no timing).

    valgrind --tool=callgrind --trace-children=yes --collect-atstart=no \\
        --toggle-collect=functools_reduce .venv/bin/python bench/callgrind_decode.py HOW K TYPE

HOW: rclpy (``deserialize_message`` and the field reads the node made of it) | cdr
(``belt_core.cdr``'s reader, what the nodes use); TYPE: joint_state (a controller's state: the
decode and ``parse_joint_state``) | wrench (a plant's command: the decode, stamp and torque.z).
The message is the plant's own one-joint JointState, or a controller's WrenchStamped. 100
warm-up decodes, then K inside functools.reduce, so that ``--toggle-collect=functools_reduce``
counts exactly those. Divide callgrind's "Collected" by K.
"""

import functools
import sys

from belt_core import cdr
from belt_ros.cdr import joint_state_patcher
from belt_ros.cdr import wrench_torque_z_patcher
from belt_ros.controller_node import parse_joint_state
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState


def _rclpy_joint_state(data):
    """What the controllers did before belt_core.cdr: rclpy's message, then the same checks."""
    m = deserialize_message(data, JointState)
    return parse_joint_state(cdr.JointStateFields(
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, list(m.name),
        m.position, m.velocity, m.effort))


def _rclpy_wrench(data):
    m = deserialize_message(data, WrenchStamped)
    return m.header.stamp.sec, m.header.stamp.nanosec, float(m.wrench.torque.z)


def _cdr_wrench(data):
    w = cdr.read_wrench_stamped(data)
    return w.sec, w.nanosec, w.torque[2]


DECODERS = {
    ('rclpy', 'joint_state'): _rclpy_joint_state,
    ('cdr', 'joint_state'): lambda data: parse_joint_state(cdr.read_joint_state(data)),
    ('rclpy', 'wrench'): _rclpy_wrench,
    ('cdr', 'wrench'): _cdr_wrench,
}


def main(argv):
    if argv[:1] in (['-h'], ['--help']):
        print(__doc__)
        return 0
    if len(argv) != 3 or (argv[0], argv[2]) not in DECODERS or not argv[1].isdigit():
        print(__doc__, file=sys.stderr)
        return 2
    how, k, what = argv[0], int(argv[1]), argv[2]
    if what == 'joint_state':
        data = joint_state_patcher('belt_torsion').bytes_for(12, 345_000_000, 0.02, -2.0, 0.1)
    else:
        data = wrench_torque_z_patcher('belt_torsion').bytes_for(12, 345_000_000, 0.75)
    decode = DECODERS[how, what]
    for _ in range(100):
        decode(data)
    functools.reduce(lambda acc, i: decode(data), range(k), None)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
