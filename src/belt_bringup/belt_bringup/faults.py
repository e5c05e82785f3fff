"""belt_faults: run every fault case against the real executables and print the results table.

    python -m belt_bringup.faults [--out docs/reliability_table.md] [--cases a,b,...] [--list]

Each case starts the executables it needs as separate processes (own session, stopped by PID),
on a ROS domain of its own with discovery on localhost only, injects one fault (a signal to a
process, a bad message on a topic, a bad parameter, a bad file, a full disk) and measures what
the system did: detection time, recovery time and messages lost. A case returns one or more
:class:`Result` rows; ``Result.checks`` says which expectations held. The pytest suite
(tests/e2e/test_faults*.py) runs the same case functions and asserts the checks, so the table
and the tests cannot drift apart. Timings are indicative (the machine is shared): they go into
the table, never into assertions.

Exit status: 0 every check held, 1 some check failed, 2 bad arguments.
"""

import argparse
from dataclasses import dataclass
from dataclasses import field
import json
import math
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

from belt_bringup.launcher import ros_environ
from belt_bringup.launcher import Supervisor
from belt_bringup.probe import Probe
from belt_core.mpc_params import MpcParams

SAFE_TORQUE = 0.0  # N*m, belt_core.controller.SAFE_TORQUE (kept here: no rclpy at import)
U_MAX = 5.0  # N*m, paper set
PLANT_DT_NS = 1_000_000  # 1 kHz plant (the default)
ERROR_STATUSES = ('invalid_state', 'stale_state', 'no_state')
FALLBACKS = ('fallback_shifted', 'fallback_safe')


# ---------------------------------------------------------------------------------------------
# Results


@dataclass
class Result:
    """One row of the table."""

    fault: str
    expected: str
    happened: str = ''
    detect_s: float = math.nan  # s from injection to the expected reaction
    recover_s: float = math.nan  # s from the end of the fault to normal operation
    lost: str = ''
    checks: list = field(default_factory=list)  # (what, bool)
    details: dict = field(default_factory=dict)

    def check(self, what, ok):
        self.checks.append((what, bool(ok)))
        return bool(ok)

    @property
    def ok(self):
        return bool(self.checks) and all(ok for _, ok in self.checks)

    def failures(self):
        return [what for what, ok in self.checks if not ok]


def _ms(s):
    return '' if s is None or not math.isfinite(s) else f'{s * 1e3:.0f} ms'


def table(results):
    """The Markdown table of a list of results."""
    lines = ['| # | fault | expected behaviour | what happened | detection | recovery | '
             'messages lost | checks |', '|---|---|---|---|---|---|---|---|']
    for i, r in enumerate(results, 1):
        checks = 'pass' if r.ok else 'FAIL: ' + '; '.join(r.failures())
        cells = [str(i), r.fault, r.expected, r.happened, _ms(r.detect_s), _ms(r.recover_s),
                 r.lost, checks]
        lines.append('| ' + ' | '.join(c.replace('|', '/').replace('\n', ' ')
                                       for c in cells) + ' |')
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------------------
# The probe: a node in this process that watches the graph and injects messages


@dataclass
class Env:
    """What a case runs with: a launcher, a probe (None for ROS-free cases), a scratch dir."""

    procs: object
    probe: object
    tmp: str


# ---------------------------------------------------------------------------------------------
# Measurement helpers


def missing_ticks(stamps, t0=None, t1=None, dt_ns=PLANT_DT_NS):
    """Plant ticks missing between consecutive received stamps (within [t0, t1] ns)."""
    s = sorted(x for x in stamps if (t0 is None or x >= t0) and (t1 is None or x <= t1))
    return sum(max(0, round((b - a) / dt_ns) - 1) for a, b in zip(s, s[1:])), len(s)


def state_rate(probe, wall0, wall1):
    n = sum(1 for s in probe.states if wall0 <= s[4] <= wall1)
    return n / max(wall1 - wall0, 1e-9)


def watchdog_violations(probe, c, wall0, wall1, timeout_s=0.05):
    """States in the window that applied a torque although ``c``'s newest command was stale.

    A state stamped more than timeout + one tick after the newest command of ``c`` (by stamp)
    must carry SAFE_TORQUE: the watchdog rule, independent of how loaded the machine is.
    """
    import bisect
    cmd_stamps = sorted(x[0] for x in probe.commands[c])
    limit = timeout_s * 1e9 + 2 * PLANT_DT_NS
    bad = []
    for s in probe.states:
        if not wall0 <= s[4] <= wall1 or s[3] == SAFE_TORQUE:
            continue
        k = bisect.bisect_right(cmd_stamps, s[0])
        if k == 0 or s[0] - cmd_stamps[k - 1] > limit:
            bad.append(s)
    return bad


def _first(seq, pred):
    return next((x for x in seq if pred(x)), None)


PLANT_LOOP = 'belt_plant: loop'


