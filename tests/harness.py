"""Test harness for real ROS 2 processes and in-process rclpy, shared by all tiers.

Isolation rules (README.md, Tests): every test gets its own ROS_DOMAIN_ID, discovery stays on
localhost, ROS logs go to the test's tmp dir, every wait is bounded, and every process started
here is stopped by its PID (SIGINT, then SIGKILL of its process group after a grace period).
"""

import fcntl
import itertools
import os
import re
import subprocess
import sys
import tempfile
import time

# The project's own supervisor (src/belt_verify/belt_verify/launcher.py): the same code starts
# and stops processes in belt_demo, belt_faults and here.
from belt_core import kinds
from belt_core import topics
from belt_verify.launcher import Child as Proc  # noqa: F401 (re-exported for the tests)
from belt_verify.launcher import ros_environ  # noqa: F401
from belt_verify.launcher import Supervisor as ProcGroup  # noqa: F401

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The separate arrangement's executables: the plant and every feedback controller, from the
# registry (belt_core.kinds).
GRAPH_EXES = (topics.PLANT_NODE,) + tuple(kinds.get(c).executable for c in topics.CONTROLLERS)
VENV_BIN = os.path.dirname(sys.executable)

# Domain ids: a per-session random base, then one per test. Valid ROS_DOMAIN_ID for Fast DDS on
# Linux: 0..101; we use 1..100. BELT_TEST_DOMAINS=LO-HI confines a session to a range. A domain
# is taken with an exclusive lock on a file of this machine's temporary directory, held until
# the test ends (``release_domains``, tests/conftest.py) or, for a graph kept across tests,
# until ``release_domain``: test runs side by side (two platforms, pytest-xdist workers, other
# checkouts) never share a domain, however their ranges overlap. Before the locks, a graph of
# another run on the same domain could appear in a test's graph (a foreign /belt/joint_state).


def _domain_range():
    spec = os.environ.get('BELT_TEST_DOMAINS', '')
    if spec:
        lo, _, hi = spec.partition('-')
        lo, hi = int(lo), int(hi or lo)
        if not 1 <= lo <= hi <= 100:
            raise ValueError(f'BELT_TEST_DOMAINS={spec!r}: want LO-HI within 1-100')
        return lo, hi
    return 1, 100


_DOMAIN_LO, _DOMAIN_HI = _domain_range()
_domain_counter = itertools.count(int.from_bytes(os.urandom(2), 'little'))
DOMAIN_LOCK_DIR = os.path.join(tempfile.gettempdir(), 'beltdrive-ros-domains')
_held = {}  # domain id -> (file descriptor of its lock, 'test' or 'kept')


def _try_lock(domain):
    os.makedirs(DOMAIN_LOCK_DIR, exist_ok=True)
    fd = os.open(os.path.join(DOMAIN_LOCK_DIR, f'{domain}.lock'), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def next_domain_id(keep=False, timeout=120.0):
    """A domain id that no other test (of this run or of any run beside it) holds now.

    Locked until the end of the test, or with ``keep`` until ``release_domain``. Waits (at
    most ``timeout`` s) while every id of the range is taken."""
    size = _DOMAIN_HI - _DOMAIN_LO + 1
    deadline = time.monotonic() + timeout
    while True:
        for _ in range(size):
            domain = _DOMAIN_LO + next(_domain_counter) % size
            if domain in _held:
                continue
            fd = _try_lock(domain)
            if fd is not None:
                _held[domain] = (fd, 'kept' if keep else 'test')
                return domain
        if time.monotonic() > deadline:
            raise RuntimeError(f'every ROS domain id of {_DOMAIN_LO}-{_DOMAIN_HI} is in use')
        time.sleep(0.2)


def release_domain(domain):
    """Let other tests have ``domain`` again."""
    fd, _ = _held.pop(domain, (None, None))
    if fd is not None:
        os.close(fd)


def release_domains():
    """Release the domains taken for the test that just ended (not the kept ones)."""
    for domain, (_, scope) in list(_held.items()):
        if scope == 'test':
            release_domain(domain)


def wait_for(predicate, timeout, interval=0.05, what='condition'):
    """Poll predicate() until true; raise AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:.1f} s waiting for {what}')
        time.sleep(interval)


def spin_until(executor, predicate, timeout, what='condition'):
    """Spin an rclpy executor until predicate() is true; bounded by ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:.1f} s waiting for {what}')
        executor.spin_once(timeout_sec=0.02)
    return True


CAP_SYS_NICE = 23  # linux/capability.h


def may_fifo(priority):
    """Whether this process may set SCHED_FIFO ``priority``: CAP_SYS_NICE in its effective
    set (root has it, unless dropped: tools/test runs its side-by-side phase without it), or an
    RLIMIT_RTPRIO of at least ``priority``."""
    import resource
    try:
        with open('/proc/self/status') as f:
            eff = next(int(line.split()[1], 16) for line in f if line.startswith('CapEff:'))
        if eff >> CAP_SYS_NICE & 1:
            return True
    except (OSError, StopIteration, ValueError):
        pass
    try:
        return resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= priority
    except (AttributeError, OSError):
        return False


def fifo_marks(priority, what):
    """The marks of a test that needs SCHED_FIFO ``priority``: ``realtime`` (tools/test's
    side-by-side mode runs these after its unprivileged phase) and skipped, saying ``what`` is
    not tested, where the permission is missing (a user without rtprio)."""
    import pytest
    return [pytest.mark.realtime, pytest.mark.skipif(
        not may_fifo(priority), reason=f'this user may not set SCHED_FIFO {priority} (no '
        f'CAP_SYS_NICE, RLIMIT_RTPRIO < {priority}): {what}')]


def needs_fifo(priority, what):
    """``fifo_marks`` as a decorator of one test."""
    def mark(test):
        for m in fifo_marks(priority, what):
            test = m(test)
        return test
    return mark


# Test platforms (tools/platforms.sh) and their requirement files, for the static checks.
def platform_names():
    """The platforms tools/test runs, in order (the first is the default)."""
    script = 'source tools/platforms.sh && echo "${BELT_PLATFORMS[@]}"'
    return subprocess.run(['bash', '-c', script], cwd=REPO, capture_output=True, text=True,
                          timeout=30, check=True).stdout.split()


def platform(name):
    """(Python 'X.Y', lock path, constraints path or None) of a platform."""
    script = ('source tools/platforms.sh && belt_platform "$1" && '
              'echo "$plat_python $plat_lock ${plat_constraints:--}"')
    py, lock, cons = subprocess.run(['bash', '-c', script, 'bash', name], cwd=REPO,
                                    capture_output=True, text=True, timeout=30,
                                    check=True).stdout.split()
    return py, os.path.join(REPO, lock), None if cons == '-' else os.path.join(REPO, cons)


def normalised(name):
    """A distribution name in its PEP 503 normal form."""
    return re.sub(r'[-_.]+', '-', name).lower()


def requirements(path):
    """[(normalised name, version or None)] of a requirements, constraints or lock file."""
    out = []
    for line in open(path):
        line = line.split('#', 1)[0].strip()
        if line:
            m = re.match(r'([A-Za-z0-9_.-]+)(?:\[[^\]]*\])?\s*(?:==\s*(\S+))?', line)
            out.append((normalised(m.group(1)), m.group(2)))
    return out
