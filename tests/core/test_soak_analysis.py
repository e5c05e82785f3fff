"""belt_analysis.soak: windows, drift tests, trip and stall attribution on synthetic runs.

The runs are built by hand, so every expected figure is known exactly: a 1 kHz state stream
with gaps put where the test wants them, controller miss counters that grow at a chosen rate,
trips inside and outside the fault windows, RSS that grows at a chosen slope.
"""

import math

from belt_analysis.soak import analyse
from belt_analysis.soak import attribute_stall
from belt_analysis.soak import drift
from belt_analysis.soak import Limits
from belt_analysis.soak import Run
from belt_analysis.soak import slope_per_min
import pytest

NS = 1_000_000_000
MS = 1_000_000
T0 = 1_700_000_000 * NS


def make_run(minutes=12, miss_rate=lambda t: 60.0, gaps=(), trips=(), faults=(),
             rss_slope_kb_min=0.0, soak_stalls=(), behind=(), latency_ms=2.0):
    """A run of ``minutes``: states every ms with ``gaps`` [(t_s, missing ticks, delivery
    stall s)], controller misses per minute ``miss_rate(t_min)``, diagnostics every s. A
    delivery stall holds every state stamped in it until its end (delivery keeps the order)."""
    t1 = T0 + int(minutes * 60 * NS)
    states, skip = [], {int(t * 1000): (m, d) for t, m, d in gaps}
    k = 0
    held_until = 0
    while True:
        stamp = T0 + k * MS
        if stamp > t1:
            break
        if k in skip:
            m, d = skip[k]
            k += m  # the plant resynced: m ticks never published
            stamp = T0 + k * MS
            held_until, k_held = stamp + int(d * NS), k
        log = stamp + 200_000
        if stamp < held_until:
            log = held_until + (k - k_held) * 1000  # the burst, 1 us apart, in order
        states.append((stamp, log))
        k += 1
    misses, total = [], 0.0
    for s in range(int(minutes * 60) + 1):
        total += miss_rate(s / 60.0) / 60.0
        misses.append((T0 + s * NS, int(total)))
    cmds = [(T0 + i * 10 * MS, T0 + i * 10 * MS + int(latency_ms * MS))
            for i in range(int(minutes * 6000))]
    procs = {'belt_plant': [(T0 + s * NS, 70_000 + rss_slope_kb_min * s / 60.0, 0.5 * s)
                            for s in range(int(minutes * 60) + 1)]}
    return Run(arrangement='nodes', t0_ns=T0, t1_ns=t1, plant_dt_ns=MS, faults=list(faults),
               events=[], states=states, commands={'mpc': cmds}, misses={'belt_mpc': misses},
               trips=list(trips), trips_total=len(trips), procs=procs,
               steal=[(T0 + s * NS, 0.0) for s in range(int(minutes * 60) + 1)],
               soak_stalls=list(soak_stalls), behind=list(behind), cpus=2)


LIMITS = Limits(window_s=60.0, rss_warmup_s=60.0)


def test_slope_per_min_is_the_least_squares_slope():
    pts = [(T0 + s * NS, 3.0 + 0.5 * s) for s in range(100)]  # 0.5 per s = 30 per min
    assert slope_per_min(pts) == pytest.approx(30.0, rel=1e-9)
    assert math.isnan(slope_per_min(pts[:2]))


def test_drift_flags_a_doubling_and_not_noise():
    flat = [100.0, 104.0, 97.0, 101.0, 99.0, 103.0, 98.0, 102.0, 100.0]
    assert not drift('m', flat, LIMITS, 5.0).drifting
    rising = [100.0 + 25.0 * i for i in range(9)]  # 100 -> 300
    d = drift('m', rising, LIMITS, 5.0)
    assert d.drifting and d.first == pytest.approx(125.0) and d.last == pytest.approx(275.0)
    # The slope per hour of windows: 25 per 60 s window = 1500 per hour.
    assert d.slope_per_h == pytest.approx(1500.0)


def test_a_steady_run_passes_with_its_figures():
    faults = [(T0 + s * NS, T0 + s * NS + 200 * MS) for s in (30, 90, 150)]
    trips = [(a + 60 * MS, 'command 0.051 s old') for a, _ in faults]
    rep = analyse(make_run(minutes=4, faults=faults, trips=trips), LIMITS)
    assert rep.ok, rep.failures
    assert len(rep.windows) == 4
    w = rep.windows[1]
    assert w['misses/min belt_mpc'] == pytest.approx(60.0, abs=2.0)
    assert w['latency p99 mpc'] == pytest.approx(2.0)
    assert w['cpu % belt_plant'] == pytest.approx(50.0)
    assert sum(r['trips at faults'] for r in rep.windows) == 3
    assert rep.trips_outside == [] and rep.stalls == []


