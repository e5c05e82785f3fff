"""What a loop thread was doing while it stalled (ROS-free).

A loop that misses tens of deadlines at once was, for that time, in one of four states, and
each has a different cure:

- **on its CPU**: it ran, doing something long (a call that does not return, a collection);
  its own CPU time grew by about the stall;
- **waiting for a CPU**: it was runnable but the scheduler ran something else (a thread of
  equal or higher priority on its CPU); the kernel's run-queue delay of the thread grew;
- **stolen**: the hypervisor ran another guest on this virtual CPU; the machine's steal time
  (``/proc/stat``) grew, and the guest's scheduler saw the thread neither running nor waiting;
- **neither**: stopped (SIGSTOP: the soak's injected faults), asleep longer than asked, or
  blocked (a lock, the interpreter lock held by another thread inside a C call, a page fault
  served from disk).

``StallWatch`` tells them apart at O(1) cost per cycle: the loop hands it the start of each
cycle (wall) and the thread's CPU clock it reads anyway; the kernel's per-thread counters
(``/proc/thread-self/schedstat``: CPU time and run-queue delay) and the machine's steal time
are read only at ``sample`` (the loop's snapshot, 10 a second) and when a stall is seen, so
the run-queue delay and the steal of a stall are those of the interval since the last sample
(at most a snapshot period more than the stall itself).
"""

import collections
import os

from belt_core import procstat

STALL_LOG_LENGTH = 16  # stalls kept between two drains (the diagnostics period's)


def read_schedstat(fd):
    """(CPU ns, run-queue delay ns) of the thread whose schedstat ``fd`` is; None if unknown."""
    if fd is None:
        return None
    try:
        parts = os.pread(fd, 128, 0).split()
        return int(parts[0]), int(parts[1])
    except (OSError, ValueError, IndexError):
        return None


def read_steal_ns():
    """The machine's steal time over all CPUs, ns (0 where the kernel does not count it)."""
    return int(round(procstat.steal_seconds() * 1e9))


def classify(stall_ns, cpu_ns, runq_ns, steal_ns):
    """The state that explains at least half of a stall: 'on CPU', 'waiting for a CPU',
    'stolen' (steal over all CPUs counts: the loop's CPU is one of them) or 'neither'."""
    half = stall_ns / 2
    if cpu_ns >= half:
        return 'on CPU'
    if runq_ns >= half:
        return 'waiting for a CPU'
    if steal_ns >= half:
        return 'stolen'
    return 'neither'


class StallWatch:
    """Stalls of the calling thread longer than ``over_s``: counted, and each kept (bounded)
    with its CPU time, run-queue delay, the machine's steal and the verdict.

    Create it in the thread it watches (``/proc/thread-self`` is that thread's)."""

    def __init__(self, over_s, log_length=STALL_LOG_LENGTH, schedstat=None, steal=None):
        self.over_ns = int(over_s * 1e9)
        self.total = 0
        self.log = collections.deque(maxlen=log_length)
        self._read_steal = steal or read_steal_ns
        self._fd = None
        if schedstat is None:
            try:
                self._fd = os.open('/proc/thread-self/schedstat', os.O_RDONLY)
            except OSError:  # no schedstat (a kernel without it): CPU time and steal only
                self._fd = None
            self._read_sched = lambda: read_schedstat(self._fd)
        else:
            self._read_sched = schedstat
        self._last_start = None  # wall ns of the previous cycle's start
        self._last_cpu = None  # the thread's CPU ns then
        self.sample()

    def sample(self):
        """The baselines of the run-queue delay and the steal (each snapshot)."""
        sched = self._read_sched()
        self._runq0 = sched[1] if sched else None
        self._steal0 = self._read_steal()

    def cycle(self, start_ns, cpu_ns, key):
        """A cycle starts at wall ``start_ns`` with the thread's CPU clock at ``cpu_ns``;
        ``key`` names it in the log (the tick of the deadline the stall ends at). True when the
        time since the previous cycle's start was a stall (longer than ``over_s``)."""
        prev, prev_cpu = self._last_start, self._last_cpu
        self._last_start, self._last_cpu = start_ns, cpu_ns
        if prev is None or start_ns - prev <= self.over_ns:
            return False
        gap = start_ns - prev
        sched = self._read_sched()
        runq = sched[1] - self._runq0 if sched and self._runq0 is not None else 0
        steal = max(0, self._read_steal() - self._steal0)
        cpu = max(0, cpu_ns - prev_cpu)
        self.total += 1
        self.log.append((key, gap, cpu, runq, steal, classify(gap, cpu, runq, steal)))
        self.sample()  # the next stall's figures start here
        return True

    def take(self, key_of=None):
        """Drain the log into one diagnostics value: 'key:stall ms:on CPU ms:waiting ms:steal
        ms:verdict;...' (``key_of`` turns a key into what the value carries, e.g. a stamp)."""
        items = []
        while True:
            try:
                key, gap, cpu, runq, steal, verdict = self.log.popleft()
            except IndexError:
                break
            items.append(f'{key if key_of is None else key_of(key)}:{gap / 1e6:.1f}:'
                         f'{cpu / 1e6:.1f}:{runq / 1e6:.1f}:{steal / 1e6:.1f}:{verdict}')
        return ';'.join(items)

    def close(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def parse(text):
    """[(key, stall ms, on CPU ms, waiting ms, steal ms, verdict)] of a ``take`` value
    (malformed items are skipped)."""
    out = []
    for item in filter(None, str(text).split(';')):
        parts = item.split(':')
        if len(parts) != 6:
            continue
        try:
            out.append((int(parts[0]), *(float(p) for p in parts[1:5]), parts[5]))
        except ValueError:
            continue
    return out
