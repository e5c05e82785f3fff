"""The machine's floor: what a bare loop at the same rate and policy loses on this machine.

A loop figure (missed cycles of ``belt_control`` at 1 kHz, say) means something only beside
what the machine itself allows in the same minutes: on a VM whose host steals the CPU for
milliseconds, no program meets every deadline. Two probes, run under the loop's policy:

- ``bare_loop``: the project's own minimal loop, the very ``Pacer`` of ``belt_control`` (the
  same sleep-then-spin to absolute deadlines) with no work in the cycle. A deadline counts as
  missed by belt_control's rule for a cycle whose own work is ``budget`` of the period: the wake-up
  later than ``(1 - budget) * period`` (the cycle would run past its period), or a deadline
  that passed while the loop was stalled (skipped).
- ``cyclictest`` (Debian's rt-tests, where installed): the kernel's own latency probe at the
  same interval and priority; the wake-ups later than the same threshold, from its histogram.

``python -m belt_core.floor --rate 1000 --seconds 10 --priority 50`` prints both; tools/bench
nodes and the demo's physical section run it before their loops. ``--watch-over MS`` runs the
bare loop (sleeping only, no spin: a few % of a core) until SIGINT or SIGTERM and prints one
line ``stall <wall ns> <late s>`` for every wake-up later than MS: belt_soak runs it beside the
graph to tell a watchdog trip the machine caused from one it did not. ROS-free.
"""

import argparse
from dataclasses import dataclass
from dataclasses import field
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time

from belt_core import realtime
from belt_core.control_loop import Pacer
from belt_core.stats import histogram_percentile
from belt_core.stats import percentile

DEFAULT_BUDGET = 0.5  # share of the period a cycle's own work takes (belt_control: 0.4-0.5)
HIST_US = 100_000  # cyclictest's histogram range, us


@dataclass
class Floor:
    """What one probe lost: deadlines, missed ones (late + skipped), the stalls."""

    probe: str  # 'bare loop' | 'cyclictest'
    policy: str
    rate_hz: float
    seconds: float
    deadlines: int = 0
    late: int = 0  # wake-ups later than the threshold
    skipped: int = 0  # deadlines passed during a stall (bare loop only)
    late_p50_ms: float = math.nan
    late_p99_ms: float = math.nan
    late_max_ms: float = math.nan
    # (seconds since the start, ms late) of every wake-up later than the threshold
    stalls: list = field(default_factory=list)
    note: str = ''

    @property
    def missed(self):
        return self.late + self.skipped

    @property
    def share(self):
        """Missed deadlines / deadlines (nan without any)."""
        return self.missed / self.deadlines if self.deadlines else math.nan

    def as_dict(self):
        d = dict(self.__dict__)
        d.update(missed=self.missed, share=self.share)
        return d


def bare_loop(rate_hz, seconds, priority=0, spin=2e-4, budget=DEFAULT_BUDGET):
    """Run the bare loop in a thread of its own under ``priority`` (0: SCHED_OTHER)."""
    period = 1.0 / float(rate_hz)
    threshold = (1.0 - budget) * period
    out = Floor('bare loop', 'SCHED_OTHER', float(rate_hz), float(seconds))

    def run():
        rt = realtime.apply(priority, memory=False)
        out.policy = rt.policy
        if rt.warnings:
            out.note = '; '.join(rt.warnings)
        pacer = Pacer(period, spin=spin)
        start = pacer.begin()
        n = int(round(seconds * rate_hz))
        lates = []
        k = 0
        while k < n:
            late = pacer.wait(k)
            lates.append(late)
            if late > threshold:
                out.late += 1
                out.stalls.append((k * period, late * 1e3))
            k += 1
            due = pacer.due()
            if due >= k + 1:  # deadlines passed while stalled: skipped, as belt_control does
                out.skipped += min(due, n) - k
                k = due
        out.deadlines = n
        out.seconds = time.monotonic() - start
        out.late_p50_ms = percentile(lates, 50) * 1e3
        out.late_p99_ms = percentile(lates, 99) * 1e3
        out.late_max_ms = (max(lates) if lates else math.nan) * 1e3

    t = threading.Thread(target=run, name='floor_bare_loop', daemon=True)
    t.start()
    t.join()
    return out