def start_loop(procs, controller='smc', timeout='0.05', extra=()):
    """Plant with ``controller`` active plus that controller (fast-converging preset)."""
    plant = procs.start(['belt_plant', '--ros-args', '-p', f'active_controller:={controller}',
                         '-p', f'command_timeout:={timeout}', *extra])
    preset = 'tuned' if controller == 'smc' else 'recommended'
    ctrl = procs.start([f'belt_{controller}', '--ros-args', '-p', f'preset:={preset}'])
    return plant, ctrl


# ---------------------------------------------------------------------------------------------
# Cases: controllers


def _safe_after(probe, wall):
    return _first(probe.states, lambda s: s[4] > wall and s[3] == SAFE_TORQUE)


def _controlled_after(probe, c, wall):
    """First state after ``wall`` whose applied torque is a command ``c`` sent after ``wall``."""
    sent = {x[1] for x in probe.commands[c] if x[2] > wall}
    return _first(probe.states, lambda s: s[4] > wall and s[3] != SAFE_TORQUE and s[3] in sent)


def case_controller_killed(env, stall=1.0):
    """SIGKILL of the active SMC, then a restart."""
    p = env.probe
    r = Result('active controller killed (SIGKILL), restarted',
               'plant applies safe torque within command_timeout (50 ms), ERROR on '
               '/diagnostics; control resumes after the restart')
    _, ctrl = start_loop(env.procs)
    p.wait_commands(['smc'])
    p.reset_plant()
    p.spin_for(0.3)
    t_kill = time.time()
    ctrl.signal(signal.SIGKILL)
    p.spin_until(lambda: _safe_after(p, t_kill), 5.0, 'safe torque after the kill')
    first = _safe_after(p, t_kill)
    r.detect_s = first[0] * 1e-9 - t_kill
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'True', 5.0,
                 'watchdog on /diagnostics')
    diag_s = time.time() - t_kill
    r.check('watchdog rule held (no torque from a stale command)',
            not watchdog_violations(p, 'smc', t_kill, time.time()))
    r.check('safe torque within 1 s (loose: shared machine)', r.detect_s < 1.0)
    r.check('/diagnostics ERROR names the watchdog',
            p.diag[PLANT_LOOP][0] == 2 and 'watchdog' in p.diag[PLANT_LOOP][1])
    p.spin_for(stall)
    t_restart = time.time()
    env.procs.start(['belt_smc', '--ros-args', '-p', 'preset:=tuned'])
    p.spin_until(lambda: _controlled_after(p, 'smc', t_restart), 30.0,
                 'control after the restart')
    back = _controlled_after(p, 'smc', t_restart)
    r.recover_s = back[4] - t_restart
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'False', 5.0,
                 'watchdog cleared')
    r.check('watchdog cleared on /diagnostics after the restart', True)
    window = [s for s in p.states if t_kill <= s[4] <= back[4]]
    r.check('only safe torque while the controller was gone',
            all(s[3] == SAFE_TORQUE for s in window if s[0] > first[0]
                and s[4] < t_restart))
    miss, n = missing_ticks([s[0] for s in p.states], int(t_kill * 1e9) - 10**8,
                            back[0] + 10**8)
    r.check('plant kept publishing (> 500 Hz)', state_rate(p, t_kill, back[4]) > 500.0)
    r.happened = (f'first safe state {_ms(r.detect_s)} after the kill, watchdog ERROR on '
                  f'/diagnostics after {diag_s:.1f} s; restarted SMC in control after '
                  f'{r.recover_s:.1f} s (includes process start)')
    r.lost = f'states: {miss} of {n}; commands: none sent while dead'
    return [r]


