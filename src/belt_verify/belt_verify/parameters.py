"""Fault cases, parameters: OSQP failures set live, invalid sets, bad YAML, use_sim_time."""

import math
import os
import re
import time

from belt_verify.probe import PLANT_LOOP
from belt_core import kinds
from belt_core import topics
from belt_core.mpc_params import MpcParams
from belt_verify.common import first_of
from belt_verify.common import exit_times
from belt_verify.common import plant_kept_publishing
from belt_verify.common import Result
from belt_verify.common import start_loop
from belt_verify.common import state_rate
from belt_verify.common import U_MAX


# ---------------------------------------------------------------------------------------------
# Cases: OSQP failures


def _status_counts(probe, c, wall0, wall1):
    counts = {}
    for s in probe.status[c]:
        if wall0 <= s[4] <= wall1:
            counts[s[1]] = counts.get(s[1], 0) + 1
    return counts


SOLVED = ('solved', 'solved_inaccurate')  # a solve that leaves a fresh plan (belt_core.mpc)
CHAIN = SOLVED + ('fallback_shifted', 'fallback_safe')


def _move(message):
    """k of a fallback_shifted step's 'move k of the previous plan' (None if absent)."""
    m = re.search(r'move (\d+) of the previous plan', message or '')
    return int(m.group(1)) if m else None


def chain_violations(steps, horizon):
    """Consecutive MPC steps (probe status rows) that the fallback chain does not allow.

    belt_core.mpc: a solve that succeeds (solved, solved_inaccurate) leaves a fresh plan; a
    failed solve then moves along that plan, 'move 1', each further failure the next move up
    to horizon - 1; after that, and only then, the safe law, until a solve succeeds again.
    Pairs with a step outside the chain (no solve: stale_state, invalid_state, ...) are not
    judged; nor is the step after a rebuild, which starts without a plan: the caller passes
    the steps from the first one the rebuilt controller made.
    """
    bad = []
    for prev, cur in zip(steps, steps[1:]):
        if prev[1] not in CHAIN or cur[1] not in CHAIN:
            continue
        k_prev = _move(prev[3]) if prev[1] == 'fallback_shifted' else 0
        if cur[1] == 'fallback_shifted':
            k = _move(cur[3])
            ok = (prev[1] != 'fallback_safe' and k_prev is not None and k == k_prev + 1
                  and k <= horizon - 1)
        elif cur[1] == 'fallback_safe':
            ok = prev[1] == 'fallback_safe' or (prev[1] == 'fallback_shifted'
                                                and k_prev == horizon - 1)
        else:
            ok = True
        if not ok:
            bad.append((prev[1], prev[3][:60], cur[1], cur[3][:60]))
    return bad


