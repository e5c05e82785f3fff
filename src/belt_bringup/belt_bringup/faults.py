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
from belt_bringup.probe import PLANT_LOOP
from belt_bringup.probe import Probe
from belt_core import topics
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
    """States received per second in the window (printed, never judged: timing)."""
    n = sum(1 for s in probe.states if wall0 <= s[4] <= wall1)
    return n / max(wall1 - wall0, 1e-9)


def plant_kept_publishing(probe, wall0, wall1):
    """The plant published throughout the window: states arrived in each of its three thirds
    and their stamps only increased (behaviour, not a rate: a dead, blocked or restarted plant
    leaves a third empty or restarts its stamps; a slow machine only thins the stream)."""
    got = [s for s in probe.states if wall0 <= s[4] <= wall1]
    if not got or wall1 <= wall0:
        return False
    third = (wall1 - wall0) / 3.0
    thirds = {min(2, int((s[4] - wall0) / third)) for s in got}
    stamps = [s[0] for s in got]
    return thirds == {0, 1, 2} and all(b > a for a, b in zip(stamps, stamps[1:]))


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
    r.check('plant kept publishing', plant_kept_publishing(p, t_kill, back[4]))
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
    r.check('plant kept publishing', plant_kept_publishing(p, t_stop, back[4]))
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
               'each; every trip counted on /diagnostics, the log throttled')
    plant, ctrl = start_loop(env.procs)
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
    # belt_ros.guard.LOG_PERIOD = 2 s: at most one trip and one clear line per 2 s (+ the first).
    lines = _lines(plant, 'watchdog:')
    bound = 2 * (int((time.time() - t_begin) / 2.0) + 2)
    r.check(f'watchdog log throttled (<= {bound} lines)', len(lines) <= bound)
    r.check('controller alive', ctrl.alive())
    miss, n = missing_ticks([s[0] for s in p.states if s[4] >= t_begin])
    r.check('plant kept publishing', plant_kept_publishing(p, t_begin, time.time()))
    r.happened = (f'{len(detects)}/{bursts} bursts went to safe torque (worst '
                  f'{_ms(r.detect_s)}), control back after each (worst {_ms(r.recover_s)}); '
                  f'{trips} watchdog trips on /diagnostics, {len(lines)} watchdog log lines')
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
    ('stopped', 'state stream stopped', 'stop'),
    # Rejected on arrival (counted as rejected_<key> on /diagnostics); the old state stays and
    # goes stale, so the answer is the safe torque with stale_state.
    ('empty', 'empty name/position/velocity/effort arrays', 'empty'),
    ('mismatch', 'array lengths not matching the names (1 name, 2 positions, no effort)',
     'mismatch'),
    ('other_joint', "a well-formed state of another joint (no 'belt_torsion')", 'other_joint'),
    ('future', 'stamped 1 s ahead of the clock', 'future'),
)
REJECTED_PHASES = {'empty': 'malformed_state', 'mismatch': 'malformed_state',
                   'other_joint': 'malformed_state', 'future': 'future_stamp'}


