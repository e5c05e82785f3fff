"""Loop statistics and /diagnostics messages (diagnostic_msgs/DiagnosticArray, ~1 Hz).

``LoopStats`` collects, per reporting window, the tick instants (monotonic wall clock) and
the work time of each tick; ``report()`` gives the achieved rate, the period jitter
(|period - nominal|) p50/p99/max, deadline misses and work-time percentiles, then starts a new
window. A *deadline miss* is a tick that began more than 1.5 nominal periods after the one
before it (a late or skipped tick) or whose own work took longer than one period. Counters that
matter over the whole run (misses, fallbacks, statuses) are also kept as totals.

The builders are plain functions so nodes stay thin.
"""

from collections import Counter
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import numpy as np

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE

LATE_FACTOR = 1.5  # a tick starting later than 1.5 nominal periods after the last one is missed


def percentiles(samples, qs=(50.0, 99.0)):
    """Percentiles of ``samples`` (nan for none) plus the max, as a tuple."""
    if len(samples) == 0:
        return tuple(math.nan for _ in qs) + (math.nan,)
    a = np.asarray(samples, dtype=float)
    return tuple(float(np.percentile(a, q)) for q in qs) + (float(a.max()),)


class LoopStats:
    """Rate, jitter, deadline misses and work time of a periodic loop."""

    def __init__(self, period, clock=time.monotonic):
        self.period = float(period)  # s, nominal
        self._clock = clock
        self.misses_total = 0
        self.ticks_total = 0
        self._last_start = None
        self._reset_window()

    def _reset_window(self):
        self._starts = []
        self._work = []
        self._misses = 0
        self._window_start = self._clock()

    def tick_start(self):
        """Call at the start of a tick; returns the start instant."""
        now = self._clock()
        if self._last_start is not None and now - self._last_start > LATE_FACTOR * self.period:
            self._misses += 1
            self.misses_total += 1
        self._starts.append(now)
        self._last_start = now
        self.ticks_total += 1
        return now

    def tick_end(self, start):
        """Call at the end of a tick with the value ``tick_start`` returned."""
        work = self._clock() - start
        self._work.append(work)
        if work > self.period:
            self._misses += 1
            self.misses_total += 1

    def report(self):
        """Dict of the window's numbers (then a new window starts)."""
        now = self._clock()
        span = now - self._window_start
        n = len(self._starts)
        periods = np.diff(self._starts) if n > 1 else np.array([])
        jitter = np.abs(periods - self.period) if periods.size else periods
        j50, j99, jmax = percentiles(jitter)
        w50, w99, wmax = percentiles(self._work)
        out = {
            'rate_nominal_hz': 1.0 / self.period,
            'rate_achieved_hz': n / span if span > 0 else math.nan,
            'jitter_p50_ms': j50 * 1e3,
            'jitter_p99_ms': j99 * 1e3,
            'jitter_max_ms': jmax * 1e3,
            'work_p50_ms': w50 * 1e3,
            'work_p99_ms': w99 * 1e3,
            'work_max_ms': wmax * 1e3,
            'deadline_misses': self._misses,
            'deadline_misses_total': self.misses_total,
            'ticks_total': self.ticks_total,
        }
        self._reset_window()
        return out


class SampleWindow:
    """Values collected over one reporting window (e.g. solve times), with percentiles."""

    def __init__(self):
        self.samples = []

    def add(self, value):
        self.samples.append(float(value))

    def take(self):
        """(p50, p99, max) of the window, then clear."""
        out = percentiles(self.samples)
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


def take_trip_log(log, stamp_ns=None):
    """Drain a deque of ``(key, why)`` watchdog trips into one diagnostics value.

    The value is 'stamp_ns:why;stamp_ns:why' (empty when none; the deque's maxlen bounds it),
    ``stamp_ns(key)`` turning a key into its stamp (the key is the stamp when None). Entries are
    taken one by one with ``popleft``, so a control thread may append meanwhile.
    """
    items = []
    while True:
        try:
            key, why = log.popleft()
        except IndexError:
            break
        items.append(f'{key if stamp_ns is None else stamp_ns(key)}:{why}')
    return ';'.join(items)


def parse_trip_log(text):
    """[(stamp_ns, why)] from a ``take_trip_log`` value (malformed items are skipped)."""
    out = []
    for item in filter(None, str(text).split(';')):
        stamp, _, why = item.partition(':')
        try:
            out.append((int(stamp), why))
        except ValueError:
            continue
    return out


def _fmt(value):
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else f'{value:.6g}'
    return str(value)


def status(name, level, message, values, hardware_id=''):
    """A DiagnosticStatus with ``values`` (a dict) as KeyValue pairs."""
    st = DiagnosticStatus()
    st.level = bytes([level]) if isinstance(level, int) else level
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    return st


def array(stamp, statuses):
    """A DiagnosticArray stamped ``stamp`` (builtin_interfaces/Time)."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def values_of(diag_status):
    """{key: value} of a DiagnosticStatus (for tests and tools)."""
    return {kv.key: kv.value for kv in diag_status.values}
