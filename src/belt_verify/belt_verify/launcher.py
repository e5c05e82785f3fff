"""Start executables and stop them by PID: the one process supervisor of the project.

The pip-only machines have no ``ros2 launch``; this is the part of it that belt_demo,
belt_faults, belt_soak, the benchmarks and the tests need. Each child runs in its own session
(a terminal's Ctrl-C reaches only its parent), writes stdout and stderr to files, and is
stopped with SIGCONT + SIGINT, then, after a grace period, SIGKILL of its process group; one
of the project's executables is first asked for its threads' Python stacks (SIGUSR1,
``belt_core.entry``), so a child that hung says where in its stderr. Arguments are argv lists,
never shell strings.
"""

import os
import shutil
import signal
import subprocess
import sys

from belt_core import entry


def ros_environ(domain_id, log_dir, extra=None):
    """Environment for ROS processes of a run: its own domain, discovery on localhost only."""
    env = dict(os.environ)
    env.update({
        'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_LOG_DIR': str(log_dir),
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_LOGGING_BUFFERED_STREAM': '0',
        'RCUTILS_COLORIZED_OUTPUT': '0',
        'PATH': os.path.dirname(sys.executable) + os.pathsep + env.get('PATH', ''),
    })
    env.pop('ROS_LOCALHOST_ONLY', None)
    prefixes = [sys.prefix] + [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                               if p and p != sys.prefix]
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    if extra:
        env.update(extra)
    return env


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
    """One supervised process; its output goes to ``<log_dir>/<name>.out`` and ``.err``."""

    def __init__(self, argv, env, log_dir, name):
        self.argv = list(argv)
        self.name = name
        os.makedirs(log_dir, exist_ok=True)
        self.out_path = os.path.join(log_dir, f'{name}.out')
        self.err_path = os.path.join(log_dir, f'{name}.err')
        self._out = open(self.out_path, 'wb')
        self._err = open(self.err_path, 'wb')
        self.popen = subprocess.Popen(self.argv, env=env, stdout=self._out, stderr=self._err,
                                      stdin=subprocess.DEVNULL, start_new_session=True)
        self.pid = self.popen.pid
        self.returncode = None
        self.resent = False  # stop() needed a second SIGINT
        self._interrupted = False
        # one of this project's executables: SIGUSR1 gets its stacks (dump_stacks)
        self.stacks_on_request = os.path.basename(self.argv[0]) in entry.TARGETS

    def alive(self):
        """True while the process runs."""
        return self.popen.poll() is None

    def signal(self, sig):
        """Send ``sig`` to the process (by PID)."""
        if self.alive():
            os.kill(self.pid, sig)

    def interrupt(self):
        """Ask the process to exit: SIGCONT (a stopped process cannot handle SIGINT), SIGINT."""
        if self.alive():
            try:
                os.kill(self.pid, signal.SIGCONT)
                os.kill(self.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            self._interrupted = True

    def stop(self, grace=8.0):
        """SIGINT (unless ``interrupt`` sent it), wait ``grace`` s, then SIGKILL the process
        group; return the exit code."""
        if self.alive():
            try:
                if not self._interrupted:
                    self.interrupt()
                try:
                    self.popen.wait(timeout=min(2.0, grace))
                except subprocess.TimeoutExpired:
                    # One more SIGINT: a library can take the first one for itself (OSQP ends
                    # its solve on SIGINT; the MPC re-raises it, this covers older builds).
                    os.kill(self.pid, signal.SIGINT)
                    self.resent = True
                    self.popen.wait(timeout=max(0.0, grace - 2.0))
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        if self.alive():
            self.dump_stacks()
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(timeout=5.0)
        self.returncode = self.popen.returncode
        self._out.close()
        self._err.close()
        return self.returncode

    def dump_stacks(self, wait=1.0):
        """Ask a child that is still running for its threads' Python stacks (an executable of
        this project writes them to its stderr on SIGUSR1: ``belt_core.entry``); give it
        ``wait`` s. Not for other programs, for which SIGUSR1 is the end."""
        if not self.stacks_on_request or not self.alive():
            return
        try:
            os.kill(self.pid, entry.STACKS_SIGNAL)
            self.popen.wait(timeout=wait)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass

    def output(self):
        """(stdout, stderr) so far, as text."""
        for f in (self._out, self._err):
            if not f.closed:
                f.flush()
        with open(self.out_path, 'rb') as f:
            out = f.read().decode(errors='replace')
        with open(self.err_path, 'rb') as f:
            err = f.read().decode(errors='replace')
        return out, err

    def tail(self, n=20):
        """The last n lines of stderr and stdout (ROS logs go to stderr)."""
        out, err = self.output()
        return '\n'.join((err.splitlines() + out.splitlines())[-n:])


class Supervisor:
    """Starts children with one environment; ``stop_all`` stops every one by PID."""

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = str(log_dir)
        self.procs = []

    def start(self, argv, name=None, extra_env=None):
        """Start argv; a bare executable name is looked up next to this interpreter first."""
        argv = list(argv)
        if os.sep not in argv[0]:
            argv[0] = find_executable(argv[0])
        env = dict(self.env)
        env.update(extra_env or {})
        base = name or os.path.basename(argv[0])
        n = sum(1 for p in self.procs if p.name.split('.')[0] == base)
        child = Child(argv, env, self.log_dir, base if n == 0 else f'{base}.{n}')
        self.procs.append(child)
        return child

    def stop_all(self, grace=8.0, together=False):
        """Stop every child still running (last started first); return {name: exit code}.

        ``together``: SIGINT all of them first, then wait for each (a benchmark's graph stops
        at once; otherwise each child is stopped before the next one is asked)."""
        codes = {}
        if together:
            for child in reversed(self.procs):
                if child.returncode is None:
                    child.interrupt()
        for child in reversed(self.procs):
            if child.returncode is None:
                child.stop(grace)
            codes[child.name] = child.returncode
        return codes
