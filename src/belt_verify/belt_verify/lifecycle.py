"""Fault cases, lifecycle and shutdown: invalid transitions, shutdown from active, swaps to
inactive controllers; SIGINT and SIGTERM to every executable while it runs."""

import os
import random
import signal
import subprocess
import time

from belt_verify.probe import PLANT_LOOP
from belt_core import kinds
from belt_core import topics
from belt_verify.common import ARRANGEMENTS
from belt_verify.common import controlled_after
from belt_verify.common import log_lines
from belt_verify.common import loop_name
from belt_verify.common import next_diag
from belt_verify.common import safe_after
from belt_verify.common import Result
from belt_verify.common import lifecycle_state
from belt_verify.common import SAFE_TORQUE
from belt_verify.common import start_arrangement
from belt_verify.common import start_controller
from belt_verify.common import start_loop
from belt_verify.recorder import write_state_bag


# ---------------------------------------------------------------------------------------------
# Cases: lifecycle


def _lifecycle(p, node, transition_id=0, label=''):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    req = ChangeState.Request(transition=Transition(id=transition_id, label=label))
    return p.call(ChangeState, f'/{node}/change_state', req, resend_after=None).success


def case_lifecycle(env):
    """Invalid transition by id; shutdown from active; swaps to inactive/finalized controllers."""
    from lifecycle_msgs.msg import Transition
    p = env.probe
    rows = []
    plant, smc = start_loop(env.procs)
    start_controller(env.procs, 'mpc')
    p.wait_commands(topics.CONTROLLERS)

    r = Result('ChangeState by id: TRANSITION_ACTIVATE to an active controller (issue item 2)',
               'rejected (success false), counted as rejected_invalid_transition, node alive '
               'and still active')
    n0 = int(next_diag(p, 'belt_smc')[2].get('rejected_invalid_transition_total', 0))
    ok = _lifecycle(p, 'belt_smc', Transition.TRANSITION_ACTIVATE)
    n1 = int(next_diag(p, 'belt_smc')[2].get('rejected_invalid_transition_total', 0))
    p.wait_commands(['smc'])
    r.check('answered success=false', ok is False)
    r.check('counted on /diagnostics', n1 - n0 == 1)
    r.check('node alive and active', smc.alive() and lifecycle_state(p, 'belt_smc') == 'active')
    r.check('reason logged', bool(log_lines(smc, 'invalid_transition')))
    r.happened = (f'success={ok}; rejected_invalid_transition +{n1 - n0}; belt_smc '
                  f'{lifecycle_state(p, "belt_smc")}, commands continue')
    r.lost = 'n/a'
    rows.append(r)

    r = Result('swap to an inactive, then a finalized controller (issue item 9)',
               'refused with the reason (no fresh command from it), the active controller '
               'stays in control')
    assert _lifecycle(p, 'belt_mpc', label='deactivate')
    p.spin_for(1.3)  # > SWAP_FRESHNESS (1 s): the inactive MPC's last command is stale
    (res1,) = p.set_params('belt_plant', active_controller='mpc')
    r_shutdown = Result('lifecycle shutdown of the active controller (issue item 9)',
                        'safe torque sent and logged (as deactivate does); the plant goes safe '
                        'by its watchdog; the node stays up finalized')
    assert _lifecycle(p, 'belt_mpc', label='shutdown')
    (res2,) = p.set_params('belt_plant', active_controller='mpc')
    t = time.time()
    # The probe's view lags a loaded graph: wait (at most 10 s, over 10x the typical 10-50 ms)
    # for a state that applied a command the SMC sent after the refusals.
    try:
        p.spin_until(lambda: controlled_after(p, 'smc', t) is not None, 10.0, 'SMC control')
    except TimeoutError:
        pass  # judged below
    r.check('swap to the inactive MPC refused', not res1.successful)
    r.check('swap to the finalized MPC refused', not res2.successful)
    r.check('reason names the stale commands', 'refused' in res1.reason
            and 'refused' in res2.reason)
    r.check('SMC still in control', controlled_after(p, 'smc', t) is not None)
    r.happened = f'refused: "{res1.reason}"; then "{res2.reason[:80]}"'
    r.lost = 'n/a'
    rows.append(r)

    t_sd = time.time()
    n_sd = len(p.commands['smc'])
    ok = _lifecycle(p, 'belt_smc', label='shutdown')
    # The safe command was acknowledged by the probe's reader before the answer came; the
    # probe's executor takes it as soon as it gets through its backlog (at most 10 s, over 10x
    # the typical): then 0.5 s more for any command that would follow it. Judged by order of
    # arrival (one writer, reliable), not wall time: a loaded probe receives commands sent
    # before the shutdown late, after it.
    try:
        p.spin_until(lambda: any(x[1] == SAFE_TORQUE for x in p.commands['smc'][n_sd:]), 10.0,
                     'the safe command')
    except TimeoutError:
        pass  # judged below
    p.spin_for(0.5)
    after_sd = p.commands['smc'][n_sd:]
    safe = [x for x in after_sd if x[1] == SAFE_TORQUE]
    r_shutdown.check('transition succeeded', ok)
    r_shutdown.check('one safe-torque command sent', len(safe) >= 1)
    r_shutdown.check('no command after it', bool(after_sd) and after_sd[-1][1] == SAFE_TORQUE)
    r_shutdown.check('logged', bool(log_lines(smc, 'shutting down from active')))
    r_shutdown.check('node alive (finalized)', smc.alive()
                     and lifecycle_state(p, 'belt_smc') == 'finalized')
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'True', 5.0,
                 'plant watchdog')
    r_shutdown.check('the plant applies the safe torque', safe_after(p, t_sd) is not None)
    r_shutdown.happened = (f'{len(safe)} safe command(s) at shutdown, none after; '
                           f'"{(log_lines(smc, "shutting down from active") or [""])[0][-70:]}"')
    r_shutdown.lost = 'n/a'
    rows.append(r_shutdown)
    return rows