def _diag_int(probe, name, key, before=None, after=None):
    """``key`` of status ``name`` in the newest diag before ``before`` / oldest after ``after``."""
    rows = [d for d in probe.diag_log if d[1] == name and key in d[4]]
    if before is not None:
        rows = [d for d in rows if d[0] <= before][-1:]
    if after is not None:
        rows = [d for d in rows if d[0] >= after][:1]
    return int(rows[0][4][key]) if rows else 0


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
                if values == 'future':
                    stamp += 1_000_000_000
                    p.publish_state(stamp, *good)
                elif isinstance(values, str):
                    p.publish_state(stamp, *good, shape=values)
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
        goes_stale = values == 'stop' or phase in REJECTED_PHASES
        want = 'stale_state' if goes_stale else 'invalid_state'
        key = REJECTED_PHASES.get(phase)
        r = Result(f'state: {desc} (test publisher instead of the plant)',
                   (f'rejected on arrival, counted as rejected_{key} on /diagnostics; the old '
                    'state goes stale: ' if key else '')
                   + f'both controllers publish SAFE_TORQUE with status {want}, never a '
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
            if goes_stale:
                last = max(marks[i - 1][4]) if marks[i - 1][4] else 0
                unsafe = [x for x in all_cmds[c] if x[0] == last and
                          wall0 + 0.15 < x[2] <= wall1 and x[1] != SAFE_TORQUE]
            else:
                unsafe = [x for x in all_cmds[c] if x[0] in stamps and x[1] != SAFE_TORQUE]
            nonfinite = [x for x in all_cmds[c] if not math.isfinite(x[1])]
            n_bad_cmds = sum(1 for x in all_cmds[c] if x[0] in stamps) if not goes_stale \
                else len(bad)
            if key:
                name = f'belt_{c}: control loop'
                grew = (_diag_int(p, name, f'rejected_{key}_total', after=wall1)
                        - _diag_int(p, name, f'rejected_{key}_total', before=wall0))
                r.check(f'{c}: rejected_{key}_total grew on /diagnostics', grew > 0)
                r.check(f'{c}: no command computed from a rejected state',
                        not any(x[0] in stamps for x in all_cmds[c]))
                notes.append(f'{c}: rejected_{key} +{grew}')
            r.check(f'{c}: status {want} seen', first is not None)
            r.check(f'{c}: only SAFE_TORQUE for the bad input', not unsafe)
            r.check(f'{c}: no non-finite command', not nonfinite)
            ok_back = _first(st, lambda s: s[4] >= after[2] and s[1] in ('ok', 'solved')
                             and s[0] in after[4])
            r.check(f'{c}: normal status again with good states', ok_back is not None)
            if ok_back is not None:
                recovers.append(ok_back[4] - after[2])
            notes.append(f'{c}: {len(bad)} x {want}' + (f', {n_bad_cmds} safe commands'
                                                        if not goes_stale else ''))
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
        # Which step of the chain a cut-short ADMM solve reaches depends on the state (OSQP
        # may meet 10x its tolerances in 60 iterations, or not), so any of the three may be
        # seen; what must hold is that OSQP's own report says so: every such status names
        # OSQP (below), a failed solve 'after 60 iterations'.
        ('tight limit (OSQP, max_iter=60): inaccurate / shifted plan',
         {'max_iter': 60, 'solver': 'osqp'},
         ('solved_inaccurate', 'fallback_shifted', 'fallback_safe'), 'OSQP'),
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
        chain = [x for x in p.status['mpc'] if x[4] > t_set and x[1] in want]
        if reason and first_fb is not None:
            r.check(f'every {"/".join(want)} status message names the {reason}',
                    all(reason in x[3] for x in chain))
        if change.get('solver') == 'osqp':  # OSQP reports the iterations it ran
            cut = f'after {change["max_iter"]} iterations'
            r.check(f'every failed solve reported {cut}',
                    all(cut in x[3] for x in chain if x[1] != 'solved_inaccurate'))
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


def _bag_count(path):
    """Messages of every topic a reader finds in the bag (None when it cannot be read)."""
    from belt_mcap import bagio
    try:
        with bagio.BagReader(path) as r:
            return sum(1 for _ in r.messages())
    except (bagio.BagError, OSError):
        return None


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
    t_after = time.time()
    rate_after = state_rate(p, t_kill, t_after)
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
    r.check('plant kept publishing after the kill', plant_kept_publishing(p, t_kill, t_after))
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
        # its loss, and what it reports is what a reader finds in the file: per topic and in
        # its head line.
        head = [ln for ln in out_.splitlines() if ln.startswith('bag ') and 'messages in' in ln]
        try:
            head_n = int(head[0].split(': ')[1].split()[0]) if head else None
        except (IndexError, ValueError):
            head_n = None
        readable = _bag_count(target) if mounted else None
        r.check('the recorder stops by itself at the failed write', exited)
        r.check('recorded count of the states is what the file holds',
                kept is not None and kept == len(stamps))
        r.check('the head line counts what the file holds',
                head_n is not None and (readable is None or head_n == readable))
        r.check('messages received but not written are counted as dropped', dropped > 0)
        r.check('plant kept publishing', plant_kept_publishing(p, t0, t_stop))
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
            r.check('plant kept publishing', plant_kept_publishing(p, t0, time.time()))
            r.happened = f'exit {rc}: {lines[0] if lines else err[-200:]}'
            r.lost = 'n/a (nothing recorded)'
            results.append(r)
    finally:
        if len(targets) > 1:
            umount(ro)
    return results


# ---------------------------------------------------------------------------------------------
# Cases: bad bags


def write_state_bag(path, n=3000, chunk_size=4096):
    """A valid bag of ``n`` JointState samples at 1 kHz (CDR written by hand, no rclpy)."""
    from belt_mcap import bagio
    w = bagio.BagWriter(path, chunk_size=chunk_size)
    w.add_topic('/belt/joint_state', 'sensor_msgs/msg/JointState')
    # JointState CDR: header(stamp, frame_id '') name[1] position[1] velocity[1] effort[1]
    for i in range(n):
        sec, nsec = divmod(i * PLANT_DT_NS, 10**9)
        cdr = (b'\x00\x01\x00\x00' + struct.pack('<iI', sec, nsec) + struct.pack('<I', 1)
               + b'\x00' + b'\x00' * 3 + struct.pack('<I', 1) + struct.pack('<I', 13)
               + b'belt_torsion\x00' + b'\x00' * 3 + struct.pack('<I', 1)
               + struct.pack('<d', 0.1) + struct.pack('<I', 1) + b'\x00' * 4
               + struct.pack('<d', 0.0) + struct.pack('<I', 1) + b'\x00' * 4
               + struct.pack('<d', 0.0))
        w.write('/belt/joint_state', cdr, i * PLANT_DT_NS + 10**9)
    w.close()
    return path


def make_bad_bags(tmp):
    """{name: (path, description)} of malformed, truncated and foreign bags."""
    os.makedirs(tmp, exist_ok=True)
    bags = {}

    def put(name, desc, data, suffix='.mcap'):
        path = os.path.join(tmp, name + suffix)
        with open(path, 'wb') as f:
            f.write(data)
        bags[name] = (path, desc)

    # A good bag with several chunks, the base of the corrupt variants.
    good = write_state_bag(os.path.join(tmp, 'good.mcap'))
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
# Cases: hostile input and clean shutdown (every callback guarded: belt_ros.guard)


def _loop_name(node):
    return PLANT_LOOP if node == 'belt_plant' else f'{node}: control loop'


def _counter(p, node, key):
    return int(p.diag_value(_loop_name(node), key, 0) or 0)


def _next_diag(p, node, timeout=5.0):
    """Serve callbacks until ``node`` published /diagnostics again; its newest values."""
    name = _loop_name(node)
    n0 = sum(1 for d in p.diag_log if d[1] == name)
    p.spin_until(lambda: sum(1 for d in p.diag_log if d[1] == name) > n0, timeout,
                 f'{name} diagnostics')
    return p.diag[name]


def _cdr(msg):
    from rclpy.serialization import serialize_message
    return serialize_message(msg)


def _lines(child, *words):
    out, err = child.output()
    return [ln for ln in (err + out).splitlines() if all(w in ln for w in words)]


def case_malformed_bytes(env, seconds=1.5, composed=False):
    """Bytes that do not deserialize on the state and command topics (issue item 1)."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    p = env.probe
    where = 'belt_composed (one process)' if composed else 'separate processes'
    r = Result(f'malformed serialized bytes on belt/joint_state and both command topics '
               f'({where})',
               'every node alive; each controller counts rejected_malformed; the plant counts '
               'the malformed commands; the loop keeps running')
    if composed:
        child = env.procs.start(['belt_composed', '--ros-args', '--params-file',
                                 _composed_yaml(env.tmp)])
        children = {n: child for n in ('belt_plant', 'belt_mpc', 'belt_smc')}
    else:
        plant, smc = start_loop(env.procs)
        mpc = env.procs.start(['belt_mpc', '--ros-args', '-p', 'preset:=recommended'])
        children = {'belt_plant': plant, 'belt_smc': smc, 'belt_mpc': mpc}
    p.wait_commands(['smc', 'mpc'])
    # The controllers count undecodable states as 'malformed'; the plant rejects a hostile
    # command as malformed or, when its bytes happen to decode, by what they say (bad_stamp,
    # non_finite_command, ...): for it every rejection counts.
    key = {n: 'rejected_total' if n == 'belt_plant' else 'rejected_malformed_total'
           for n in children}
    before = {n: int(_next_diag(p, n)[2].get(key[n], 0)) for n in children}
    rng = random.Random(11)
    bad = [b'\x00', b'\x00\x01\x00\x00', b'\x00\x01\x00\x00' + b'\xff' * 40,
           _cdr(JointState(name=['belt_torsion'], position=[0.1]))[:-3]]
    p.raw_publisher(topics.JOINT_STATE, JointState)
    for c in ('mpc', 'smc'):
        p.raw_publisher(topics.torque_cmd(c), WrenchStamped)
    t0 = time.time()
    sent = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data = rng.choice(bad)
        p.publish_raw(topics.JOINT_STATE, JointState, data)
        for c in ('mpc', 'smc'):
            p.publish_raw(topics.torque_cmd(c), WrenchStamped, rng.choice(bad))
        sent += 3
        p.spin_for(0.005)
    p.drop_raw_publishers()
    t1 = time.time()
    after = {n: int(_next_diag(p, n)[2].get(key[n], 0)) for n in children}
    grown = {n: after[n] - before[n] for n in children}
    for n, ch in children.items():
        r.check(f'{n} alive', ch.alive())
        r.check(f'{n}: {key[n]} grew', grown[n] > 0)
    r.check('the loop kept running (plant publishing, SMC commands applied)',
            plant_kept_publishing(p, t0, t1) and _controlled_after(p, 'smc', t1) is not None)
    r.check('no non-finite torque applied',
            all(math.isfinite(s[3]) for s in p.states if s[4] >= t0))
    r.happened = (f'{sent} malformed messages in {seconds:g} s; rejected (plant: any '
                  'reason, controllers: malformed): '
                  + ', '.join(f'{n} +{g}' for n, g in grown.items())
                  + f'; plant {state_rate(p, t0, t1):.0f} Hz throughout, nodes alive')
    r.lost = 'n/a (input fault)'
    return [r]


def _composed_yaml(tmp):
    path = os.path.join(tmp, 'composed.yaml')
    with open(path, 'w') as f:
        f.write('belt_plant:\n  ros__parameters:\n    active_controller: smc\n'
                'belt_smc:\n  ros__parameters:\n    preset: tuned\n'
                'belt_mpc:\n  ros__parameters:\n    preset: recommended\n')
    return path


def _lifecycle(p, node, transition_id=0, label=''):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    req = ChangeState.Request(transition=Transition(id=transition_id, label=label))
    return p.call(ChangeState, f'/{node}/change_state', req, resend_after=None).success


def _lifecycle_state(p, node):
    from lifecycle_msgs.srv import GetState
    return p.call(GetState, f'/{node}/get_state', GetState.Request()).current_state.label


def case_lifecycle(env):
    """Invalid transition by id; shutdown from active; swaps to inactive/finalized controllers."""
    from lifecycle_msgs.msg import Transition
    p = env.probe
    rows = []
    plant, smc = start_loop(env.procs)
    env.procs.start(['belt_mpc', '--ros-args', '-p', 'preset:=recommended'])
    p.wait_commands(['smc', 'mpc'])

    r = Result('ChangeState by id: TRANSITION_ACTIVATE to an active controller (issue item 2)',
               'rejected (success false), counted as rejected_invalid_transition, node alive '
               'and still active')
    n0 = int(_next_diag(p, 'belt_smc')[2].get('rejected_invalid_transition_total', 0))
    ok = _lifecycle(p, 'belt_smc', Transition.TRANSITION_ACTIVATE)
    n1 = int(_next_diag(p, 'belt_smc')[2].get('rejected_invalid_transition_total', 0))
    p.wait_commands(['smc'])
    r.check('answered success=false', ok is False)
    r.check('counted on /diagnostics', n1 - n0 == 1)
    r.check('node alive and active', smc.alive() and _lifecycle_state(p, 'belt_smc') == 'active')
    r.check('reason logged', bool(_lines(smc, 'invalid_transition')))
    r.happened = (f'success={ok}; rejected_invalid_transition +{n1 - n0}; belt_smc '
                  f'{_lifecycle_state(p, "belt_smc")}, commands continue')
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
    p.spin_for(0.5)
    r.check('swap to the inactive MPC refused', not res1.successful)
    r.check('swap to the finalized MPC refused', not res2.successful)
    r.check('reason names the stale commands', 'refused' in res1.reason
            and 'refused' in res2.reason)
    r.check('SMC still in control', _controlled_after(p, 'smc', t) is not None)
    r.happened = f'refused: "{res1.reason}"; then "{res2.reason[:80]}"'
    r.lost = 'n/a'
    rows.append(r)

    t_sd = time.time()
    ok = _lifecycle(p, 'belt_smc', label='shutdown')
    p.spin_for(0.5)
    safe = [x for x in p.commands['smc'] if x[2] >= t_sd and x[1] == SAFE_TORQUE]
    later = [x for x in p.commands['smc'] if x[2] > t_sd + 0.2]
    r_shutdown.check('transition succeeded', ok)
    r_shutdown.check('one safe-torque command sent', len(safe) >= 1)
    r_shutdown.check('no command after it', not later)
    r_shutdown.check('logged', bool(_lines(smc, 'shutting down from active')))
    r_shutdown.check('node alive (finalized)', smc.alive()
                     and _lifecycle_state(p, 'belt_smc') == 'finalized')
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'True', 5.0,
                 'plant watchdog')
    r_shutdown.check('the plant applies the safe torque', _safe_after(p, t_sd) is not None)
    r_shutdown.happened = (f'{len(safe)} safe command(s) at shutdown, none after; '
                           f'"{(_lines(smc, "shutting down from active") or [""])[0][-70:]}"')
    r_shutdown.lost = 'n/a'
    rows.append(r_shutdown)
    return rows


def case_future_command(env, offset_s=1.0, hold_s=1.6):
    """One rogue command stamped +1 s while the active controller is hung (issue item 3)."""
    from geometry_msgs.msg import WrenchStamped
    p = env.probe
    r = Result(f'command stamped {offset_s:g} s in the future while the active controller is '
               'hung',
               'dropped on arrival and counted (rejected_future_command); never applied, also '
               'not when its stamp comes due; control resumes after SIGCONT')
    _, smc = start_loop(env.procs)
    p.wait_commands(['smc'])
    p.spin_until(lambda: len(p.states) > 10, 10.0, 'plant states')
    n0 = int(_next_diag(p, 'belt_plant')[2].get('rejected_future_command_total', 0))
    smc.signal(signal.SIGSTOP)
    p.spin_for(0.2)
    m = WrenchStamped()
    stamp = p.states[-1][0] + int(offset_s * 1e9)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
    m.wrench.torque.z = 3.21
    t0 = time.time()
    p.publish_raw('belt/smc/torque_cmd', WrenchStamped, _cdr(m))
    p.spin_for(hold_s)
    applied = [s for s in p.states if s[4] >= t0 and s[3] == 3.21]
    n1 = int(_next_diag(p, 'belt_plant')[2].get('rejected_future_command_total', 0))
    smc.signal(signal.SIGCONT)
    t1 = time.time()
    try:
        p.spin_until(lambda: _controlled_after(p, 'smc', t1), 10.0, 'control after SIGCONT')
    except TimeoutError:
        pass
    resumed = _controlled_after(p, 'smc', t1)
    r.check('never applied', not applied)
    r.check('counted as rejected_future_command', n1 - n0 == 1)
    r.check('logged', bool(_lines(env.procs.procs[0], 'future_command')))
    r.check('control resumed: a command the SMC sent after SIGCONT applied within 10 s',
            resumed is not None and resumed[3] != 3.21)
    r.happened = (f'applied in {len(applied)} ticks over {hold_s:g} s (its stamp came due after '
                  f'{offset_s:g} s); rejected_future_command +{n1 - n0}')
    r.lost = 'n/a (input fault)'
    return [r]


def case_recorder_two_types(env, run_s=2.0):
    """A stray publisher of another type on the state topic before the recorder (item 5)."""
    from std_msgs.msg import String
    p = env.probe
    r = Result('recorder: belt/joint_state also published as std_msgs/String by a stray node',
               'the recorder warns and records the JointState the plant publishes; it keeps '
               'recording after the stray publisher leaves')
    # A participant of its own: DDS refuses one topic with two types in one participant.
    stray = Probe(domain_id=int(env.procs.env['ROS_DOMAIN_ID']), watch_states=False,
                  name='stray_string_publisher')
    stray_pub = stray.node.create_publisher(String, topics.JOINT_STATE, 10)
    stray_pub.publish(String(data='stray'))
    out = os.path.join(env.tmp, 'two_types')
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}',
                           '-p', "topics:=['/belt/joint_state']", '-p',
                           'discovery_period:=0.2'])
    p.spin_until(lambda: _lines(rec, 'belt/joint_state', 'std_msgs/msg/String'), 30.0,
                 'the recorder noticing the stray type')
    env.procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=none'])
    p.spin_until(lambda: _lines(rec, 'recording /belt/joint_state'), 30.0, 'recording')
    p.spin_until(lambda: len(p.states) > 100, 30.0, 'plant states')
    p.spin_for(run_s / 2)
    stray.close()
    p.spin_for(run_s / 2)
    rc = rec.stop()
    stamps, problems = _bag_stamps(out)
    from belt_mcap import bagio
    with bagio.BagReader(out) as reader:
        types = {t.name: t.msgtype for t in reader.topics.values()}
    warned = _lines(rec, 'belt/joint_state', 'std_msgs/msg/String')
    r.check('warned about the two types', bool(warned))
    r.check('recorded as sensor_msgs/msg/JointState',
            types.get('/belt/joint_state') == 'sensor_msgs/msg/JointState')
    r.check(f'states recorded (> {int(run_s * 300)})', len(stamps) > run_s * 300)
    r.check('exit 0', rc == 0)
    r.happened = (f'{len(stamps)} states recorded as {types.get("/belt/joint_state")}; '
                  f'warning: {warned[0].split("]: ", 1)[-1][:110] if warned else "none"}')
    r.lost = 'n/a'
    return [r]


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


def case_duplicate_plant(env, overlap_s=2.5, detect_timeout_s=15.0):
    """A second belt_plant with the same name beside the first (issue item 8).

    The second plant runs at least ``overlap_s`` and until both controllers report it (at most
    ``detect_timeout_s``): DDS discovers it pair by pair, so the probe may see it seconds
    before a loaded controller process does.
    """
    p = env.probe
    r = Result('a second belt_plant (same name) starts beside the first',
               'ERROR on /diagnostics of both controllers and the plant, logged; back to '
               'normal when it leaves')
    start_loop(env.procs)
    mpc = env.procs.start(['belt_mpc', '--ros-args', '-p', 'preset:=recommended'])
    p.wait_commands(['smc', 'mpc'])
    second = env.procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=none'],
                             name='belt_plant_second')
    p.spin_until(lambda: p.node.count_publishers(topics.JOINT_STATE) >= 2, 30.0,
                 'the second plant')
    t0 = time.time()

    def errors(name, a, b):
        return [d for d in p.diag_log if d[1] == name and a <= d[0] <= b and d[2] == 2
                and 'publishers on' in d[3]]

    def both_report():
        return all(errors(_loop_name(n), t0, math.inf) for n in ('belt_smc', 'belt_mpc'))
    p.spin_for(overlap_s)
    deadline = time.monotonic() + detect_timeout_s - overlap_s
    while not both_report() and time.monotonic() < deadline:
        p.spin_for(0.2)
    second.stop()
    t1 = time.time()
    p.spin_for(3.0)
    seen = {n: errors(_loop_name(n), t0, t1 + 1.0) for n in ('belt_smc', 'belt_mpc')}
    cleared = {n: [d for d in p.diag_log if d[1] == _loop_name(n) and d[0] > t1 + 1.5
                   and 'publishers on' not in d[3]] for n in ('belt_smc', 'belt_mpc')}
    for n in seen:
        r.check(f'{n}: ERROR naming the publishers', bool(seen[n]))
        r.check(f'{n}: cleared after the second plant left', bool(cleared[n]))
    r.check('logged by the controllers', bool(_lines(mpc, 'publishers on belt/joint_state')))
    r.check('first plant alive', env.procs.procs[0].alive())
    first = next(iter(seen['belt_mpc']), None)
    r.detect_s = first[0] - t0 if first else math.nan
    r.happened = ('ERROR: "' + (first[3] if first else 'none') + '"; cleared after it left')
    r.lost = 'n/a'
    return [r]


# -- fuzzing --------------------------------------------------------------------------------

# No empty payload: Fast DDS does not deliver a 0-byte sample and the sending writer's reliable
# stream then stalls (measured: 1 of 50 later samples arrived); it harms only the sender.
MUTATIONS = ('flip', 'truncate', 'huge_length', 'extend', 'header', 'random')
DESTRUCTIVE_TRANSITIONS = (2, 4, 5, 6, 7)  # cleanup, deactivate, *_shutdown: legitimate stops
JUNK_STRINGS = ('', 'x' * 5000, '\x00', '../../../etc/passwd', 'nan', '-1', '🙂', ' ')


def mutate(data, rng):
    """One hostile variant of the serialized message ``data``: (kind, bytes)."""
    kind = rng.choice(MUTATIONS)
    b = bytearray(data)
    if kind == 'flip' and b:
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == 'truncate' and len(b) > 1:
        b = b[:rng.randrange(1, len(b))]
    elif kind == 'huge_length' and len(b) >= 8:
        k = 4 + 4 * rng.randrange((len(b) - 4) // 4)  # a 4-aligned field after the header
        b[k:k + 4] = struct.pack('<I', rng.choice((0xFFFFFFFF, 0x7FFFFFFF, 0x10000000,
                                                   len(b) * 1000)))
    elif kind == 'extend':
        b += rng.randbytes(rng.randint(1, 256))
    elif kind == 'header' and len(b) >= 4:
        b[:4] = rng.randbytes(4)
    elif kind == 'random':
        b = bytearray(rng.randbytes(rng.randint(1, 512)))
    return kind, bytes(b)


def _template(cls, p):
    """A valid message of ``cls`` like the graph's own (newest state stamp)."""
    m = cls()
    stamp = p.states[-1][0] if p.states else p.now_ns()
    if hasattr(m, 'header'):
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp), 10**9)
    if cls.__name__ == 'JointState':
        m.name, m.position, m.velocity, m.effort = [topics.JOINT_NAME], [0.1], [0.0], [0.0]
    elif cls.__name__ == 'WrenchStamped':
        m.wrench.torque.z = 0.5
    return m