def test_growing_misses_are_a_drift_failure():
    rep = analyse(make_run(minutes=10, miss_rate=lambda t: 60.0 + 40.0 * t), LIMITS)
    assert not rep.ok
    assert any('misses/min belt_mpc drifts' in f for f in rep.failures)


def test_rss_growth_over_the_limit_fails_and_under_it_passes():
    assert analyse(make_run(minutes=5, rss_slope_kb_min=8.0), LIMITS).ok
    rep = analyse(make_run(minutes=5, rss_slope_kb_min=30.0), LIMITS)
    assert rep.rss_slopes['belt_plant'] == pytest.approx(30.0, rel=1e-6)
    assert any('belt_plant RSS grows' in f for f in rep.failures)


def test_a_trip_outside_a_fault_fails_with_its_cause():
    faults = [(T0 + 30 * NS, T0 + 30 * NS + 200 * MS)]
    trips = [(T0 + 30 * NS + 60 * MS, 'command 0.051 s old'),
             (T0 + 100 * NS, 'command 0.051 s old')]
    rep = analyse(make_run(minutes=3, faults=faults, trips=trips,
                           soak_stalls=[(T0 + 100 * NS - 80 * MS, 0.08)]), LIMITS)
    assert not rep.ok
    assert len(rep.trips_outside) == 1
    stamp, why, cause = rep.trips_outside[0]
    assert stamp == T0 + 100 * NS and 'soak process stalled 80 ms' in cause
    assert rep.windows[1]['trips outside'] == 1 and rep.windows[0]['trips at faults'] == 1


def test_trips_outside_are_judged_by_the_floor_probe_beside_the_graph():
    faults = [(T0 + 30 * NS, T0 + 30 * NS + 200 * MS)]
    trips = [(T0 + 30 * NS + 60 * MS, 'command 0.051 s old'),  # at the fault
             (T0 + 100 * NS, 'command 0.052 s old'),  # the probe stalled 70 ms, 0.4 s before
             (T0 + 140 * NS, 'command 0.051 s old')]  # the probe woke only 20 ms late
    floor = [(T0 + 100 * NS - 400 * MS, 0.070), (T0 + 140 * NS, 0.020),
             (T0 + 150 * NS, 0.300)]  # a stall with no trip next to it: nothing to explain
    run = make_run(minutes=3, faults=faults, trips=trips)
    run.floor_stalls = floor
    rep = analyse(run, LIMITS)
    assert len(rep.trips_outside) == 2
    causes = {stamp: cause for stamp, _, cause in rep.trips_outside}
    assert 'floor probe woke 70 ms late within 1 s (machine)' in causes[T0 + 100 * NS]
    # 20 ms < the 50 ms command timeout: told, not taken as the cause
    assert 'floor probe woke at most 20 ms late within 1 s' in causes[T0 + 140 * NS]
    assert '(machine)' not in causes[T0 + 140 * NS]
    assert rep.failures == ['1 watchdog trips outside the fault windows with no stall of the '
                            'floor probe in the same second (1 more had one)']
    run.floor_stalls = floor + [(T0 + 140 * NS + 900 * MS, 0.060)]  # within the second
    assert analyse(run, LIMITS).ok
    run.floor_stalls = floor + [(T0 + 141 * NS + 100 * MS, 0.060)]  # 1.1 s after: not
    assert not analyse(run, LIMITS).ok


def test_a_stall_shorter_than_the_timeout_by_up_to_a_control_period_can_trip():
    # Controllers at 100 Hz: the command held when a stall begins is up to 10 ms old, so a
    # 42 ms stall of the machine can take it past the 50 ms timeout; a 38 ms one cannot.
    trips = [(T0 + 100 * NS, 'command 0.051 s old')]
    run = make_run(minutes=3, trips=trips)
    unexplained = ['1 watchdog trips outside the fault windows with no stall of the floor '
                   'probe in the same second (0 more had one)']
    run.floor_stalls = [(T0 + 100 * NS - 45 * MS, 0.042)]
    # No control period given: the full 50 ms is needed.
    assert analyse(run, LIMITS).failures == unexplained
    run.control_period_s = 0.01
    assert run.tripping_stall_s() == pytest.approx(0.040)
    rep = analyse(run, LIMITS)
    assert rep.ok, rep.failures
    assert 'floor probe woke 42 ms late' in rep.trips_outside[0][2]
    run.floor_stalls = [(T0 + 100 * NS - 45 * MS, 0.038)]
    assert analyse(run, LIMITS).failures == unexplained


