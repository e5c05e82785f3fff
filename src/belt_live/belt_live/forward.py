"""Parameters and the reset service of the graph, forwarded for WebSocket clients.

belt_live keeps no copy of any parameter: a client's getParameters becomes the nodes' own
``list_parameters`` / ``get_parameters`` service calls, a setParameters their
``set_parameters``, so the nodes validate the value exactly as for ``ros2 param set`` and the
client is told the node's own rejection reason. A parameter is named ``<node>.<parameter>`` on
the WebSocket (``belt_plant.active_controller``, ``belt_mpc.preset``), the convention of
foxglove_bridge; node names hold no dot, so the first dot splits the two.

The calls are made from the SDK's threads (its listener callbacks) while the node's executor
spins in the main thread; each waits for its response at most ``timeout`` s and then gives up
with a reason (the client gets it as a status message), so a node that does not answer never
holds a client's request forever.

Types: a ROS double is sent with the Float64 hint (JSON cannot tell 2.0 from 2); a value that
comes back as a whole number for a parameter that is a double in the node is sent to the node
as a double (the only conversion made). Everything else is forwarded as the client sent it and
the node accepts or rejects it (a string for a double: the node's ``Wrong parameter type``).
"""

import threading
import time

from rcl_interfaces.msg import Parameter as RosParameter
from rcl_interfaces.msg import ParameterType as RosType
from rcl_interfaces.msg import ParameterValue as RosValue
from rcl_interfaces.srv import GetParameters
from rcl_interfaces.srv import ListParameters
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import parameter_value_to_python

RESEND = 1.0  # s, an unanswered parameter request is sent again after this long


class ForwardError(Exception):
    """A request that could not be forwarded; the text says why (sent to the client)."""


def split_name(name):
    """('belt_plant', 'active_controller') of 'belt_plant.active_controller'."""
    node, sep, param = name.partition('.')
    if not sep or not node or not param:
        raise ForwardError(f'{name!r}: want <node>.<parameter>, e.g. '
                           'belt_plant.active_controller')
    return node.lstrip('/'), param


def ros_value(value, current_type):
    """An rcl_interfaces ParameterValue of a client's ``value`` (see the module docstring)."""
    v = RosValue()
    if isinstance(value, bool):
        v.type, v.bool_value = RosType.PARAMETER_BOOL, value
    elif isinstance(value, int) and current_type == RosType.PARAMETER_DOUBLE:
        v.type, v.double_value = RosType.PARAMETER_DOUBLE, float(value)
    elif isinstance(value, int):
        v.type, v.integer_value = RosType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        v.type, v.double_value = RosType.PARAMETER_DOUBLE, value
    elif isinstance(value, str):
        v.type, v.string_value = RosType.PARAMETER_STRING, value
    elif isinstance(value, (bytes, bytearray)):
        v.type, v.byte_array_value = RosType.PARAMETER_BYTE_ARRAY, [bytes([b]) for b in value]
    elif isinstance(value, list):
        if all(isinstance(x, bool) for x in value) and value:
            v.type, v.bool_array_value = RosType.PARAMETER_BOOL_ARRAY, value
        elif all(isinstance(x, str) for x in value) and value:
            v.type, v.string_array_value = RosType.PARAMETER_STRING_ARRAY, value
        elif all(isinstance(x, int) and not isinstance(x, bool) for x in value) and (
                current_type != RosType.PARAMETER_DOUBLE_ARRAY):
            v.type, v.integer_array_value = RosType.PARAMETER_INTEGER_ARRAY, value
        elif all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            v.type = RosType.PARAMETER_DOUBLE_ARRAY
            v.double_array_value = [float(x) for x in value]
        else:
            raise ForwardError(f'a list of mixed types ({value!r:.80}) is no ROS parameter')
    elif value is None:
        v.type = RosType.PARAMETER_NOT_SET
    else:
        raise ForwardError(f'a {type(value).__name__} value is no ROS parameter')
    return v


