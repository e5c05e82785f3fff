"""belt_record: record topics of the graph into a rosbag2-compatible MCAP bag (no rosbag2 needed).

Generic serialized subscriptions (``raw=True``, the type class found by name), QoS matched to
the publishers' offered QoS, periodic graph polling for topics that appear later. The DDS
callback only queues the bytes; a writer thread owns the :class:`belt_mcap.bagio.BagWriter`
(compression and file I/O off the executor). SIGINT/SIGTERM: the queue is drained, the file
finished (summary, indexes, metadata) and counts per topic are logged. SIGKILL: everything up to
the last written chunk survives (at most ``chunk_duration`` s or ``chunk_size`` bytes lost).

Executor: the EventsExecutor by default (``executor`` parameter), like the nodes. Its rclpy
7.1 build cannot call a subscription callback that takes the message info (every message
raises ``SystemError: null argument to internal routine`` in spin_once): that, not the late
creation of the subscriptions, is why an earlier attempt recorded nothing. On it the callback
takes the bytes only, so publication-sequence gaps are counted only on ``single_threaded``
(DDS ``message_lost`` events and backlog drops are counted on both).

A topic seen with several types (a stray publisher of another type) is re-checked at every
graph poll: one of the project's topics is recorded with the type the project's nodes publish
(``belt_mcap.baglog.EXPECTED_TYPES``), any other topic once a single type is left.

    belt_record --ros-args -p output:=bags/run1 -p topics:="['/belt/joint_state']"
"""

import collections
import importlib
import re
import signal
import sys
import threading
import time

from belt_bag import cli
from belt_mcap import bagio
from belt_mcap.baglog import EXPECTED_TYPES
from belt_core import topics as names
from rcl_interfaces.msg import ParameterDescriptor
from belt_ros.guard import GuardedNode
from belt_ros.runtime import DEFAULT_EXECUTOR
from belt_ros.runtime import EXECUTORS
from belt_ros.runtime import EXIT_BAD_CONFIG
from belt_ros.runtime import finish_rclpy
from belt_ros.runtime import init_rclpy
from belt_ros.runtime import make_executor
from belt_ros.runtime import one_line
from belt_ros.runtime import spin_executor
from belt_ros.runtime import STARTUP_ERRORS
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

_INF_NS = (1 << 63) - 1

PARAMS = {
    # name: (default, description)
    'output': ('', 'bag directory (rosbag2 layout) or a .mcap file path; '
                   "'' = bags/belt_<date>_<time>"),
    'topics': ([''], "topics to record (absolute or relative names); [''] = every topic"),
    'regex': ('', 'record only topics matching this regular expression (re.search)'),
    'exclude_regex': ('', 'do not record topics matching this regular expression'),
    'include_hidden': (False, 'also record hidden topics (a name token starting with _)'),
    'discovery_period': (0.5, 's between graph polls for new topics'),
    'chunk_size': (1 << 20, 'bytes of uncompressed data per MCAP chunk'),
    'chunk_duration': (1.0, 's: a chunk is written at the latest this long after it opened '
                            '(bound on loss if killed)'),
    'compression': ('zstd', 'chunk compression: zstd, lz4 or none'),
    'split_size': (0, 'bytes per file before a new file starts (0 = no split)'),
    'split_duration': (0.0, 's per file before a new file starts (0 = no split)'),
    'queue_depth': (1000, 'KEEP_LAST depth of each subscription'),
    'max_backlog': (200000, 'messages queued for the writer before new ones are dropped'),
    'executor': (DEFAULT_EXECUTOR, 'rclpy executor: events (rclpy.experimental.EventsExecutor) '
                                   'or single_threaded (also counts publication-sequence gaps)'),
}