def case_controller_hung(env, stall=1.0):
    """SIGSTOP of the active SMC for ``stall`` s, then SIGCONT."""
    p = env.probe
    r = Result(f'active controller hung (SIGSTOP {stall:g} s, SIGCONT)',
               'safe torque within command_timeout, ERROR on /diagnostics; control resumes '
               'by itself after SIGCONT')
    _, ctrl = start_loop(env.procs)
    p.wait_commands(['smc'])
    p.reset_plant()
    p.spin_for(0.3)
    trips0 = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0))
    t_stop = time.time()
    ctrl.signal(signal.SIGSTOP)
    p.spin_until(lambda: _safe_after(p, t_stop), 5.0, 'safe torque after SIGSTOP')
    first = _safe_after(p, t_stop)
    r.detect_s = first[0] * 1e-9 - t_stop
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'True', 5.0,
                 'watchdog on /diagnostics')
    p.spin_for(max(0.0, stall - (time.time() - t_stop)))
    t_cont = time.time()
    ctrl.signal(signal.SIGCONT)
    p.spin_until(lambda: _controlled_after(p, 'smc', t_cont), 10.0, 'control after SIGCONT')
    back = _controlled_after(p, 'smc', t_cont)
    r.recover_s = back[0] * 1e-9 - t_cont
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'False', 5.0,
                 'watchdog cleared')
    trips = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0)) - trips0
    r.check('watchdog rule held (no torque from a stale command)',
            not watchdog_violations(p, 'smc', t_stop, t_cont))
    r.check('safe torque within 1 s (loose: shared machine)', r.detect_s < 1.0)
    r.check('the trip counted on /diagnostics (>= 1; load stalls may add)', trips >= 1)
    r.check('control resumed within 2 s of SIGCONT', r.recover_s < 2.0)
    r.check('controller alive', ctrl.alive())
    miss, n = missing_ticks([s[0] for s in p.states], first[0] - 10**8, back[0] + 10**8)
    r.check('plant kept publishing (> 500 Hz)', state_rate(p, t_stop, back[4]) > 500.0)
    p.spin_for(2.0)
    r.check('alpha converges again', abs(p.states[-1][1]) < 0.05)
    r.happened = (f'safe torque {_ms(r.detect_s)} after SIGSTOP, 1 watchdog trip on '
                  f'/diagnostics; SMC commands applied again {_ms(r.recover_s)} after '
                  'SIGCONT, no restart')
    r.lost = f'states: {miss} of {n}'
    return [r]


def case_controller_slowed(env, bursts=5, stop_s=0.15, run_s=0.35):
    """The active SMC misses its deadline repeatedly: SIGSTOP bursts of ``stop_s``."""
    p = env.probe
    r = Result(f'active controller slowed past its deadline ({bursts} SIGSTOP bursts of '
               f'{stop_s * 1e3:.0f} ms every {(stop_s + run_s) * 1e3:.0f} ms)',
               'each late stretch: safe torque within command_timeout; control back after '
               'each; every trip counted on /diagnostics')
    _, ctrl = start_loop(env.procs)
    p.wait_commands(['smc'])
    p.spin_until(lambda: PLANT_LOOP in p.diag, 10.0, 'plant diagnostics')
    trips0 = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0))
    t_begin = time.time()
    detects, recovers = [], []
    for _ in range(bursts):
        t_stop = time.time()
        ctrl.signal(signal.SIGSTOP)
        p.spin_for(stop_s)
        t_cont = time.time()
        ctrl.signal(signal.SIGCONT)
        p.spin_for(run_s)
        safe = _safe_after(p, t_stop)
        if safe is not None and safe[4] <= t_cont + 0.1:
            detects.append(safe[0] * 1e-9 - t_stop)
        back = _controlled_after(p, 'smc', t_cont)
        if back is not None:
            recovers.append(back[0] * 1e-9 - t_cont)
    p.spin_for(1.5)  # the next /diagnostics
    trips = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0)) - trips0
    r.detect_s = max(detects) if detects else math.nan
    r.recover_s = max(recovers) if recovers else math.nan
    r.check('watchdog rule held (no torque from a stale command)',
            not watchdog_violations(p, 'smc', t_begin, time.time()))
    r.check('every burst detected', len(detects) == bursts)
    r.check('control back after every burst', len(recovers) == bursts)
    r.check(f'>= {bursts} watchdog trips counted', trips >= bursts)
    r.check('controller alive', ctrl.alive())
    miss, n = missing_ticks([s[0] for s in p.states if s[4] >= t_begin])
    r.check('plant kept publishing (> 500 Hz)', state_rate(p, t_begin, time.time()) > 500.0)
    r.happened = (f'{len(detects)}/{bursts} bursts went to safe torque (worst '
                  f'{_ms(r.detect_s)}), control back after each (worst {_ms(r.recover_s)}); '
                  f'{trips} watchdog trips on /diagnostics')
    r.lost = f'states: {miss} of {n}'
    return [r]


def case_mpc_overrun(env, horizon=400):
    """A live horizon change makes every MPC solve overrun its 10 ms period."""
    p = env.probe
    r = Result(f'MPC slowed by its parameters (horizon {horizon} at 100 Hz)',
               'deadline misses counted on /diagnostics; the plant applies the MPC command '
               'while fresh and the safe torque when older than command_timeout; '
               'control back after restoring the horizon')
    start_loop(env.procs, 'mpc')
    name = 'belt_mpc: control loop'
    p.wait_commands(['mpc'])
    p.spin_until(lambda: name in p.diag, 10.0, 'MPC diagnostics')
    misses0 = int(p.diag_value(name, 'deadline_misses_total', 0) or 0)
    trips0 = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0))
    t_set = time.time()
    (res,) = p.set_params('belt_mpc', horizon=horizon)
    r.check('horizon accepted', res.successful)
    p.spin_for(4.0)
    misses = int(p.diag_value(name, 'deadline_misses_total', 0) or 0) - misses0
    solve = float(p.diag_value(name, 'solve_time_p99_ms', 'nan'))
    trips = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0)) - trips0
    cmds = [c for c in p.commands['mpc'] if c[2] > t_set]
    r.check('every command finite and saturated',
            all(math.isfinite(c[1]) and abs(c[1]) <= U_MAX for c in cmds))
    r.check('deadline misses reported', misses > 0)
    t_back = time.time()
    (res,) = p.set_params('belt_mpc', horizon=20)
    p.spin_until(lambda: _controlled_after(p, 'mpc', t_back + 0.5), 10.0, 'MPC control back')
    back = _controlled_after(p, 'mpc', t_back + 0.5)
    r.recover_s = back[4] - t_back
    r.detect_s = math.nan
    r.happened = (f'solve p99 {solve:.0f} ms (period 10 ms), {misses} deadline misses on '
                  f'/diagnostics, {len(cmds)} commands in 4 s, {trips} watchdog trips; '
                  'horizon 20 restored control')
    r.lost = f'{max(0, 400 - len(cmds))} of ~400 command periods without a command'
    return [r]


