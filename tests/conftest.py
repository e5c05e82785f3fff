"""Fixtures shared by all test tiers (see harness.py for the isolation rules)."""

import json
import os

import pytest

import harness

# rclpy in this process (tier 2) must never leave the machine either.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of this test's own (locked against every other run: tests/harness.py)."""
    return harness.next_domain_id()


@pytest.fixture(autouse=True)
def _release_domains():
    """The domain locks a test took are let go after all its other fixtures (its processes)."""
    yield
    harness.release_domains()


@pytest.fixture
def ros_env(domain_id, tmp_path):
    """Environment dict for ROS processes of this test."""
    return harness.ros_environ(domain_id, tmp_path / 'roslog')


@pytest.fixture
def procs(ros_env, tmp_path):
    """Start processes with ``procs.start([...])``; all are stopped by PID at teardown."""
    group = harness.ProcGroup(ros_env, tmp_path / 'proc')
    yield group
    group.stop_all()


@pytest.fixture
def rclpy_context(domain_id, tmp_path):
    """A private, initialised rclpy Context on this test's domain (tier 2)."""
    import rclpy
    from rclpy.context import Context
    os.environ['ROS_LOG_DIR'] = str(tmp_path / 'roslog')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


# -- quarantine and the outcome record ----------------------------------------------------------
# No test is retried by default. A test with evidence of flakiness that is not yet fixed carries
# ``@pytest.mark.quarantine(reason='...')``: it gets one rerun (pytest-rerunfailures), and
# every rerun and every quarantined result is listed, by test id, at the end of pytest's output
# and in tools/test's closing summary. A rerun of a test that is not quarantined (``--reruns``,
# or a ``flaky`` marker) fails the session. ``BELT_TEST_RERUNS=0`` turns the quarantine's rerun
# off, to see why a test needed it. BELT_TEST_OUTCOMES=PATH writes what happened as JSON
# (tools/test reads it: the junit XML does not record reruns).

QUARANTINE_RERUNS = 1
_quarantined = {}    # nodeid -> reason
_reruns = []         # [nodeid], one entry per rerun
_final = {}          # nodeid -> 'passed' | 'failed' | 'skipped' (the last attempt)
_durations = {}      # nodeid -> seconds, setup + call + teardown of every attempt
_rerun_reports = []  # [(nodeid, phase, the failed attempt's report text)], one per rerun
_cpu = {}            # nodeid -> CPU seconds the whole machine was busy during the item


def pytest_collection_modifyitems(config, items):
    reruns = int(os.environ.get('BELT_TEST_RERUNS', str(QUARANTINE_RERUNS)))
    for item in items:
        mark = item.get_closest_marker('quarantine')
        if mark is None:
            continue
        reason = mark.kwargs.get('reason') or (mark.args[0] if mark.args else '')
        if not reason:
            raise pytest.UsageError(f'{item.nodeid}: quarantine needs reason=...')
        _quarantined[item.nodeid] = reason
        if reruns > 0:
            item.add_marker(pytest.mark.flaky(reruns=reruns, reruns_delay=1))


def pytest_runtest_logreport(report):
    nodeid = report.nodeid
    _durations[nodeid] = _durations.get(nodeid, 0.0) + report.duration
    if report.outcome == 'rerun':
        # pytest prints nothing of an attempt that a rerun passes: keep why it failed.
        _reruns.append(nodeid)
        _rerun_reports.append((nodeid, report.when, report.longreprtext or ''))
        _final.pop(nodeid, None)
    elif report.failed:
        _final[nodeid] = 'failed'
    elif report.skipped:
        _final.setdefault(nodeid, 'skipped')
    elif report.when == 'call':
        _final.setdefault(nodeid, 'passed')


def machine_busy_seconds():
    """CPU seconds this machine's CPUs have been busy since boot (/proc/stat: everything but
    idle, iowait and the host's steal), or None where there is no /proc/stat."""
    try:
        with open('/proc/stat') as f:
            ticks = [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return None
    # user nice system idle iowait irq softirq steal (guest time is inside user already)
    busy = ticks[0] + ticks[1] + ticks[2] + ticks[5] + ticks[6]
    return busy / os.sysconf('SC_CLK_TCK')


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    # What an item costs the machine, not only its wall time: the suite's CPU is the graphs its
    # whole-system tests start (README.md, Tests). Machine-wide, so on a quiet machine only.
    before = machine_busy_seconds()
    yield
    after = machine_busy_seconds()
    if before is not None and after is not None:
        _cpu[item.nodeid] = _cpu.get(item.nodeid, 0.0) + after - before


def _unquarantined_reruns():
    return sorted({n for n in _reruns if n not in _quarantined})


def why_failed(text, lines=3):
    """The gist of a failure report: its last ``E`` lines (the exception and its message), or
    its last line when it has none."""
    rows = [r.strip() for r in text.splitlines() if r.strip()]
    errors = [r[1:].strip() for r in rows if r.startswith('E ')]
    gist = errors[-lines:] if errors else rows[-1:]
    return ' / '.join(gist)[:400]


def pytest_terminal_summary(terminalreporter):
    tr = terminalreporter
    ran = [n for n in _quarantined if n in _final]
    if ran:
        tr.write_sep('=', 'quarantined tests (tests/conftest.py)', yellow=True)
        for n in ran:
            tr.write_line(f'{_final[n].upper()} {n}: {_reruns.count(n)} rerun; '
                          f'{_quarantined[n]}')
    if _rerun_reports:
        tr.write_sep('=', 'why each rerun was needed: the failed attempts (tests/conftest.py)',
                     yellow=True)
        for n, phase, text in _rerun_reports:
            tr.write_sep('_', f'{n} ({phase}), the attempt before its rerun')
            tr.write_line(text)
    bad = _unquarantined_reruns()
    if bad:
        tr.write_sep('=', 'RERUN OF A TEST THAT IS NOT QUARANTINED: the session fails', red=True)
        for n in bad:
            tr.write_line(n, red=True)


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    if _unquarantined_reruns() and session.exitstatus == 0:
        session.exitstatus = 1
    path = os.environ.get('BELT_TEST_OUTCOMES')
    if path:
        with open(path, 'w') as f:
            json.dump({
                'reruns': _reruns,
                'rerun_why': [[n, phase, why_failed(text)] for n, phase, text in _rerun_reports],
                'quarantined': {n: {'reason': r, 'outcome': _final.get(n, 'not run')}
                                for n, r in _quarantined.items()},
                'unquarantined_reruns': _unquarantined_reruns(),
                'durations': _durations,
                'cpu': _cpu}, f, indent=1)