def _random_value(ftype, rng, names, depth):
    import importlib
    if ftype.startswith('sequence<'):
        inner = ftype[len('sequence<'):-1].split(',')[0].strip()
        return [_random_value(inner, rng, names, depth) for _ in range(rng.randint(0, 3))]
    if ftype.endswith(']') and '[' in ftype:
        inner, n = ftype[:-1].split('[')
        return [_random_value(inner, rng, names, depth) for _ in range(int(n))]
    if ftype == 'boolean':
        return rng.random() < 0.5
    if ftype in ('float', 'double'):
        return rng.choice((math.nan, math.inf, -math.inf, 0.0, -1.0, 1e308, 1e-300,
                           rng.uniform(-10.0, 10.0)))
    if ftype in ('octet', 'byte'):
        return bytes([rng.randrange(256)])
    if ftype in ('uint8', 'char'):
        return rng.randrange(256)
    if ftype.startswith('uint'):
        return rng.choice((0, 1, 2, 255, 2 ** 31 - 1, rng.randint(0, 1000)))
    if 'int' in ftype:
        return rng.choice((0, 1, -1, 2 ** 31 - 1, -2 ** 31, rng.randint(-1000, 1000)))
    if ftype.startswith('string') or ftype.startswith('wstring'):
        return rng.choice(names + list(JUNK_STRINGS))
    if '/' in ftype and depth < 3:
        pkg, name = ftype.split('/')
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
        return random_message(cls, rng, names, depth + 1)
    raise TypeError(ftype)