def test_an_injected_fault_that_trips_nothing_fails():
    faults = [(T0 + 30 * NS, T0 + 30 * NS + 200 * MS)]
    rep = analyse(make_run(minutes=2, faults=faults), LIMITS)
    assert any('0 of 1 injected faults' in f for f in rep.failures)


def test_stalls_are_attributed_to_the_process_they_came_from():
    # 1) the plant skipped 300 ticks (it did not run), nothing else stalled: belt_plant;
    # 2) the stamps are contiguous but arrived 150 ms late: the recorder (delivery);
    # 3) the plant skipped 400 ticks while the soak process stalled too: the machine.
    gaps = [(20.0, 300, 0.0), (50.0, 0, 0.15), (80.0, 400, 0.0)]
    run = make_run(minutes=2, gaps=gaps, soak_stalls=[(T0 + 80 * NS, 0.39)],
                   behind=[(T0 + 20 * NS + 300 * MS, 300)])
    rep = analyse(run, LIMITS)
    sources = [s['source'] for s in rep.stalls]
    assert len(sources) == 3, rep.stalls
    assert sources[0].startswith('belt_plant (stamps skip 300 ticks; it logged falling 300')
    assert sources[1].startswith('belt_record')
    assert sources[2].startswith('machine')
    assert [s['missing'] for s in rep.stalls] == [300, 0, 400]
    # Two of them are not the machine's: a failure, and the missing ticks are counted.
    assert any('2 stalls over 100 ms' in f for f in rep.failures)
    assert sum(r['missing ticks'] for r in rep.windows) == 700


def test_attribution_names_belt_control_in_that_arrangement():
    run = make_run(minutes=1)
    run.arrangement = 'control'
    assert attribute_stall(run, T0, T0 + 200 * MS, 150).startswith('belt_control')


def test_a_lossy_trip_log_is_reported():
    run = make_run(minutes=1, faults=[(T0 + 10 * NS, T0 + 10 * NS + 200 * MS)],
                   trips=[(T0 + 10 * NS + 60 * MS, 'command 0.051 s old')])
    run.trips_total = 5
    rep = analyse(run, LIMITS)
    assert any('lost 4 of 5 trips' in f for f in rep.failures)


def test_misses_that_follow_the_steal_are_not_a_drift():
    # The machine's steal rises over the run and the misses follow it exactly (70 + 50 per %):
    # first-vs-last alone calls that a drift; with the steal regressed out there is none.
    steal = [0.5, 1.0, 0.2, 2.0, 1.5, 3.0, 2.5, 4.0, 5.0, 4.5, 6.0]
    misses = [70.0 + 50.0 * s for s in steal]
    assert drift('m', misses, LIMITS, 5.0).drifting  # no steal given: looks like a drift
    d = drift('m', misses, LIMITS, 5.0, steal)
    assert not d.drifting
    assert d.trend_per_h == pytest.approx(0.0, abs=1e-6)


def test_a_trend_under_varying_steal_is_a_drift():
    rng = __import__('random').Random(3)
    steal = [rng.uniform(0.0, 6.0) for _ in range(11)]
    misses = [70.0 + 50.0 * s + 30.0 * i for i, s in enumerate(steal)]  # +30 per window
    d = drift('m', misses, LIMITS, 5.0, steal)
    assert d.drifting
    assert d.trend_per_h == pytest.approx(30.0 * 60.0, rel=1e-6)  # 60 s windows: 60 per hour


def _hide_loop_gap(run, t_s, skipped, stall_s):
    """The hour's trip (2026-12-25): the loop did not run for ``skipped`` ticks from 10 ms
    after ``t_s``, inside a delivery stall of the recorder of ``stall_s`` from ``t_s``: every
    state stamped in the stall arrives in one burst after it, so the stamps' gap lies between
    two states that arrived together and the arrival gap has contiguous stamps at its edges."""
    a, b = T0 + int(t_s * NS), T0 + int(t_s * NS) + int(stall_s * NS)
    gap0, gap1 = a + 10 * MS, a + (11 + skipped) * MS  # stamps gap0 < s < gap1 never published
    states = []
    for stamp, log in run.states:
        if gap0 < stamp < gap1:
            continue
        if a <= stamp < b:
            log = b + (stamp - a) // 1000  # the burst: 1 us apart
        states.append((stamp, log))
    run.states = states


