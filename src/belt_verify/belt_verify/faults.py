"""belt_faults: run every fault case against the real executables and print the results table.

    python -m belt_verify.faults [--out docs/reliability_table.md] [--cases a,b,...] [--list]

Each case starts the executables it needs as separate processes (own session, stopped by PID),
on a ROS domain of its own with discovery on localhost only, injects one fault (a signal to a
process, a bad message on a topic, a bad parameter, a bad file, a full disk) and measures what
the system did: detection time, recovery time and messages lost. A case returns one or more
:class:`Result` rows; ``Result.checks`` says which expectations held. The pytest suite
(tests/e2e/test_faults*.py) runs the same case functions and asserts the checks, so the table
and the tests cannot drift apart. Timings are indicative (the machine is shared): they go into
the table, never into assertions.

The cases live by family beside this runner: ``processes`` (a controller killed, hung, slowed,
overrun; a second plant), ``inputs`` (bad states, malformed bytes, a future command, the fuzz),
``parameters`` (OSQP failures set live, invalid sets, bad YAML, use_sim_time), ``recorder``
(the recorder's faults, bad bags) and ``lifecycle`` (transitions, shutdown signals); ``common``
holds the result rows and the measurement helpers. Here is only the table of cases and the
command line.

Exit status: 0 every check held, 1 some check failed, 2 bad arguments.
"""

import argparse
import os
import random
import shutil
import sys
import tempfile
import time

from belt_verify.launcher import ros_environ
from belt_verify.launcher import Supervisor
from belt_verify.probe import Probe
from belt_verify.common import Env
from belt_verify.common import Result
from belt_verify.common import table
from belt_verify.inputs import case_bad_state
from belt_verify.inputs import case_future_command
from belt_verify.inputs import case_future_state
from belt_verify.inputs import case_fuzz
from belt_verify.inputs import case_malformed_bytes
from belt_verify.lifecycle import case_lifecycle
from belt_verify.lifecycle import case_lifecycle_bad_ids
from belt_verify.lifecycle import case_shutdown_signals
from belt_verify.parameters import case_bad_params_service
from belt_verify.parameters import case_bad_yaml
from belt_verify.parameters import case_osqp_failures
from belt_verify.parameters import case_sim_time
from belt_verify.processes import case_controller_hung
from belt_verify.processes import case_controller_killed
from belt_verify.processes import case_controller_slowed
from belt_verify.processes import case_duplicate_plant
from belt_verify.processes import case_mpc_overrun
from belt_verify.recorder import case_bad_bags
from belt_verify.recorder import case_recorder_faults
from belt_verify.recorder import case_recorder_two_types


# ---------------------------------------------------------------------------------------------
# The runner


CASES = {
    'controller_killed': (case_controller_killed, True),
    'controller_hung': (case_controller_hung, True),
    'controller_slowed': (case_controller_slowed, True),
    'mpc_overrun': (case_mpc_overrun, True),
    'bad_state': (case_bad_state, True),
    'osqp_failures': (case_osqp_failures, True),
    'bad_params_service': (case_bad_params_service, True),
    'bad_params_service_control': (lambda env: case_bad_params_service(env, control=True),
                                   True),
    'bad_yaml': (case_bad_yaml, False),
    'recorder_faults': (case_recorder_faults, True),
    'bad_bags': (case_bad_bags, False),
    'malformed_bytes': (case_malformed_bytes, True),
    'malformed_bytes_composed': (lambda env: case_malformed_bytes(env, arrangement='composed'),
                                 True),
    'malformed_bytes_control': (lambda env: case_malformed_bytes(env, arrangement='control'),
                                True),
    'lifecycle': (case_lifecycle, True),
    'lifecycle_bad_ids': (case_lifecycle_bad_ids, True),
    'future_command': (case_future_command, True),
    'future_state': (case_future_state, True),
    'recorder_two_types': (case_recorder_two_types, True),
    'sim_time': (case_sim_time, True),
    'duplicate_plant': (case_duplicate_plant, True),
    'fuzz': (case_fuzz, True),
    'shutdown_signals': (case_shutdown_signals, True),
}


def run_case(name, tmp_root, domain_id):
    """Run one case in a fresh domain, context and launcher; always returns result rows."""
    func, needs_ros = CASES[name]
    tmp = os.path.join(tmp_root, name)
    os.makedirs(tmp, exist_ok=True)
    env_vars = ros_environ(domain_id, os.path.join(tmp, 'roslog'))
    procs = Supervisor(env_vars, os.path.join(tmp, 'proc'))
    probe = None
    try:
        if needs_ros:
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
            os.environ['ROS_LOG_DIR'] = os.path.join(tmp, 'roslog')
            probe = Probe(domain_id=domain_id)
        return func(Env(procs, probe, tmp))
    except (TimeoutError, RuntimeError, AssertionError, OSError) as exc:
        r = Result(name, '(see the case)', happened=f'case aborted: {exc}')
        r.check(f'case ran to the end ({exc})', False)
        return [r]
    finally:
        procs.stop_all()
        if probe is not None:
            probe.close()


def build_parser():
    ap = argparse.ArgumentParser(prog='belt_faults', description=__doc__.split('\n')[0])
    ap.add_argument('--cases', default='', help='comma-separated case names (default: all)')
    ap.add_argument('--out', default='', help='also write the Markdown table to this file')
    ap.add_argument('--keep', action='store_true', help='keep the scratch directory')
    ap.add_argument('--list', action='store_true', help='list the cases and exit')
    return ap


def main(argv=None):
    args = build_parser().parse_args(argv)
    if args.list:
        print('\n'.join(CASES))
        return 0
    names = [n for n in args.cases.split(',') if n] or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        print(f'belt_faults: error: unknown case(s) {unknown}; known: {list(CASES)}',
              file=sys.stderr)
        return 2
    tmp_root = tempfile.mkdtemp(prefix='belt_faults_')
    # BELT_TEST_DOMAINS=LO-HI (as for the tests) keeps runs side by side apart.
    lo, _, hi = os.environ.get('BELT_TEST_DOMAINS', '1-100').partition('-')
    lo, hi = int(lo), int(hi or lo)
    base = random.Random().randrange(hi - lo + 1)
    results = []
    t_start = time.time()
    for i, name in enumerate(names):
        t0 = time.time()
        rows = run_case(name, tmp_root, lo + (base + i) % (hi - lo + 1))
        results += rows
        state = 'pass' if all(r.ok for r in rows) else 'FAIL'
        print(f'belt_faults: {name}: {len(rows)} row(s), {state} ({time.time() - t0:.0f} s)',
              file=sys.stderr, flush=True)
    text = table(results)
    n_ok = sum(r.ok for r in results)
    footer = (f'\n\n{n_ok} of {len(results)} rows pass; {len(names)} cases in '
              f'{time.time() - t_start:.0f} s on {os.cpu_count()} cores '
              f'({time.strftime("%Y-%m-%d %H:%M")}).')
    print(text + footer)
    if args.out:
        with open(args.out, 'w') as f:
            f.write(text + footer + '\n')
    if not args.keep:
        shutil.rmtree(tmp_root, ignore_errors=True)
    else:
        print(f'belt_faults: scratch kept in {tmp_root}', file=sys.stderr)
    return 0 if n_ok == len(results) else 1


if __name__ == '__main__':
    sys.exit(main())