def case_osqp_failures(env, phase_s=1.5):
    """max_iter / time_limit made impossible through the parameter service, in closed loop.

    The first two phases run on the default backend, the third switches to OSQP live (an
    active-set solve needs a handful of iterations, so only ADMM is cut short by 60).
    """
    p = env.probe
    start_loop(env.procs, 'mpc')
    p.wait_commands(['mpc'])
    # Commands flow before the MPC hears the plant (no_state: the safe torque); the phases
    # start once it solves from the plant's states (a loaded machine discovers the pair late).
    p.spin_until(lambda: any(s[1] == 'solved' for s in p.status['mpc'][-20:]), 30.0,
                 'the MPC solving from the states of the plant')
    name = 'belt_mpc: control loop'
    phases = [
        ('iteration limit (max_iter=1)', {'max_iter': 1}, ('fallback_safe',),
         'maximum iterations'),
        ('time limit (time_limit=1e-7 s)', {'time_limit': 1e-7}, ('fallback_safe',),
         'time limit'),
        # Whether a cut-short ADMM solve meets 10x its tolerances in 60 iterations depends on
        # the state, so solved, solved_inaccurate or a failure may come at any step: any of
        # the three (with solved) is accepted. What does not depend on the state is the order
        # in which a failure goes down the chain (chain_violations: a shifted move only after a
        # solve or the move before it, the safe law only once the plan is used up) and that
        # OSQP's own report says so: every such status names OSQP, a failed solve 'after 60
        # iterations'.
        ('tight limit (OSQP, max_iter=60): inaccurate / shifted plan',
         {'max_iter': 60, 'solver': 'osqp'},
         ('solved_inaccurate', 'fallback_shifted', 'fallback_safe'), 'OSQP'),
    ]
    results = []
    restore = {'max_iter': 4000, 'time_limit': 0.0, 'solver': MpcParams().solver}
    horizon = p.get_params('belt_mpc', 'horizon')['horizon']
    for label, change, want, reason in phases:
        r = Result(f'OSQP failure: {label}, set live via /belt_mpc/set_parameters',
                   'fallback chain (solved_inaccurate -> shifted plan -> safe law), reported '
                   'in the status and on /diagnostics; commands finite and within u_max; '
                   'the plant never trips the watchdog; solved again after restoring')
        fb0 = int(p.diag_value(name, 'fallbacks_total', 0) or 0)
        trips0 = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0) or 0)
        p.reset_plant()
        t_set = time.time()
        res = p.set_params('belt_mpc', atomically=True, **change)
        r.check('change accepted', res.successful)
        p.spin_for(phase_s)
        p.spin_until(lambda: p.diag_value(name, 'fallbacks_total') is not None, 3.0, 'diag')
        counts = _status_counts(p, 'mpc', t_set, time.time())
        first_fb = first_of(p.status['mpc'], lambda s: s[4] > t_set and s[1] in want)
        r.detect_s = first_fb[4] - t_set if first_fb else math.nan
        r.check(f'status {"/".join(want)} reported', first_fb is not None)
        chain = [x for x in p.status['mpc'] if x[4] > t_set and x[1] in want]
        if reason and first_fb is not None:
            r.check(f'every {"/".join(want)} status message names the {reason}',
                    all(reason in x[3] for x in chain))
        if change.get('solver') == 'osqp':  # OSQP reports the iterations it ran
            cut = f'after {change["max_iter"]} iterations'
            r.check(f'every failed solve reported {cut}',
                    all(cut in x[3] for x in chain if x[1] != 'solved_inaccurate'))
        # The steps of the rebuilt controller (all before the restoring set below): from the
        # first that reports the phase's reason.
        steps = [x for x in p.status['mpc'] if x[4] > t_set]
        k0 = next((i for i, x in enumerate(steps) if reason in (x[3] or '')), len(steps))
        broken = chain_violations(steps[k0:], horizon)
        r.check(f'the statuses follow the fallback chain (N = {horizon})', not broken)
        r.details['chain_violations'] = broken[:5]
        cmds = [c for c in p.commands['mpc'] if c[2] > t_set]
        r.check('commands finite and within u_max',
                cmds and all(math.isfinite(c[1]) and abs(c[1]) <= U_MAX + 1e-9 for c in cmds))
        p.spin_for(1.1)
        fb = int(p.diag_value(name, 'fallbacks_total', 0) or 0) - fb0
        level = [d for d in p.diag_log if d[0] > t_set and d[1] == name]
        r.check('fallbacks_total grows on /diagnostics', fb > 0 or 'fallback_safe' not in want)
        r.check('/diagnostics WARN (or ERROR) for the window',
                any(d[2] >= 1 for d in level))
        alpha = [s[1] for s in p.states if s[4] > t_set + phase_s - 0.3 and s[4] < t_set +
                 phase_s]
        trips = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0) or 0) - trips0
        # A fallback is a command too: 10x below one per 10 ms period (a silent MPC sends none;
        # measured: one every period, 150-160 steps in 1.5 s, docs/reliability.md).
        r.check('a command (fallback or not) at least every 10th period',
                len(cmds) >= 0.1 * 100.0 * phase_s)
        t_back = time.time()
        res = p.set_params('belt_mpc', atomically=True, **restore)
        p.spin_until(lambda: first_of(p.status['mpc'], lambda s: s[4] > t_back and s[1] ==
                                      'solved'), 5.0, 'solved after restoring')
        r.recover_s = first_of(p.status['mpc'], lambda s: s[4] > t_back and s[1] ==
                               'solved')[4] - t_back
        r.happened = (f'statuses {counts}; |alpha| {max(map(abs, alpha)):.3f} rad '
                      f'{phase_s - 0.3:g} s after a reset; fallbacks_total +{fb}; '
                      f'{trips} plant watchdog trips'
                      if alpha else f'statuses {counts}')
        if broken:
            r.happened += f'; out of the chain: {broken[:2]}'
        r.lost = 'none (a command every period)'
        results.append(r)
    return results


# ---------------------------------------------------------------------------------------------
# Cases: parameters