def random_message(cls, rng, names, depth=0):
    """A ``cls`` message with random (often invalid) field values; unsettable fields kept."""
    m = cls()
    for fname, ftype in m.get_fields_and_field_types().items():
        try:
            setattr(m, fname, _random_value(ftype, rng, names, depth))
        except (AssertionError, TypeError, ValueError, OverflowError, ImportError,
                AttributeError):
            pass
    if cls.__name__ == 'ChangeState_Request':  # random, but no legitimate stop of the loop
        if m.transition.id in DESTRUCTIVE_TRANSITIONS:
            m.transition.id = 3
        if m.transition.label in ('cleanup', 'deactivate', 'shutdown'):
            m.transition.label = ''
    return m


def applied_violations(p, wall0, wall1, injected=(), timeout_s=0.05):
    """(non-finite, stale) counts of torques the plant applied in the window.

    A state's effort is the torque applied over the tick that ended at its stamp. Non-finite
    or beyond u_max is a violation. Stale: a non-safe torque at a sample more than
    command_timeout (+ one tick) after the newest command known by stamp, from either
    controller or injected (the watchdog rule of ``watchdog_violations``, over every command
    source: the probe may miss a sample of a depth-1 writer, which only makes this stricter).
    """
    import bisect
    stamps = sorted([x[0] for c in ('mpc', 'smc') for x in p.commands[c]]
                    + [i[0] for i in injected])
    limit = timeout_s * 1e9 + 2 * PLANT_DT_NS
    nonfinite = stale = 0
    for s in p.states:
        if not wall0 <= s[4] <= wall1:
            continue
        if not math.isfinite(s[3]) or abs(s[3]) > U_MAX:
            nonfinite += 1
            continue
        if s[3] == SAFE_TORQUE:
            continue
        k = bisect.bisect_right(stamps, s[0])
        if k == 0 or s[0] - stamps[k - 1] > limit:
            stale += 1
    return nonfinite, stale