# Transition ids no ChangeState may take: beyond the largest lifecycle_msgs/Transition id (99),
# an id no transition has, and an internal one (on_activate's success: never requested).
BAD_TRANSITION_IDS = (255, 9, 30)
# In every arrangement (belt_plant and the excitation source are no lifecycle nodes).
LIFECYCLE_NODES = tuple(k.node for k in kinds.KINDS.values() if k.lifecycle)


def _bad_ids_rows(p, children, arrangement, ids=BAD_TRANSITION_IDS):
    """Each of ``ids`` to every lifecycle node of ``children`` (node name -> process)."""
    key = 'rejected_invalid_transition_total'
    rows = []
    for node, child in children.items():
        if node not in LIFECYCLE_NODES:
            continue
        kind = next(k.name for k in kinds.KINDS.values() if k.node == node)
        r = Result(f'ChangeState with transition ids {", ".join(map(str, ids))} '
                   f'({arrangement}): {node}',
                   'each rejected (success false) and counted as rejected_invalid_transition '
                   'where the node reports its rejections; state unchanged, process alive, '
                   'the controller still commanding')
        d0 = next_diag(p, node)[2]
        n0 = int(d0.get(key, 0))
        state0 = lifecycle_state(p, node)
        answers = [_lifecycle(p, node, i) for i in ids]
        state1 = lifecycle_state(p, node)

        def counted():
            return int(p.diag.get(loop_name(node), (None, '', {}))[2].get(key, 0))
        try:  # the count, as soon as a /diagnostics has it (1 s period); judged below
            p.spin_until(lambda: counted() >= n0 + len(ids), 5.0, f'{node} {key}')
        except TimeoutError:
            pass
        d1 = next_diag(p, node)[2]
        n1 = int(d1.get(key, 0))
        n = len(p.commands[kind])
        try:
            p.spin_until(lambda: len(p.commands[kind]) > n + 5, 10.0, f'{kind} commands')
        except TimeoutError:
            pass
        r.check('every request answered success=false', all(a is False for a in answers))
        r.check('state unchanged (active)', state0 == state1 == 'active')
        r.check('process alive', child.alive())
        r.check('still commanding', len(p.commands[kind]) > n + 5)
        reports = 'rejected_total' in d1  # the node reports its rejections on /diagnostics
        if reports:
            r.check(f'{key} grew by {len(ids)}', n1 - n0 == len(ids))
        r.happened = (f'success {answers}; {state0} -> {state1}; '
                      + (f'rejected_invalid_transition +{n1 - n0}' if reports else
                         'not counted: no rejected_* values on its /diagnostics')
                      + f'; {"alive" if child.alive() else "DEAD"}')
        r.lost = 'n/a'
        rows.append(r)
    return rows


def case_lifecycle_bad_ids(env, arrangements=('nodes', 'composed', 'control')):
    """Out-of-range and non-existent transition ids to every lifecycle node, per arrangement."""
    p = env.probe
    rows = []
    for k, arrangement in enumerate(arrangements):
        if k:
            env.procs.stop_all()
            p.clear()
            p.diag.clear()
        children = start_arrangement(env, arrangement)
        p.wait_commands(topics.CONTROLLERS)
        rows += _bad_ids_rows(p, children, ARRANGEMENTS[arrangement])
    return rows


