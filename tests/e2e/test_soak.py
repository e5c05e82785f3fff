"""Tier 3: a short belt_soak in both arrangements (the hour-long run is in docs/reliability.md).

Half a minute each, with a swap every 10 s and a 0.2 s SIGSTOP every 15 s (two faults). What is
asserted holds on a loaded machine too: every process lives and exits 0, the bag is complete,
each injected fault trips the watchdog and is seen as a fault (not as a trip outside one), and
the report has its windows, CPU and RSS per process. Whether the run passes its drift and
timing criteria depends on the machine and is not asserted here.
"""

import json
import os
import subprocess
import sys

from harness import GRAPH_EXES
from harness import next_domain_id
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.e2e, pytest.mark.long]

BIN = os.path.dirname(sys.executable)


ABORT = pytest.mark.quarantine(
    reason="2026-12-21, py311 CI run: belt_control exited -6 (abort) at the soak's SIGINT. The "
           'cause for lifecycle nodes is fixed (docs/reliability.md, bug 5); kept while '
           'belt_control still aborted once at SIGINT in 7 runs of '
           'tests/e2e/test_hostile.py::test_sigint_and_sigterm_are_quiet beside a loaded suite')


@pytest.mark.parametrize('arrangement,processes', [
    ('nodes', {*GRAPH_EXES, 'belt_record'}),
    pytest.param('control', {'belt_control', 'belt_record'}, marks=ABORT)])
def test_short_soak(arrangement, processes, tmp_path):
    out = tmp_path / 'soak.json'
    env = dict(os.environ, PATH=BIN + os.pathsep + os.environ.get('PATH', ''))
    r = subprocess.run([os.path.join(BIN, 'belt_soak'), '--arrangement', arrangement,
                        '--minutes', '0.5', '--swap-period', '10', '--fault-period', '15',
                        '--window', '10', '--domain', str(next_domain_id()),
                        '--bag', str(tmp_path / 'bag'), '--json', str(out)],
                       capture_output=True, text=True, timeout=240, env=env)
    print(r.stdout[-4000:], r.stderr[-2000:])
    assert r.returncode in (0, 1), r.stderr[-2000:]  # 1: a criterion failed (load), not a crash
    assert 'Traceback' not in r.stderr
    rep = json.loads(out.read_text())
    assert rep['arrangement'] == arrangement
    assert set(rep['alive']) == processes and all(rep['alive'].values())
    assert all(c == 0 for c in rep['exit_codes'].values()), rep['exit_codes']
    assert rep['faults'] == 2
    assert not any('injected faults tripped' in f for f in rep['failures']), rep['failures']
    assert not any('processes died' in f or 'exit codes' in f for f in rep['failures'])
    assert sum(w['trips at faults'] for w in rep['windows']) >= 2
    assert len(rep['windows']) == 3
    for name in processes:
        assert any(f'rss MB {name}' in w for w in rep['windows']), name
    assert os.path.isdir(tmp_path / 'bag')
