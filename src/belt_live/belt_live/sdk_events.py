"""What the foxglove-sdk WebSocket server did with its clients, counted from its log records.

foxglove-sdk 0.30.3 handles the connections in its own (Rust) threads and tells the program
about refused handshakes, malformed frames, protocol errors and full client outboxes only
through its log, which it forwards to Python's ``logging`` under the ``foxglove`` logger
(``foxglove.set_log_level``). ``SdkEvents`` is a ``logging.Handler`` on that logger: each
record is sorted into one counter (never throttled) and passed on to the node's throttled log,
so a flood of bad frames costs a counter increment each and a log line every few seconds.

The sorting matches the messages of the pinned SDK version (requirements.lock); a record that
matches none is counted as ``sdk_other`` (WARNING and above) and logged, so a changed message
shows up as a changed count, and tests/e2e/test_live.py checks each counter with a real
connection.
"""

import logging
import threading

# (counter, logger name prefix, text the message starts with or contains)
PATTERNS = (
    ('connections', 'foxglove.websocket.server', 'Registered client'),
    ('disconnections', 'foxglove.websocket.server', 'Unregistered client'),
    ('handshakes_refused', 'foxglove.websocket.server', 'handshake failed'),
    ('malformed_messages', 'foxglove.websocket.connected_client', 'Invalid message from'),
    ('protocol_errors', 'foxglove.websocket.connected_client.poller', 'Error receiving from'),
    # The SDK throttles this line to one per 30 s for all clients: a lower bound of how often
    # a client fell behind, not a count of the messages it lost (docs/reports.md, Watching live).
    ('outbox_full', 'foxglove.websocket.connected_client.send_lossy', 'outbox for client'),
)
KEYS = tuple(dict.fromkeys(p[0] for p in PATTERNS)) + ('sdk_other',)
# Counters whose records are worth a (throttled) warning in the node's log.
WARN = frozenset(('handshakes_refused', 'malformed_messages', 'protocol_errors', 'outbox_full',
                  'sdk_other'))


def classify(name, level, text):
    """The counter a record of logger ``name`` at ``level`` with message ``text`` belongs to."""
    for key, prefix, needle in PATTERNS:
        if name.startswith(prefix) and needle in text:
            return key
    if level >= logging.WARNING:
        return 'sdk_other'
    return None


class SdkEvents(logging.Handler):
    """Counts the SDK's log records by kind; forwards them to ``log(key, level, text)``."""

    def __init__(self, log=None):
        super().__init__(level=logging.DEBUG)
        self.counts = dict.fromkeys(KEYS, 0)
        self._lock = threading.Lock()
        self._log = log

    def emit(self, record):
        try:
            text = record.getMessage()
        except Exception:  # noqa: B902 - a record that cannot format is still counted
            text = str(record.msg)
        key = classify(record.name, record.levelno, text)
        if key is None:
            return
        with self._lock:
            self.counts[key] += 1
        if self._log is not None and key in WARN:
            self._log(f'sdk:{key}', 'warning', f'foxglove server: {" ".join(text.split())[:300]}')

    def snapshot(self):
        """{counter: total so far}."""
        with self._lock:
            return dict(self.counts)


def install(handler, level=logging.INFO):
    """Attach ``handler`` to the ``foxglove`` logger (not propagated to the root logger) and
    turn the SDK's log forwarding on at ``level`` (only the first call in a process counts)."""
    import foxglove
    logger = logging.getLogger('foxglove')
    logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False
    # set_log_level calls logging.basicConfig when the root logger has no handler; the
    # records never reach the root logger (propagate is off), so give it one that drops them.
    root = logging.getLogger()
    if not root.handlers:
        root.addHandler(logging.NullHandler())
    foxglove.set_log_level(level)