SERVICE_BAD = [
    # node, change, atomically, words the reason must contain
    ('belt_mpc', {'horizon': 0}, False, ('horizon', '1', '1000')),
    ('belt_mpc', {'max_iter': 0}, False, ('max_iter',)),
    ('belt_mpc', {'q_alpha': -1.0}, False, ('q_alpha',)),
    ('belt_mpc', {'time_limit': 0.5}, False, ('time_limit', 'ts')),
    ('belt_mpc', {'terminal': 'bogus'}, False, ('terminal',)),
    ('belt_mpc', {'preset': 'nope'}, False, ('preset',)),
    ('belt_mpc', {'rate_hz': 250.0}, False, ('read-only',)),
    ('belt_mpc', {'q_alpha': 7.0, 'time_limit': 0.5}, True, ('time_limit',)),
    ('belt_smc', {'lambda_': -1.0}, False, ('lambda_',)),
    ('belt_smc', {'phi': 0.0}, False, ('phi',)),
    ('belt_smc', {'eta': 80.0, 'lambda_': 2.0}, True, ('phi',)),
    ('belt_smc', {'state_timeout': 0.0}, False, ('state_timeout',)),
]
WATCHED = {'belt_mpc': ('horizon', 'max_iter', 'q_alpha', 'time_limit', 'terminal', 'preset',
                        'rate_hz'),
           'belt_smc': ('lambda_', 'phi', 'eta', 'state_timeout')}


def case_bad_params_service(env, control=False):
    """Invalid values alone and together through the real parameter services.

    ``control``: to the controllers belt_control hosts (same names, same validation), with
    belt_control's own joint running beside them."""
    p = env.probe
    if control:
        proc = env.procs.start(['belt_control', '--ros-args'])
        procs = [proc]
    else:
        procs = [env.procs.start([kinds.get(c).executable, '--ros-args'])
                 for c in kinds.FEEDBACK]
    p.wait_commands(kinds.FEEDBACK)  # (separate: no plant, no_state commands; the loop runs)
    before = {n: p.get_params(n, *names) for n, names in WATCHED.items()}
    r = Result(f'{len(SERVICE_BAD)} invalid parameter sets via set_parameters / '
               'set_parameters_atomically (MPC and SMC; alone and only-invalid-together'
               + ('; hosted by belt_control)' if control else ')'),
               'rejected with the field and valid range, old values kept, node keeps running')
    reasons = []
    t0 = time.time()
    for node, change, atomic, words in SERVICE_BAD:
        if atomic:
            res = p.set_params(node, atomically=True, **change)
        else:
            res = p.set_params(node, **change)
            res = next((x for x in res if not x.successful), res[0])
        reasons.append((node, change, res.reason))
        r.check(f'{node} {change} rejected', not res.successful)
        r.check(f'{node} {change}: reason names {words}',
                all(w in res.reason for w in words))
    r.detect_s = (time.time() - t0) / len(SERVICE_BAD)
    after = {n: p.get_params(n, *names) for n, names in WATCHED.items()}
    r.check('old values kept', after == before)
    n = {c: len(p.commands[c]) for c in kinds.FEEDBACK}
    p.spin_for(0.5)
    r.check('both nodes still running', all(len(p.commands[c]) > n[c] + 10
                                            for c in kinds.FEEDBACK))
    r.check('no process exited', all(pr.alive() for pr in procs))
    r.details['reasons'] = reasons
    r.happened = (f'{sum(1 for *_, why in reasons if why)} of {len(reasons)} rejected with a '
                  f'reason, e.g. "{reasons[3][2]}"; values unchanged; commands kept flowing')
    r.lost = 'none'
    return [r]


# The plant's and every feedback controller's executable (a '/**' section reaches them all).
EVERY_NODE_EXE = (topics.PLANT_NODE,) + tuple(kinds.get(c).executable for c in topics.CONTROLLERS)
YAML_BAD = [
    # file name, node section, body, executables, words of the reason
    ('range', 'belt_plant', 'command_timeout: -1.0', ('belt_plant',), ('command_timeout',)),
    ('type', '/**', 'mu: 2', EVERY_NODE_EXE, ('mu',)),
    ('choice', 'belt_plant', 'active_controller: pid', ('belt_plant',),
     ('active_controller', 'mpc')),
    ('int_range', 'belt_mpc', 'horizon: 0', ('belt_mpc',), ('horizon',)),
    ('together', 'belt_smc', 'eta: 50.0\n    phi: 0.2', ('belt_smc',), ('phi',)),
    ('together', 'belt_mpc', 'time_limit: 0.5', ('belt_mpc',), ('time_limit',)),
    ('syntax', 'belt_plant', 'rate_hz: [1, :', ('belt_plant', 'belt_mpc'), ('params',)),
]


