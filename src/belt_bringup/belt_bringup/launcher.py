"""A small process supervisor for the demo: start executables, stop them by PID.

The pip-only machines have no ``ros2 launch``; this is the part of it the demo needs. Each
child runs in its own session (so a terminal's Ctrl-C reaches only us), writes its output to a
log file, and is stopped with SIGINT then, after a grace period, SIGKILL of its process group.
Arguments are passed as argv lists, never through a shell.
"""

import os
import shutil
import signal
import subprocess
import sys


def find_executable(name):
    """Path of a console script: next to this interpreter first (the venv), then PATH."""
    cand = os.path.join(os.path.dirname(sys.executable), name)
    if os.access(cand, os.X_OK):
        return cand
    found = shutil.which(name)
    if not found:
        raise FileNotFoundError(f'executable {name!r} not found next to {sys.executable} '
                                'or on PATH (run tools/bootstrap, or source install/setup.bash)')
    return found


class Child:
    """One supervised process."""

    def __init__(self, name, argv, env, log_dir):
        self.name = name
        self.argv = list(argv)
        self.log_path = os.path.join(log_dir, f'{name}.log')
        self._log = open(self.log_path, 'wb')
        self.popen = subprocess.Popen(self.argv, env=env, stdout=self._log,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True)
        self.pid = self.popen.pid
        self.returncode = None

    def alive(self):
        """True while the process runs."""
        return self.popen.poll() is None

    def stop(self, grace=8.0):
        """SIGINT, wait ``grace`` s, then SIGKILL the process group; return the exit code."""
        if self.alive():
            try:
                os.kill(self.pid, signal.SIGINT)
                self.popen.wait(timeout=grace)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        if self.alive():
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(timeout=5.0)
        self.returncode = self.popen.returncode
        self._log.close()
        return self.returncode

    def tail(self, n=20):
        """Last n lines of the process log."""
        if not self._log.closed:
            self._log.flush()
        with open(self.log_path, 'rb') as f:
            lines = f.read().decode(errors='replace').splitlines()
        return '\n'.join(lines[-n:])


class Supervisor:
    """Starts children with one environment; stops them in reverse order."""

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = log_dir
        os.makedirs(log_dir, exist_ok=True)
        self.children = []

    def start(self, name, executable, args=()):
        """Start ``executable`` (a console-script name or a path) with ``args``."""
        path = executable if os.sep in executable else find_executable(executable)
        child = Child(name, [path, *args], self.env, self.log_dir)
        self.children.append(child)
        return child

    def stop_all(self, grace=8.0):
        """Stop every child (last started first); return {name: exit code}."""
        return {c.name: c.stop(grace) for c in reversed(self.children)}
