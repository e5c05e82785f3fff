"""Hostile input never ends a node: every callback guarded, every rejection counted and logged.

``GuardedNode`` is a mixin placed before ``rclpy.node.Node`` (or ``LifecycleNode``) in a node
class's bases. It owns a :class:`Guard` and makes every subscription callback, service handler
and timer of the node go through it:

- ``create_subscription`` / ``create_service`` / ``create_timer`` wrap the callback they are
  given (also the ones rclpy creates through them: the parameter services, the /clock
  subscription of use_sim_time);
- ``guard_existing()`` (called at the end of the node's ``__init__``) wraps what rclpy built
  without them (the lifecycle services);
- a typed subscription is created as a raw one and decoded inside the guard: rclpy's own take
  drops a message it cannot deserialize without a word, the guard counts it (``malformed``).
  ``reader=`` replaces rclpy's deserializer with a function of the bytes (``belt_core.cdr``'s
  readers, for the topics a loop takes at its rate); ``Guard.decode`` is the same step for a
  node that keeps the bytes and decodes later.

Inside a guarded callback:

- ``raise Rejected(key, why)`` rejects the input: counted under ``key`` in /diagnostics,
  logged (throttled), and nothing else happens, so the node keeps its old state. A callback
  checks its input first and raises before it changes anything;
- any other exception is a bug met by input: counted as ``callback_errors``, logged with its
  one-line text (throttled), the callback returns (a service answers its default response:
  ``success = false`` or empty);
- during shutdown (the context is no longer ok) an exception is expected and dropped quietly: a
  timer that publishes while SIGINT tears the context down is no error. A KeyboardInterrupt
  raised inside a callback shuts the context down (the spin then ends, exit 0) instead of
  escaping into the executor, which would log it as FATAL.

Logging is throttled per key: the first occurrence is logged at once, then at most one line per
``LOG_PERIOD`` s, which says how many were not logged since. Counting is never throttled.
"""

from collections import Counter
import time

from rclpy.serialization import deserialize_message

LOG_PERIOD = 2.0  # s, at most one log line per key in this period (the rest are counted)


class Rejected(Exception):
    """Raised by a guarded callback to reject its input (counted, logged, old state kept)."""

    def __init__(self, key, why):
        super().__init__(why)
        self.key = key
        self.why = why


def one_line(exc):
    """An exception as one short line."""
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + '...'


class ThrottledLog:
    """Log lines per key at most once per ``period`` s; say how many were held back."""

    def __init__(self, logger, period=LOG_PERIOD, clock=time.monotonic):
        self._logger = logger
        self.period = period
        self._clock = clock
        self._last = {}  # key -> [time of the last line, lines held back since]

    def __call__(self, key, level, text):
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last[0] < self.period:
            last[1] += 1
            return False
        if last is not None and last[1]:
            text += f' ({last[1]} more like this in the last {now - last[0]:.1f} s)'
        self._last[key] = [now, 0]
        # One call site per severity: rclpy refuses two severities from the same line.
        try:
            if level == 'error':
                self._logger.error(text)
            elif level == 'warning':
                self._logger.warning(text)
            else:
                self._logger.info(text)
        except Exception:  # noqa: B902 - logging must never be what ends a callback
            return False
        return True

    def held_back(self, key):
        """Lines of ``key`` held back since its last line written; None if it never logged."""
        last = self._last.get(key)
        return None if last is None else last[1]


class Guard:
    """Counts of rejected input and caught callback failures of one node, for /diagnostics."""

    def __init__(self, node):
        self._node = node
        self.log = ThrottledLog(node.get_logger())
        self.rejected = Counter()  # key -> total
        self.window = Counter()  # key -> since the last diagnostics report
        self.errors = 0
        self.last = ''  # text of the newest rejection or failure
        self.last_at = 0.0  # monotonic s of it

    def reject(self, key, why):
        """Count and log one rejected input."""
        self.rejected[key] += 1
        self.window[key] += 1
        self.last = f'{key}: {why}'
        self.last_at = time.monotonic()
        self.log(f'reject:{key}', 'warning', f'rejected input ({key}): {why}')

    def failure(self, where, exc):
        """Count and log one exception a callback raised (it did not end the node)."""
        self.errors += 1
        self.window['callback_error'] += 1
        self.last = f'{where}: {type(exc).__name__}: {one_line(exc)}'
        self.last_at = time.monotonic()
        self.log(f'error:{where}', 'error', f'{where} failed, node continues: '
                 f'{type(exc).__name__}: {one_line(exc)}')

    def decode(self, topic, data, reader):
        """``reader(data)``; None when the bytes on ``topic`` do not decode (counted and logged
        as ``malformed``, nothing else happens)."""
        try:
            return reader(data)
        except Exception as exc:  # noqa: B902 - rmw raises RMWError, belt_core.cdr CdrError
            name = getattr(reader, 'type_name', 'the topic type')
            self.reject('malformed', f'{topic}: {len(data)} bytes that do not decode as '
                        f'{name} ({one_line(exc)})')
            return None

    def take_window(self, *others):
        """{key: count} since the last call, of this guard and ``others`` (a node that reports
        for the nodes it hosts: belt_control and its belt_plant), summed."""
        out = Counter(self.window)
        self.window = Counter()
        for g in others:
            out.update(g.take_window())
        return dict(out)

    def values(self, *others):
        """Totals for the /diagnostics key-value list, of this guard and ``others`` summed;
        the newest rejection among them."""
        guards = (self,) + others
        rejected = Counter()
        for g in guards:
            rejected.update(g.rejected)
        out = {'rejected_total': sum(rejected.values()),
               'callback_errors_total': sum(g.errors for g in guards)}
        out.update({f'rejected_{k}_total': v for k, v in sorted(rejected.items())})
        last = max((g for g in guards if g.last), key=lambda g: g.last_at, default=None)
        if last is not None:
            out['last_rejection'] = last.last
        return out

    def run(self, where, fn, args, default=None):
        """Call ``fn(*args)``; a rejection or failure is counted and ``default`` returned."""
        try:
            return fn(*args)
        except Rejected as r:
            self.reject(r.key, r.why)
        except KeyboardInterrupt:
            # SIGINT landed inside the callback (Python raises it at the next bytecode, before
            # rclpy's own handler has shut the context down). Re-raised, the EventsExecutor
            # logs it as FATAL; shutting the context down ends the spin just as quietly.
            self._node.context.try_shutdown()
        except Exception as exc:  # noqa: B902 - nothing from outside may end the node
            if self._node.context.ok():
                self.failure(where, exc)
        return default


