"""Test harness for real ROS 2 processes and in-process rclpy, shared by all tiers.

Isolation rules (docs/testing.md): every test gets its own ROS_DOMAIN_ID, discovery stays on
localhost, ROS logs go to the test's tmp dir, every wait is bounded, and every process started
here is stopped by its PID (SIGINT, then SIGKILL of its process group after a grace period).
"""

import itertools
import os
import signal
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV_BIN = os.path.dirname(sys.executable)

# Domain ids: a per-session random base so parallel sessions rarely collide, then one per test.
# Valid ROS_DOMAIN_ID for Fast DDS on Linux: 0..101; we use 1..100.
_domain_counter = itertools.count(int.from_bytes(os.urandom(2), 'little') % 100)


def next_domain_id():
    """A domain id not used by any earlier test of this session (cycles after 100)."""
    return 1 + next(_domain_counter) % 100


def ros_environ(domain_id, log_dir, extra=None):
    """Environment for a ROS process of a test: isolated domain, localhost discovery."""
    env = dict(os.environ)
    env.update({
        'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_LOG_DIR': str(log_dir),
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_LOGGING_BUFFERED_STREAM': '0',
        'RCUTILS_COLORIZED_OUTPUT': '0',
        'PATH': VENV_BIN + os.pathsep + env.get('PATH', ''),
    })
    prefixes = [sys.prefix] + [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                               if p and p != sys.prefix]
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    env.pop('ROS_LOCALHOST_ONLY', None)
    if extra:
        env.update(extra)
    return env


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


class Proc:
    """A child process in its own session; output goes to files; stop() is by PID."""

    def __init__(self, argv, env, log_dir, name=None):
        self.argv = list(argv)
        self.name = name or os.path.basename(self.argv[0])
        os.makedirs(log_dir, exist_ok=True)
        self.out_path = os.path.join(log_dir, f'{self.name}.out')
        self.err_path = os.path.join(log_dir, f'{self.name}.err')
        self._out = open(self.out_path, 'wb')
        self._err = open(self.err_path, 'wb')
        self.popen = subprocess.Popen(self.argv, env=env, stdout=self._out, stderr=self._err,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
        self.pid = self.popen.pid
        self.returncode = None

    def alive(self):
        """True while the process runs."""
        return self.popen.poll() is None

    def signal(self, sig):
        """Send ``sig`` to the process (by PID)."""
        if self.alive():
            os.kill(self.pid, sig)

    def stop(self, grace=5.0):
        """SIGINT, wait up to ``grace`` s, then SIGKILL the whole process group; return rc."""
        if self.alive():
            try:
                os.kill(self.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
        if self.alive():
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(timeout=5.0)
        else:
            # Reap any grandchildren left in the group.
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.returncode = self.popen.returncode
        self._out.close()
        self._err.close()
        return self.returncode

    def output(self):
        """(stdout, stderr) so far, as text."""
        self._out.flush()
        self._err.flush()
        with open(self.out_path, 'rb') as f:
            out = f.read().decode(errors='replace')
        with open(self.err_path, 'rb') as f:
            err = f.read().decode(errors='replace')
        return out, err


class ProcGroup:
    """Starts processes for one test and stops every one of them at teardown."""

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = str(log_dir)
        self.procs = []

    def start(self, argv, name=None, extra_env=None):
        """Start argv (an executable name is looked up in the venv's bin first)."""
        argv = list(argv)
        if os.sep not in argv[0]:
            cand = os.path.join(VENV_BIN, argv[0])
            if os.path.exists(cand):
                argv[0] = cand
        env = dict(self.env)
        if extra_env:
            env.update(extra_env)
        base = name or os.path.basename(argv[0])
        n = sum(1 for p in self.procs if p.name.split('.')[0] == base)
        proc = Proc(argv, env, self.log_dir, name=base if n == 0 else f'{base}.{n}')
        self.procs.append(proc)
        return proc

    def stop_all(self):
        """Stop every process (reverse start order); return {name: returncode}."""
        codes = {}
        for proc in reversed(self.procs):
            if proc.returncode is None:
                proc.stop()
            codes[proc.name] = proc.returncode
        return codes


def spin_until(executor, predicate, timeout, what='condition'):
    """Spin an rclpy executor until predicate() is true; bounded by ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:.1f} s waiting for {what}')
        executor.spin_once(timeout_sec=0.02)
    return True