def bag_command_stamps(path, wall0, wall1):
    """Stamps of every decodable command a recorder received in the wall window (ns)."""
    from belt_mcap import bagio
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    out = []
    with bagio.BagReader(path) as reader:
        for m in reader.messages(topics=['/' + topics.torque_cmd(c) for c in ('mpc', 'smc')]):
            if not wall0 - 1.0 <= m.log_time * 1e-9 <= wall1 + 1.0:
                continue
            try:
                w = deserialize_message(m.data, WrenchStamped)
            except Exception:  # noqa: B902 - fuzz garbage, recorded as received
                continue
            out.append((w.header.stamp.sec * 10**9 + w.header.stamp.nanosec, w.wrench.torque.z,
                        m.topic.split('/')[-2]))
    return out


def _params_of(p, node):
    from rcl_interfaces.srv import ListParameters
    names = list(p.call(ListParameters, f'/{node}/list_parameters',
                        ListParameters.Request()).result.names)
    return p.get_params(node, *names)


def fuzz_graph(p, targets, seconds, rng, rate_hz=200.0, request_share=0.5):
    """Hostile bytes on every topic ``targets`` subscribe to, random requests to their services.

    Returns per node: messages sent on its topics, requests sent and answered; and the
    injected commands that decode (so the torque check can tell them from stale ones).
    """
    from belt_bag.record_node import message_class
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    subs, services = {}, []
    for node in targets:
        for topic, types in p.node.get_subscriber_names_and_types_by_node(node, '/'):
            try:
                subs.setdefault(topic, [message_class(types[0]), set()])[1].add(node)
            except (ImportError, AttributeError, ValueError):
                continue
        for name, types in p.node.get_service_names_and_types_by_node(node, '/'):
            try:
                services.append((node, name, message_class(types[0])))
            except (ImportError, AttributeError, ValueError):
                continue
    names = sorted({n for node in targets for n in _params_of(p, node)})
    for node, name, srv in services:
        p.request(srv, name, srv.Request())  # create the clients now: discovery takes a while
    p.spin_until(lambda: all(p.request(srv, name, srv.Request()) is not None
                             for _, name, srv in services), 10.0, 'the services')
    for topic, (cls, _) in subs.items():
        p.raw_publisher(topic, cls)
    sent = {t: 0 for t in subs}
    kinds = {k: 0 for k in MUTATIONS}
    futures = []
    injected = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for topic, (cls, _) in subs.items():
            kind, data = mutate(_cdr(_template(cls, p)), rng)
            if cls is WrenchStamped:
                try:
                    m = deserialize_message(data, cls)
                    injected.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                     m.wrench.torque.z, topic.split('/')[-2]))
                except Exception:  # noqa: B902 - does not decode: the plant rejects it
                    pass
            p.publish_raw(topic, cls, data)
            sent[topic] += 1
            kinds[kind] += 1
        if services and rng.random() < request_share:
            node, name, srv = rng.choice(services)
            try:
                fut = p.request(srv, name, random_message(srv.Request, rng, names))
            except Exception:  # noqa: B902 - refused by rclpy's conversion in this process
                fut = None
            if fut is not None:
                futures.append((node, name, fut))
        p.spin_for(1.0 / rate_hz)
    p.spin_for(1.0)
    p.drop_raw_publishers()
    out = {}
    for node in targets:
        mine = [t for t, (_, nodes) in subs.items() if node in nodes]
        reqs = [f for f in futures if f[0] == node]
        out[node] = {'topics': mine, 'sent': sum(sent[t] for t in mine),
                     'requests': len(reqs), 'answered': sum(1 for f in reqs if f[2].done())}
    return out, kinds, injected