def _duration(d):
    ns = d.nanoseconds
    if ns <= 0 or ns >= _INF_NS or ns >= 0x7FFFFFFF * 10**9:
        return dict(bagio.qos_profile()['deadline'])
    return {'sec': ns // 10**9, 'nsec': ns % 10**9}


def _enum_name(value):
    return value.name.lower() if hasattr(value, 'name') else str(value)


def offered_qos(endpoint_qos):
    """rclpy QoSProfile of a discovered publisher -> rosbag2 v9 profile dict."""
    q = endpoint_qos
    return bagio.qos_profile(
        history=_enum_name(HistoryPolicy(q.history)), depth=q.depth,
        reliability=_enum_name(ReliabilityPolicy(q.reliability)),
        durability=_enum_name(DurabilityPolicy(q.durability)),
        deadline=_duration(q.deadline), lifespan=_duration(q.lifespan),
        liveliness=_enum_name(q.liveliness),
        liveliness_lease_duration=_duration(q.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def request_qos(offered, depth):
    """A subscription QoS compatible with every offered profile (rosbag2's adaptation)."""
    reliable = bool(offered) and all(p['reliability'] == 'reliable' for p in offered)
    latched = bool(offered) and all(p['durability'] == 'transient_local' for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                    else DurabilityPolicy.VOLATILE))


def message_class(msgtype):
    """Python class of 'pkg/msg/Type' (or pkg/srv, pkg/action) through importlib."""
    pkg, sub, name = bagio.normalize_type(msgtype).split('/')
    module = importlib.import_module(f'{pkg}.{sub}')
    return getattr(module, name)


def is_hidden(topic):
    return any(tok.startswith('_') for tok in topic.split('/') if tok)


class _Stats:
    __slots__ = ('received', 'dropped', 'lost', 'gaps', 'last_seq', 'single_pub')

    def __init__(self):
        self.received = 0
        self.dropped = 0  # backlog full (ours)
        self.lost = 0  # DDS message_lost events
        self.gaps = 0  # publication sequence gaps (single-publisher topics)
        self.last_seq = None
        self.single_pub = False


def pick_type(topic, types):
    """The type to record ``topic`` with, or None (not yet: ambiguous or foreign).

    A topic of the beltdrive graph is recorded only with the type its nodes publish, whatever
    else appears on it; any other topic once it has a single type.
    """
    expected = EXPECTED_TYPES.get(topic)
    if expected is not None:
        return expected if expected in types else None
    return types[0] if len(types) == 1 else None


class Recorder(GuardedNode, Node):
    """Subscribes to the selected topics and hands serialized messages to a writer thread."""

    def __init__(self, **kwargs):
        super().__init__(names.RECORD_NODE, **kwargs)
        for name, (default, desc) in PARAMS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=desc, read_only=True))
        p = {name: self.get_parameter(name).value for name in PARAMS}
        if p['executor'] not in EXECUTORS:
            raise bagio.BagError(f"parameter 'executor' = {p['executor']!r}: must be one of "
                                 f'{", ".join(EXECUTORS)}')
        self.cfg = p
        self._with_info = p['executor'] == 'single_threaded'
        self._wanted = {self._resolve(t) for t in p['topics'] if t}
        try:
            self._regex = re.compile(p['regex']) if p['regex'] else None
            self._exclude = re.compile(p['exclude_regex']) if p['exclude_regex'] else None
        except re.error as exc:
            raise bagio.BagError(f'bad regex: {exc}') from None
        output = p['output'] or time.strftime('bags/belt_%Y%m%d_%H%M%S')
        self.writer = bagio.BagWriter(
            output, chunk_size=p['chunk_size'], chunk_duration=p['chunk_duration'],
            compression=p['compression'], split_size=p['split_size'],
            split_duration=p['split_duration'])
        self.stats = {}
        self._subs = {}
        self._skipped = set()
        self._ambiguous = {}  # topic -> the type list last warned about
        self._queue = collections.deque()
        self._stop = threading.Event()
        self._error = None
        self._thread = threading.Thread(target=self._write_loop, name='bag_writer', daemon=True)
        self._thread.start()
        self.get_logger().info(f'recording to {self.writer.path} (chunks of '
                               f'{p["chunk_size"]} B or {p["chunk_duration"]} s, '
                               f'{p["compression"]})')
        try:
            self._discover()
            self.create_timer(p['discovery_period'], self._discover)
            self.create_timer(0.2, self._check_writer)
            self.guard_existing()
        except BaseException:  # e.g. SIGINT shut the context down mid-start: a valid bag
            self.finish()
            raise

    def _check_writer(self):
        """A failed write (disk full, file gone) stops the recorder at once, loudly."""
        if self._error is not None:
            self.get_logger().error(f'writing {self.writer.path} failed: {self._error}; '
                                    'stopping the recording')
            self.context.try_shutdown()

    def _resolve(self, topic):
        try:
            return self.resolve_topic_name(topic)
        except Exception:  # noqa: B902 - older rclpy without resolve_topic_name
            return topic if topic.startswith('/') else '/' + topic

    def _selected(self, topic):
        if self._wanted and topic not in self._wanted:
            return False
        if not self._wanted and not self.cfg['include_hidden'] and is_hidden(topic):
            return False
        if self._regex and not self._regex.search(topic):
            return False
        if self._exclude and self._exclude.search(topic):
            return False
        return True

    def _discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped or not self._selected(topic):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue  # subscribers only: wait until someone publishes
            msgtype = pick_type(topic, types)
            if (len(types) != 1 or msgtype is None) and self._ambiguous.get(topic) != types:
                self._ambiguous[topic] = types
                self.get_logger().warn(
                    f'{topic} has type(s) {types}: ' + (
                        f'recording {msgtype} (what the beltdrive nodes publish)' if msgtype
                        else 'not recording it until it has '
                        + (f'{EXPECTED_TYPES[topic]} (what the beltdrive nodes publish)'
                           if topic in EXPECTED_TYPES else 'a single type')
                        + ' (checked at every poll)'))
            if msgtype is None:
                continue
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, bagio.BagError) as exc:
                self.get_logger().warn(f'not recording {topic}: type {msgtype} not importable '
                                       f'({exc})')
                self._skipped.add(topic)
                continue
            offered = [offered_qos(e.qos_profile) for e in pubs]
            qos = request_qos(offered, self.cfg['queue_depth'])
            stats = self.stats[topic] = _Stats()
            stats.single_pub = len(pubs) == 1
            self._queue.append(('topic', topic, msgtype, offered))
            self._subs[topic] = self.create_subscription(
                cls, topic, self._make_callback(topic, stats), qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    message_lost=self._make_lost(stats), use_default_callbacks=False))
            self.get_logger().info(
                f'recording {topic} [{msgtype}] {qos.reliability.name.lower()}/'
                f'{qos.durability.name.lower()} ({len(pubs)} publisher(s))')
        for topic, stats in self.stats.items():  # gap counting only with one publisher
            if stats.single_pub and self.count_publishers(topic) > 1:
                stats.single_pub = False

    def _make_callback(self, topic, stats):
        queue = self._queue
        clock = self.get_clock()
        limit = self.cfg['max_backlog']

        def callback(data):
            if len(queue) >= limit:
                stats.received += 1
                stats.dropped += 1
                return
            stats.received += 1
            queue.append((topic, data, clock.now().nanoseconds))

        if not self._with_info:
            return callback

        def callback_with_info(data, info):
            seq = info.get('publication_sequence_number') if stats.single_pub else None
            if seq:
                if stats.last_seq is not None and seq > stats.last_seq + 1:
                    stats.gaps += seq - stats.last_seq - 1
                stats.last_seq = seq
            callback(data)
        return callback_with_info

    @staticmethod
    def _make_lost(stats):
        def on_lost(info):
            stats.lost += info.total_count_change
        return on_lost

    def _write_loop(self):
        queue = self._queue
        writer = self.writer
        try:
            while True:
                try:
                    item = queue.popleft()
                except IndexError:
                    if self._stop.is_set():
                        return
                    writer.tick()
                    time.sleep(0.002)
                    continue
                if item[0] == 'topic':
                    writer.add_topic(item[1], item[2], item[3])
                else:
                    writer.write(item[0], item[1], item[2])
        except Exception as exc:  # noqa: B902 - reported by finish(), never silently lost
            self._error = exc

    @property
    def backlog(self):
        return len(self._queue)

    def readable_counts(self):
        """{topic: messages} a reader finds in the bag's files as they are on disk now.

        After a failed write (a full disk) the writer's own bookkeeping cannot say which
        chunk made it: ENOSPC may strike after a chunk record is complete but before its
        message index is, so a chunk the writer never saw finished is readable, and the
        open one is not; the counts once differed from the file by about a chunk both ways
        (4,480 claimed against 3,274 readable; 2,028 against 3,032). The reader decides."""
        counts = {}
        try:
            with bagio.BagReader(self.writer.path) as r:
                for m in r.messages():
                    counts[m.topic] = counts.get(m.topic, 0) + 1
        except (bagio.BagError, OSError):
            pass
        return counts

    @property
    def failed(self):
        """Whether writing the bag failed (the error is in the summary and the log)."""
        return self._error is not None

    def finish(self):
        """Drain the queue, finish the bag, return the lines of the summary."""
        self._stop.set()
        self._thread.join()
        if self._error is None:
            self.writer.close()
            counts = {name: t.count for name, t in self.writer.topics.items()}
        else:
            counts = self.readable_counts()  # what a reader finds, not what was handed over
        lines = [f'bag {self.writer.path}: {sum(counts.values())}'
                 f' messages in {len(self.writer.files)} file(s)']
        if self._error is not None:
            lines.append(f'writer failed: {self._error}')
        total_drop = 0
        for topic in sorted(self.stats):
            s = self.stats[topic]
            kept = counts.get(topic, 0)
            if self._error is None:
                unwritten = 0
            else:
                # What arrived but is not readable in the file is lost.
                unwritten = max(0, s.received - s.dropped - kept)
            drops = s.dropped + s.lost + s.gaps + unwritten
            total_drop += drops
            gaps = s.gaps if self._with_info else 'n/a'
            lines.append(f'  {topic}: {kept} recorded, {drops} dropped '
                         f'(backlog {s.dropped}, lost {s.lost}, sequence gaps {gaps}, '
                         f'unwritten {unwritten})')
        lines.append(f'dropped total: {total_drop}')
        if not self._with_info:
            # The EventsExecutor gives a callback no message info (rclpy 7.1: a two-argument
            # raw callback raises in spin_once), so no publication sequence numbers. 'lost'
            # is then only what DDS reported: at 1 kHz on a full machine a bag lacked 1,534
            # states in a 15 s window, the summary 476 over the whole run (docs/
            # benchmarks_nodes.md, 2026-12-25).
            lines.append('sequence gaps are counted with executor:=single_threaded only; '
                         "'lost' here is what DDS reported, and a sample a depth-1 publisher "
                         'overwrote before this reader had it may be missing from both')
        return lines


