"""Real-time scheduling of a loop thread, where the machine allows it (ROS-free).

What ``ros2_control_node`` does for its update thread, for beltdrive's loops (belt_control's
loop thread, the executor thread of belt_plant, belt_mpc and belt_smc):

- ``SCHED_FIFO`` at a moderate priority for the calling thread (Linux schedules threads, so
  the process's other threads keep their policy unless ``others`` asks for them too: the
  middleware's threads, which receive a message before the executor sees it). A FIFO thread
  runs as soon as it is runnable, ahead of every normal process: the recorder, a viewer, the
  build in the next terminal. The kernel's real-time throttling (``sched_rt_runtime_us``, by
  default 950 ms of every second) still leaves the rest of the machine 5 %.
- ``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the process: no page of the loop is paged out or
  faulted in lazily later.
- an optional CPU affinity for the calling thread.

Each step that is not permitted (no ``CAP_SYS_NICE`` and an ``RLIMIT_RTPRIO`` below the
priority; no ``CAP_IPC_LOCK`` and an ``RLIMIT_MEMLOCK`` below the process's size; a CPU not in
the allowed set) is skipped with a warning that says why and how to grant it, and the loop goes
on with normal scheduling (docs/nodes.md, "Real-time scheduling").
"""

import ctypes
import ctypes.util
from dataclasses import dataclass
from dataclasses import field
import os
import resource
import threading

from belt_core import procstat

DEFAULT_PRIORITY = 50  # as ros2_control_node's update thread
MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux

_GRANT = ('grant it with an rtprio limit (/etc/security/limits.conf: "@realtime - rtprio 99" '
          'and log in again; docker run --cap-add=SYS_NICE --ulimit rtprio=99) or run the '
          'executable under chrt')


@dataclass
class Applied:
    """What ``apply`` did: the policy text for /diagnostics and the warnings to log once."""

    policy: str = 'SCHED_OTHER'
    priority: int = 0
    memory_locked: bool = False
    cpus: tuple = ()
    others: int = 0  # other threads of the process set to the same policy
    warnings: list = field(default_factory=list)


def rtprio_limit():
    """The soft RLIMIT_RTPRIO of this process (the highest FIFO priority it may set without
    CAP_SYS_NICE); -1 where unknown."""
    try:
        return int(resource.getrlimit(resource.RLIMIT_RTPRIO)[0])
    except (AttributeError, OSError, ValueError):
        return -1


def current_policy():
    """'SCHED_FIFO 50', 'SCHED_OTHER', ... of the calling thread."""
    try:
        pol = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):
        return 'unknown'
    name = {getattr(os, n, None): n for n in ('SCHED_OTHER', 'SCHED_FIFO', 'SCHED_RR',
                                              'SCHED_BATCH', 'SCHED_IDLE')}.get(pol, str(pol))
    return f'{name} {prio}' if prio else name


def set_fifo(priority):
    """SCHED_FIFO ``priority`` (1..99) for the calling thread; '' or why it was refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return ''
    except AttributeError:
        return 'SCHED_FIFO is not available on this platform'
    except OSError as exc:
        limit = rtprio_limit()
        return (f'SCHED_FIFO {priority} not permitted ({exc.strerror}; RLIMIT_RTPRIO is '
                f'{limit}): {_GRANT}')


def set_fifo_others(priority):
    """SCHED_FIFO ``priority`` for every other thread the process has now (threads they start
    later inherit it); (how many were set, '' or why it was refused). A thread that ended
    meanwhile is skipped."""
    count = 0
    own = threading.get_native_id()
    for tid in (t for t in procstat.thread_ids() if t != own):
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
            count += 1
        except ProcessLookupError:
            continue
        except AttributeError:
            return count, 'SCHED_FIFO is not available on this platform'
        except OSError as exc:
            return count, (f'SCHED_FIFO {priority} for the other threads not permitted '
                           f'({exc.strerror}): {_GRANT}')
    return count, ''


def lock_memory():
    """mlockall(MCL_CURRENT | MCL_FUTURE) for the process; '' or why it was refused."""
    name = ctypes.util.find_library('c')
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE)
    except (OSError, AttributeError) as exc:
        return f'mlockall unavailable ({exc})'
    if rc == 0:
        return ''
    err = ctypes.get_errno()
    try:
        limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
        limit = 'unlimited' if limit == resource.RLIM_INFINITY else f'{limit} bytes'
    except (AttributeError, OSError, ValueError):
        limit = 'unknown'
    return (f'mlockall refused ({os.strerror(err)}; RLIMIT_MEMLOCK is {limit}): grant '
            'CAP_IPC_LOCK or raise the memlock limit (limits.conf "memlock unlimited"; '
            'docker run --ulimit memlock=-1)')


def set_affinity(cpus):
    """Pin the calling thread to ``cpus`` (a sequence of CPU numbers); '' or why not."""
    try:
        os.sched_setaffinity(0, set(int(c) for c in cpus))
        return ''
    except AttributeError:
        return 'CPU affinity is not available on this platform'
    except (OSError, ValueError) as exc:
        try:
            allowed = sorted(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            allowed = '?'
        return f'CPU affinity {list(cpus)} refused ({exc}; allowed CPUs: {allowed})'


def apply(priority=DEFAULT_PRIORITY, memory=True, cpus=(), others=0):
    """Real-time settings for the calling thread (and the memory lock for its process).

    ``priority`` 0 leaves the scheduling alone; ``memory`` False skips mlockall; ``cpus``
    empty keeps the affinity; ``others`` > 0: SCHED_FIFO at that priority for the process's
    other threads too (``set_fifo_others``), once the calling thread has its own. Never
    raises: a refused step is a warning in the result."""
    out = Applied()
    if priority and int(priority) > 0:
        why = set_fifo(priority)
        if why:
            out.warnings.append(why)
        else:
            out.priority = int(priority)
            if others and int(others) > 0:
                out.others, why = set_fifo_others(others)
                if why:
                    out.warnings.append(why)
    if memory:
        why = lock_memory()
        if why:
            out.warnings.append(why)
        else:
            out.memory_locked = True
    if cpus:
        why = set_affinity(cpus)
        if why:
            out.warnings.append(why)
        else:
            out.cpus = tuple(int(c) for c in cpus)
    out.policy = current_policy()
    return out
