"""tests/conftest.py's rerun policy, on a small suite run by a real pytest in a subprocess.

No test is retried unless it is quarantined; a quarantined test gets one rerun, and the
outcome record (``BELT_TEST_OUTCOMES``, read by tools/test) lists the rerun by test id with
why its first attempt failed (pytest itself prints nothing of an attempt a rerun passes). A
rerun of a test that is not quarantined fails the session.
"""

import json
import os
import subprocess
import sys

from harness import REPO

SUITE = """
import os
import pytest

def _first_time(name):
    flag = os.path.join(os.environ['FLAGS'], name)
    if os.path.exists(flag):
        return False
    open(flag, 'w').close()
    return True

@pytest.mark.quarantine(reason='a known flake, for the test of the policy')
def test_quarantined_fails_once():
    assert not _first_time('q'), 'first attempt of the quarantined test'

def test_plain_fails_once():
    assert not _first_time('p'), 'first attempt of the plain test'

@pytest.mark.flaky(reruns=1)
def test_rerun_without_quarantine():
    assert not _first_time('f'), 'first attempt of the unquarantined rerun'
"""


def run_suite(tmp_path, *select):
    (tmp_path / 'flags').mkdir()
    (tmp_path / 'test_suite.py').write_text(SUITE)
    out = tmp_path / 'outcomes.json'
    env = dict(os.environ, FLAGS=str(tmp_path / 'flags'), BELT_TEST_OUTCOMES=str(out))
    env.pop('BELT_TEST_RERUNS', None)
    r = subprocess.run([sys.executable, '-m', 'pytest', '-c', os.path.join(REPO, 'pytest.ini'),
                        '--rootdir', str(tmp_path), '-p', 'conftest', '-q',
                        *[f'{tmp_path / "test_suite.py"}::{s}' for s in select]],
                       capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    return r, json.loads(out.read_text())


def test_a_quarantined_flake_reruns_once_and_the_record_says_why(tmp_path):
    r, d = run_suite(tmp_path, 'test_quarantined_fails_once', 'test_plain_fails_once')
    assert r.returncode == 1, r.stdout  # the plain test's failure is not retried
    qid = 'test_suite.py::test_quarantined_fails_once'
    assert d['reruns'] == [qid]
    assert d['quarantined'][qid]['outcome'] == 'passed'
    assert d['unquarantined_reruns'] == []
    (nodeid, phase, why), = d['rerun_why']
    assert (nodeid, phase) == (qid, 'call')
    assert 'first attempt of the quarantined test' in why, why
    assert 'why each rerun was needed' in r.stdout
    assert '1 failed, 1 passed, 1 rerun' in r.stdout


def test_a_rerun_of_a_test_that_is_not_quarantined_fails_the_session(tmp_path):
    r, d = run_suite(tmp_path, 'test_rerun_without_quarantine')
    assert '1 passed, 1 rerun' in r.stdout, r.stdout
    assert r.returncode == 1
    assert d['unquarantined_reruns'] == ['test_suite.py::test_rerun_without_quarantine']
    assert 'RERUN OF A TEST THAT IS NOT QUARANTINED' in r.stdout
