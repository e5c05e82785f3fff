"""belt_core.floor: the bare loop counts every deadline once, by belt_control's rule; the
watch mode reports stalls as parseable lines; cyclictest (where installed) is read from its
histogram. Counts, not timing: how many deadlines a machine misses is never asserted."""

import io
import shutil
import threading

from belt_core import floor
import harness
import pytest


def test_bare_loop_accounts_for_every_deadline():
    f = floor.bare_loop(1000.0, 0.3, priority=0)
    assert f.deadlines == 300 and f.policy == 'SCHED_OTHER'
    # every deadline is met, late or skipped: the late ones are the stalls listed
    assert 0 <= f.missed <= f.deadlines and f.late == len(f.stalls)
    assert all(late_ms > 0.5 for _, late_ms in f.stalls)  # later than half the 1 ms period
    assert 0.0 <= f.late_p50_ms <= f.late_p99_ms <= f.late_max_ms
    assert f.share == pytest.approx(f.missed / 300)


def test_watch_lines_round_trip_and_it_stops_on_request():
    out, stop = io.StringIO(), threading.Event()
    t = threading.Thread(target=floor.watch, args=(1000.0, 0.0),
                         kwargs={'out': out, 'stop': stop})
    t.start()  # over 0 s: every wake-up after its deadline is a line
    stop.wait(0.2)
    stop.set()
    t.join(5.0)
    assert not t.is_alive()
    text = out.getvalue()
    assert text.startswith('watch 1000 Hz SCHED_OTHER over 0 s\n')
    stalls = floor.parse_watch(text + 'stall garbage 1\nnoise\n')
    assert stalls and len(stalls) == text.count('\nstall ')
    assert all(late > 0.0 for _, late in stalls)
    assert [t for t, _ in stalls] == sorted(t for t, _ in stalls)


# cyclictest checks for real-time permission before anything else, even for --policy=other
# ('Unable to change scheduling policy!' without it): ``realtime`` tests (tools/test runs them
# after its side-by-side phase, which has none).
def needs_cyclictest(test):
    """Marks a test of cyclictest: ``realtime``, skipped where it is missing or not permitted."""
    test = pytest.mark.skipif(shutil.which('cyclictest') is None,
                              reason='cyclictest (Debian rt-tests) is not installed here')(test)
    return harness.needs_fifo(1, 'cyclictest checks for the permission first')(test)


@needs_cyclictest
def test_cyclictest_histogram_is_read():
    f = floor.cyclictest(1000.0, 0.3, priority=0)
    assert f.note == '' and f.policy == 'SCHED_OTHER'
    assert f.deadlines == 300 and 0 <= f.late <= 300
    assert 0.0 <= f.late_p50_ms <= f.late_p99_ms <= f.late_max_ms


@needs_cyclictest
def test_cyclictest_beside_a_window_reads_the_same_histogram():
    started = floor.start_beside(1000.0, 0.3, priority=0)
    f = floor.finish_beside(started)
    assert f.probe == 'cyclictest' and f.policy == 'SCHED_OTHER' and f.deadlines == 300
    assert floor.finish_beside(None) is None