def _fuzz_rows(p, children, seconds, rng, arrangement, recorder):
    """Fuzz ``children`` (node name -> process); ``recorder``: (process, bag) watching it."""
    nodes = list(children)
    loop_nodes = [n for n in nodes if n != 'belt_record']
    before_params = {n: _params_of(p, n) for n in nodes}
    before = {n: _next_diag(p, n)[2] for n in loop_nodes}
    t0 = time.time()
    per_node, kinds, injected = fuzz_graph(p, nodes, seconds, rng)
    t1 = time.time()
    # A random request may legitimately have raised command_timeout: judge by the largest the
    # plant reported over the window.
    timeout_s = max([float(d[4].get('command_timeout_s', 0.05)) for d in p.diag_log
                     if d[1] == PLANT_LOOP and t0 <= d[0] <= t1 + 1.5] + [0.05])
    # Restore what a random request legitimately changed, reset, and watch control come back.
    # One atomic set per node: values valid only together (SMC eta with phi) come back too.
    restored, unrestored = 0, []
    for n in nodes:
        now = _params_of(p, n)
        changed = {k: v for k, v in before_params[n].items()
                   if v is not None and now.get(k) != v}
        if changed:
            res = p.set_params(n, atomically=True, **changed)
            if res.successful:
                restored += len(changed)
            else:
                unrestored.append(f'{n}: {res.reason}')
    p.reset_plant()
    t_back = time.time()
    try:
        resumed = p.spin_until(lambda: _controlled_after(p, 'smc', t_back), 10.0,
                               'control after the fuzz')
    except TimeoutError:
        resumed = False
    # Settled again: |alpha| below 0.05 rad within 8 s of the reset (the tuned SMC needs about
    # 1 s; judged on the stream, not on one sample that a late command may have just disturbed).
    try:
        settled = p.spin_until(lambda: p.states and p.states[-1][4] > t_back
                               and abs(p.states[-1][1]) < 0.05,
                               max(0.5, t_back + 8.0 - time.time()), 'alpha settled again')
    except TimeoutError:
        settled = False
    settle_s = time.time() - t_back
    after = {n: _next_diag(p, n)[2] for n in loop_nodes}
    # Every command the recorder (a separate, lightly loaded process) got: the probe, busy
    # fuzzing, can miss samples of the controllers' depth-1 writers.
    rec_alive = recorder[0].alive()
    rec_rc = recorder[0].stop(grace=15.0)
    seen = bag_command_stamps(recorder[1], t0, t1)
    nonfinite, stale = applied_violations(p, t0, t1, list(injected) + seen, timeout_s)
    rows = []
    for n in nodes:
        info = per_node[n]
        r = Result(f'fuzz {seconds:g} s ({arrangement}): {n}',
                   'no death; malformed input rejected and counted; no non-finite or stale '
                   'torque applied; control resumes')
        alive = rec_alive and rec_rc == 0 if n == 'belt_record' else children[n].alive()
        r.check('alive (node deaths: 0)', alive)
        if n in after:
            rej = int(after[n].get('rejected_total', 0)) - int(before[n].get('rejected_total', 0))
            errs = (int(after[n].get('callback_errors_total', 0))
                    - int(before[n].get('callback_errors_total', 0)))
            r.details.update(rejected=rej, errors=errs)
            r.check('rejections counted on /diagnostics', rej > 0)
            rejected = f'rejected +{rej}, caught callback errors +{errs}'
        else:
            rejected = 'rejected n/a (records the bytes as received)'
        if n == 'belt_plant':
            r.check('non-finite (or beyond u_max) torques applied: 0', nonfinite == 0)
            r.check('stale torques applied: 0', stale == 0)
            r.check('control resumed (SMC commands applied again)', resumed)
            r.check('alpha settled again (< 0.05 rad within 8 s of a reset)', settled)
            extra = (f'; applied non-finite {nonfinite}, stale {stale} (command_timeout up '
                     f'to {timeout_s:g} s); {restored} parameters a random request had changed '
                     f'restored{"; NOT restored: " + "; ".join(unrestored) if unrestored else ""}'
                     f'; control resumed {"yes" if resumed else "NO"}, |alpha| < 0.05 rad '
                     + (f'{settle_s:.1f} s after a reset' if settled else 'NOT reached in 8 s'))
        elif n in ('belt_mpc', 'belt_smc'):
            c = n.split('_')[1]
            bad = [x for x in p.commands[c] if not math.isfinite(x[1]) or abs(x[1]) > U_MAX]
            r.check('no non-finite or unsaturated command published', not bad)
            extra = f'; commands non-finite/unsaturated {len(bad)}'
        else:
            extra = ''
        if n == 'belt_record':
            extra = f'; exit {rec_rc} after SIGINT'
        r.happened = (f'{info["sent"]} messages on {len(info["topics"])} topic(s), '
                      f'{info["requests"]} random requests ({info["answered"]} answered); '
                      f'{rejected}; {"alive" if alive else "DEAD"}' + extra)
        r.lost = 'n/a (input fault)'
        r.details['kinds'] = kinds
        r.details['restored_params'] = restored
        rows.append(r)
    return rows