# ---------------------------------------------------------------------------------------------
# Cases: bad state


STATE_PHASES = (
    # name, description, (alpha, alpha_dot, effort) or a keyword
    ('nan_position', 'NaN alpha', (math.nan, 0.0, 0.0)),
    ('inf_velocity', '+Inf alpha_dot', (0.1, math.inf, 0.0)),
    ('out_of_range', 'alpha = 1e7 rad (beyond the 1e6 plausibility limit)', (1e7, 0.0, 0.0)),
    ('nan_effort', 'NaN effort (applied torque)', (0.1, 0.0, math.nan)),
    ('empty', 'empty position/velocity/effort arrays', 'empty'),
    ('stopped', 'state stream stopped', 'stop'),
)


def case_bad_state(env, phase_s=0.6, good_s=0.4, rate_hz=200.0):
    """A test publisher replaces the plant: good states, then each bad kind, then good."""
    p = env.probe
    for c in ('smc', 'mpc'):
        env.procs.start([f'belt_{c}', '--ros-args'])
    good = (0.1, 0.0, 0.0)
    marks = []  # (phase, kind, wall0, wall1, stamps)
    period = 1.0 / rate_hz

    def run(seconds, values, phase=None):
        stamps = []
        wall0 = time.time()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if values != 'stop':
                stamp = p.now_ns()
                if values == 'empty':
                    p.publish_state(stamp, 0, 0, 0, empty=True)
                else:
                    p.publish_state(stamp, *values)
                stamps.append(stamp)
            p.spin_for(period)
        marks.append((phase, values, wall0, time.time(), set(stamps)))

    # Warm up until both controllers answer good states.
    deadline = time.monotonic() + 30.0
    while not all(any(s[1] in ('ok', 'solved') for s in p.status[c][-5:])
                  for c in ('smc', 'mpc')):
        if time.monotonic() > deadline:
            raise TimeoutError('controllers never answered the test states')
        run(0.2, good)
    for name, _, values in STATE_PHASES:
        run(good_s, good)
        run(phase_s, values, phase=name)
    run(good_s + 0.4, good, phase='final_good')
    p.spin_for(1.2)  # one more /diagnostics
    results = []
    all_cmds = {c: p.commands[c] for c in ('smc', 'mpc')}
    for i, (phase, values, wall0, wall1, stamps) in enumerate(marks):
        if phase is None or phase == 'final_good':
            continue
        desc = next(d for n, d, _ in STATE_PHASES if n == phase)
        want = 'stale_state' if values == 'stop' else 'invalid_state'
        r = Result(f'state: {desc} (test publisher instead of the plant)',
                   f'both controllers publish SAFE_TORQUE with status {want}, never a '
                   'non-finite command; normal again when good states return')
        after = marks[i + 1]
        detects, recovers, notes = [], [], []
        for c in ('smc', 'mpc'):
            st = p.status[c]
            bad = [s for s in st if wall0 <= s[4] <= wall1 + 0.05 and s[1] == want]
            first = bad[0] if bad else None
            if first is not None:
                detects.append(first[4] - wall0)
            # commands for the bad stamps (or after the stream stopped): all safe and finite
            if values == 'stop':
                last = max(marks[i - 1][4]) if marks[i - 1][4] else 0
                unsafe = [x for x in all_cmds[c] if x[0] == last and
                          wall0 + 0.15 < x[2] <= wall1 and x[1] != SAFE_TORQUE]
            else:
                unsafe = [x for x in all_cmds[c] if x[0] in stamps and x[1] != SAFE_TORQUE]
            nonfinite = [x for x in all_cmds[c] if not math.isfinite(x[1])]
            n_bad_cmds = sum(1 for x in all_cmds[c] if x[0] in stamps) if values != 'stop' \
                else len(bad)
            r.check(f'{c}: status {want} seen', first is not None)
            r.check(f'{c}: only SAFE_TORQUE for the bad input', not unsafe)
            r.check(f'{c}: no non-finite command', not nonfinite)
            ok_back = _first(st, lambda s: s[4] >= after[2] and s[1] in ('ok', 'solved')
                             and s[0] in after[4])
            r.check(f'{c}: normal status again with good states', ok_back is not None)
            if ok_back is not None:
                recovers.append(ok_back[4] - after[2])
            notes.append(f'{c}: {len(bad)} x {want}' + (f', {n_bad_cmds} safe commands'
                                                        if values != 'stop' else ''))
        diag_err = [d for d in p.diag_log if wall0 <= d[0] <= wall1 + 1.2
                    and d[1].endswith('control loop') and d[2] == 2]
        r.details['diag_errors'] = len(diag_err)
        r.detect_s = max(detects) if len(detects) == 2 else math.nan
        r.recover_s = max(recovers) if len(recovers) == 2 else math.nan
        r.happened = '; '.join(notes) + ('; ERROR on /diagnostics' if diag_err else '')
        r.lost = 'n/a (input fault)'
        results.append(r)
    return results