def watch(rate_hz, over_s, priority=0, out=sys.stdout, stop=None, cpu=None):
    """The bare loop (sleep only) until ``stop`` (a threading.Event) is set; one line per
    wake-up later than ``over_s``: 'stall <wall ns of the deadline> <late s>'. Returns the
    number of stalls. ``cpu``: run on that CPU only. On a VM each virtual CPU is stolen by the
    host on its own, so one probe pinned to each CPU sees every stall a loop can suffer,
    wherever the loop runs; an unpinned probe sees the stalls of whichever CPU it is on."""
    stop = stop or threading.Event()
    where = ''
    if cpu is not None:
        os.sched_setaffinity(0, {int(cpu)})  # this thread
        where = f' on CPU {int(cpu)}'
    rt = realtime.apply(priority, memory=False)
    out.write(f'watch {rate_hz:g} Hz {rt.policy}{where} over {over_s:g} s\n')
    out.flush()
    pacer = Pacer(1.0 / float(rate_hz), spin=0.0)
    pacer.begin()
    wall0 = time.time_ns() - int((time.monotonic() - pacer.start) * 1e9)
    k, stalls = 0, 0
    while not stop.is_set():
        late = pacer.wait(k)
        if late > over_s:
            stalls += 1
            try:
                out.write(f'stall {wall0 + int((pacer.deadline(k) - pacer.start) * 1e9)} '
                          f'{late:.6f}\n')
                out.flush()
            except OSError:  # the reader went away: nothing left to tell
                break
        k = max(k + 1, pacer.due())
    return stalls


def parse_watch(text):
    """[(wall ns, late s)] of the 'stall' lines of ``watch`` output (others skipped)."""
    out = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == 'stall':
            try:
                out.append((int(parts[1]), float(parts[2])))
            except ValueError:
                continue
    return out


def cyclictest_command(rate_hz, seconds, priority=0, exe=None):
    """The cyclictest command line (histogram to 100 ms) or None where it is not installed."""
    exe = exe or shutil.which('cyclictest')
    if exe is None:
        return None
    interval_us = max(1, int(round(1e6 / float(rate_hz))))
    cmd = [exe, '-q', '-m', '-t1', f'-p{int(priority)}', f'-i{interval_us}',
           f'-l{int(round(seconds * rate_hz))}', f'-h{HIST_US}']
    if priority <= 0:
        cmd.append('--policy=other')
    return cmd


def parse_cyclictest(text, rate_hz, seconds, priority=0, budget=DEFAULT_BUDGET):
    """A ``Floor`` from cyclictest's histogram output (-q -h): wake-ups later than
    ``(1 - budget)`` of the period count as missed."""
    policy = f'SCHED_FIFO {priority}' if priority > 0 else 'SCHED_OTHER'
    f = Floor('cyclictest', policy, float(rate_hz), float(seconds))
    threshold_us = (1.0 - budget) * 1e6 / float(rate_hz)
    counts, overflows = {}, 0
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0].isdigit() and parts[1].isdigit():
            counts[int(parts[0])] = int(parts[1])
        elif line.startswith('# Histogram Overflows:') and len(parts) > 3:
            overflows = int(parts[3])
    total = sum(counts.values()) + overflows
    f.deadlines = total
    f.late = sum(n for us, n in counts.items() if us > threshold_us) + overflows
    lat = sorted((us, n) for us, n in counts.items() if n)
    if total and lat:
        f.late_p50_ms, f.late_p99_ms = (
            histogram_percentile(counts, q, total, beyond=HIST_US) * 1e-3 for q in (50, 99))
        f.late_max_ms = (HIST_US if overflows else lat[-1][0]) * 1e-3
    return f


def start_beside(rate_hz, seconds, priority=0):
    """cyclictest started now, to run beside a measured window of ``seconds`` (it stops by
    itself after its loop count); None where rt-tests is not installed or it cannot start.
    ``finish_beside`` reads it."""
    cmd = cyclictest_command(rate_hz, seconds, priority)
    if cmd is None:
        return None
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    except OSError:
        return None
    return proc, float(rate_hz), float(seconds), int(priority)