def _one_line_reason(stderr):
    """The lines of stderr that are not ROS log lines."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith('[')]


def case_bad_yaml(env, timeout=30.0):
    """Bad YAML at start-up: refuse to start (or stay unconfigured) with a one-line reason."""
    started = []
    for i, (kind, section, body, exes, words) in enumerate(YAML_BAD):
        path = os.path.join(env.tmp, f'bad_{i}_{kind}.yaml')
        with open(path, 'w') as f:
            f.write(f'{section}:\n  ros__parameters:\n    {body}\n')
        for exe in exes:
            started.append((kind, body, exe, words, time.time(),
                            env.procs.start([exe, '--ros-args', '--params-file', path],
                                            name=f'{exe}_{i}')))
    results = []
    ends = exit_times([run[-1] for run in started if not (run[2] != 'belt_plant'
                                                          and run[0] == 'together')], timeout)
    for kind, body, exe, words, t0, proc in started:
        lifecycle = exe != 'belt_plant' and kind == 'together'
        r = Result(f'YAML at start-up, {kind}: {exe} with `{body.splitlines()[0]}`'
                   + (' ...' if '\n' in body else ''),
                   'node stays up unconfigured, logs the field and range (documented)'
                   if lifecycle else
                   'refuses to start: non-zero exit, one-line reason naming the field, '
                   'no traceback')
        if lifecycle:
            end = time.monotonic() + 30.0
            while time.monotonic() < end and 'configure failed' not in proc.output()[1]:
                time.sleep(0.05)
            r.detect_s = time.time() - t0
            alive = proc.alive()
            proc.stop()
        else:
            end = ends.get(id(proc))
            r.detect_s = end - t0 if end is not None else math.nan
        out, err = proc.output()
        text = out + err
        r.check('no traceback', 'Traceback' not in text)
        if lifecycle:
            r.check('stays up', alive)
            errs = [ln for ln in err.splitlines() if 'configure failed' in ln]
            r.check('configure failed, reason names the field',
                    errs and all(w in errs[0] for w in words))
            r.happened = (errs[0].split(']: ', 1)[-1] if errs else 'no reason logged')[:160]
        else:
            lines = _one_line_reason(err)
            r.check('exits non-zero', not proc.alive() and proc.popen.returncode not in
                    (0, None))
            r.check('one line of reason', len(lines) == 1)
            r.check('reason names the field', lines and all(w in lines[-1] for w in words))
            r.happened = (f'exit {proc.popen.returncode}; ' + (
                f'{len(lines)} stderr lines, last: {lines[-1][:140]}' if lines else
                'nothing on stderr'))
        r.lost = 'n/a'
        results.append(r)
    return results


def case_sim_time(env):
    """use_sim_time on the plant, live and at start-up, and live on a controller (item 6)."""
    p = env.probe
    r = Result('use_sim_time set live with no /clock (plant and SMC), and at plant start-up',
               'refused with the reason (the plant is the time source; a controller cannot '
               'switch time base live); the plant keeps running; at start-up: exit 2, one line')
    start_loop(env.procs)
    p.wait_commands(['smc'])
    (res_p,) = p.set_params('belt_plant', use_sim_time=True)
    (res_c,) = p.set_params('belt_smc', use_sim_time=True)
    t0 = time.time()
    p.spin_for(1.5)
    t1 = time.time()
    rate = state_rate(p, t0, t1)
    bad = env.procs.start(['belt_plant', '--ros-args', '-p', 'use_sim_time:=true',
                           '-r', '__ns:=/other'], name='belt_plant_sim_time')
    end = time.monotonic() + 30.0
    while bad.alive() and time.monotonic() < end:
        p.spin_for(0.1)
    rc = bad.stop()
    lines = _one_line_reason(bad.output()[1])
    r.check('plant: refused', not res_p.successful and 'use_sim_time' in res_p.reason)
    r.check('SMC: refused', not res_c.successful and 'use_sim_time' in res_c.reason)
    # A freeze is 0 Hz; 100 Hz leaves room for the start of the second process on 2 cores.
    r.check('plant not frozen (publishing throughout)', plant_kept_publishing(p, t0, t1))
    r.check('start-up: exit 2, one line naming use_sim_time',
            rc == 2 and len(lines) == 1 and 'use_sim_time' in lines[0])
    r.happened = (f'plant: "{res_p.reason[:90]}"; {rate:.0f} Hz after; start-up: exit {rc}, '
                  f'"{lines[0][:90] if lines else ""}"')
    r.lost = 'n/a'
    return [r]
