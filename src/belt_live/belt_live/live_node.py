"""belt_live: the running graph on a local Foxglove WebSocket (foxglove-sdk), for Foxglove and
Lichtblick: live channels, the nodes' parameters, the reset service.

    belt_live                                        # ws://127.0.0.1:8765
    belt_live --ros-args -p port:=8766 -r __ns:=/joint1

What it does (docs/reports.md, Watching live):

- subscribes to the graph's topics as serialized messages (``raw=True``) and serves each as a
  ROS 2 channel (encoding ``cdr``, schema ``ros2msg`` with the installed .msg text, as in a
  bag): the CDR bytes DDS delivered go to the clients unchanged, nothing is deserialized;
- is one more subscriber and nothing else to the loop: best-effort subscriptions, callbacks
  that only append the bytes to a bounded queue (the oldest entries are not evicted: a message
  that finds the queue full is dropped and counted), and a thread of its own that hands them
  to the server every 5 ms (``POLL``). A topic is subscribed to only while a client watches
  one of its channels (``_sync_subscriptions``): with no client, belt_live is no subscriber
  at all. The server keeps a bounded outbox per client (``message_backlog``; the oldest
  message goes when it is full), so a stalled client costs a fixed amount of memory and never
  blocks anything but its own stream;
- decimated channels ``<topic>/decimated_<n>`` (every n-th message of the topic) for clients
  that want less (a browser plotting a 1 kHz state at 10 Hz); a channel costs nothing while
  no client subscribes to it;
- parameters of belt_plant, belt_mpc and belt_smc by the protocol's getParameters /
  setParameters, forwarded to the nodes' own parameter services (``belt_live.forward``): the
  node validates and its rejection reason reaches the client as a status message;
- the service ``/belt_plant/reset`` (std_srvs/srv/Trigger) forwarded to the plant;
- every client event the server reports (connections, refused handshakes, malformed frames,
  protocol errors, full outboxes) counted in /diagnostics (``belt_live.sdk_events``).

The server binds to loopback unless ``address`` says otherwise: anyone who reaches the port
can read the state, set parameters and reset the joint (the protocol has no authentication;
docs/reports.md and docs/security.md).
"""

import collections
import os
import threading
import time

from belt_core import kinds
from belt_core import topics
from belt_live import forward
from belt_live import sdk_events
from belt_mcap import bagio
from belt_ros import diagnostics
from belt_ros.guard import GuardedNode
from belt_ros.params import descriptor
from belt_ros.params import ParamSpec
from belt_ros.qos import DIAGNOSTICS_QOS
from belt_ros.runtime import DEFAULT_EXECUTOR
from belt_ros.runtime import EXECUTORS
from belt_ros.runtime import run_nodes
from belt_ros.usage import node_usage
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

NODE_NAME = 'belt_live'
PROG = 'belt_live'

SPECS = (
    ParamSpec('address', '127.0.0.1', 'Address the WebSocket server binds to. 127.0.0.1 '
              '(loopback, the default): this machine only. Any other address (0.0.0.0: every '
              'interface) lets whoever reaches the port read the state, set parameters and '
              'reset the joint; the protocol has no authentication (docs/security.md).',
              read_only=True),
    ParamSpec('port', 8765, 'TCP port of the WebSocket server; 0: any free port (the one '
              'chosen is logged and reported in /diagnostics as url).', 0, 65535,
              read_only=True),
    ParamSpec('message_backlog', 256, 'Messages (count) the server holds per client; when a '
              'client falls behind, its oldest message is dropped (its memory stays bounded).',
              4, 65536, read_only=True),
    ParamSpec('queue_depth', 4096, 'Messages (count) held between the subscription callbacks '
              'and the server thread; a message that finds it full is dropped and counted.',
              16, 1000000, read_only=True),
    ParamSpec('decimations', [10, 100], 'Decimation factors (count): for each n, every topic '
              'also has a channel <topic>/decimated_<n> with every n-th message.', 2, 100000,
              read_only=True),
    ParamSpec('nodes', [topics.PLANT_NODE] + [kinds.node_of(c) for c in topics.CONTROLLERS],
              'Nodes whose parameters clients may read and set (names relative to the '
              'namespace).',
              read_only=True),
    ParamSpec('request_timeout', 5.0, 'Longest wait (s) for a node to answer a forwarded '
              'parameter or reset request.', 0.1, 60.0, read_only=True),
    ParamSpec('diagnostics_period', 1.0, 'Period (s) of the /diagnostics report.', 0.1, 60.0,
              read_only=True),
    ParamSpec('executor', DEFAULT_EXECUTOR, 'rclpy executor of the process.', read_only=True,
              choices=EXECUTORS),
)