def main(args=None):
    try:
        flags = cli.record_overrides(args, PARAMS)
    except cli.Exit as exc:
        return exc.emit()
    if not init_rclpy('belt_record', cli.ros_args(args)):
        return EXIT_BAD_CONFIG
    node = None
    code = 0
    try:
        node = Recorder(parameter_overrides=cli.as_parameters(flags))
    except bagio.BagError as exc:
        sys.stderr.write(f'belt_record: error: {exc}\n')
        finish_rclpy()
        return EXIT_BAD_CONFIG
    except STARTUP_ERRORS as exc:
        sys.stderr.write(f'belt_record: error: invalid parameters: {one_line(exc)}\n')
        finish_rclpy()
        return EXIT_BAD_CONFIG
    except (RCLError, ExternalShutdownException):
        if rclpy.ok():
            raise
        return 0  # stopped during start-up (SIGINT, SIGTERM); the recorder closed its bag
    executor = make_executor(node.cfg['executor'])
    executor.add_node(node)
    try:
        spin_executor(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():  # e.g. 'failed to initialize wait set' racing a SIGTERM: not an error
            raise
    finally:
        # A second SIGINT/SIGTERM (a supervisor's or an impatient user's) must not cut the
        # bag short while it is being finished; SIGKILL still ends it (docs/bags.md).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        # The summary is the result of the run; printed, because the context (and /rosout)
        # is already down when a signal stopped the spin.
        lines = node.finish()
        sys.stdout.write('\n'.join(lines) + '\n')
        sys.stdout.flush()
        if node.failed:
            code = 1
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        finish_rclpy()
    return code


if __name__ == '__main__':
    sys.exit(main())
