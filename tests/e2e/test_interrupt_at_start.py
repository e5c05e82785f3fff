"""Ctrl-C at any instant of start-up ends every executable quietly (docs/nodes.md: exit 0, no
traceback). The console scripts go through belt_core.entry, which covers the import of their
module, before any handler of theirs exists: a SIGINT during it used to give a
KeyboardInterrupt traceback and exit status -2 (belt_record, 1 to 3 of 10 tries at 0.05-0.10 s).
"""

import glob
import os
import random
import re
import signal
import subprocess
import time

import harness
import pytest

from belt_core import entry

# SIGINT delays, s: the imports (0.3-1 s), rclpy.init and the first spin. The interpreter's own
# start (its site initialisation, 40-80 ms here, longer under load) comes before the first
# line of any program and is Python's (belt_core.entry).
DELAYS = (0.15, 0.2, 0.3, 0.45, 0.6, 0.9)


def test_every_console_script_goes_through_the_quiet_entry():
    scripts = {}
    for path in glob.glob(os.path.join(harness.REPO, 'src', '*', 'setup.py')):
        with open(path) as f:
            for name, target in re.findall(r"'(belt_\w+) = ([\w.]+:\w+)'", f.read()):
                scripts[name] = target
    assert scripts == {name: f'belt_core.entry:{name}' for name in entry.TARGETS}


HEAP = pytest.mark.quarantine(
    reason="2026-12-20, py312 CI: belt_control aborted (-6, glibc 'malloc_consolidate(): "
           "unaligned fastbin chunk detected') on a SIGINT 0.87 s after start. The cause for "
           'lifecycle nodes is fixed (docs/reliability.md, bug 5; 3 of 3 passes after); kept '
           'while belt_control still aborted once at SIGINT in 7 runs of '
           'tests/e2e/test_hostile.py::test_sigint_and_sigterm_are_quiet beside a loaded suite')


@pytest.mark.parametrize('exe', ['belt_record', 'belt_plant',
                                 pytest.param('belt_control', marks=HEAP)])
def test_sigint_during_start_up_is_quiet(procs, tmp_path, exe):
    rng = random.Random(exe)
    delays = list(DELAYS) + [rng.uniform(0.15, 1.0) for _ in range(3)]
    argv = {'belt_record': ['belt_record', '--ros-args', '-p',
                            f'output:={tmp_path}/bag_{{k}}'],
            'belt_plant': ['belt_plant'], 'belt_control': ['belt_control']}[exe]
    outcomes = []
    for k, delay in enumerate(delays):
        child = procs.start([a.replace('{k}', str(k)) for a in argv], name=f'{exe}_{k}')
        time.sleep(delay)
        child.signal(signal.SIGINT)
        try:  # one SIGINT only: a second one would test something else
            child.popen.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            pass
        rc = child.stop(grace=5.0)  # exited by itself: its status; else stopped, a failure
        out, err = child.output()
        outcomes.append((delay, rc, 'Traceback' in out + err, (out + err)[-1500:]))
    bad = [o for o in outcomes if o[1] != 0 or o[2]]
    assert not bad, f'(delay s, exit status, traceback) of the bad ones: {bad}'