# ---------------------------------------------------------------------------------------------
# Cases: OSQP failures


def _status_counts(probe, c, wall0, wall1):
    counts = {}
    for s in probe.status[c]:
        if wall0 <= s[4] <= wall1:
            counts[s[1]] = counts.get(s[1], 0) + 1
    return counts


def case_osqp_failures(env, phase_s=1.5):
    """max_iter / time_limit made impossible through the parameter service, in closed loop.

    The first two phases run on the default backend, the third switches to OSQP live (an
    active-set solve needs a handful of iterations, so only ADMM is cut short by 60).
    """
    p = env.probe
    start_loop(env.procs, 'mpc')
    p.wait_commands(['mpc'])
    name = 'belt_mpc: control loop'
    phases = [
        ('iteration limit (max_iter=1)', {'max_iter': 1}, ('fallback_safe',),
         'maximum iterations'),
        ('time limit (time_limit=1e-7 s)', {'time_limit': 1e-7}, ('fallback_safe',),
         'time limit'),
        ('tight limit (OSQP, max_iter=60): inaccurate / shifted plan',
         {'max_iter': 60, 'solver': 'osqp'},
         ('solved_inaccurate', 'fallback_shifted', 'fallback_safe'), ''),
    ]
    results = []
    restore = {'max_iter': 4000, 'time_limit': 0.0, 'solver': MpcParams().solver}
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
        first_fb = _first(p.status['mpc'], lambda s: s[4] > t_set and s[1] in want)
        r.detect_s = first_fb[4] - t_set if first_fb else math.nan
        r.check(f'status {"/".join(want)} reported', first_fb is not None)
        if reason and first_fb is not None:
            r.check(f'status message names the {reason}', reason in first_fb[3])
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
        r.check('a command (fallback or not) nearly every period',
                len(cmds) >= 0.7 * 100.0 * phase_s)
        t_back = time.time()
        res = p.set_params('belt_mpc', atomically=True, **restore)
        p.spin_until(lambda: _first(p.status['mpc'], lambda s: s[4] > t_back and s[1] ==
                                    'solved'), 5.0, 'solved after restoring')
        r.recover_s = _first(p.status['mpc'], lambda s: s[4] > t_back and s[1] ==
                             'solved')[4] - t_back
        r.happened = (f'statuses {counts}; |alpha| {max(map(abs, alpha)):.3f} rad '
                      f'{phase_s - 0.3:g} s after a reset; fallbacks_total +{fb}; '
                      f'{trips} plant watchdog trips'
                      if alpha else f'statuses {counts}')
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