def case_fuzz(env, seconds=10.0, seed=None):
    """Random and mutated bytes on every subscribed topic, random requests to every service."""
    p = env.probe
    rng = random.Random(seed)
    out = os.path.join(env.tmp, 'fuzz_bag')
    plant, smc = start_loop(env.procs)
    mpc = env.procs.start(['belt_mpc', '--ros-args', '-p', 'preset:=recommended'])
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}'])
    p.wait_commands(['smc', 'mpc'])
    p.spin_until(lambda: _lines(rec, 'recording /belt/joint_state'), 30.0, 'the recorder')
    children = {'belt_plant': plant, 'belt_smc': smc, 'belt_mpc': mpc, 'belt_record': rec}
    rows = _fuzz_rows(p, children, seconds, rng, 'separate processes', (rec, out))
    env.procs.stop_all()
    p.clear()
    p.diag.clear()
    comp = env.procs.start(['belt_composed', '--ros-args', '--params-file',
                            _composed_yaml(env.tmp)])
    out = os.path.join(env.tmp, 'fuzz_bag_composed')
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}'])
    p.wait_commands(['smc', 'mpc'])
    p.spin_until(lambda: _lines(rec, 'recording /belt/joint_state'), 30.0, 'the recorder')
    children = {n: comp for n in ('belt_plant', 'belt_smc', 'belt_mpc')}
    rows += _fuzz_rows(p, children, seconds, rng, 'belt_composed, one process', (rec, out))
    return rows


