"""belt_core.procstat (/proc readers of the benches and the soak) and stats.lost_instants.

The readers are checked against the process itself (os.times, a child it starts) and a
/proc/stat written by hand; lost_instants against streams whose gaps are placed by hand.
"""

import os
import subprocess
import sys
import threading
import time

from belt_core import procstat
from belt_core import stats
import pytest


def test_cpu_seconds_is_this_process_utime_plus_stime():
    end = time.process_time() + 0.2
    while time.process_time() < end:  # 0.2 s of CPU, so the clock ticks several times
        pass
    t = os.times()
    # The kernel's tick count against the same count through os.times: one tick apart at most.
    tick = 1.0 / procstat.CLK_TCK
    assert procstat.cpu_seconds(os.getpid()) == pytest.approx(t.user + t.system, abs=2 * tick)


def test_children_are_found_and_counted_and_a_gone_process_is_none():
    child = subprocess.Popen([sys.executable, '-c', (
        'import time\n'
        'end = time.process_time() + 0.3\n'
        'while time.process_time() < end:\n'
        '    pass\n'
        'print("done", flush=True)\n'
        'time.sleep(30)\n')], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == 'done'
        assert child.pid in procstat.child_pids(os.getpid())
        assert b'time.process_time' in procstat.cmdline(child.pid)
        own = procstat.cpu_seconds(os.getpid())
        both = procstat.cpu_seconds(os.getpid(), children=True)
        assert both - own >= 0.3 - 2.0 / procstat.CLK_TCK, (own, both)
        assert procstat.rss_kb(child.pid) > 1000  # an interpreter: megabytes
    finally:
        child.kill()
        child.wait(10.0)
    assert procstat.cpu_seconds(child.pid) is None
    assert procstat.rss_kb(child.pid) is None
    assert procstat.cmdline(child.pid) == b''


def test_thread_ids_are_this_process_threads_and_none_of_a_gone_process():
    seen, go = [], threading.Event()
    t = threading.Thread(target=lambda: (seen.append(threading.get_native_id()), go.wait(10)))
    t.start()
    try:
        while not seen:
            time.sleep(0.01)
        ids = procstat.thread_ids()
        assert threading.get_native_id() in ids and seen[0] in ids
        assert ids == procstat.thread_ids(os.getpid())
    finally:
        go.set()
        t.join()
    gone = subprocess.Popen([sys.executable, '-c', 'pass'])
    gone.wait()
    assert procstat.thread_ids(gone.pid) == []


def test_steal_is_the_eighth_number_of_the_cpu_line(tmp_path):
    stat = tmp_path / 'stat'
    stat.write_text(f'cpu  10 0 5 100 0 0 0 {3 * procstat.CLK_TCK} 0 0\ncpu0 1 2 3\n')
    assert procstat.steal_seconds(str(stat)) == pytest.approx(3.0)
    stat.write_text('cpu  10 0 5 100\n')  # an old kernel without the column
    assert procstat.steal_seconds(str(stat)) == 0.0
    assert procstat.steal_seconds(str(tmp_path / 'missing')) == 0.0
    assert procstat.steal_seconds() >= 0.0


def test_lost_instants_counts_the_missing_steps_of_a_grid():
    period = 1_000_000
    stamps = [k * period for k in range(100) if k not in (10, 11, 50)]
    assert stats.lost_instants(stamps, period) == (3, 99)
    assert stats.lost_instants(stamps + stamps[:5], period) == (3, 99)  # repeats are one
    assert stats.lost_instants([0, period], period) == (0, 1)