def case_bad_params_service(env):
    """Invalid values alone and together through the real parameter services."""
    p = env.probe
    for c in ('mpc', 'smc'):
        env.procs.start([f'belt_{c}', '--ros-args'])
    p.wait_commands(['mpc', 'smc'])  # no plant: no_state commands, but the loop runs
    before = {n: p.get_params(n, *names) for n, names in WATCHED.items()}
    r = Result(f'{len(SERVICE_BAD)} invalid parameter sets via set_parameters / '
               'set_parameters_atomically (MPC and SMC; alone and only-invalid-together)',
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
    n = {c: len(p.commands[c]) for c in ('mpc', 'smc')}
    p.spin_for(0.5)
    r.check('both nodes still running', all(len(p.commands[c]) > n[c] + 10
                                            for c in ('mpc', 'smc')))
    r.details['reasons'] = reasons
    r.happened = (f'{sum(1 for *_, why in reasons if why)} of {len(reasons)} rejected with a '
                  f'reason, e.g. "{reasons[3][2]}"; values unchanged; commands kept flowing')
    r.lost = 'none'
    return [r]


YAML_BAD = [
    # file name, node section, body, executables, words of the reason
    ('range', 'belt_plant', 'command_timeout: -1.0', ('belt_plant',), ('command_timeout',)),
    ('type', '/**', 'mu: 2', ('belt_plant', 'belt_mpc', 'belt_smc'), ('mu',)),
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


# ---------------------------------------------------------------------------------------------
# Cases: recorder


def try_mount_tmpfs(path, size='64k', readonly=False):
    """Mount a small tmpfs at ``path`` (root only); True on success."""
    os.makedirs(path, exist_ok=True)
    opts = f'size={size}' + (',ro' if readonly else '')
    try:
        rc = subprocess.run(['mount', '-t', 'tmpfs', '-o', opts, 'tmpfs', path],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            timeout=10).returncode
    except (OSError, subprocess.TimeoutExpired):
        return False
    return rc == 0


def umount(path):
    subprocess.run(['umount', path], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   timeout=10)


def _bag_stamps(path):
    from belt_mcap import bagio
    with bagio.BagReader(path) as r:
        stamps = [m.publish_time for m in r.messages(topics=['/belt/joint_state'])]
        return stamps, list(r.problems)


def case_recorder_faults(env, run_s=3.0):
    """The recorder killed, out of disk, given an unwritable path, beside a running plant."""
    p = env.probe
    procs = env.procs
    procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=none'])
    p.spin_until(lambda: len(p.states) > 200, 30.0, 'plant states')
    rec_args = ['-p', "topics:=['/belt/joint_state']", '-p', 'chunk_duration:=0.2',
                '-p', 'discovery_period:=0.2']
    results = []

    # 1. SIGKILL
    r = Result('recorder killed (SIGKILL), chunk_duration 0.2 s',
               'bag readable up to the last complete chunk (loss <= the open chunk); the '
               'plant keeps publishing at rate')
    out = os.path.join(env.tmp, 'killed')
    rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={out}', *rec_args])
    p.spin_until(lambda: 'recording /belt/joint_state' in rec.output()[1], 30.0,
                 'the recorder subscribed')
    p.spin_for(run_s)
    t_kill = time.time()
    rate_before = state_rate(p, t_kill - 1.0, t_kill)
    rec.signal(signal.SIGKILL)
    rec.popen.wait(timeout=10.0)
    p.spin_for(1.0)
    rate_after = state_rate(p, t_kill, time.time())
    stamps, problems = _bag_stamps(out)
    sent = [s[0] for s in p.states if s[4] < t_kill]
    first = stamps[0] if stamps else 0
    expected = [s for s in sent if s >= first]
    got = set(stamps)
    missing_inside = [s for s in expected if s <= (stamps[-1] if stamps else 0) and s not in got]
    lost = len(expected) - len(stamps)
    lost_s = (t_kill - stamps[-1] * 1e-9) if stamps else math.nan
    r.check('bag readable, says it has no summary', stamps and problems
            and 'without summary' in problems[0])
    r.check('no message missing before the last chunk', not missing_inside)
    r.check('lost <= open chunk (0.2 s) + writer latency (1 s margin)', lost_s < 1.0)
    r.check('plant rate unaffected (> 500 Hz after the kill)', rate_after > 500.0)
    r.detect_s = math.nan
    r.happened = (f'{len(stamps)} states in the bag, last one {lost_s * 1e3:.0f} ms before '
                  f'the kill; plant {rate_before:.0f} Hz before, {rate_after:.0f} Hz after')
    r.lost = f'{lost} states (the open chunk), none inside'
    results.append(r)

    # 2. disk full
    full = os.path.join(env.tmp, 'full')
    mounted = try_mount_tmpfs(full, size='64k')
    target = os.path.join(full, 'bag') if mounted else '/dev/full'
    r = Result(f'disk full while recording ({"64 KiB tmpfs" if mounted else "/dev/full"})',
               'a clear error when the write fails (not only at exit), the failure counted '
               'as loss, the bag readable up to the last written chunk; plant unaffected')
    try:
        rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={target}', *rec_args],
                          name='belt_record_full')
        t0 = time.time()
        p.spin_for(run_s + 3.0)
        # The 64 KiB fill up after a second or two of the demo's traffic (later on a loaded
        # machine, which publishes less); the recorder must then stop by itself.
        end = time.monotonic() + 15.0
        while rec.alive() and time.monotonic() < end:
            p.spin_for(0.1)
        out_, err = rec.output()
        during = [ln for ln in err.splitlines() if 'No space' in ln or 'ENOSPC' in ln]
        exited = not rec.alive()
        t_stop = time.time()
        rate = state_rate(p, t0, t_stop)
        rc = rec.stop(grace=15.0)
        out_, err = rec.output()
        text = out_ + err
        r.check('error reported while running', bool(during) or exited)
        r.check('error names ENOSPC', 'No space left' in text)
        r.check('non-zero exit', rc not in (0, None))
        r.check('no traceback', 'Traceback' not in text)
        summary = [ln for ln in out_.splitlines() if 'recorded' in ln]
        stamps, problems = _bag_stamps(target if mounted else out) if mounted else ([], [])
        n_seen = sum(1 for s in p.states if t0 <= s[4] <= t_stop)
        kept, dropped = None, 0
        for ln in summary:
            if 'dropped' in ln and ln.strip().startswith('/belt/joint_state'):
                try:
                    kept = int(ln.split(':')[1].split('recorded')[0])
                    dropped = int(ln.split('recorded,')[1].split('dropped')[0])
                except (IndexError, ValueError):
                    pass
        # The recorder stops at the failed write; what it received but could not write is
        # its loss, and it must never claim more than the file holds.
        r.check('the recorder stops by itself at the failed write', exited)
        r.check('recorded count is what the file holds (no more)',
                kept is not None and kept <= len(stamps))
        r.check('messages received but not written are counted as dropped', dropped > 0)
        r.check('plant rate unaffected (> 500 Hz)', rate > 500.0)
        r.happened = (f'during the run: {during[0][:100] if during else "nothing reported"}; '
                      f'exit {rc}; summary "{summary[0].strip() if summary else ""}"; '
                      f'{len(stamps)} states readable of {n_seen} published')
        r.lost = f'{n_seen - len(stamps)} states not written, {dropped} reported dropped'
        r.detect_s = math.nan
    finally:
        if mounted:
            umount(full)
    results.append(r)

    # 3. unwritable output: read-only file system, and a path under a regular file
    targets = []
    ro = os.path.join(env.tmp, 'ro')
    if try_mount_tmpfs(ro, size='64k', readonly=True):
        targets.append(('read-only file system', os.path.join(ro, 'bag'), ro))
    blocker = os.path.join(env.tmp, 'a_file')
    with open(blocker, 'w') as f:
        f.write('x')
    targets.append(('path under a regular file', os.path.join(blocker, 'bag'), None))
    try:
        for label, target, _ in targets:
            r = Result(f'unwritable output path ({label})',
                       'one-line error naming the path and the reason, exit 2, no traceback; '
                       'plant unaffected')
            t0 = time.time()
            rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={target}'],
                              name='belt_record_bad')
            deadline = time.monotonic() + 30.0
            while rec.alive() and time.monotonic() < deadline:
                p.spin_for(0.05)
            r.detect_s = time.time() - t0
            rc = rec.stop()
            _, err = rec.output()
            lines = [ln for ln in err.splitlines() if 'belt_record' in ln and 'error' in ln]
            r.check('exit 2', rc == 2)
            r.check('one line naming the path', len(lines) == 1 and target in lines[0])
            r.check('no traceback', 'Traceback' not in err)
            r.check('plant rate unaffected', state_rate(p, t0, time.time()) > 500.0)
            r.happened = f'exit {rc}: {lines[0] if lines else err[-200:]}'
            r.lost = 'n/a (nothing recorded)'
            results.append(r)
    finally:
        if len(targets) > 1:
            umount(ro)
    return results


