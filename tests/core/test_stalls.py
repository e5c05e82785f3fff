"""belt_core.stalls: a loop thread's stalls and what it was doing meanwhile.

The pure part runs on counters given by hand (every figure known exactly); the kernel's own
counters are checked on real threads of this process: one that burns its CPU, one that
sleeps, and one kept off its CPU by a busier thread of the same process pinned to the same
CPU.
"""

import os
import subprocess
import sys
import threading
import time

from belt_core import stalls
import pytest

MS = 1_000_000


class Counters:
    """Hand-set schedstat and steal readers."""

    def __init__(self):
        self.runq = 0
        self.steal = 0

    def sched(self):
        return (0, self.runq)

    def read_steal(self):
        return self.steal


def test_classify_names_the_state_that_explains_half_the_stall():
    assert stalls.classify(50 * MS, 30 * MS, 0, 0) == 'on CPU'
    assert stalls.classify(50 * MS, 1 * MS, 40 * MS, 0) == 'waiting for a CPU'
    assert stalls.classify(50 * MS, 1 * MS, 2 * MS, 45 * MS) == 'stolen'
    assert stalls.classify(50 * MS, 1 * MS, 2 * MS, 3 * MS) == 'neither'
    assert stalls.classify(50 * MS, 24 * MS, 24 * MS, 0) == 'neither'  # no half: neither


def test_a_gap_over_the_threshold_is_logged_with_its_counters_and_drained_once():
    c = Counters()
    w = stalls.StallWatch(0.01, schedstat=c.sched, steal=c.read_steal)
    t, cpu = 1_000 * MS, 5 * MS
    for k in range(5):  # on time: 1 ms apart, no stall
        assert not w.cycle(t + k * MS, cpu + k * 200_000, k)
    # 52 ms to the next cycle start; the thread ran 0.3 ms of it, the run queue held it 1 ms,
    # the host stole 40 ms.
    c.runq, c.steal = 1 * MS, 40 * MS
    assert w.cycle(t + 56 * MS, cpu + 4 * 200_000 + 300_000, 56)
    assert w.total == 1
    assert w.take(lambda k: k * 10) == '560:52.0:0.3:1.0:40.0:stolen'
    assert w.take() == ''  # drained
    # The next stall's counters start at the last one (not at the first sample).
    c.runq = 30 * MS
    assert w.cycle(t + 120 * MS, cpu + 4 * 200_000 + 500_000, 120)
    (key, gap, on_cpu, runq, steal, verdict), = stalls.parse(w.take())
    assert (key, gap, on_cpu, runq, steal, verdict) == (120, 64.0, 0.2, 29.0, 0.0, 'neither')


def test_sample_moves_the_baselines():
    c = Counters()
    w = stalls.StallWatch(0.01, schedstat=c.sched, steal=c.read_steal)
    w.cycle(0, 0, 0)
    c.runq, c.steal = 100 * MS, 100 * MS  # long before the stall: another snapshot's window
    w.sample()
    c.runq += 15 * MS
    assert w.cycle(20 * MS, 0, 20)
    assert stalls.parse(w.take())[0][3:] == (15.0, 0.0, 'waiting for a CPU')


def test_parse_skips_malformed_items():
    text = '10:52.0:0.3:1.0:40.0:stolen;junk;x:1:2:3:4:on CPU;20:11.0:0.1:0.0:0.0:neither'
    assert stalls.parse(text) == [(10, 52.0, 0.3, 1.0, 40.0, 'stolen'),
                                  (20, 11.0, 0.1, 0.0, 0.0, 'neither')]
    assert stalls.parse('') == []


def _watched(target, over_s=0.02):
    """Run ``target(watch)`` in a thread of its own that made its StallWatch; the log."""
    out = {}

    def body():
        w = stalls.StallWatch(over_s)
        try:
            target(w)
            out['log'] = stalls.parse(w.take())
        finally:
            w.close()
    th = threading.Thread(target=body)
    th.start()
    th.join(30.0)
    return out['log']


def _cycle(w, k):
    return w.cycle(time.monotonic_ns(), time.thread_time_ns(), k)


@pytest.mark.skipif(not os.path.exists('/proc/thread-self/schedstat'),
                    reason='this kernel has no per-thread schedstat')
def test_real_threads_on_cpu_and_asleep():
    def burn(w):
        _cycle(w, 0)
        end = time.thread_time() + 0.06
        while time.thread_time() < end:  # 60 ms of this thread's own CPU
            pass
        _cycle(w, 1)

    def sleep(w):
        _cycle(w, 0)
        time.sleep(0.06)
        _cycle(w, 1)

    (burnt,) = _watched(burn)
    assert burnt[5] == 'on CPU' and burnt[2] >= 60.0 * 0.99, burnt
    (slept,) = _watched(sleep)
    # Asleep: neither on its CPU nor waiting for one (the CPU time is the clock reads').
    assert slept[5] == 'neither' and slept[2] < 5.0 and slept[1] >= 60.0, slept


@pytest.mark.skipif(not os.path.exists('/proc/thread-self/schedstat'),
                    reason='this kernel has no per-thread schedstat')
def test_a_thread_kept_off_its_cpu_waits_for_it():
    # The watched thread and a busy process of the same (normal) priority pinned to one CPU:
    # the scheduler shares the CPU, so the watched thread, runnable all along, spends part of
    # the time in the run queue. (A busy thread of this process would not do: the watched one
    # would wait for the interpreter lock, asleep, not for the CPU.)
    cpu = min(os.sched_getaffinity(0))
    hog = subprocess.Popen([sys.executable, '-c', (
        'import os, sys, time\n'
        f'os.sched_setaffinity(0, {{{cpu}}})\n'
        'print("busy", flush=True)\n'
        'end = time.monotonic() + 1.0\n'
        'while time.monotonic() < end:\n'
        '    pass\n')], stdout=subprocess.PIPE, text=True)
    try:
        assert hog.stdout.readline().strip() == 'busy'

        def watched(w):
            os.sched_setaffinity(0, {cpu})
            _cycle(w, 0)
            end = time.monotonic() + 0.3
            while time.monotonic() < end:  # runnable all along: on its CPU or waiting
                pass
            _cycle(w, 1)
        (x,) = _watched(watched)
    finally:
        hog.kill()
        hog.wait(10.0)
    key, gap, on_cpu, runq, steal, verdict = x
    # Runnable the whole 300 ms: on its CPU or waiting for it, except what the host stole
    # (steal counts every CPU, so it may exceed this CPU's share); 5 ms for the clock reads
    # and the kernel's accounting granularity.
    assert on_cpu + runq <= gap + 5.0, x
    assert on_cpu + runq + steal >= gap - 5.0, x
    assert runq > 0.2 * gap, x  # it really waited: the busy process had the CPU part of it