def finish_beside(started, budget=DEFAULT_BUDGET):
    """The ``Floor`` of a ``start_beside`` run (None for none, or when it did not end within
    30 s after its window: then it is killed by its PID)."""
    if started is None:
        return None
    proc, rate_hz, seconds, priority = started
    try:
        text = proc.communicate(timeout=seconds + 30.0)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return None
    return parse_cyclictest(text, rate_hz, seconds, priority, budget)


def cyclictest(rate_hz, seconds, priority=0, budget=DEFAULT_BUDGET, exe=None):
    """cyclictest at the same interval and priority; None where rt-tests is not installed."""
    cmd = cyclictest_command(rate_hz, seconds, priority, exe)
    if cmd is None:
        return None
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return Floor('cyclictest', '?', float(rate_hz), float(seconds),
                     note=f'did not run: {exc}')
    if p.returncode != 0:
        return Floor('cyclictest', '?', float(rate_hz), float(seconds),
                     note=f'exit {p.returncode}: {p.stderr.strip()[:200]}')
    return parse_cyclictest(p.stdout, rate_hz, seconds, priority, budget)


def measure(rate_hz, seconds, priority=0, spin=2e-4, budget=DEFAULT_BUDGET, with_cyclictest=True):
    """Both probes, one after the other: [Floor] (cyclictest left out where absent)."""
    out = [bare_loop(rate_hz, seconds, priority, spin, budget)]
    if with_cyclictest:
        c = cyclictest(rate_hz, seconds, priority, budget)
        if c is not None:
            out.append(c)
    return out


def table(floors):
    """Markdown rows of the probes."""
    lines = ['| floor probe | policy | deadlines | missed | missed % | late p50 / p99 / max ms |',
             '|---|---|---|---|---|---|']
    for f in floors:
        lines.append(f'| {f.probe} | {f.policy} | {f.deadlines} | {f.missed} | '
                     f'{100 * f.share:.3f} | {f.late_p50_ms:.3f} / {f.late_p99_ms:.3f} / '
                     f'{f.late_max_ms:.2f} |' + (f' {f.note}' if f.note else ''))
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m belt_core.floor',
                                 description="The machine's floor: a bare loop (and "
                                 'cyclictest where installed) at a rate and policy.')
    ap.add_argument('--rate', type=float, default=1000.0, help='loop rate, Hz')
    ap.add_argument('--seconds', type=float, default=10.0, help='duration of each probe, s')
    ap.add_argument('--priority', type=int, default=realtime.DEFAULT_PRIORITY,
                    help='SCHED_FIFO priority (0: SCHED_OTHER)')
    ap.add_argument('--spin', type=float, default=2e-4, help='Pacer spin margin, s')
    ap.add_argument('--budget', type=float, default=DEFAULT_BUDGET,
                    help='share of the period a cycle works (the late threshold is the rest)')
    ap.add_argument('--no-cyclictest', action='store_true')
    ap.add_argument('--watch-over', type=float, default=None, metavar='MS',
                    help='run until SIGINT/SIGTERM, printing each wake-up later than MS')
    ap.add_argument('--cpu', type=int, default=None,
                    help='with --watch-over: run the probe on this CPU only')
    ap.add_argument('--json', action='store_true', help='print JSON instead of a table')
    a = ap.parse_args(argv)
    if not (a.rate > 0 and a.seconds > 0 and 0.0 <= a.budget < 1.0):
        ap.error('--rate and --seconds must be positive, --budget in [0, 1)')
    if a.cpu is not None and a.cpu not in os.sched_getaffinity(0):
        ap.error(f'--cpu {a.cpu}: not one of the CPUs this process may use '
                 f'({sorted(os.sched_getaffinity(0))})')
    if a.watch_over is not None:
        stop = threading.Event()
        import signal
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        t = threading.Thread(target=watch, args=(a.rate, a.watch_over * 1e-3, a.priority),
                             kwargs={'stop': stop, 'cpu': a.cpu}, daemon=True)
        t.start()
        while t.is_alive():
            t.join(0.2)
        return 0
    floors = measure(a.rate, a.seconds, a.priority, a.spin, a.budget, not a.no_cyclictest)
    if a.json:
        print(json.dumps([f.as_dict() for f in floors]))
    else:
        print(table(floors))
    return 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