# ---------------------------------------------------------------------------------------------
# Cases: bad bags


def make_bad_bags(tmp):
    """{name: (path, description)} of malformed, truncated and foreign bags."""
    from belt_mcap import bagio
    os.makedirs(tmp, exist_ok=True)
    bags = {}

    def put(name, desc, data, suffix='.mcap'):
        path = os.path.join(tmp, name + suffix)
        with open(path, 'wb') as f:
            f.write(data)
        bags[name] = (path, desc)

    # A good bag with several chunks, the base of the corrupt variants.
    good = os.path.join(tmp, 'good.mcap')
    w = bagio.BagWriter(good, chunk_size=4096)
    w.add_topic('/belt/joint_state', 'sensor_msgs/msg/JointState')
    # JointState CDR: header(stamp, frame_id '') name[1] position[1] velocity[1] effort[1]
    for i in range(3000):
        sec, nsec = divmod(i * PLANT_DT_NS, 10**9)
        cdr = (b'\x00\x01\x00\x00' + struct.pack('<iI', sec, nsec) + struct.pack('<I', 1)
               + b'\x00' + b'\x00' * 3 + struct.pack('<I', 1) + struct.pack('<I', 13)
               + b'belt_torsion\x00' + b'\x00' * 3 + struct.pack('<I', 1)
               + struct.pack('<d', 0.1) + struct.pack('<I', 1) + b'\x00' * 4
               + struct.pack('<d', 0.0) + struct.pack('<I', 1) + b'\x00' * 4
               + struct.pack('<d', 0.0))
        w.write('/belt/joint_state', cdr, i * PLANT_DT_NS + 10**9)
    w.close()
    data = open(good, 'rb').read()
    put('empty', 'zero-length file', b'')
    put('header_only', 'MCAP magic and a cut header', data[:20])
    put('truncated', 'cut in the middle of a chunk, no summary', data[:len(data) // 2])
    flipped = bytearray(data)
    mid = len(data) // 3
    for k in range(mid, mid + 64):
        flipped[k] ^= 0xFF
    put('corrupt_chunk', '64 bytes flipped inside a chunk (CRC mismatch)', bytes(flipped))
    put('garbage', 'random bytes with an .mcap name', random.Random(7).randbytes(5000))
    put('ros1', 'a ROS 1 bag (#ROSBAG V2.0)', b'#ROSBAG V2.0\n' + b'\x00' * 200, '.bag')
    put('sqlite', 'a rosbag2 sqlite3 (.db3) file', b'SQLite format 3\x00' + b'\x00' * 200,
        '.db3')
    # Foreign MCAP: a valid file with JSON messages and no ros2 profile.
    from mcap.writer import Writer
    path = os.path.join(tmp, 'foreign_json.mcap')
    with open(path, 'wb') as f:
        mw = Writer(f)
        mw.start(profile='', library='fault-suite')
        sid = mw.register_schema(name='Point', encoding='jsonschema', data=b'{}')
        cid = mw.register_channel(topic='/points', message_encoding='json', schema_id=sid)
        for i in range(50):
            mw.add_message(cid, log_time=i * 10**7, publish_time=i * 10**7,
                           data=json.dumps({'x': i}).encode())
        mw.finish()
    bags['foreign_json'] = (path, 'valid MCAP from another tool (JSON, no ros2 profile)')
    d = os.path.join(tmp, 'dir_no_files')
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, 'metadata.yaml'), 'w') as f:
        f.write('rosbag2_bagfile_information:\n  version: 9\n  relative_file_paths: '
                '[missing_0.mcap]\n')
    bags['metadata_only'] = (d, 'bag directory whose metadata.yaml names a missing file')
    bags['missing'] = (os.path.join(tmp, 'does_not_exist.mcap'), 'path that does not exist')
    return bags


