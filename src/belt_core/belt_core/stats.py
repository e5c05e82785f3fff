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