def test_a_loop_gap_hidden_in_a_delivery_stall_is_counted_and_named():
    run = make_run(minutes=3, trips=[(T0 + 100 * NS + 70 * MS, 'command 0.051 s old')])
    run.arrangement = 'control'
    _hide_loop_gap(run, 100.0, 51, 0.119)
    rep = analyse(run, LIMITS)
    assert [(s['missing'], round(s['length_ms'])) for s in rep.stalls] == [(51, 120)]
    assert rep.stalls[0]['source'].startswith('belt_control (stamps skip 51 ticks')
    assert sum(r['missing ticks'] for r in rep.windows) == 51
    (_, _, cause), = rep.trips_outside
    assert 'stall of 120 ms from belt_control (stamps skip 51 ticks' in cause, cause


def test_a_trip_names_the_loop_gap_before_it_and_the_floor_probes_worst():
    # A 52 ms gap of the loop's stamps, no delivery stall (the arrival gap is 52 ms < 100):
    # no stall of the stream, but the trip 8 ms after it says the loop did not run, and what
    # the floor probe saw in the same second (35 ms late: less than the 40 ms that can trip).
    run = make_run(minutes=3, gaps=[(100.0, 51, 0.0)],
                   trips=[(T0 + 100 * NS + 60 * MS, 'command 0.051 s old')])
    run.arrangement = 'control'
    run.control_period_s = 0.01
    run.floor_stalls = [(T0 + 100 * NS + 10 * MS, 0.035)]
    rep = analyse(run, LIMITS)
    assert rep.stalls == []
    (_, _, cause), = rep.trips_outside
    assert 'the floor probe woke at most 35 ms late within 1 s' in cause, cause
    assert ('the state stamps skip 51 ticks within 1 s before it (longest gap 52 ms: '
            'belt_control did not run)') in cause, cause
    assert rep.failures == ['1 watchdog trips outside the fault windows with no stall of the '
                            'floor probe in the same second (0 more had one)']
    # A gap shorter than what can trip (30 ms) is not named.
    run = make_run(minutes=3, gaps=[(100.0, 29, 0.0)],
                   trips=[(T0 + 100 * NS + 60 * MS, 'command 0.051 s old')])
    run.control_period_s = 0.01
    (_, _, cause), = analyse(run, LIMITS).trips_outside
    assert 'stamps skip' not in cause, cause


def test_a_trip_names_the_loops_own_stall_and_the_report_counts_them_by_verdict():
    faults = [(T0 + 30 * NS, T0 + 30 * NS + 200 * MS)]
    trip = T0 + 100 * NS + 60 * MS
    run = make_run(minutes=3, faults=faults, trips=[(T0 + 30 * NS + 60 * MS, 'command 0.051 s '
                                                     'old'), (trip, 'command 0.051 s old')])
    run.arrangement = 'control'
    run.control_period_s = 0.01
    run.loop_stalls = [(T0 + 30 * NS + 201 * MS, 201.0, 0.0, 0.1, 0.0, 'neither'),  # the fault
                       (trip, 52.0, 0.3, 0.2, 41.0, 'stolen'),
                       (T0 + 150 * NS, 12.0, 11.5, 0.0, 0.0, 'on CPU')]
    rep = analyse(run, LIMITS)
    (_, _, cause), = rep.trips_outside
    assert ('the loop stalled 52 ms before it (stolen: on its CPU 0.3 ms, waiting for a CPU '
            '0.2 ms, steal 41.0 ms of all CPUs)') in cause, cause
    line, = [x for x in rep.lines if x.startswith("The loop's own stalls")]
    assert ': 3, by what it was doing: 1 neither, 1 on CPU, 1 stolen; 1 of the 1 injected ' \
           'faults among them; longest outside the faults: 52 ms' in line, line
    i = rep.lines.index(line)  # then the ones outside the faults, longest first
    assert rep.lines[i + 1] == ('- at 100.1 s: 52 ms, stolen (on its CPU 0.3 ms, waiting for a '
                                'CPU 0.2 ms, steal 41.0 ms of all CPUs)')
    assert rep.lines[i + 2].startswith('- at 150.0 s: 12 ms, on CPU')
    # A stall shorter than what can trip (40 ms here) is not the trip's cause.
    run.loop_stalls = [(trip, 30.0, 0.3, 0.2, 25.0, 'stolen')]
    (_, _, cause), = analyse(run, LIMITS).trips_outside
    assert 'the loop stalled' not in cause, cause
