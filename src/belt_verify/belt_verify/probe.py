"""The one probe: an rclpy node that watches and drives a running belt graph from outside.

belt_demo, belt_faults, belt_soak, the node benchmark and the end-to-end tests all use it. It
records what the graph publishes (states, both command topics, controller statuses,
/diagnostics) with the wall-clock arrival time of each sample, publishes states when a test
injects them, and calls services (parameters, the plant's reset). Every wait is bounded and
raises ``TimeoutError`` naming what it waited for.

Records (tuples, so a long run stays cheap):
- ``states``: (stamp_ns, alpha, alpha_dot, effort, wall_s); a malformed sample gives NaN fields;
- ``commands[c]``: (stamp_ns, u, wall_s); ``status[c]``: (stamp_ns, status, u, message, wall_s);
- ``diag``: status name -> (level, message, values) of the newest array; ``diag_log``: every
  status as (wall_s, name, level, message, values, stamp_s): arrival, and the array's header
  stamp (when its node published it; under load an array can arrive much later).

The probe is hostile-input proof itself: it subscribes to raw bytes and decodes them, counting
what does not deserialize in ``malformed`` (a fuzz run sends garbage on the topics it watches).
Bytes the probe published itself (``publish_raw``) are not recorded as the graph's: a fuzzed
state that happens to decode is not mistaken for one of the plant's.
"""

import json
import math
import os
import time

from belt_core import cdr
from belt_core import topics
from belt_core.status import expand

PLANT_LOOP = 'belt_plant: loop'  # the plant's /diagnostics status (belt_plant, belt_control)


def _count(text):
    """An integer diagnostics value; 0 when absent or not a number."""
    try:
        return int(text)
    except (TypeError, ValueError):
        return 0


def param_msg(name, value):
    """rcl_interfaces/Parameter for a bool, int, float or str value."""
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.msg import ParameterType as T
    from rcl_interfaces.msg import ParameterValue
    pv = ParameterValue()
    if isinstance(value, bool):
        pv.type, pv.bool_value = T.PARAMETER_BOOL, value
    elif isinstance(value, int):
        pv.type, pv.integer_value = T.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = T.PARAMETER_DOUBLE, value
    else:
        pv.type, pv.string_value = T.PARAMETER_STRING, value
    return Parameter(name=name, value=pv)


def _first(a):
    return a[0] if len(a) else math.nan


