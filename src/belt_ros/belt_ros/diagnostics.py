"""/diagnostics messages (diagnostic_msgs/DiagnosticArray, ~1 Hz) and their window counters.

A loop's rate, jitter and deadline misses are ``belt_core.stats.LoopStats`` (loop maths, also
used by belt_control's loop process). Counters that matter over the whole run (misses,
fallbacks, statuses) are also kept as totals.

The builders are plain functions so nodes stay thin. ``status()`` makes a light ``Status``
record (no ROS message objects); ``cdr(stamp_ns, statuses)`` serializes the DiagnosticArray in
pure Python and a node publishes those bytes (``publish``). rclpy's ``publish(msg)`` of the
same array converts ~200 KeyValue objects to C in one call that holds the GIL for 0.75-0.96 ms
on the 2-core machine (2026-12-20, 4 statuses of 40 values): every diagnostics period a loop
thread in the same process (belt_control's) could not run for that long. The Python encoder
releases the GIL between bytecodes like any Python code, and ``publish(bytes)`` takes 33-62 us.
``array()`` still builds the ROS message (tests compare the two).
"""

from collections import Counter
import math
import struct
from typing import NamedTuple

from belt_core import topics
from belt_core.control_loop import PLANT_JOINT_KEYS
from belt_core.controller import SAFE_TORQUE
from belt_core.controller import FALLBACK_STATUSES
from belt_core.controller import NO_STATE_STATUSES
from belt_core.stats import summary
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


class SampleWindow:
    """Values collected over one reporting window (e.g. solve times), with percentiles."""

    def __init__(self):
        self.samples = []

    def add(self, value):
        self.samples.append(float(value))

    def take(self):
        """(p50, p99, max) of the window, then clear."""
        out = summary(self.samples)  # belt_core.stats
        self.samples = []
        return out


class StatusCounts:
    """Counts of status strings, per window and in total."""

    def __init__(self):
        self.window = Counter()
        self.total = Counter()

    def add(self, status):
        self.window[status] += 1
        self.total[status] += 1

    def take(self):
        out = dict(self.window)
        self.window = Counter()
        return out


def _fmt(value):
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else f'{value:.6g}'
    return str(value)


