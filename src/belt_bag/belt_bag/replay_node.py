"""belt_replay: publish a bag's messages with their original timing (no rosbag2 needed).

Reads bags from belt_record, rosbag2 (``-s mcap``) or any rosbag2-compatible writer, a bag
directory or one ``.mcap`` file, also one whose writer was killed (no summary: read up to the
last complete chunk). Messages are published as the stored CDR bytes, on publishers with the
recorded QoS (reliability/durability), at ``log_time`` spacing divided by ``rate``.

    belt_replay --ros-args -p bag:=bags/run1 -p rate:=2.0 -p topics:="['/belt/joint_state']" \
        -p remap:="['/belt/joint_state:=/replay/joint_state']" -p clock:=100.0

Exit codes: 0 done; 2 the bag cannot be read (missing, not MCAP, corrupt summary, bad
parameters); 3 the bag was replayed up to a truncated or corrupt part (the error says where).
"""

import sys
import time

from belt_core.stats import percentile
from belt_bag.record_node import message_class
from belt_bag import cli
from belt_mcap import bagio
from belt_core import topics as names
from rcl_interfaces.msg import ParameterDescriptor
from belt_ros.runtime import EXIT_BAD_CONFIG
from belt_ros.runtime import finish_rclpy
from belt_ros.runtime import init_rclpy
from belt_ros.runtime import one_line
from belt_ros.runtime import STARTUP_ERRORS
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

PARAMS = {
    'bag': ('', 'bag directory or .mcap file to replay'),
    'rate': (1.0, 'playback speed factor (2.0 = twice as fast)'),
    'start_offset': (0.0, 's into the bag where playback starts'),
    'loop': (False, 'start over at the end'),
    'topics': ([''], "topics to replay; [''] = all"),
    'remap': ([''], "renames as 'from:=to' (bag topic name on the left)"),
    'clock': (0.0, 'Hz: publish /clock with the bag time at this rate (0 = no /clock)'),
    'delay': (0.0, 's to wait after creating the publishers, before the first message'),
    'wait_for_subscribers': (0, 'wait until every publisher has this many subscribers'),
    'wait_timeout': (10.0, 's: longest wait for subscribers (then play anyway, with a warning)'),
}

# KEEP_LAST depth of a replay publisher at the least: a reliable writer overwrites its oldest
# sample once this many are not yet acknowledged, so a reader stalled longer than this many
# messages' spacing loses them (100 was 50 ms at 2 kHz: a loaded reader lost replayed states).
MIN_DEPTH = 1000
# s: at the end, the longest wait for every reader to acknowledge the last messages before the
# publishers go (a writer destroyed first takes its unacknowledged samples with it).
ACK_TIMEOUT = 5.0


def publisher_qos(offered):
    """Publisher QoS from the recorded offered profiles (rosbag2 play's choice, simplified)."""
    latched = bool(offered) and all(p.get('durability') == 'transient_local' for p in offered)
    best_effort = bool(offered) and all(p.get('reliability') == 'best_effort' for p in offered)
    depths = [int(p.get('depth') or 0) for p in offered]
    depth = max(depths + [0])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=(depth or 10) if latched else max(depth, MIN_DEPTH),
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def parse_remaps(entries):
    """['a:=b', ...] -> {a: b}; ValueError naming the bad entry."""
    out = {}
    for entry in entries:
        if not entry:
            continue
        src, sep, dst = entry.partition(':=')
        if not sep or not src or not dst:
            raise ValueError(f"remap entry {entry!r}: expected 'from:=to'")
        out[src] = dst
    return out


