"""belt_core.stats: the percentile helper, LoopStats on a scripted clock, LatencyWindow."""

import math

from belt_core.stats import histogram_percentile
from belt_core.stats import LatencyWindow
from belt_core.stats import LoopStats
from belt_core.stats import percentile
from belt_core.stats import summary
import pytest


def test_percentile_interpolates_between_ranks_and_is_nan_for_nothing():
    # Linear interpolation between closest ranks: rank (n - 1) q / 100 = 2.25 of 0..4 ->
    # 30 + 0.25 * (40 - 30).
    assert percentile([10, 20, 30, 40, 50], 56.25) == pytest.approx(32.5)
    assert math.isnan(percentile([], 50))
    assert percentile([1.0, math.inf, math.nan, 3.0], 50, finite_only=True) == 2.0
    assert summary([4.0, 1.0, 2.0, 3.0]) == (pytest.approx(2.5), pytest.approx(3.97), 4.0)


class Clock:
    def __init__(self, times):
        self.times = list(times)

    def __call__(self):
        return self.times.pop(0)


def test_histogram_percentile_is_the_lower_rank_bin_and_says_beyond():
    # 10 samples: 5 at 1, 4 at 3, 1 at 7 (unsorted dict, a zero bin among them).
    counts = {7: 1, 1: 5, 3: 4, 5: 0}
    expanded = sorted(v for v, n in counts.items() for _ in range(n))
    for q in (10, 50, 60, 90, 100):
        # Lower rank: the ceil(q/100 * n)-th smallest sample (1-based).
        assert histogram_percentile(counts, q) == expanded[math.ceil(q / 100 * 10) - 1]
    # Two more samples beyond the histogram (overflows): the 99th is beyond it.
    assert histogram_percentile(counts, 99, total=12, beyond=1000) == 1000
    assert histogram_percentile(counts, 50, total=12) == 3  # the 6th of 12
    assert math.isnan(histogram_percentile({}, 50))


def test_loop_stats_counts_a_late_start_and_an_overlong_tick_as_misses():
    # Period 1 ms. Ticks start at 0, 1, 2.4, 5.5 ms (the 3.1 ms gap > 1.5 periods: one miss);
    # the tick at 1 ms works 1.2 ms (> one period: one miss); the others 0.1 ms.
    period = 1e-3
    instants = [0.0]  # the window's start
    for start, work in ((0.0, 0.1e-3), (1e-3, 1.2e-3), (2.4e-3, 0.1e-3), (5.5e-3, 0.1e-3)):
        instants += [start, start + work]
    instants += [6e-3, 6e-3]  # take_window's span, the next window's start
    stats = LoopStats(period, clock=Clock(instants))
    for _ in range(4):
        stats.tick_end(stats.tick_start())
    r = stats.report()
    assert r['ticks_total'] == 4
    assert r['deadline_misses'] == 2
    assert r['rate_achieved_hz'] == pytest.approx(4 / 6e-3)
    assert r['work_max_ms'] == pytest.approx(1.2)
    # |period - nominal| of the gaps 1, 1.4, 3.1 ms: 0, 0.4, 2.1 ms.
    assert r['jitter_max_ms'] == pytest.approx(2.1)
    assert r['jitter_p50_ms'] == pytest.approx(0.4)


def test_latency_window_reports_each_source_heard_from_then_starts_again():
    w = LatencyWindow(('mpc', 'smc'), cap=3)
    for ns in (1_000_000, 2_000_000, 4_000_000, 9_000_000):  # the fourth is over the cap
        w.add('mpc', ns)
    r = w.report()
    assert set(r) == {'command_latency_mpc_p50_ms', 'command_latency_mpc_p99_ms',
                      'command_latency_mpc_max_ms', 'command_latency_mpc_n'}
    assert r['command_latency_mpc_n'] == 4  # counted, though not kept
    assert r['command_latency_mpc_p50_ms'] == pytest.approx(2.0)
    assert r['command_latency_mpc_max_ms'] == pytest.approx(4.0)
    assert r['command_latency_mpc_p99_ms'] == pytest.approx(2.0 + 0.98 * 2.0)
    assert w.report() == {}  # a new window: nothing heard yet
