"""belt_ros.diagnostics.cdr: the pure-Python DiagnosticArray encoder against rclpy's own CDR.

rclpy's deserializer is the independent truth: every encoded array must deserialize to the
message ``diagnostics.array`` builds from the same statuses, with the byte length rclpy's own
serializer gives (only padding bytes may differ: rclpy leaves them uninitialised)."""

import math
import random

from belt_ros import diagnostics
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message

ALPHABET = 'abz:_ /é€\u00a0\U0001f600'  # 1 to 4 UTF-8 bytes per character: every alignment


def _text(rng):
    return ''.join(rng.choice(ALPHABET) for _ in range(rng.randrange(0, 10)))


def _statuses(rng):
    return [diagnostics.status(
        _text(rng), rng.randrange(4), _text(rng),
        {_text(rng) + str(i): rng.choice([1.5, -3, True, _text(rng), math.nan, 1e300])
         for i in range(rng.randrange(7))}, hardware_id=_text(rng))
        for _ in range(rng.randrange(6))]


def test_encoder_matches_rclpy_on_random_arrays():
    rng = random.Random(20261220)
    for trial in range(400):
        statuses = _statuses(rng)
        ns = rng.choice([0, 1, 999_999_999, rng.randrange(0, 2**31 * 10**9)])
        frame = _text(rng)
        data = diagnostics.cdr(ns, statuses, frame_id=frame)
        ref = diagnostics.array(Time(sec=ns // 10**9, nanosec=ns % 10**9), statuses)
        ref.header.frame_id = frame
        assert len(data) == len(serialize_message(ref)), trial
        assert deserialize_message(data, DiagnosticArray) == ref, trial


def test_values_are_formatted_as_on_the_wire_and_read_back():
    st = diagnostics.status('belt_plant: loop', diagnostics.WARN, 'running',
                            {'rate_hz': 1000.0, 'n': 3, 'nan': math.nan, 'flag': False})
    msg = deserialize_message(diagnostics.cdr(5, [st]), DiagnosticArray)
    assert msg.status[0].level == diagnostics.WARN  # an octet: bytes of length 1
    assert diagnostics.values_of(msg.status[0]) == diagnostics.values_of(st) == {
        'rate_hz': '1000', 'n': '3', 'nan': 'nan', 'flag': 'False'}