class Probe:
    """Watch and drive a belt graph.

    Pass an initialised ``context``, or a ``domain_id`` for a context of the probe's own (shut
    down by ``close()``). ``watch_states=False`` leaves the 1 kHz state stream alone (the node
    benchmark, whose numbers a state subscriber would disturb); ``watch_status=False`` leaves the
    controllers' JSON status topics alone too (a status nobody reads is not published).
    """

    def __init__(self, context=None, domain_id=None, name=None, watch_states=True, depth=5000,
                 watch_status=True):
        import rclpy
        from rclpy.context import Context
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy
        from rclpy.qos import QoSProfile
        from rclpy.qos import ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        self._rclpy = rclpy
        self._own_context = context is None
        if context is None:
            context = Context()
            rclpy.init(context=context, domain_id=domain_id)
        self.context = context
        self._JointState = JointState
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                          reliability=ReliabilityPolicy.RELIABLE)
        self.node = Node(name or f'belt_probe_{os.getpid()}', context=context)
        # The EventsExecutor: the SingleThreadedExecutor rebuilds its wait set per callback and
        # could not take 1 kHz of states on a slow machine (363 Hz received, 2026-12-17).
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)
        self.states = []
        self.commands = {c: [] for c in topics.CONTROLLERS}
        self.status = {c: [] for c in topics.CONTROLLERS}
        self.diag = {}
        self.diag_log = []
        self.events = []  # (wall_s, what): resets and swaps made through this probe
        self.malformed = 0  # received messages that did not deserialize
        self.own = set()  # bytes this probe published raw (not the graph's)
        self._raw_pubs = {}
        self._clients = {}
        self.calls_resent = 0  # service requests sent again (``call``)
        self._subs = []
        # The 1 kHz topics are read from their bytes (belt_core.cdr), not through rclpy's
        # deserializer: a probe that watches costs the graph it watches less CPU.
        if watch_states:
            self._subscribe(JointState, topics.JOINT_STATE, self._on_state, deep,
                            cdr.read_joint_state)
        for c in topics.CONTROLLERS:
            self._subscribe(WrenchStamped, topics.torque_cmd(c),
                            lambda w, c=c: self.commands[c].append(
                                (w.sec * 1_000_000_000 + w.nanosec, w.torque[2], time.time())),
                            deep, cdr.read_wrench_stamped)
            if watch_status:
                self._subscribe(String, topics.controller_status(c),
                                lambda m, c=c: self._on_status(c, m), deep)
        self._subscribe(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 100)
        self.state_pub = None

    def _subscribe(self, msg_type, topic, callback, qos, reader=None):
        """Subscribe to raw bytes; ``callback`` gets ``reader(bytes)`` (default: rclpy's
        deserializer for ``msg_type``)."""
        if reader is None:
            from rclpy.serialization import deserialize_message

            def reader(data):
                return deserialize_message(data, msg_type)

        def on_raw(data):
            if data in self.own:
                return
            try:
                msg = reader(data)
            except Exception:  # noqa: B902 - garbage on the wire (a fuzz run): counted
                self.malformed += 1
                return
            callback(msg)
        self._subs.append(self.node.create_subscription(msg_type, topic, on_raw, qos, raw=True))

    def _on_state(self, js):
        self.states.append((js.sec * 1_000_000_000 + js.nanosec, _first(js.position),
                            _first(js.velocity), _first(js.effort), time.time()))

    def _on_status(self, c, m):
        try:
            steps = expand(json.loads(m.data))  # one row per control step (belt_core.status)
        except ValueError:
            steps = [{'status': 'unparsable', 'message': m.data[:200]}]
        now = time.time()
        self.status[c].extend((d.get('stamp_ns'), d.get('status'), d.get('u'),
                               d.get('message', ''), now) for d in steps)

    def _on_diag(self, m):
        now = time.time()
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        for st in m.status:
            values = {kv.key: kv.value for kv in st.values}
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.diag[st.name] = (level, st.message, values)
            self.diag_log.append((now, st.name, level, st.message, values, stamp))

    def diag_value(self, name, key, default=None):
        """The newest value of ``key`` in the diagnostics status ``name``."""
        return self.diag.get(name, (None, '', {}))[2].get(key, default)

    def unwatch(self):
        """Stop watching (destroy every subscription); services and parameters still work.

        A long run that only drives the graph (belt_soak) leaves the CPU to the graph: watching
        the command, status and diagnostics topics cost a third of a core on a slow machine."""
        for sub in self._subs:
            self.node.destroy_subscription(sub)
        self._subs.clear()

    def clear(self):
        """Forget every record (keeps a long run's memory flat)."""
        self.states.clear()
        for c in topics.CONTROLLERS:
            self.commands[c].clear()
            self.status[c].clear()
        self.diag_log.clear()

    # -- spinning ---------------------------------------------------------------------------

    def spin_until(self, predicate, timeout, what='condition'):
        """Serve callbacks until ``predicate()``; TimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f'timed out after {timeout:.1f} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds):
        """Serve callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.005, max(0.0, end - time.monotonic())))

    def wait_commands(self, controllers, timeout=30.0, n=5):
        """Until each of ``controllers`` has sent ``n`` more commands."""
        start = {c: len(self.commands[c]) for c in controllers}
        self.spin_until(lambda: all(len(self.commands[c]) > start[c] + n for c in controllers),
                        timeout, f'commands from {list(controllers)}')

    def wait_plant_heard(self, controllers, timeout=30.0):
        """Until the plant's /diagnostics count commands received from each of ``controllers``.

        That this probe receives a controller's commands says nothing about the plant: DDS
        discovery matches each pair of processes on its own, and on a loaded machine the plant's
        subscription can match a controller seconds after the probe's did (a swap to that
        controller is then refused: the plant has heard nothing from it). Needs the plant's
        diagnostics (period ``diagnostics_period``, 1 s by default)."""
        def heard():
            values = self.diag.get(PLANT_LOOP, (None, '', {}))[2]
            return all(_count(values.get(f'commands_{c}')) > 0 for c in controllers)
        self.spin_until(heard, timeout, f'the plant to receive commands from {list(controllers)}')

    def wait_graph(self, children=(), timeout=60.0, services=True, subscriber=None):
        """Until the plant's services exist and both controllers publish (the graph is up).

        With ``subscriber`` (a node name), also until that node subscribes to the state, both
        command topics and /diagnostics (a recorder is recording). A child process that exits
        meanwhile ends the wait with RuntimeError.
        """
        from rcl_interfaces.srv import SetParameters
        from std_srvs.srv import Trigger
        clients = []
        if services:
            clients = [self.node.create_client(SetParameters,
                                               f'/{topics.PLANT_NODE}/set_parameters'),
                       self.node.create_client(Trigger, '/' + topics.RESET_SERVICE)]
        cmd_topics = ['/' + topics.torque_cmd(c) for c in topics.CONTROLLERS]
        wanted = ['/' + topics.JOINT_STATE, topics.DIAGNOSTICS] + cmd_topics

        def ready():
            dead = [c.name for c in children if not c.alive()]
            if dead:
                raise RuntimeError(f'{", ".join(dead)} exited during start-up')
            up = (all(c.service_is_ready() for c in clients)
                  and all(self.node.count_publishers(t) > 0 for t in cmd_topics))
            if up and subscriber:
                up = all(any(i.node_name == subscriber
                             for i in self.node.get_subscriptions_info_by_topic(t))
                         for t in wanted)
            return up
        try:
            self.spin_until(ready, timeout, 'the graph (plant services, controllers'
                            + (f', {subscriber} subscribed)' if subscriber else ')'))
        finally:
            for c in clients:
                self.node.destroy_client(c)

    # -- injecting --------------------------------------------------------------------------

    def publish_state(self, stamp, alpha, alpha_dot, effort, shape='ok'):
        """Publish one JointState on the state topic, as a rogue or replaying plant would.

        ``shape``: 'ok'; 'empty' (no names, no values); 'mismatch' (one name, two positions,
        no effort); 'other_joint' (a well-formed state of a joint that is not belt_torsion).
        """
        from rclpy.qos import QoSProfile
        from rclpy.qos import ReliabilityPolicy
        if self.state_pub is None:
            self.state_pub = self.node.create_publisher(
                self._JointState, topics.JOINT_STATE,
                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        m = self._JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp), 1_000_000_000)
        if shape == 'ok':
            m.name = [topics.JOINT_NAME]
            m.position, m.velocity, m.effort = [alpha], [alpha_dot], [effort]
        elif shape == 'mismatch':
            m.name = [topics.JOINT_NAME]
            m.position, m.velocity = [alpha, alpha], [alpha_dot]
        elif shape == 'other_joint':
            m.name = ['wrist_pitch']
            m.position, m.velocity, m.effort = [alpha], [alpha_dot], [effort]
        self.state_pub.publish(m)

    def raw_publisher(self, topic, msg_type, timeout=10.0):
        """The probe's publisher for ``publish_raw``, matched with every known subscriber.

        Reliable and transient-local, so it matches every reader (volatile or latched,
        reliable or best effort). Its first messages would be lost until discovery matched it,
        so this waits (at most ``timeout`` s, then goes on) until it matches as many
        subscriptions as the graph lists.
        """
        from rclpy.qos import DurabilityPolicy
        from rclpy.qos import QoSProfile
        from rclpy.qos import ReliabilityPolicy
        key = (topic, msg_type)
        pub = self._raw_pubs.get(key)
        if pub is None:
            pub = self._raw_pubs[key] = self.node.create_publisher(
                msg_type, topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
            try:
                self.spin_until(lambda: pub.get_subscription_count()
                                >= self.node.count_subscribers(topic), timeout)
            except TimeoutError:
                pass  # e.g. a reader with a deadline this publisher cannot offer
        return pub

    def publish_raw(self, topic, msg_type, data):
        """Publish serialized ``data`` (any bytes) on ``topic`` as type ``msg_type``."""
        pub = self.raw_publisher(topic, msg_type)
        self.own.add(bytes(data))
        pub.publish(bytes(data))

    def drop_raw_publishers(self):
        """Destroy the publishers ``publish_raw`` made (the graph sees them leave)."""
        for pub in self._raw_pubs.values():
            self.node.destroy_publisher(pub)
        self._raw_pubs.clear()

    def request(self, srv_type, name, request):
        """Send a service request without waiting: the Future, or None if not served."""
        key = (name, srv_type)
        client = self._clients.get(key)
        if client is None:
            client = self._clients[key] = self.node.create_client(srv_type, name)
        if not client.service_is_ready():
            return None
        return client.call_async(request)

    def now_ns(self):
        """The probe node's clock, in ns."""
        return self.node.get_clock().now().nanoseconds

    # -- services ---------------------------------------------------------------------------

    def call(self, srv_type, name, request, timeout=20.0, resend_after=2.0):
        """Call a service; TimeoutError if it is missing or does not answer in time.

        The client is kept for the next call. A server answers on the client's response
        topic, which DDS discovers separately from the request topic: ``wait_for_service``
        can succeed while the server does not know the client's response reader yet, and
        that first response is lost (seen under a busy 1 kHz loop). An unanswered request is
        therefore sent again every ``resend_after`` s until ``timeout``: right for idempotent
        requests (getting and setting parameters). ``resend_after=None`` sends once (a
        lifecycle transition: a second request would fail once the first one took effect).
        ``timeout`` covers the discovery of the service too, which took up to 5.4 s on the
        loaded 2-core machine.
        """
        key = (name, srv_type)
        client = self._clients.get(key)
        if client is None:
            client = self._clients[key] = self.node.create_client(srv_type, name)
        deadline = time.monotonic() + timeout
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f'service {name} not found')
        while True:
            future = client.call_async(request)
            left = max(deadline - time.monotonic(), 0.0)
            wait = left if resend_after is None else min(resend_after, left)
            self.executor.spin_until_future_complete(future, timeout_sec=wait)
            if future.done():
                return future.result()
            client.remove_pending_request(future)
            if resend_after is None or time.monotonic() >= deadline:
                raise TimeoutError(f'no response from {name} within {timeout} s')
            self.calls_resent += 1

    def set_params(self, node, atomically=False, **values):
        """Set parameters of ``node``: a list of SetParametersResult (one if atomically)."""
        from rcl_interfaces.srv import SetParameters
        from rcl_interfaces.srv import SetParametersAtomically
        params = [param_msg(k, v) for k, v in values.items()]
        if atomically:
            return self.call(SetParametersAtomically, f'/{node}/set_parameters_atomically',
                             SetParametersAtomically.Request(parameters=params)).result
        return self.call(SetParameters, f'/{node}/set_parameters',
                         SetParameters.Request(parameters=params)).results

    def get_params(self, node, *names):
        """{name: value} of ``node``'s parameters (None for an unset one)."""
        from rcl_interfaces.msg import ParameterType as T
        from rcl_interfaces.srv import GetParameters
        res = self.call(GetParameters, f'/{node}/get_parameters',
                        GetParameters.Request(names=list(names)))
        return {n: {T.PARAMETER_DOUBLE: v.double_value, T.PARAMETER_STRING: v.string_value,
                    T.PARAMETER_INTEGER: v.integer_value, T.PARAMETER_BOOL: v.bool_value}.get(
                        v.type) for n, v in zip(names, res.values)}

    def reset_plant(self):
        """Call the plant's reset service; return the wall time of the call."""
        from std_srvs.srv import Trigger
        res = self.call(Trigger, '/' + topics.RESET_SERVICE, Trigger.Request())
        if not res.success:
            raise RuntimeError(f'reset refused: {res.message}')
        now = time.time()
        self.events.append((now, 'reset'))
        return now

    def swap(self, controller):
        """Make ``controller`` the active one (the plant's active_controller parameter)."""
        (res,) = self.set_params(topics.PLANT_NODE, active_controller=controller)
        if not res.successful:
            raise RuntimeError(f'swap to {controller} refused: {res.reason}')
        self.events.append((time.time(), f'swap->{controller}'))

    def close(self):
        """Destroy the node (and the probe's own context, if it made one)."""
        for client in self._clients.values():
            self.node.destroy_client(client)
        self._clients.clear()
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        if self._own_context:
            from belt_ros.runtime import finish_rclpy
            self.executor.shutdown()
            finish_rclpy(self.context)  # finalized now, not by the exit handlers