class Forwarder:
    """Service clients of the target nodes' parameter services and of the reset service."""

    def __init__(self, node, targets, timeout):
        self.node = node
        self.targets = tuple(targets)
        self.timeout = float(timeout)
        self._clients = {}
        for target in self.targets:
            self._clients[target] = {
                'list': node.create_client(ListParameters, f'{target}/list_parameters'),
                'get': node.create_client(GetParameters, f'{target}/get_parameters'),
                'set': node.create_client(SetParameters, f'{target}/set_parameters'),
            }

    def call(self, client, request, what, resend=True):
        """The response of one service call, or ForwardError after ``timeout`` s.

        An unanswered request is sent again every ``RESEND`` s (``resend``; parameter requests
        are idempotent): DDS matches a client's response reader on its own, and a server that
        does not know it yet answers into the void (belt_verify.probe.Probe.call)."""
        if not client.service_is_ready():
            raise ForwardError(f'{what}: service {client.srv_name} is not available')
        deadline = time.monotonic() + self.timeout
        while True:
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _, done=done: done.set())
            left = max(0.0, deadline - time.monotonic())
            if done.wait(min(RESEND, left) if resend else left):
                break
            client.remove_pending_request(future)
            if not resend or time.monotonic() >= deadline:
                raise ForwardError(f'{what}: no answer from {client.srv_name} in '
                                   f'{self.timeout:g} s')
        if future.exception() is not None:
            raise ForwardError(f'{what}: {future.exception()}')
        return future.result()

    def _target(self, node):
        if node not in self._clients:
            raise ForwardError(f'node {node!r} is not one belt_live forwards to (one of: '
                               f'{", ".join(self.targets)})')
        return self._clients[node]

    def get(self, names):
        """[(name, python value, ROS type)] of ``names`` (all parameters of every target node
        that answers when ``names`` is empty), and [reason] of what could not be read."""
        wanted = {}
        problems = []
        if not names:
            for target in self.targets:
                try:
                    res = self.call(self._clients[target]['list'],
                                    ListParameters.Request(), f'list {target}')
                except ForwardError as exc:
                    problems.append(str(exc))
                    continue
                wanted[target] = sorted(res.result.names)
        else:
            for name in names:
                try:
                    node, param = split_name(name)
                    self._target(node)
                except ForwardError as exc:
                    problems.append(str(exc))
                    continue
                wanted.setdefault(node, []).append(param)
        out = []
        for node, params in wanted.items():
            if not params:
                continue
            try:
                res = self.call(self._clients[node]['get'],
                                GetParameters.Request(names=params), f'get {node}')
            except ForwardError as exc:
                problems.append(str(exc))
                continue
            for param, value in zip(params, res.values):
                if value.type == RosType.PARAMETER_NOT_SET:
                    problems.append(f'{node}.{param}: no such parameter')
                    continue
                out.append((f'{node}.{param}', parameter_value_to_python(value), value.type))
        return out, problems

    def set(self, items):
        """Set [(name, python value)] in the nodes; [(name, reason)] of the rejected ones.

        One set_parameters call per node (not atomic across parameters, like ``ros2 param
        set`` of one parameter after another)."""
        by_node = {}
        rejected = []
        for name, value in items:
            try:
                node, param = split_name(name)
                self._target(node)
            except ForwardError as exc:
                rejected.append((name, str(exc)))
                continue
            by_node.setdefault(node, []).append((param, value))
        for node, pairs in by_node.items():
            current = {}
            try:
                res = self.call(self._clients[node]['get'],
                                GetParameters.Request(names=[p for p, _ in pairs]),
                                f'get {node}')
                current = {p: v.type for (p, _), v in zip(pairs, res.values)}
            except ForwardError as exc:
                rejected += [(f'{node}.{p}', str(exc)) for p, _ in pairs]
                continue
            request = SetParameters.Request()
            names = []
            for param, value in pairs:
                try:
                    request.parameters.append(RosParameter(
                        name=param, value=ros_value(value, current.get(param))))
                    names.append(param)
                except ForwardError as exc:
                    rejected.append((f'{node}.{param}', str(exc)))
            if not names:
                continue
            try:
                res = self.call(self._clients[node]['set'], request, f'set {node}')
            except ForwardError as exc:
                rejected += [(f'{node}.{p}', str(exc)) for p in names]
                continue
            for param, result in zip(names, res.results):
                if not result.successful:
                    rejected.append((f'{node}.{param}', result.reason or 'rejected'))
        return rejected
