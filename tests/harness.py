"""Test harness for real ROS 2 processes and in-process rclpy, shared by all tiers.

Isolation rules (README.md, Tests): every test gets its own ROS_DOMAIN_ID, discovery stays on
localhost, ROS logs go to the test's tmp dir, every wait is bounded, and every process started
here is stopped by its PID (SIGINT, then SIGKILL of its process group after a grace period).
"""

import itertools
import os
import re
import subprocess
import sys
import time

# The project's own supervisor (src/belt_bringup/belt_bringup/launcher.py): the same code starts
# and stops processes in belt_demo, belt_faults and here.
from belt_bringup.launcher import Child as Proc  # noqa: F401 (re-exported for the tests)
from belt_bringup.launcher import ros_environ  # noqa: F401
from belt_bringup.launcher import Supervisor as ProcGroup  # noqa: F401

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV_BIN = os.path.dirname(sys.executable)

# Domain ids: a per-session random base so parallel sessions rarely collide, then one per test.
# Valid ROS_DOMAIN_ID for Fast DDS on Linux: 0..101; we use 1..100. BELT_TEST_DOMAINS=LO-HI
# confines a session to its own range (for test runs side by side on one machine).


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


def next_domain_id():
    """A domain id not used by any earlier test of this session (cycles through the range)."""
    return _DOMAIN_LO + next(_domain_counter) % (_DOMAIN_HI - _DOMAIN_LO + 1)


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
