"""belt_core.realtime: SCHED_FIFO, mlockall and affinity where permitted, a clean warning
where not. Run in child processes (scheduling and memory locks are process state)."""

import subprocess
import sys
import textwrap

import harness

CHILD = textwrap.dedent("""
    import json, os, resource, sys, threading
    from belt_core import realtime
    if sys.argv[1] == 'unprivileged':
        # What a normal user has: no real-time priority and a small memlock limit. As root,
        # drop to nobody first (root's CAP_SYS_NICE ignores RLIMIT_RTPRIO).
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        resource.setrlimit(resource.RLIMIT_MEMLOCK, (1 << 16, 1 << 16))
        if os.getuid() == 0:
            os.setgid(65534)
            os.setuid(65534)
    others = int(sys.argv[2])
    out = {}
    # A thread that exists before the loop thread asks (as the DDS threads do), waiting.
    go = threading.Event()
    def bystander():
        go.wait(30)
        out['bystander_policy'] = realtime.current_policy()
    b = threading.Thread(target=bystander)
    b.start()
    def loop_thread():
        r = realtime.apply(40, memory=True, cpus=(0,), others=others)
        out.update(policy=r.policy, priority=r.priority, locked=r.memory_locked,
                   cpus=list(r.cpus), warnings=r.warnings, others=r.others,
                   affinity=sorted(os.sched_getaffinity(0)))
    t = threading.Thread(target=loop_thread)
    t.start()
    t.join()
    go.set()
    b.join()
    out['main_policy'] = realtime.current_policy()  # another thread: untouched unless others
    # A thread started afterwards inherits its creator's policy (POSIX threads' default).
    late = threading.Thread(target=lambda: out.update(late_policy=realtime.current_policy()))
    late.start()
    late.join()
    print(json.dumps(out))
""")


def _run(mode, others=0):
    import json
    p = subprocess.run([sys.executable, '-c', CHILD, mode, str(others)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0 and not p.stderr, p.stderr
    return json.loads(p.stdout)


def test_without_permission_it_warns_and_goes_on():
    r = _run('unprivileged')
    assert r['policy'] == 'SCHED_OTHER' and r['priority'] == 0 and not r['locked']
    assert r['main_policy'] == r['bystander_policy'] == 'SCHED_OTHER'
    fifo = [w for w in r['warnings'] if w.startswith('SCHED_FIFO 40 not permitted')]
    assert len(fifo) == 1 and 'RLIMIT_RTPRIO is 0' in fifo[0] and 'rtprio' in fifo[0]
    assert any(w.startswith('mlockall refused') and 'memlock' in w for w in r['warnings'])
    # Affinity needs no privilege for one's own thread.
    assert r['cpus'] == [0] and r['affinity'] == [0]


needs_fifo = harness.needs_fifo(40, 'the permitted path is not testable here')


@needs_fifo
def test_with_permission_only_the_calling_thread_becomes_fifo():
    r = _run('privileged')
    assert r['policy'] == 'SCHED_FIFO 40' and r['priority'] == 40
    assert r['main_policy'] == r['bystander_policy'] == r['late_policy'] == 'SCHED_OTHER'
    assert r['others'] == 0
    assert r['cpus'] == [0] and r['affinity'] == [0]
    assert r['locked'] == (not any(w.startswith('mlockall') for w in r['warnings']))


def test_without_permission_the_other_threads_are_not_tried():
    r = _run('unprivileged', others=30)
    assert r['policy'] == 'SCHED_OTHER' and r['others'] == 0
    assert r['main_policy'] == r['bystander_policy'] == r['late_policy'] == 'SCHED_OTHER'
    # One refusal, the calling thread's: the others are not asked once it was refused.
    assert len([w for w in r['warnings'] if w.startswith('SCHED_FIFO')]) == 1


@needs_fifo
def test_with_permission_others_gives_every_thread_of_the_process_fifo():
    r = _run('privileged', others=30)
    assert r['policy'] == 'SCHED_FIFO 40'
    # The two other threads that existed (main, bystander), and the one started later by the
    # main thread inherits it.
    assert r['others'] == 2
    assert r['main_policy'] == r['bystander_policy'] == r['late_policy'] == 'SCHED_FIFO 30'
    assert not [w for w in r['warnings'] if w.startswith('SCHED_FIFO')]
