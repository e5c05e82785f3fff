"""Tier 3: the fault-injection suite against real processes (cases in belt_verify).

The same case functions produce the table of docs/reliability.md (``python -m
belt_verify.faults``); here their checks are asserted. Timings are never asserted beyond
generous bounds (the machine is shared); the killed-controller basics are in test_nodes.py.
"""

from belt_verify.probe import Probe
from belt_verify import inputs
from belt_verify import parameters
from belt_verify import processes
from belt_verify import recorder
from belt_verify.common import Env
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.e2e]


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


@pytest.fixture
def env(procs, probe, tmp_path):
    return Env(procs, probe, str(tmp_path))


@pytest.fixture
def file_env(procs, tmp_path):
    return Env(procs, None, str(tmp_path))


def assert_rows(rows):
    bad = [(r.fault, r.failures(), r.happened) for r in rows if not r.ok]
    for r in rows:
        print(f'{r.fault}: {r.happened}')
    assert not bad, bad


def test_hung_controller_goes_safe_and_resumes_after_sigcont(env):
    assert_rows(processes.case_controller_hung(env))


def test_slowed_controller_every_late_stretch_goes_safe(env):
    assert_rows(processes.case_controller_slowed(env, bursts=4))


def test_bad_state_gives_safe_torque_and_error_status(env):
    rows = inputs.case_bad_state(env, phase_s=0.4, good_s=0.3)
    assert len(rows) == len(inputs.STATE_PHASES)
    assert_rows(rows)


def test_osqp_failures_use_the_fallback_chain(env):
    assert_rows(parameters.case_osqp_failures(env, phase_s=1.0))


@pytest.mark.parametrize('control', [False, True], ids=['nodes', 'control'])
def test_bad_parameter_sets_via_service_are_rejected(env, control):
    assert_rows(parameters.case_bad_params_service(env, control=control))


def test_bad_yaml_at_startup(file_env):
    """Range, type, choice and syntax errors must stop a node with one line, no traceback."""
    assert_rows(parameters.case_bad_yaml(file_env))


def test_recorder_killed_disk_full_unwritable(env):
    assert_rows(recorder.case_recorder_faults(env, run_s=2.0))


def test_bad_bags_to_replay_and_report(file_env):
    assert_rows(recorder.case_bad_bags(file_env))
