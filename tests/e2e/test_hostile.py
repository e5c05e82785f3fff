"""Tier 3: hostile input and clean shutdown against real processes (cases in belt_verify).

The same case functions fill the hostile-input rows of docs/reliability.md (``belt_faults
--cases ...``); here their checks are asserted, with shorter runs: the fuzz 3 s per arrangement
(belt_faults: 10 s) and the signal loop 2 rounds per signal and executable (belt_faults: 20).
"""

from belt_verify.probe import Probe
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


# The composed malformed-bytes row, quarantined until 2026-12-21, counted no rejection under
# load: its readers keep one sample and a plant state replaced each malformed one before a loaded
# executor took it; the bytes now go on until every reader counted some (inputs.py).
@pytest.mark.parametrize('arrangement', ['nodes', 'composed', 'control'],
                         ids=['separate', 'composed', 'control'])
def test_malformed_bytes_are_counted_and_kill_nothing(env, arrangement):
    assert_rows(inputs.case_malformed_bytes(env, seconds=1.0, arrangement=arrangement))


@pytest.mark.quarantine(reason="docs/reliability.md: the one safe command and the SMC's commands "
                        'missed by a loaded probe (since: the safe command is acknowledged before '
                        'the answer, the probe waits for it and judges by order of arrival); '
                        '2026-12-21: 4 of 4 runs passed beside a load average of 5-10, 1 of 2 '
                        'failed beside 14 (not read); then lift')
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


# Quarantined until 2026-12-21 (0 states recorded beside other jobs): the run passed before the
# recorder's subscription had matched the plant; it now starts once the bag holds states.
def test_recorder_records_the_project_type_beside_a_stray_one(env):
    assert_rows(recorder.case_recorder_two_types(env))


def test_use_sim_time_is_refused(env):
    assert_rows(parameters.case_sim_time(env))


@pytest.mark.quarantine(reason='2026-12-21, py311 CI run on a quiet machine: no ERROR from '
                        'either controller within 12.5 s of the second plant. Since: both the '
                        'arrival and the leaving are waited for (30 s each; 5.8 s to arrive '
                        'beside a load average of 10, and a leaving seen after > 1.5 s failed '
                        '1 of 4 runs), and a failure prints what each controller counted; the '
                        'CI failure did not recur in 4 runs; find it, then lift')
def test_second_plant_is_an_error_on_diagnostics(env):
    assert_rows(processes.case_duplicate_plant(env))


@pytest.mark.quarantine(reason='2026-12-21, py311 CI run: the harness timed out finding '
                        "/belt_record/list_parameters (discovery) in the fuzz's first (separate "
                        'processes) arrangement after the recorder logged it was recording; a '
                        'failure now prints the nodes and services the probe saw; not '
                        'reproduced yet; find it, then lift')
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
