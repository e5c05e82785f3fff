"""What /proc says about a process and the machine, for the benches, the soak and the
real-time settings (ROS-free).

One reader each: a process's threads, its CPU time (utime + stime, all its threads,
optionally with its children: belt_control's loop process), its children, its resident
memory, and the machine's steal time (the CPU the hypervisor gave to other guests). Each
returns None (or 0 for the steal, an empty list for the threads) where /proc cannot tell, so
a process that has just exited never raises.
"""

import os

CLK_TCK = os.sysconf('SC_CLK_TCK')


def _stat_fields(pid):
    """The fields of /proc/PID/stat after the command name (which may hold spaces and ')')."""
    with open(f'/proc/{pid}/stat') as f:
        return f.read().rsplit(')', 1)[1].split()


def thread_ids(pid='self'):
    """The thread ids of a process (``'self'``: this one); empty once it is gone or where
    /proc has no task list."""
    try:
        return sorted(int(t) for t in os.listdir(f'/proc/{pid}/task'))
    except (OSError, ValueError):
        return []


def child_pids(pid):
    """The direct children of a process, from every thread's /proc children list."""
    out = []
    try:
        for tid in thread_ids(pid):
            with open(f'/proc/{pid}/task/{tid}/children') as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def cpu_seconds(pid, children=False):
    """utime + stime of a process (all its threads), s, and with ``children`` those of its
    running children too; None once it is gone."""
    try:
        fields = _stat_fields(pid)
    except OSError:
        return None
    own = (int(fields[11]) + int(fields[12])) / CLK_TCK  # fields 14 and 15 of proc(5)'s stat
    if children:
        own += sum(c for c in (cpu_seconds(k) for k in child_pids(pid)) if c)
    return own


def rss_kb(pid):
    """The resident set of a process, kB; None once it is gone."""
    try:
        with open(f'/proc/{pid}/status') as f:
            return next(int(line.split()[1]) for line in f if line.startswith('VmRSS:'))
    except (OSError, StopIteration, ValueError, IndexError):
        return None


def steal_seconds(path='/proc/stat'):
    """The machine's cumulative steal time, s summed over its CPUs (0 where not counted)."""
    try:
        with open(path) as f:
            fields = f.readline().split()
        return int(fields[8]) / CLK_TCK if len(fields) > 8 else 0.0
    except (OSError, ValueError):
        return 0.0


def cmdline(pid):
    """The command line of a process as bytes (arguments NUL-separated); b'' once it is gone."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read()
    except OSError:
        return b''