class Status(NamedTuple):
    """One diagnostic_msgs/DiagnosticStatus as plain values (``values``: [(key, text)])."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: list


def status(name, level, message, values, hardware_id=''):
    """A ``Status`` with ``values`` (a dict) as (key, text) pairs, formatted as on the wire."""
    lvl = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
    return Status(lvl, str(name), str(message), str(hardware_id),
                  [(str(k), _fmt(v)) for k, v in values.items()])


def plant_status(joint, values, first=None, then=None):
    """The one ``belt_plant: loop`` status of every arrangement.

    ``joint`` holds the values of ``PLANT_JOINT_KEYS``; ``values`` the host's own (its loop
    figures first, they are listed before the joint's). The level and message: ``first`` (a
    (level, message) of the host that outranks the watchdog, or None), else the watchdog's
    ERROR while it trips with an active controller, else ``then`` (a lesser finding of the
    host), else OK, running."""
    out = dict(values)
    out.update({k: joint[k] for k in PLANT_JOINT_KEYS})
    active, source = joint['active_controller'], joint['applied_source']
    if first is not None:
        level, message = first
    elif joint['watchdog_tripped'] and active != topics.OPEN_LOOP:
        level = ERROR
        message = (f'watchdog: no fresh command from {active}, applying safe torque '
                   f'{SAFE_TORQUE:g} N*m')
    elif then is not None:
        level, message = then
    else:
        level, message = OK, f'running, applying {source}'
    return status(f'{topics.PLANT_NODE}: loop', level, message, out,
                  hardware_id=topics.JOINT_NAME)


def plant_findings(source, rejected, publishers=None, cmd_publishers=None, waiting=None):
    """The host's findings for ``plant_status``, one rule for every arrangement: (first, then).

    ``first`` outranks the watchdog: a second publisher on the state topic (``publishers``,
    those beyond the plant's own; None: not counted), else a lockstep plant ``waiting`` (the
    message, or None). ``then`` is a lesser finding: input rejected in the window
    (``rejected``: {key: count}), else several publishers on a command topic
    (``cmd_publishers``: {source: count}, None: not counted)."""
    first = then = None
    if publishers is not None and publishers > 1:
        first = (ERROR, f'{publishers} publishers on {topics.JOINT_STATE} (expected this plant '
                 'only)')
    elif waiting:
        first = (WARN, waiting)
    if rejected:
        then = (WARN, f'running, applying {source}; rejected input ' + _counts(rejected))
    elif cmd_publishers and any(n > 1 for n in cmd_publishers.values()):
        then = (WARN, f'running, applying {source}; several publishers on a command topic: '
                f'{cmd_publishers}')
    return first, then


def source_status(name, label, values, window=None, rejected=None, problem='',
                  publishers=None, active=True):
    """The one /diagnostics status of a command source, for every arrangement (a controller
    node's own, the excitation node's, and belt_control's for the sources it hosts).

    The level and message, most serious first: ERROR for a second publisher on the state topic
    (``publishers`` beyond this node's view of the plant; None: not counted), for invalid
    parameters (``problem``) and, while ``active``, for steps without a usable state in the
    window (``window``: {status: count}); WARN while active for solver fallbacks, then for
    input rejected in the window (``rejected``: {key: count}); else OK, ``label``."""
    window = window or {}
    if publishers is not None and publishers > 1:
        level, message = ERROR, (f'{label}: {publishers} publishers on {topics.JOINT_STATE} '
                                 '(expected one plant)')
    elif problem:
        level, message = ERROR, f'{label}: invalid parameters: {problem}'
    elif active and any(window.get(s) for s in NO_STATE_STATUSES):
        level, message = ERROR, f'{label}: no usable state, sending safe torque'
    elif active and any(window.get(s) for s in FALLBACK_STATUSES):
        level, message = WARN, f'{label}: solver fallbacks'
    elif rejected:
        level, message = WARN, f'{label}: rejected input ' + _counts(rejected)
    else:
        level, message = OK, label
    return status(name, level, message, values, hardware_id=topics.JOINT_NAME)


def _counts(counts):
    return ', '.join(f'{k} x{v}' for k, v in sorted(counts.items()))


def array(stamp, statuses):
    """The ``diagnostic_msgs/DiagnosticArray`` message of ``statuses`` stamped ``stamp``
    (builtin_interfaces/Time)."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    out = []
    for s in statuses:
        st = DiagnosticStatus()
        st.level = bytes([s.level])
        st.name, st.message, st.hardware_id = s.name, s.message, s.hardware_id
        st.values = [KeyValue(key=k, value=v) for k, v in s.values]
        out.append(st)
    msg.status = out
    return msg


_U32 = struct.Struct('<I')
_HEAD = struct.Struct('<iI')
_PAD = (b'', b'\x00\x00\x00', b'\x00\x00', b'\x00')  # to the next multiple of 4, by n % 4


def cdr(stamp_ns, statuses, frame_id=''):
    """The serialized DiagnosticArray of ``statuses`` (``Status``) stamped ``stamp_ns``, as
    ``rclpy.serialization.serialize_message`` gives it up to the padding bytes (rclpy leaves
    those uninitialised; the tests compare the deserialized messages).

    Little-endian XCDR1, alignment counted from the byte after the 4-byte encapsulation
    header. Every field but the level octet (which needs no alignment) is a 4-aligned uint32 or
    a string (uint32 length with the NUL, the bytes, the NUL), so the only state is the offset
    modulo 4.
    """
    head = _HEAD.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)
    parts = [b'\x00\x01\x00\x00', head]
    add = parts.append
    pack = _U32.pack
    pad = _PAD
    n = 0  # offset modulo 4 after the stamp (8 bytes)

    def string(text, n):
        b = text.encode('utf-8', 'replace')
        add(pad[n])
        add(pack(len(b) + 1))
        add(b)
        add(b'\x00')
        return (len(b) + 1) & 3

    n = string(frame_id, n)
    add(pad[n])
    add(pack(len(statuses)))
    n = 0
    for s in statuses:
        add(bytes((s.level & 0xFF,)))  # an octet: no alignment
        n = (n + 1) & 3
        n = string(s.name, n)
        n = string(s.message, n)
        n = string(s.hardware_id, n)
        add(pad[n])
        add(pack(len(s.values)))
        n = 0
        for k, v in s.values:
            n = string(k, n)
            n = string(v, n)
    return b''.join(parts)


def publish(pub, stamp_ns, statuses):
    """Publish ``statuses`` on ``pub`` (a DiagnosticArray publisher) as CDR bytes."""
    pub.publish(cdr(int(stamp_ns), list(statuses)))


def values_of(diag_status):
    """{key: value} of a DiagnosticStatus message or a ``Status`` (for tests and tools)."""
    if isinstance(diag_status, Status):
        return dict(diag_status.values)
    return {kv.key: kv.value for kv in diag_status.values}