class Replayer(Node):
    """Publishers for a bag's topics and the timed publishing loop (run from main)."""

    def __init__(self, **kwargs):
        super().__init__(names.REPLAY_NODE, **kwargs)
        for name, (default, desc) in PARAMS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=desc, read_only=True))
        self.cfg = {name: self.get_parameter(name).value for name in PARAMS}
        if not self.cfg['bag']:
            raise bagio.BagError("parameter 'bag' is empty: give a bag directory or .mcap file")
        if self.cfg['rate'] <= 0.0:
            raise bagio.BagError(f"parameter 'rate' = {self.cfg['rate']}: must be > 0")
        try:
            self.remaps = parse_remaps(self.cfg['remap'])
        except ValueError as exc:
            raise bagio.BagError(str(exc)) from None
        self.reader = bagio.BagReader(self.cfg['bag'])
        wanted = {t for t in self.cfg['topics'] if t}
        self.publishers_ = {}
        for info in self.reader.topics.values():
            if wanted and info.name not in wanted:
                continue
            try:
                cls = message_class(info.msgtype)
            except (ImportError, AttributeError, bagio.BagError) as exc:
                self.get_logger().warn(f'skipping {info.name}: type {info.msgtype!r} not '
                                       f'available here ({exc})')
                continue
            out = self.remaps.get(info.name, info.name)
            self.publishers_[info.name] = self.create_publisher(
                cls, out, publisher_qos(info.qos))
        missing = wanted - set(self.reader.topics)
        if missing:
            self.get_logger().warn(f'not in the bag: {", ".join(sorted(missing))}')
        self.clock_pub = None
        if self.cfg['clock'] > 0.0:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = self.create_publisher(Clock, names.CLOCK, 10)
        self.lateness = []  # s, actual minus intended publish time
        self.published = 0
        self.get_logger().info(
            f'replaying {len(self.publishers_)} topic(s) from {self.reader.path} '
            f'({self.reader.message_count} messages, rate {self.cfg["rate"]})')

    def wait_for_subscribers(self):
        want = self.cfg['wait_for_subscribers']
        if want <= 0:
            return True
        deadline = time.monotonic() + self.cfg['wait_timeout']
        while self.context.ok():
            short = [t for t, p in self.publishers_.items() if p.get_subscription_count() < want]
            if not short:
                return True
            if time.monotonic() > deadline:
                self.get_logger().warn(f'playing without {want} subscriber(s) on: '
                                       + ', '.join(short))
                return False
            time.sleep(0.05)
        return False

    def wait_for_acks(self, timeout=ACK_TIMEOUT):
        """Until every reliable reader acknowledged every message (at most ``timeout`` s in
        all); False if one did not (its messages may be lost when the publishers go)."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout
        ok = True
        for pub in self.publishers_.values():
            left = max(0.0, deadline - time.monotonic())
            try:
                ok = pub.wait_for_all_acked(Duration(seconds=left)) and ok
            except Exception:  # noqa: B902 - the context went down (a signal)
                return False
        return ok

    def _publish_clock(self, bag_ns):
        from rosgraph_msgs.msg import Clock
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 10**9)
        self.clock_pub.publish(msg)

    def _sleep_until(self, target, bag_at):
        """Sleep until monotonic ``target``; publish /clock meanwhile; False if shut down."""
        period = 1.0 / self.cfg['clock'] if self.clock_pub else None
        while self.context.ok():
            now = time.monotonic()
            if self.clock_pub and now >= self._next_clock:
                self._publish_clock(bag_at(now))
                self._next_clock = now + period
            remaining = target - now
            if remaining <= 0:
                return True
            step = remaining if period is None else min(remaining, self._next_clock - now)
            time.sleep(max(0.0, min(step, 0.05)))
        return False

    def play_once(self):
        """One pass over the bag; False if interrupted."""
        rate = self.cfg['rate']
        offset_ns = int(self.cfg['start_offset'] * 1e9)
        topics = set(self.publishers_)
        first = None
        wall0 = None
        self._next_clock = 0.0
        for msg in self.reader.messages(topics=topics):
            if first is None:
                first = msg.log_time + offset_ns
            if msg.log_time < first:
                continue
            if wall0 is None:
                wall0 = time.monotonic()

            # The bag time at wall time ``now``, never past the message to publish next: a
            # replay running late (a loaded machine) must not put /clock ahead of the
            # messages it has not published yet, nor past the bag's end.
            def bag_at(now, first=first, wall0=wall0, limit=msg.log_time):
                return min(first + (now - wall0) * rate * 1e9, limit)
            target = wall0 + (msg.log_time - first) / 1e9 / rate
            if not self._sleep_until(target, bag_at):
                return False
            try:
                self.publishers_[msg.topic].publish(msg.data)
            except Exception:  # noqa: B902 - context shut down by a signal mid-publish
                if not self.context.ok():
                    return False
                raise
            self.lateness.append(time.monotonic() - target)
            self.published += 1
        return True


def main(args=None):
    try:
        flags = cli.replay_overrides(args, PARAMS)
    except cli.Exit as exc:
        return exc.emit()
    if not init_rclpy('belt_replay', cli.ros_args(args)):
        return EXIT_BAD_CONFIG
    node = None
    code = 0
    try:
        try:
            node = Replayer(parameter_overrides=cli.as_parameters(flags))
        except STARTUP_ERRORS as exc:
            sys.stderr.write(f'belt_replay: error: invalid parameters: {one_line(exc)}\n')
            return EXIT_BAD_CONFIG
        if node.cfg['delay'] > 0:
            time.sleep(node.cfg['delay'])
        node.wait_for_subscribers()
        while node.context.ok():
            if not node.play_once() or not node.cfg['loop']:
                break
        if node.context.ok() and not node.wait_for_acks():
            node.get_logger().warn(f'a reader did not acknowledge the last messages within '
                                   f'{ACK_TIMEOUT:g} s: it may miss them')
        if node.reader.problems:
            for problem in node.reader.problems:
                sys.stderr.write(f'belt_replay: error: {problem}\n')
            code = 3
        lat = node.lateness
        sys.stdout.write(
            f'published {node.published} messages; lateness p50 '
            f'{percentile(lat, 50) * 1e3:.3f} ms, p99 {percentile(lat, 99) * 1e3:.3f} ms, '
            f'max {max(lat, default=0.0) * 1e3:.3f} ms\n')
    except bagio.BagError as exc:
        sys.stderr.write(f'belt_replay: error: {exc}\n')
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():  # a publish or a wait racing the SIGINT shutdown is not an error
            raise
    finally:
        if node is not None:
            if getattr(node, 'reader', None) is not None:
                node.reader.close()
            node.destroy_node()
        finish_rclpy()
    return code


if __name__ == '__main__':
    sys.exit(main())