# What is served: (topic, message class, ROS type name). Relative names, resolved in the node's
# namespace like every node of the graph.
SOURCES = (
    (topics.JOINT_STATE, JointState, 'sensor_msgs/msg/JointState'),
) + tuple(
    (topics.torque_cmd(c), WrenchStamped, 'geometry_msgs/msg/WrenchStamped')
    for c in topics.CONTROLLERS
) + tuple(
    (topics.controller_status(c), String, 'std_msgs/msg/String') for c in topics.CONTROLLERS
) + (
    (topics.DIAGNOSTICS, DiagnosticArray, 'diagnostic_msgs/msg/DiagnosticArray'),
    # The swaps, for the layout's /parameter_events panel (absolute, as rclpy publishes it).
    ('/parameter_events', ParameterEvent, 'rcl_interfaces/msg/ParameterEvent'),
)

POLL = 0.005  # s, the server thread's period (a viewer draws a frame every ~16 ms)
SYNC_PERIOD = 0.1  # s, how often the ROS subscriptions follow the clients' subscriptions
UNSUBSCRIBE_AFTER = 2.0  # s without a client on a topic before its subscription goes

# Best effort: the publishers (reliable) never wait for or resend to this subscriber.
LIVE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.BEST_EFFORT)


def decimated_topic(topic, n):
    """The channel with every n-th message of ``topic``."""
    return f'{topic}/decimated_{n}'


def _srv_parts(srvtype):
    """(request text, response text) of an installed .srv definition ('' if not found)."""
    pkg, _, name = srvtype.split('/')
    for prefix in bagio.ament_prefixes():
        path = os.path.join(prefix, 'share', pkg, 'srv', f'{name}.srv')
        if os.path.isfile(path):
            with open(path, encoding='utf-8') as f:
                lines = f.read().splitlines()
            cut = next((i for i, line in enumerate(lines) if line.strip() == '---'),
                       len(lines))
            return ('\n'.join(lines[:cut]).strip() + '\n',
                    '\n'.join(lines[cut + 1:]).strip() + '\n')
    return '', ''


class _Source:
    """One served topic: its channels, counters and decimation counter."""

    __slots__ = ('topic', 'full', 'decimated', 'received', 'dropped', 'sent', 'seq', 'wanted',
                 'ros', 'sub', 'last_wanted')

    def __init__(self, topic, full, decimated):
        self.topic = topic
        self.full = full
        self.decimated = decimated  # [(n, channel)]
        self.received = 0
        self.dropped = 0
        self.sent = 0
        self.seq = 0
        self.wanted = False  # a client subscribes to one of its channels (server thread sets)
        self.ros = None  # (message class, topic) of the ROS subscription
        self.sub = None  # the ROS subscription while a client watches
        self.last_wanted = 0.0