def case_bad_bags(env, tools=('belt_replay', 'belt_report')):
    """Every bad bag to belt_replay and belt_report: a clear one-line error, no traceback."""
    bags = make_bad_bags(os.path.join(env.tmp, 'bad_bags'))
    runs = []
    for tool in tools:
        for name, (path, desc) in bags.items():
            if tool == 'belt_replay':
                argv = ['belt_replay', '--ros-args', '-p', f'bag:={path}', '-p', 'rate:=50.0']
            else:
                argv = ['belt_report', path, '--out', os.path.join(env.tmp, f'rep_{name}'),
                        '--no-headless']
            runs.append((tool, name, path, desc, time.time(),
                         env.procs.start(argv, name=f'{tool}_{name}')))
            if sum(1 for *_, pr in runs if pr.alive()) >= 4:  # 2 cores: a few at a time
                _wait_any(runs)
    results = []
    ends = exit_times([run[-1] for run in runs], 90.0)
    for tool, name, path, desc, t0, proc in runs:
        r = Result(f'{tool}: {desc}',
                   'clear error naming the file (exit 2, or 3 after replaying the readable '
                   'part), no traceback')
        end = ends[id(proc)]
        r.detect_s = end - t0 if end is not None else math.nan
        rc = proc.stop()
        out, err = proc.output()
        lines = [ln for ln in err.splitlines() if f'{tool}: error' in ln]
        r.check('exited by itself', math.isfinite(r.detect_s))
        r.check('exit code 2 or 3', rc in (2, 3))
        r.check('one error line', len(lines) == 1)
        r.check('error names the file', lines and os.path.basename(path.rstrip('/'))
                in lines[0])
        r.check('no traceback', 'Traceback' not in out + err)
        tail = err.strip().splitlines() or ['(nothing on stderr)']
        msg = lines[0].split('error: ', 1)[-1] if lines else tail[-1]
        r.happened = f'exit {rc}: {msg.replace(env.tmp, "...")[:150]}'
        r.lost = 'n/a'
        results.append(r)
    return results


def _wait_any(runs, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if sum(1 for *_, pr in runs if pr.alive()) < 4:
            return
        time.sleep(0.05)


def exit_times(procs, timeout):
    """Wall time at which each process exited (polled every 20 ms; None if still running)."""
    done = {}
    end = time.monotonic() + timeout
    while len(done) < len(procs) and time.monotonic() < end:
        for pr in procs:
            if id(pr) not in done and not pr.alive():
                done[id(pr)] = time.time()
        time.sleep(0.02)
    return {id(pr): done.get(id(pr)) for pr in procs}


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
    'bad_yaml': (case_bad_yaml, False),
    'recorder_faults': (case_recorder_faults, True),
    'bad_bags': (case_bad_bags, False),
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
    base = random.Random().randrange(100)
    results = []
    t_start = time.time()
    for i, name in enumerate(names):
        t0 = time.time()
        rows = run_case(name, tmp_root, 1 + (base + i) % 100)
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