def _takes_info(callback):
    """True if rclpy would call this subscription callback with (msg, info) (its own rule)."""
    import inspect
    try:
        inspect.signature(callback).bind(object())
        return False
    except TypeError:
        pass
    try:
        inspect.signature(callback).bind(object(), object())
    except TypeError:
        return False
    return True


def _sub_wrapper(node, topic, callback, reader):
    where = f'subscription {topic}'

    def handle(data, *info):
        if reader is not None:
            msg = node.guard.decode(topic, data, reader)
            if msg is None:
                return
        else:
            msg = data
        node.guard.run(where, callback, (msg,) + info)

    if _takes_info(callback):
        def guarded(data, info):
            handle(data, info)
    else:
        def guarded(data):
            handle(data)
    guarded._belt_guarded = True
    return guarded


def rclpy_reader(msg_type):
    """The bytes-to-message function of rclpy's deserializer for ``msg_type``."""
    def read(data):
        return deserialize_message(data, msg_type)
    read.type_name = msg_type.__name__
    return read


def _service_wrapper(node, name, callback):
    where = f'service {name}'

    def guarded(request, response):
        out = node.guard.run(where, callback, (request, response), default=response)
        return response if out is None else out
    guarded._belt_guarded = True
    return guarded


def _timer_wrapper(node, name, callback):
    where = f'timer {name}'

    def guarded():  # Jazzy's rclpy calls timer callbacks without arguments
        node.guard.run(where, callback, ())
    guarded._belt_guarded = True
    return guarded


def _name_of(callback):
    return getattr(callback, '__name__', type(callback).__name__).lstrip('_') or 'callback'


class GuardedNode:
    """Mixin for Node / LifecycleNode: every callback of the node runs inside ``self.guard``."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.guard = Guard(self)

    def create_subscription(self, msg_type, topic, callback, qos_profile, *args, raw=False,
                            reader=None, **kwargs):
        """rclpy's, guarded; ``raw``: the callback gets the bytes; ``reader``: it gets
        ``reader(bytes)`` (default: rclpy's deserializer for ``msg_type``)."""
        if not raw and reader is None:
            reader = rclpy_reader(msg_type)
        wrapped = _sub_wrapper(self, topic, callback, None if raw else reader)
        return super().create_subscription(msg_type, topic, wrapped, qos_profile, *args,
                                           raw=True, **kwargs)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        return super().create_service(srv_type, srv_name,
                                      _service_wrapper(self, srv_name, callback),
                                      *args, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        return super().create_timer(timer_period_sec,
                                    _timer_wrapper(self, _name_of(callback), callback),
                                    *args, **kwargs)

    def guard_existing(self):
        """Wrap services and timers rclpy created without create_* (lifecycle services)."""
        for srv in self.services:
            if not getattr(srv.callback, '_belt_guarded', False):
                srv.callback = _service_wrapper(self, srv.srv_name, srv.callback)
        for tmr in self.timers:
            if not getattr(tmr.callback, '_belt_guarded', False):
                tmr.callback = _timer_wrapper(self, _name_of(tmr.callback), tmr.callback)

    def reject_live_sim_time(self, reason):
        """Refuse ``use_sim_time`` changes after start-up (registered last, so checked first)."""
        from rcl_interfaces.msg import SetParametersResult

        def on_set(params):
            if any(p.name == 'use_sim_time' for p in params):
                self.guard.reject('use_sim_time', reason)
                return SetParametersResult(successful=False, reason=reason)
            return SetParametersResult(successful=True)
        self.add_on_set_parameters_callback(on_set)

    def other_publishers(self, topic, expected=0):
        """Number of publishers on ``topic`` beyond ``expected`` (0 if the graph is unknown)."""
        try:
            return max(0, self.count_publishers(topic) - expected)
        except Exception:  # noqa: B902 - graph queries fail during shutdown
            return 0

    def state_publishers(self, effect):
        """Publishers on the joint state topic (``other_publishers``); more than one (a second
        plant, a stray publisher) is logged as an error, throttled, saying ``effect``: what
        mixing the streams does to this node's readers. One rule for the plant, the
        controllers and belt_control."""
        from belt_core import topics
        n = self.other_publishers(topics.JOINT_STATE)
        if n > 1:
            self.guard.log('duplicate_state', 'error',
                           f'{n} publishers on {topics.JOINT_STATE}: another plant or a stray '
                           f'publisher; {effect}')
        return n
