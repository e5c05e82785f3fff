"""The one percentile helper of the project (ROS-free): loop figures, reports, soak, benches.

numpy's default (linear interpolation between closest ranks); nan for no samples, so a window
without ticks prints 'nan' instead of failing.

``LoopStats`` collects, per reporting window, the tick instants (monotonic wall clock) and
the work time of each tick of a periodic loop; ``report()`` gives the achieved rate, the period
jitter (|period - nominal|) p50/p99/max, deadline misses and work-time percentiles, then starts
a new window. A *deadline miss* is a tick that began more than 1.5 nominal periods after the
one before it (a late or skipped tick) or whose own work took longer than one period.
"""

import math
import time

import numpy as np


def percentile(values, q, finite_only=False):
    """The ``q``-th percentile of ``values`` (nan for none); ``finite_only`` drops nan, inf."""
    a = np.asarray(values, dtype=float)
    if finite_only:
        a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else math.nan


def summary(values, qs=(50.0, 99.0)):
    """(percentile for each of ``qs``..., max) of ``values``; all nan for none."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return tuple(math.nan for _ in qs) + (math.nan,)
    return tuple(float(np.percentile(a, q)) for q in qs) + (float(a.max()),)


def histogram_percentile(counts, q, total=None, beyond=math.nan):
    """The ``q``-th percentile of a histogram ``counts`` ({bin value: count}): the smallest bin
    value at which the cumulative count reaches q % of ``total`` (default: the counts' sum;
    more when some samples fell beyond the histogram, which then give ``beyond``); nan for an
    empty histogram. The lower-rank definition, as cyclictest's own histogram is read."""
    total = sum(counts.values()) if total is None else total
    acc = 0
    for value, n in sorted((v, n) for v, n in counts.items() if n):
        acc += n
        if acc >= q / 100.0 * total:
            return value
    return beyond if total else math.nan


LATE_FACTOR = 1.5  # a tick starting later than 1.5 nominal periods after the last one is missed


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
        return self.summarize(self.take_window())

    def take_window(self):
        """The window's raw samples and counts (cheap: no maths), then a new window; a loop
        that must not compute hands this to another thread or process for ``summarize``."""
        window = {'period': self.period, 'span': self._clock() - self._window_start,
                  'starts': self._starts, 'work': self._work, 'misses': self._misses,
                  'misses_total': self.misses_total, 'ticks_total': self.ticks_total}
        self._reset_window()
        return window

    @staticmethod
    def summarize(w):
        """``report``'s dict from a ``take_window`` result."""
        n, span, period = len(w['starts']), w['span'], w['period']
        periods = np.diff(w['starts']) if n > 1 else np.array([])
        jitter = np.abs(periods - period) if periods.size else periods
        j50, j99, jmax = summary(jitter)
        w50, w99, wmax = summary(w['work'])
        return {
            'rate_nominal_hz': 1.0 / period,
            'rate_achieved_hz': n / span if span > 0 else math.nan,
            'jitter_p50_ms': j50 * 1e3,
            'jitter_p99_ms': j99 * 1e3,
            'jitter_max_ms': jmax * 1e3,
            'work_p50_ms': w50 * 1e3,
            'work_p99_ms': w99 * 1e3,
            'work_max_ms': wmax * 1e3,
            'deadline_misses': w['misses'],
            'deadline_misses_total': w['misses_total'],
            'ticks_total': w['ticks_total'],
        }


class LatencyWindow:
    """Per-window latency of each named source (ns samples in, ms figures out).

    The plant node adds, for every command it accepts, its arrival instant minus the command's
    stamp (the sample instant of the state it was computed from): the state-to-command latency
    where it matters, at the actuator, at the plant's own scheduling priority. ``report()``
    gives ``command_latency_<name>_p50_ms``, ``_p99_ms``, ``_max_ms`` and ``_n`` of the sources
    heard from in the window, then starts a new one. At most ``cap`` samples per source and
    window are kept (the count keeps counting), so a flood cannot grow memory.
    """

    def __init__(self, names, cap=20000):
        self.cap = int(cap)
        self._samples = {n: [] for n in names}
        self._counts = dict.fromkeys(names, 0)

    def add(self, name, latency_ns):
        self._counts[name] += 1
        samples = self._samples[name]
        if len(samples) < self.cap:
            samples.append(latency_ns)

    def report(self):
        out = {}
        for name, samples in self._samples.items():
            if not samples:
                continue
            p50, p99, top = summary(np.asarray(samples, dtype=float) * 1e-6)
            out[f'command_latency_{name}_p50_ms'] = p50
            out[f'command_latency_{name}_p99_ms'] = p99
            out[f'command_latency_{name}_max_ms'] = top
            out[f'command_latency_{name}_n'] = self._counts[name]
            self._samples[name] = []
            self._counts[name] = 0
        return out


def lost_instants(stamps_ns, period_ns):
    """(lost, instants) of a stream's stamps: the distinct stamps in order step by one period;
    a step of k periods (rounded) is k - 1 lost instants. What an observer lacks of a stream
    on a grid (the benches' probe and the recorder's bag)."""
    steps = np.rint(np.diff(np.unique(np.asarray(stamps_ns, dtype=np.int64))) / period_ns)
    steps = steps.astype(np.int64)
    return int(np.sum(np.maximum(steps - 1, 0))), max(1, int(np.sum(np.maximum(steps, 1))))