# ---------------------------------------------------------------------------------------------
# Cases: shutdown


# Every executable that runs until stopped: the plant, every command source of the registry,
# the recorder, the replayer and the two one-process arrangements.
SHUTDOWN_EXES = ((topics.PLANT_NODE,) + tuple(k.executable for k in kinds.KINDS.values())
                 + ('belt_record', 'belt_replay', 'belt_composed', 'belt_control'))


def _start_shutdown_set(env, bag, k, tag):
    argv = {
        'belt_plant': ['belt_plant', '--ros-args', '-p', 'active_controller:=smc'],
        # the feedback controllers beside this plant; any other source in a namespace of its
        # own (it answers whichever plant it hears)
        **{k.executable: [k.executable, '--ros-args'] + ([] if k.feedback else
                                                         ['-r', f'__ns:=/{k.name}'])
           for k in kinds.KINDS.values()},
        'belt_record': ['belt_record', '--ros-args', '-p',
                        f'output:={os.path.join(env.tmp, f"bag_{tag}_{k}")}',
                        '-p', "topics:=['/belt/joint_state']"],
        'belt_replay': ['belt_replay', '--ros-args', '-p', f'bag:={bag}', '-p', 'loop:=true',
                        '-p', "remap:=['/belt/joint_state:=/replay/joint_state']"],
        # its own namespace: a second plant and controllers beside the first set
        'belt_composed': ['belt_composed', '--ros-args', '-r', '__ns:=/composed'],
        # the loop arrangement in a namespace of its own
        'belt_control': ['belt_control', '--ros-args', '-r', '__ns:=/control'],
    }
    return {exe: env.procs.start(a, name=f'{exe}_{tag}_{k}') for exe, a in argv.items()}


# The log line that says an executable is up: a feedback controller's activation, the
# excitation source's schedule, the others' start-up lines.
UP_LINES = {'belt_plant': 'belt_plant:', 'belt_record': 'recording /belt/joint_state',
            'belt_replay': 'replaying', 'belt_composed': 'in one process',
            'belt_control': 'belt_control: loop at', 'belt_excitation': 'N*m over',
            **{kinds.get(c).executable: f'{c} active' for c in kinds.FEEDBACK}}


def case_shutdown_signals(env, rounds=20):
    """SIGINT and SIGTERM to every executable while it runs, ``rounds`` times each."""
    bag = write_state_bag(os.path.join(env.tmp, 'replay.mcap'), n=2000)
    rng = random.Random(5)
    rows = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        outcome = {exe: [] for exe in SHUTDOWN_EXES}
        for k in range(rounds):
            children = _start_shutdown_set(env, bag, k, signal.Signals(sig).name)
            end = time.monotonic() + 60.0
            while time.monotonic() < end and not all(
                    log_lines(ch, UP_LINES[exe]) for exe, ch in children.items()):
                if env.probe is not None:
                    env.probe.spin_for(0.1)
                else:
                    time.sleep(0.1)
            if env.probe is not None:
                env.probe.spin_for(rng.uniform(0.1, 0.6))  # mid-loop: timers are publishing
            for ch in children.values():
                ch.signal(sig)
            for exe, ch in children.items():
                try:
                    ch.popen.wait(timeout=20.0)
                except subprocess.TimeoutExpired:
                    pass
                rc = ch.popen.poll()
                ch.stop(grace=2.0)
                out, err = ch.output()
                text = out + err
                outcome[exe].append((rc, 'Traceback' in text, 'FATAL' in text,
                                     bool(log_lines(ch, UP_LINES[exe]))))
            env.procs.procs.clear()
        name = signal.Signals(sig).name
        for exe in SHUTDOWN_EXES:
            res = outcome[exe]
            codes = {}
            for rc, *_ in res:
                codes[rc] = codes.get(rc, 0) + 1
            r = Result(f'{name} to {exe} while running, {rounds} times',
                       'exit 0, no traceback, no FATAL line, every time')
            r.check('running when signalled', all(x[3] for x in res))
            r.check('exit 0 every time', codes == {0: rounds})
            r.check('no traceback', not any(x[1] for x in res))
            r.check('no FATAL line', not any(x[2] for x in res))
            r.happened = (f'exit codes {codes}; tracebacks {sum(x[1] for x in res)}, FATAL '
                          f'lines {sum(x[2] for x in res)}')
            r.lost = 'n/a'
            rows.append(r)
    return rows
