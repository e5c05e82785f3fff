"""Fault cases, processes: a controller killed, hung, slowed, overrun; a second plant."""

import math
import signal
import time

from belt_verify.probe import PLANT_LOOP
from belt_core import topics
from belt_verify.common import controlled_after
from belt_verify.common import first_of
from belt_verify.common import log_lines
from belt_verify.common import loop_name
from belt_verify.common import ms_cell
from belt_verify.common import safe_after
from belt_verify.common import missing_ticks
from belt_verify.common import plant_kept_publishing
from belt_verify.common import Result
from belt_verify.common import SAFE_TORQUE
from belt_verify.common import start_controller
from belt_verify.common import start_loop
from belt_verify.common import U_MAX
from belt_verify.common import watchdog_violations


# ---------------------------------------------------------------------------------------------
# Cases: controllers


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
    p.spin_until(lambda: safe_after(p, t_kill), 5.0, 'safe torque after the kill')
    first = safe_after(p, t_kill)
    r.detect_s = first[0] * 1e-9 - t_kill
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'True', 5.0,
                 'watchdog on /diagnostics')
    diag_s = time.time() - t_kill
    r.check('watchdog rule held (no torque from a stale command)',
            not watchdog_violations(p, 'smc', t_kill, time.time()))
    # Wall clock, 20x the measured 44-48 ms (command_timeout 50 ms; docs/reliability.md); the
    # behaviour itself is the watchdog rule above.
    r.check('safe torque within 1 s (loose: shared machine)', r.detect_s < 1.0)
    r.check('/diagnostics ERROR names the watchdog',
            p.diag[PLANT_LOOP][0] == 2 and 'watchdog' in p.diag[PLANT_LOOP][1])
    p.spin_for(stall)
    t_restart = time.time()
    start_controller(env.procs, 'smc')
    p.spin_until(lambda: controlled_after(p, 'smc', t_restart), 30.0,
                 'control after the restart')
    back = controlled_after(p, 'smc', t_restart)
    r.recover_s = back[4] - t_restart
    try:  # judged below on what the plant reported, not on whether the wait ended
        p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'False', 5.0,
                     'watchdog cleared')
    except TimeoutError:
        pass
    r.check('watchdog cleared on /diagnostics after the restart',
            p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'False')
    window = [s for s in p.states if t_kill <= s[4] <= back[4]]
    r.check('only safe torque while the controller was gone',
            all(s[3] == SAFE_TORQUE for s in window if s[0] > first[0]
                and s[4] < t_restart))
    miss, n = missing_ticks([s[0] for s in p.states], int(t_kill * 1e9) - 10**8,
                            back[0] + 10**8)
    r.check('plant kept publishing', plant_kept_publishing(p, t_kill, back[4]))
    r.happened = (f'first safe state {ms_cell(r.detect_s)} after the kill, watchdog ERROR on '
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
    p.spin_until(lambda: safe_after(p, t_stop), 5.0, 'safe torque after SIGSTOP')
    first = safe_after(p, t_stop)
    r.detect_s = first[0] * 1e-9 - t_stop
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'True', 5.0,
                 'watchdog on /diagnostics')
    p.spin_for(max(0.0, stall - (time.time() - t_stop)))
    t_cont = time.time()
    ctrl.signal(signal.SIGCONT)
    p.spin_until(lambda: controlled_after(p, 'smc', t_cont), 10.0, 'control after SIGCONT')
    back = controlled_after(p, 'smc', t_cont)
    r.recover_s = back[0] * 1e-9 - t_cont
    p.spin_until(lambda: p.diag_value(PLANT_LOOP, 'watchdog_tripped') == 'False', 5.0,
                 'watchdog cleared')
    trips = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0)) - trips0
    r.check('watchdog rule held (no torque from a stale command)',
            not watchdog_violations(p, 'smc', t_stop, t_cont))
    # Wall clock, 20x the measured 44-48 ms (command_timeout 50 ms; docs/reliability.md); the
    # behaviour itself is the watchdog rule above.
    r.check('safe torque within 1 s (loose: shared machine)', r.detect_s < 1.0)
    r.check('the trip counted on /diagnostics (>= 1; load stalls may add)', trips >= 1)
    # Wall clock, 80x the measured 24 ms (docs/reliability.md): resumed, not restarted.
    r.check('control resumed within 2 s of SIGCONT', r.recover_s < 2.0)
    r.check('controller alive', ctrl.alive())
    miss, n = missing_ticks([s[0] for s in p.states], first[0] - 10**8, back[0] + 10**8)
    r.check('plant kept publishing', plant_kept_publishing(p, t_stop, back[4]))
    p.spin_for(2.0)
    r.check('alpha converges again', abs(p.states[-1][1]) < 0.05)
    r.happened = (f'safe torque {ms_cell(r.detect_s)} after SIGSTOP, 1 watchdog trip on '
                  f'/diagnostics; SMC commands applied again {ms_cell(r.recover_s)} after '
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
    windows = []
    for _ in range(bursts):
        t_stop = time.time()
        ctrl.signal(signal.SIGSTOP)
        p.spin_for(stop_s)
        t_cont = time.time()
        ctrl.signal(signal.SIGCONT)
        p.spin_for(run_s)
        windows.append((t_stop, t_cont))
    p.spin_for(1.5)  # the next /diagnostics, and every sample of the last burst
    # Judged on the stamps once every sample is in (the plant's clock is this machine's): the
    # tick that applied the safe torque, the first tick applying a command computed from a
    # state after SIGCONT; not when this probe, loaded, heard of them (it judged each burst
    # right after it, from arrival times, and missed recoveries it had not received yet).
    detects, recovers = [], []
    for k, (t_stop, t_cont) in enumerate(windows):
        t_next = windows[k + 1][0] if k + 1 < len(windows) else math.inf
        safe = first_of(p.states, lambda s: s[0] * 1e-9 > t_stop and s[3] == SAFE_TORQUE)
        if safe is not None and safe[0] * 1e-9 <= t_cont + 0.1:
            detects.append(safe[0] * 1e-9 - t_stop)
        sent = {x[1] for x in p.commands['smc'] if x[0] * 1e-9 > t_cont}
        back = first_of(p.states, lambda s: s[0] * 1e-9 > t_cont and s[3] != SAFE_TORQUE
                        and s[3] in sent)
        if back is not None and back[0] * 1e-9 < t_next:
            recovers.append(back[0] * 1e-9 - t_cont)
    trips = int(p.diag_value(PLANT_LOOP, 'watchdog_trips_total', 0)) - trips0
    r.detect_s = max(detects) if detects else math.nan
    r.recover_s = max(recovers) if recovers else math.nan
    r.check('watchdog rule held (no torque from a stale command)',
            not watchdog_violations(p, 'smc', t_begin, time.time()))
    r.check('every burst detected', len(detects) == bursts)
    r.check('control back after every burst', len(recovers) == bursts)
    r.check(f'>= {bursts} watchdog trips counted', trips >= bursts)
    # belt_ros.guard.LOG_PERIOD = 2 s: at most one trip and one clear line per 2 s (+ the first).
    lines = log_lines(plant, 'watchdog:')
    bound = 2 * (int((time.time() - t_begin) / 2.0) + 2)
    r.check(f'watchdog log throttled (<= {bound} lines)', len(lines) <= bound)
    r.check('controller alive', ctrl.alive())
    miss, n = missing_ticks([s[0] for s in p.states if s[4] >= t_begin])
    r.check('plant kept publishing', plant_kept_publishing(p, t_begin, time.time()))
    r.happened = (f'{len(detects)}/{bursts} bursts went to safe torque (worst '
                  f'{ms_cell(r.detect_s)}), control back after each (worst '
                  f'{ms_cell(r.recover_s)}); '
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
    p.spin_until(lambda: controlled_after(p, 'mpc', t_back + 0.5), 10.0, 'MPC control back')
    back = controlled_after(p, 'mpc', t_back + 0.5)
    r.recover_s = back[4] - t_back
    r.detect_s = math.nan
    r.happened = (f'solve p99 {solve:.0f} ms (period 10 ms), {misses} deadline misses on '
                  f'/diagnostics, {len(cmds)} commands in 4 s, {trips} watchdog trips; '
                  'horizon 20 restored control')
    r.lost = f'{max(0, 400 - len(cmds))} of ~400 command periods without a command'
    return [r]


# ---------------------------------------------------------------------------------------------
# Cases: a second plant


def case_duplicate_plant(env, overlap_s=2.5, detect_timeout_s=30.0):
    """A second belt_plant with the same name beside the first (issue item 8).

    The second plant runs at least ``overlap_s`` and until both controllers report it (at most
    ``detect_timeout_s``): DDS discovers it pair by pair, so the probe may see it seconds
    before a loaded controller process does (5.8 s at a load average of 10, 2026-12-21; a
    participant is announced again every 3 s, so 30 s is 10x that). Its leaving is judged the
    same way: until both controllers report one publisher again, at most ``detect_timeout_s``
    (a participant that left without a word is dropped at its lease, 20 s).
    """
    p = env.probe
    r = Result('a second belt_plant (same name) starts beside the first',
               'ERROR on /diagnostics of both controllers and the plant, logged; back to '
               'normal when it leaves')
    start_loop(env.procs)
    mpc = start_controller(env.procs, 'mpc')
    p.wait_commands(topics.CONTROLLERS)
    second = env.procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=none'],
                             name='belt_plant_second')
    p.spin_until(lambda: p.node.count_publishers(topics.JOINT_STATE) >= 2, 30.0,
                 'the second plant')
    t0 = time.time()

    def errors(name, a, b):
        return [d for d in p.diag_log if d[1] == name and a <= d[0] <= b and d[2] == 2
                and 'publishers on' in d[3]]

    def both_report():
        return all(errors(loop_name(n), t0, math.inf) for n in ('belt_smc', 'belt_mpc'))
    p.spin_for(overlap_s)
    deadline = time.monotonic() + detect_timeout_s - overlap_s
    while not both_report() and time.monotonic() < deadline:
        p.spin_for(0.2)
    second_alive = second.alive()  # a second plant that died early was never there to report
    second_rc = second.stop()
    t1 = time.time()

    def cleared_of(n):
        return [d for d in p.diag_log if d[1] == loop_name(n) and d[0] > t1
                and 'publishers on' not in d[3]]
    try:
        p.spin_until(lambda: all(cleared_of(n) for n in ('belt_smc', 'belt_mpc')),
                     detect_timeout_s, 'the controllers to see the second plant gone')
    except TimeoutError:
        pass  # judged below
    seen = {n: errors(loop_name(n), t0, t1 + 1.0) for n in ('belt_smc', 'belt_mpc')}
    cleared = {n: cleared_of(n) for n in ('belt_smc', 'belt_mpc')}
    for n in seen:
        r.check(f'{n}: ERROR naming the publishers', bool(seen[n]))
        r.check(f'{n}: cleared after the second plant left', bool(cleared[n]))
    r.check('logged by the controllers', bool(log_lines(mpc, 'publishers on belt/joint_state')))
    r.check('first plant alive', env.procs.procs[0].alive())
    r.check('second plant ran until stopped', second_alive)
    first = next(iter(seen['belt_mpc']), None)
    r.detect_s = first[0] - t0 if first else math.nan
    # What each controller's /diagnostics said while the second plant ran (its count of state
    # publishers, levels): a failure shows whether the controller never saw the second plant
    # (discovery) or saw it and did not say so.
    said = {n: sorted({(d[4].get('state_publishers'), d[2]) for d in p.diag_log
                       if d[1] == loop_name(n) and t0 <= d[0] <= t1 + 1.0})
            for n in ('belt_smc', 'belt_mpc')}
    r.happened = ('ERROR: "' + (first[3] if first else 'none') + '"; cleared after it left'
                  + ('' if r.ok else f'; (state_publishers, level) seen: {said} over '
                     f'{t1 - t0:.1f} s; second plant exit {second_rc}: '
                     f'{second.tail(5)}'))
    r.lost = 'n/a'
    return [r]
