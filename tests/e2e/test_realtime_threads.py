"""Which threads of a running node get SCHED_FIFO (docs/nodes.md, "Real-time scheduling").

belt_plant, belt_mpc and belt_smc give their executor thread ``realtime_priority`` and, with
``realtime_middleware`` (the default), every other thread of the process too: Fast DDS
receives each state and command in a thread of its own before the executor sees it. Read
from the kernel (``sched_getscheduler`` of each thread of the real process), not from the
node's own report.
"""

import os

import harness
import pytest


# tools/test runs the tests marked ``realtime`` after its side-by-side phase, which has no
# permission for SCHED_FIFO.
pytestmark = harness.fifo_marks(50, 'the fallback is tested in tests/core/test_realtime.py')


def _policies(pid):
    """{thread id: (name, policy, priority)} of a process, from the kernel."""
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/comm') as f:
                name = f.read().strip()
            out[int(tid)] = (name, os.sched_getscheduler(int(tid)),
                             os.sched_getparam(int(tid)).sched_priority)
        except (OSError, ProcessLookupError):  # a thread that ended meanwhile
            continue
    return out


@pytest.mark.parametrize('exe', ['belt_plant', 'belt_smc'])
@pytest.mark.parametrize('middleware', [True, False])
def test_executor_and_middleware_threads_get_fifo(procs, exe, middleware):
    args = [exe, '--ros-args', '-p', f'realtime_middleware:={str(middleware).lower()}']
    child = procs.start(args, name=f'{exe}_{middleware}')

    # The line make_realtime logs once the policies are set (~1-2 s after start here; 60 s
    # is the start-up bound of a loaded 2-core machine).
    def log():
        return ''.join(child.output())
    harness.wait_for(lambda: 'executor thread: SCHED_FIFO 50' in log(), 60.0,
                     what=f'{exe} logging its scheduling')
    threads = _policies(child.popen.pid)
    fifo = {tid: t for tid, t in threads.items() if t[1:] == (os.SCHED_FIFO, 50)}
    dds = [t for t in threads.values() if t[0].startswith('dds.')]
    assert dds, threads  # Fast DDS's threads exist (the participant is up)
    assert child.popen.pid in fifo  # the executor thread: the process's main thread
    if middleware:
        assert fifo == threads, threads  # every thread, the DDS ones included
        assert 'other threads (DDS, timers) at SCHED_FIFO 50' in log()
    else:
        # The DDS threads keep the normal policy. A thread the executor thread starts after
        # it got FIFO (the EventsExecutor's timer thread, at its first spin) inherits FIFO:
        # it is the executor's own (a CI run read it 1 s after the log line; a local run
        # read the threads before it existed).
        assert not [t for t in dds if t[1] == os.SCHED_FIFO], threads
        assert 'other threads' not in log()
    assert child.stop() == 0
