"""Tier 3: hostile input and clean shutdown against real processes (cases in belt_verify).

The same case functions fill the hostile-input rows of docs/reliability.md (``belt_faults
--cases ...``); here their checks are asserted, with shorter runs: the fuzz 3 s per arrangement
(belt_faults: 10 s) and the signal loop 2 rounds per signal and executable (belt_faults: 20).
"""

from belt_bringup.probe import Probe
from belt_verify import inputs
from belt_verify import lifecycle
from belt_verify import parameters
from belt_verify import processes
from belt_verify import recorder
from belt_verify.common import Env
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.e2e]


@pytest.fixture
def env(procs, rclpy_context, tmp_path):
    p = Probe(rclpy_context)
    yield Env(procs, p, str(tmp_path))
    p.close()


def assert_rows(rows):
    bad = [(r.fault, r.failures(), r.happened) for r in rows if not r.ok]
    for r in rows:
        print(f'{r.fault}: {r.happened}')
    assert rows and not bad, bad


# Quarantined (tests/conftest.py, README.md "Tests"): docs/reliability.md records the composed
# malformed-bytes row seeing no rejection and the lifecycle rows missing the one safe command
# under load, and a quiet fresh-clone run of 2026-12-20 needed one rerun of a test of this file
# (the old blanket retry did not say which).
QUARANTINE_LOAD = pytest.mark.quarantine(
    reason='docs/reliability.md: failed under load (a rejection or the one safe command of a '
           'depth-1 writer missed by the probe); fix the probe, then lift')


@pytest.mark.parametrize('arrangement', ['nodes', pytest.param('composed', marks=QUARANTINE_LOAD),
                                         'control'], ids=['separate', 'composed', 'control'])
def test_malformed_bytes_are_counted_and_kill_nothing(env, arrangement):
    assert_rows(inputs.case_malformed_bytes(env, seconds=1.0, arrangement=arrangement))


@QUARANTINE_LOAD
def test_lifecycle_invalid_transition_shutdown_and_swaps(env):
    rows = lifecycle.case_lifecycle(env)
    assert len(rows) == 3
    assert_rows(rows)


def test_out_of_range_transition_ids_are_rejected_in_every_arrangement(env):
    rows = lifecycle.case_lifecycle_bad_ids(env)
    assert len(rows) == 6  # belt_mpc and belt_smc: separate, belt_composed, belt_control
    assert_rows(rows)


def test_future_stamped_command_is_never_applied(env):
    assert_rows(inputs.case_future_command(env))


def test_future_stamped_states_are_rejected_and_counted_by_each_controller(env):
    rows = inputs.case_future_state(env)
    assert len(rows) == 2  # SMC active, then MPC active
    assert_rows(rows)


@pytest.mark.quarantine(reason='2026-12-20, e2e tier beside other jobs: the recorder recorded '
                        '0 states of the right type (passes alone); find why, then lift')
def test_recorder_records_the_project_type_beside_a_stray_one(env):
    assert_rows(recorder.case_recorder_two_types(env))


def test_use_sim_time_is_refused(env):
    assert_rows(parameters.case_sim_time(env))


@pytest.mark.quarantine(reason='2026-12-21, py311 CI run on a quiet machine: both controllers '
                        "reported level 'none' instead of an ERROR naming the two state "
                        'publishers (passed in the run before); find it, then lift')
def test_second_plant_is_an_error_on_diagnostics(env):
    assert_rows(processes.case_duplicate_plant(env))


@pytest.mark.quarantine(reason='2026-12-21, py311 CI run: the harness timed out finding '
                        "/belt_record/list_parameters (discovery) in the fuzz's belt_control "
                        'arrangement (passed in the run before); find it, then lift')
def test_fuzz_kills_nothing_and_applies_nothing_stale(env):
    rows = inputs.case_fuzz(env, seconds=3.0, seed=3)
    assert len(rows) == 11  # 4 separate processes, 3 nodes of belt_composed, 4 of belt_control
    assert_rows(rows)


@pytest.mark.quarantine(reason='Cause found 2026-12-21 (core dumps): the DDS participant of a '
                        "lifecycle node's context was deleted by the exit handlers under its "
                        'listener thread (docs/reliability.md, bug 5); fixed, then 240 of 240 '
                        'shutdowns of plant+MPC+SMC and 110 of 110 of belt_control exited 0, but '
                        'in 7 runs of this test beside a loaded suite belt_control still aborted '
                        '(-6) once at SIGINT and belt_record once did not exit within 20 s of a '
                        'SIGTERM; find those two, then lift')
def test_sigint_and_sigterm_are_quiet(env):
    rows = lifecycle.case_shutdown_signals(env, rounds=2)
    assert len(rows) == 2 * len(lifecycle.SHUTDOWN_EXES)
    assert_rows(rows)