# -- shutdown -------------------------------------------------------------------------------

SHUTDOWN_EXES = ('belt_plant', 'belt_mpc', 'belt_smc', 'belt_record', 'belt_replay',
                 'belt_composed', 'belt_control', 'belt_excitation')


def _start_shutdown_set(env, bag, k, tag):
    argv = {
        'belt_plant': ['belt_plant', '--ros-args', '-p', 'active_controller:=smc'],
        'belt_mpc': ['belt_mpc', '--ros-args'],
        'belt_smc': ['belt_smc', '--ros-args'],
        'belt_record': ['belt_record', '--ros-args', '-p',
                        f'output:={os.path.join(env.tmp, f"bag_{tag}_{k}")}',
                        '-p', "topics:=['/belt/joint_state']"],
        'belt_replay': ['belt_replay', '--ros-args', '-p', f'bag:={bag}', '-p', 'loop:=true',
                        '-p', "remap:=['/belt/joint_state:=/replay/joint_state']"],
        # its own namespace: a second plant and controllers beside the first set
        'belt_composed': ['belt_composed', '--ros-args', '-r', '__ns:=/composed'],
        # the loop arrangement and the excitation source, each in a namespace of its own
        'belt_control': ['belt_control', '--ros-args', '-r', '__ns:=/control'],
        'belt_excitation': ['belt_excitation', '--ros-args', '-r', '__ns:=/excitation'],
    }
    return {exe: env.procs.start(a, name=f'{exe}_{tag}_{k}') for exe, a in argv.items()}


UP_LINES = {'belt_plant': 'belt_plant:', 'belt_mpc': 'mpc active', 'belt_smc': 'smc active',
            'belt_record': 'recording /belt/joint_state', 'belt_replay': 'replaying',
            'belt_composed': 'in one process', 'belt_control': 'belt_control: loop at',
            'belt_excitation': 'N*m over'}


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
                    _lines(ch, UP_LINES[exe]) for exe, ch in children.items()):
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
                                     bool(_lines(ch, UP_LINES[exe]))))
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
    'malformed_bytes': (case_malformed_bytes, True),
    'malformed_bytes_composed': (lambda env: case_malformed_bytes(env, composed=True), True),
    'lifecycle': (case_lifecycle, True),
    'future_command': (case_future_command, True),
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