class LiveNode(GuardedNode, Node):
    """The WebSocket server node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        import foxglove
        from foxglove.websocket import Capability
        for s in SPECS:
            self.declare_parameter(s.name, s.default, descriptor(s))
        cfg = self.cfg = {s.name: self.get_parameter(s.name).value for s in SPECS}
        if cfg['executor'] not in EXECUTORS:
            raise ValueError(f'executor {cfg["executor"]!r}: one of {", ".join(EXECUTORS)}')
        decimations = sorted(set(int(n) for n in cfg['decimations']))
        if any(n < 2 for n in decimations):
            raise ValueError(f'decimations {cfg["decimations"]}: each at least 2')
        self.events = sdk_events.SdkEvents(self.guard.log)
        sdk_events.install(self.events)
        self.forwarder = forward.Forwarder(self, cfg['nodes'], cfg['request_timeout'])
        self.reset_client = self.create_client(Trigger, topics.RESET_SERVICE)
        self.counts = collections.Counter()
        self.count_lock = threading.Lock()
        self.subscriptions_now = 0

        self.fg_context = foxglove.Context()
        defs = bagio.MsgDefs()
        self.sources = []
        for topic, _, msgtype in SOURCES:
            name = self.resolve_topic_name(topic)
            schema = foxglove.Schema(name=msgtype, encoding=bagio.SCHEMA_ENCODING,
                                     data=defs.full_text(msgtype).encode())
            channels = [foxglove.Channel(t, schema=schema, message_encoding='cdr',
                                         context=self.fg_context)
                        for t in [name] + [decimated_topic(name, n) for n in decimations]]
            self.sources.append(_Source(name, channels[0],
                                        list(zip(decimations, channels[1:]))))

        req, res = _srv_parts('std_srvs/srv/Trigger')
        reset_name = self.resolve_service_name(topics.RESET_SERVICE)
        reset = foxglove.Service(
            name=reset_name,
            schema=foxglove.ServiceSchema(
                name='std_srvs/srv/Trigger',
                request=foxglove.MessageSchema(encoding='cdr', schema=foxglove.Schema(
                    name='std_srvs/srv/Trigger_Request', encoding=bagio.SCHEMA_ENCODING,
                    data=req.encode())),
                response=foxglove.MessageSchema(encoding='cdr', schema=foxglove.Schema(
                    name='std_srvs/srv/Trigger_Response', encoding=bagio.SCHEMA_ENCODING,
                    data=res.encode()))),
            handler=self._on_reset_call)
        try:
            self.server = foxglove.start_server(
                name=f'beltdrive {self.get_fully_qualified_name()}',
                host=cfg['address'], port=cfg['port'],
                capabilities=[Capability.Parameters, Capability.Services],
                supported_encodings=['cdr'], services=[reset],
                server_listener=_Listener(self), context=self.fg_context,
                message_backlog_size=cfg['message_backlog'])
        except Exception as exc:  # noqa: B902 - the SDK raises its own error types
            raise ValueError(f'cannot serve on ws://{cfg["address"]}:{cfg["port"]}: '
                             f'{" ".join(str(exc).split())}') from None
        self.url = f'ws://{cfg["address"]}:{self.server.port}'

        self._queue = collections.deque()
        self._running = True
        self._thread = threading.Thread(target=self._serve, name='belt_live_server',
                                        daemon=True)
        self._thread.start()
        for (topic, cls, _), source in zip(SOURCES, self.sources):
            source.ros = (cls, topic)
        self.create_timer(SYNC_PERIOD, self._sync_subscriptions)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              DIAGNOSTICS_QOS)
        self.create_timer(cfg['diagnostics_period'], self._report)
        self.guard_existing()
        where = 'loopback only' if cfg['address'].startswith('127.') or (
            cfg['address'] in ('localhost', '::1')) else 'REACHABLE FROM OTHER MACHINES'
        self.get_logger().info(
            f'serving {len(self.sources)} topics on {self.url} ({where}); open it in Foxglove '
            'or Lichtblick (Open connection -> Foxglove WebSocket) with '
            'config/viewers/belt_foxglove_layout.json')

    # -- data path ------------------------------------------------------------------------
    def _make_callback(self, source):
        queue = self._queue
        limit = self.cfg['queue_depth']

        def callback(data):
            source.received += 1
            if not source.wanted:  # no client on any of its channels
                return
            if len(queue) >= limit:
                source.dropped += 1
                return
            queue.append((source, data, time.time_ns()))
        return callback

    def _serve(self):
        """The server thread: every POLL s, note which topics have subscribers and hand the
        queued messages to their channels (one wake-up per POLL, not one per message)."""
        queue = self._queue
        while self._running:
            time.sleep(POLL)
            for source in self.sources:
                source.wanted = source.full.has_sinks() or any(
                    ch.has_sinks() for _, ch in source.decimated)
            while queue:
                source, data, t_ns = queue.popleft()
                try:
                    self._log_one(source, data, t_ns)
                except Exception as exc:  # noqa: B902 - the thread must outlive any message
                    self.guard.failure('server thread', exc)

    def _sync_subscriptions(self):
        """Subscribe to a topic while a client watches one of its channels, and unsubscribe
        ``UNSUBSCRIBE_AFTER`` s after the last one left (executor thread: rclpy entities are
        made and destroyed where the executor runs)."""
        now = time.monotonic()
        for source in self.sources:
            if source.wanted:
                source.last_wanted = now
                if source.sub is None:
                    cls, topic = source.ros
                    source.sub = self.create_subscription(
                        cls, topic, self._make_callback(source), LIVE_QOS, raw=True)
            elif source.sub is not None and now - source.last_wanted > UNSUBSCRIBE_AFTER:
                self.destroy_subscription(source.sub)
                source.sub = None

    def _log_one(self, source, data, t_ns):
        source.seq += 1
        if source.full.has_sinks():
            source.full.log(data, log_time=t_ns)
            source.sent += 1
        for n, channel in source.decimated:
            if source.seq % n == 0 and channel.has_sinks():
                channel.log(data, log_time=t_ns)
                source.sent += 1

    # -- parameters and services (called from the SDK's threads) ---------------------------
    def count(self, key, n=1):
        with self.count_lock:
            self.counts[key] += n

    def get_parameters(self, names):
        import foxglove
        self.count('param_get_requests')
        try:
            found, problems = self.forwarder.get(list(names))
        except Exception as exc:  # noqa: B902 - a client request never ends the server
            found, problems = [], [f'{type(exc).__name__}: {exc}']
        for text in problems:
            self._tell('param_get_problems', f'getParameters: {text}')
        return [_fg_parameter(foxglove, name, value, rtype) for name, value, rtype in found]

    def set_parameters(self, params):
        import foxglove
        self.count('param_set_requests')
        items = [(p.name, p.get_value()) for p in params]
        try:
            rejected = self.forwarder.set(items)
        except Exception as exc:  # noqa: B902
            rejected = [(name, f'{type(exc).__name__}: {exc}') for name, _ in items]
        for name, reason in rejected:
            self.count('param_rejected')
            self._tell('param_rejected', f'setting {name} failed: {reason}')
        self.count('param_set', len(items) - len(rejected))
        # The answer holds every parameter asked about, with the value the node now has.
        found, _ = self.forwarder.get([name for name, _ in items]) if items else ([], [])
        return [_fg_parameter(foxglove, name, value, rtype) for name, value, rtype in found]

    def _tell(self, key, text):
        """A status message to the clients and a throttled warning in the log."""
        from foxglove import StatusLevel
        self.guard.log(f'live:{key}', 'warning', text)
        try:
            self.server.publish_status(text, StatusLevel.Warning)
        except Exception:  # noqa: B902 - a stopped server does not take statuses
            pass

    def _on_reset_call(self, request):
        self.count('reset_calls')
        try:
            res = self.forwarder.call(self.reset_client, Trigger.Request(), 'reset',
                                      resend=False)
        except forward.ForwardError as exc:
            self.count('reset_failed')
            raise RuntimeError(str(exc)) from None
        return serialize_message(res)

    # -- diagnostics and shutdown ---------------------------------------------------------
    def values(self):
        """The /diagnostics key-values (totals)."""
        out = {'url': self.url, 'subscriptions': self.subscriptions_now,
               'message_backlog': self.cfg['message_backlog'],
               'queue_length': len(self._queue)}
        sdk = self.events.snapshot()
        out['clients'] = sdk['connections'] - sdk['disconnections']
        out.update({f'{k}_total': v for k, v in sdk.items()})
        with self.count_lock:
            out.update({f'{k}_total': v for k, v in sorted(self.counts.items())})
        out['ros_subscriptions'] = sum(s.sub is not None for s in self.sources)
        out['received_total'] = sum(s.received for s in self.sources)
        out['queue_dropped_total'] = sum(s.dropped for s in self.sources)
        out['sent_total'] = sum(s.sent for s in self.sources)
        for s in self.sources:
            key = s.topic.strip('/').replace('/', '.')
            out[f'{key}.received_total'] = s.received
            out[f'{key}.queue_dropped_total'] = s.dropped
            out[f'{key}.sent_total'] = s.sent
        out.update(self.guard.values())
        return out

    def _report(self):
        values = self.values()
        window = self.guard.take_window()
        dropped = values['queue_dropped_total']
        level, message = diagnostics.OK, f'{values["clients"]} client(s) on {self.url}'
        if dropped or window:
            level = diagnostics.WARN
            message += f'; {dropped} message(s) dropped before the server, ' \
                       f'{sum(window.values())} rejection(s) in this period'
        status = diagnostics.status(f'{NODE_NAME}: server', level, message, values)
        self.diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))

    def close(self):
        """Stop the server thread and the server (idempotent)."""
        if not self._running:
            return
        self._running = False
        self._thread.join(timeout=2.0)
        try:
            self.server.stop()
        except Exception:  # noqa: B902 - already stopped
            pass

    def stop_threads(self):
        """The server thread stops before the executor and the nodes go (belt_ros.runtime)."""
        if hasattr(self, '_running'):
            self.close()

    def destroy_node(self):
        self.stop_threads()
        return super().destroy_node()


def _fg_parameter(foxglove, name, value, rtype):
    """A foxglove Parameter of a ROS value (doubles with the Float64 hint)."""
    from rcl_interfaces.msg import ParameterType as RosType
    if rtype == RosType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=float(value), type=foxglove.ParameterType.Float64)
    if rtype == RosType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(name, value=[float(x) for x in value],
                                  type=foxglove.ParameterType.Float64Array)
    if rtype == RosType.PARAMETER_BYTE_ARRAY:
        return foxglove.Parameter(name, value=bytes(b[0] if isinstance(b, bytes) else b
                                                    for b in value))
    return foxglove.Parameter(name, value=list(value) if isinstance(value, tuple) else value)


class _Listener:
    """The server's callbacks (SDK threads): parameters and subscription counts."""

    def __init__(self, node):
        self.node = node

    def on_subscribe(self, client, channel):
        with self.node.count_lock:
            self.node.subscriptions_now += 1
            self.node.counts['subscribes'] += 1

    def on_unsubscribe(self, client, channel):  # also for each subscription of a client gone
        with self.node.count_lock:
            self.node.subscriptions_now -= 1

    def on_get_parameters(self, client, param_names, request_id=None):
        return self.node.get_parameters(param_names)

    def on_set_parameters(self, client, parameters, request_id=None):
        return self.node.set_parameters(parameters)


def usage():
    summary = ('The running beltdrive graph on a local Foxglove WebSocket (foxglove-sdk): '
               'live ROS 2 channels (CDR passed through), parameters forwarded to the nodes, '
               'the reset service. Open the url in Foxglove or Lichtblick.')
    interfaces = [f'subscribes (best effort, serialized, while a client watches it): {t}'
                  for t, _, _ in SOURCES]
    interfaces += ['serves on ws://ADDRESS:PORT: each topic and <topic>/decimated_<n>; '
                   'parameters <node>.<name> of the nodes; service /belt_plant/reset',
                   f'publishes {topics.DIAGNOSTICS} (belt_live: server): clients, drops, '
                   'refused handshakes, malformed frames']
    return node_usage(PROG, summary, [('', list(SPECS))], interfaces)


def main(args=None):
    def build():
        node = LiveNode()
        return [node], node.cfg['executor']
    return run_nodes(PROG, build, args, usage)


if __name__ == '__main__':
    raise SystemExit(main())
