"""belt_control's loop process (belt_core.loop_process): the ring's hand-off never waits and
counts what it drops, lockstep through a real child process equals simulate() bit for bit, the
child imports no rclpy, the mailbox swaps / resets / rebuilds, and the child's exits are quiet.

Real child processes (``python -m belt_core.loop_process``) with bounded waits; no ROS."""

from dataclasses import dataclass
import os
import signal
import time

import numpy as np
import pytest

from belt_core import controllers
from belt_core import loop_process as lp
from belt_core import stalls
from belt_core.controller import ControlResult
from belt_core.controller import SAFE_TORQUE
from belt_core.controller import SOURCE_QP
from belt_core.controller import STATUS_SOLVED
from belt_core.controllers import make_controller
from belt_core.scenario import PAPER_SCENARIO
from belt_core.simulate import simulate

SC = PAPER_SCENARIO.replace(duration=0.5)
WAIT = 20.0  # s, bound on any wait for the child (a start takes 0.3-1.5 s on 2 busy cores)


def spec_for(sc=SC, kinds=(('smc', 'tuned'),), active='smc', **kw):
    recipes = {k: controllers.Recipe(k, p, sc.plant, {}) for k, p in kinds}
    ticks = {k: round(make_controller(k, p, sc.plant).params.ts / sc.plant_dt)
             for k, p in kinds}
    base = dict(plant=sc.plant, x0=tuple(sc.x0), dt=sc.plant_dt, substeps=sc.substeps,
                disturbance=sc.disturbance, noise=sc.noise, noise_seed=sc.seed,
                recipes=recipes, control_ticks=ticks, active=active, priority=0,
                lock_memory=False, snapshot_period=0.05)
    base.update(kw)
    return lp.LoopSpec(**base)


def wait_for(pred, timeout=WAIT, step=0.01):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return False


def records(host, n, timeout=WAIT):
    out = []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        r = host.read(0.1)
        if r is not None:
            out.append(r)
    return out


@pytest.fixture
def hosts():
    started = []
    yield started
    for h in started:
        h.stop()


def start(hosts, spec, process=True):
    msgs, snaps = [], []
    h = lp.LoopHost(spec, process=process, on_message=msgs.append, on_snapshot=snaps.append)
    h.msgs, h.snaps = msgs, snaps  # every snapshot: windowed values are per snapshot
    h.start()
    hosts.append(h)
    return h


# -- the ring ------------------------------------------------------------------------------

def result(u, msg=''):
    return ControlResult(u=u, du=0.5, status=STATUS_SOLVED, source=SOURCE_QP,
                         solve_time=1e-4, iterations=3, cost=2.5, slack=0.0, message=msg)


def test_ring_round_trip_keeps_every_field_and_cuts_long_messages_at_a_character():
    ring = lp.Ring(('mpc', 'smc'), slots=4)
    long = 'é' * 100  # 200 bytes of UTF-8: cut to at most 120, never inside a character
    assert ring.write(lp.REC_CYCLE, 7, 123456789, 0.007, np.array([0.1, -0.2]), 1.5, -2.0,
                      'mpc', {'mpc': result(-2.0, long)})
    rec = ring.read()
    assert (rec.kind, rec.tick, rec.stamp_ns, rec.t) == (lp.REC_CYCLE, 7, 123456789, 0.007)
    assert (rec.alpha, rec.alpha_dot, rec.u_prev, rec.u, rec.source) == (0.1, -0.2, 1.5, -2.0,
                                                                         'mpc')
    assert set(rec.results) == {'mpc'}
    r = rec.results['mpc']
    assert (r.u, r.du, r.status, r.source, r.solve_time, r.iterations, r.cost, r.slack) == \
        (-2.0, 0.5, STATUS_SOLVED, SOURCE_QP, 1e-4, 3, 2.5, 0.0)
    assert r.ok and r.message == 'é' * 60
    assert ring.read() is None  # nothing more, and no wait


def test_full_ring_drops_and_counts_without_waiting_and_recovers_in_order():
    ring = lp.Ring(('smc',), slots=8)
    y = np.zeros(2)
    ok = [ring.write(lp.REC_CYCLE, k, k, k * 1e-3, y, 0.0, float(k), 'smc', {})
          for k in range(20)]
    assert ok == [True] * 8 + [False] * 12  # a stalled reader costs the writer nothing
    assert ring.dropped == 12
    assert [ring.read().tick for _ in range(8)] == list(range(8))
    assert ring.read() is None
    assert ring.write(lp.REC_CYCLE, 20, 20, 0.02, y, 0.0, 20.0, 'smc', {})
    assert ring.read().tick == 20


# -- the loop in a child process ----------------------------------------------------------

@pytest.mark.parametrize('process', [True, False], ids=['process', 'thread'])
def test_lockstep_through_the_loop_process_is_simulate_bit_for_bit(hosts, process):
    h = start(hosts, spec_for(lockstep=True, lockstep_duration=SC.duration), process)
    h.send('start')
    recs = records(h, SC.n_ticks + 1)
    cyc = [r for r in recs if r.kind == lp.REC_CYCLE]
    assert len(cyc) == SC.n_ticks
    ref = simulate(SC, make_controller('smc', 'tuned', SC.plant))
    # Each cycle's record: the sample (noise-free scenario: the state) and the torque written.
    np.testing.assert_array_equal([[r.alpha, r.alpha_dot] for r in cyc], ref.x[:-1])
    np.testing.assert_array_equal([r.u for r in cyc], ref.u[:-1])
    np.testing.assert_array_equal([r.stamp_ns for r in cyc],
                                  [k * round(SC.plant_dt * 1e9) for k in range(SC.n_ticks)])
    final = recs[-1]  # then the final state, again and again (lockstep_duration reached)
    assert final.kind == lp.REC_FINAL
    np.testing.assert_array_equal([final.alpha, final.alpha_dot], ref.x[-1])
    assert wait_for(lambda: h.snapshot is not None and h.snapshot['cycles_total'] == SC.n_ticks)
    assert h.snapshot['handoff_dropped_total'] == 0  # lockstep waits instead of dropping
    if process:
        assert h.snapshot['loop_pid'] != os.getpid()
        assert h.snapshot['loop_rclpy_loaded'] is False


def test_stalled_reader_costs_the_real_time_loop_nothing_and_drops_are_counted(hosts):
    slots = 16
    h = start(hosts, spec_for(slots=slots))
    # Nobody reads: the loop runs on far past the ring's capacity, dropping each record.
    assert wait_for(lambda: h.snapshot is not None and h.snapshot['cycles_total'] > 10 * slots)
    snap = h.snapshot
    assert snap['handoff_dropped_total'] >= snap['cycles_total'] - slots - 1
    assert h.alive()
    # The records that fitted are the first ones, in order (a late cycle's skipped ticks have
    # none); new ones flow once read again.
    first = [r.tick for r in records(h, slots)]
    assert len(first) == slots and first[0] == 0 and first == sorted(set(first))
    later = records(h, 3)
    assert len(later) == 3 and later[0].tick > first[-1] + 10 * slots - slots


def test_mailbox_swaps_resets_and_rebuilds_and_a_bad_recipe_keeps_the_old_controller(hosts):
    h = start(hosts, spec_for(kinds=(('smc', 'tuned'), ('mpc', 'paper')), active='smc'))
    assert wait_for(lambda: h.snapshot is not None)
    h.send('active', 'mpc')
    assert wait_for(lambda: h.snapshot['active_controller'] == 'mpc'
                    and h.snapshot['applied_source'] == 'mpc')
    assert h.snapshot['swaps_total'] == 1
    h.send('reset', (0.5, 0.0))
    assert wait_for(lambda: h.snapshot['resets_total'] == 1)
    bad = controllers.Recipe('mpc', 'paper', SC.plant, {'horizon': -3})
    h.send('controller', 'mpc', bad)
    assert wait_for(lambda: any('rebuild failed' in m[2] for m in h.msgs if m[0] == 'log'))
    ok = controllers.Recipe('mpc', 'paper', SC.plant, {'horizon': 8})
    h.send('controller', 'mpc', ok)
    # Records keep coming from the running loop, the active controller's results in them.
    while h.read() is not None:
        pass
    recs = records(h, 50)
    assert len(recs) == 50 and any('mpc' in r.results for r in recs)
    assert h.alive()


def test_rebuilds_from_recorded_recipes_solve_nothing_in_the_child(hosts):
    """A rebuild's Riccati solve holds the child's lock, the loop's (2-3 ms for wrist_belt): a
    recipe recorded on this side carries it; one without its solutions solves there."""
    plant = SC.plant

    def recipe(r_du, recorded=True):
        r = controllers.Recipe('mpc', 'paper', plant, {'r_du': r_du, 'terminal': 'riccati'})
        return r.build_recorded()[0] if recorded else r
    spec = spec_for(kinds=(('mpc', 'paper'),), active='mpc')
    spec.recipes = {'mpc': recipe(0.05)}
    assert spec.recipes['mpc'].solved  # the terminal weight is a Riccati solution
    h = start(hosts, spec)
    assert wait_for(lambda: h.snapshot is not None)
    assert h.snapshot['memo_solves_total'] == 0  # the start-up build learned its solution
    for r_du in (0.1, 0.2, 0.1, 0.3):
        h.send('controller', 'mpc', recipe(r_du))
    assert wait_for(lambda: h.snapshot['rebuilds_total'] == 4)
    assert h.snapshot['memo_solves_total'] == 0
    h.send('controller', 'mpc', recipe(0.4, recorded=False))
    assert wait_for(lambda: h.snapshot['rebuilds_total'] == 5)
    assert h.snapshot['memo_solves_total'] == 1
    assert h.alive()


def test_child_ignores_sigint_stops_quietly_on_sigterm_and_when_its_parent_goes(hosts):
    h = start(hosts, spec_for())
    assert wait_for(lambda: h.snapshot is not None)
    pid = h.child.pid
    os.kill(pid, signal.SIGINT)  # a Ctrl-C reaches the whole group; the ROS side stops it
    time.sleep(0.3)
    assert h.alive()
    os.kill(pid, signal.SIGTERM)
    assert h.child.wait(WAIT) == 0
    h2 = start(hosts, spec_for())
    assert wait_for(lambda: h2.snapshot is not None)
    h2.conn.close()  # the parent's end of the pipe closes: as if the parent died
    assert h2.child.wait(WAIT) == 0


def test_a_loop_that_cannot_start_says_why_and_exits_1(hosts):
    h = start(hosts, spec_for(x0=(float('nan'),)))  # a state of the wrong shape
    assert wait_for(lambda: h.failed is not None)
    assert h.child.wait(WAIT) == 1
    assert any(m[0] == 'log' and 'cannot start' in m[2] for m in h.msgs)


# -- an injected slow controller (thread mode: the recipe need not be importable by a child) --

class Slow:
    """A controller that blocks ``delay`` s in every step (an injected overrun)."""

    def __init__(self, inner, delay, busy=False):
        self.inner, self.delay, self.busy = inner, delay, busy
        self.name, self.params = inner.name, inner.params

    def reset(self, u_applied=0.0):
        self.inner.reset(u_applied)

    def compute(self, t, x, u_prev, ref):
        if self.busy:  # on its CPU all along
            end = time.thread_time() + self.delay
            while time.thread_time() < end:
                pass
        else:
            time.sleep(self.delay)
        return self.inner.compute(t, x, u_prev, ref)


@dataclass(frozen=True)
class SlowRecipe:
    inner: controllers.Recipe
    delay: float
    busy: bool = False

    def build(self):
        return Slow(self.inner.build(), self.delay, self.busy)


def run_slow(hosts, delay, seconds=1.5, busy=False):
    spec = spec_for(kinds=(('smc', 'paper'),), snapshot_period=0.1)
    spec.recipes = {'smc': SlowRecipe(spec.recipes['smc'], delay, busy)}
    h = start(hosts, spec, process=False)
    recs = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r = h.read(0.1)
        if r is not None:
            recs.append(r)
    h.stop()
    return h.snapshot, recs


def test_slow_controller_is_counted_as_overruns_and_its_ticks_skipped(hosts):
    # 3 ms per SMC step (every 10th tick of a 1 ms loop): each SMC step overruns by >= 2 ms and
    # the ticks it blocked are skipped; 1.5 s hold ~150 SMC steps, 50 is a 3x margin. The most
    # recent overrun need not be an SMC step (on a loaded machine any cycle may run late), so
    # only its bookkeeping is checked (its exact value: tests/core/test_control_loop.py).
    snap, recs = run_slow(hosts, 0.003)
    assert snap['overruns_total'] >= 50, snap['overruns_total']
    assert snap['overrun_worst_ms'] >= 2.0, snap['overrun_worst_ms']
    assert 0.0 < snap['overrun_last_ms'] <= snap['overrun_worst_ms']
    assert snap['overrun_last_tick'] > 0
    assert snap['skipped_ticks_total'] >= 2 * 50
    ticks = [r.tick for r in recs]
    assert ticks == sorted(set(ticks))  # skipped ticks have no record, the rest in order
    assert len(ticks) < ticks[-1] + 1


def test_controller_blocking_past_the_timeout_trips_the_watchdog_to_the_safe_torque(hosts):
    # 80 ms per SMC step against the 50 ms command timeout: during the 80 ticks each blocked
    # step skips, the held command grows older than the timeout and the joint gets the safe
    # torque (skipped ticks are not recorded); the first cycle that runs serves the period it
    # falls in (control_loop: an instant in skipped ticks), so the recorded cycles are the
    # SMC's, each from its own sample.
    snap, recs = run_slow(hosts, 0.08)
    assert snap['watchdog_trips_total'] >= 2
    assert snap['skipped_ticks_total'] >= 50
    # The trip log is drained by each snapshot (every 0.1 s here): the trips are those of all
    # of them (the last one alone held none on a loaded machine).
    trips = [t for s in hosts[-1].snaps for t in s['watchdog_recent_trips'].split(';') if t]
    assert trips and all('old' in t for t in trips), trips  # "command 0.0xx s old"
    assert recs and all(r.source in ('smc', 'safe') for r in recs)
    assert all(r.u == SAFE_TORQUE for r in recs if r.source == 'safe')


def _stalls(h):
    """Every stall the loop logged, over all snapshots (each drains the log)."""
    return [x for snap in h.snaps for x in stalls.parse(snap['loop_recent_stalls'])]


def test_stalls_say_what_the_loop_was_doing(hosts):
    # An 80 ms step asleep (a blocking call) and a 40 ms step on the CPU: each is a stall of
    # the loop (over 10 ms), told apart by the thread's own CPU time.
    run_slow(hosts, 0.08)
    asleep = _stalls(hosts[-1])
    assert asleep and hosts[-1].snapshot['loop_stalls_total'] >= len(asleep)
    assert all(x[1] >= 80.0 for x in asleep), asleep
    assert {x[5] for x in asleep} <= {'neither', 'stolen'}, asleep  # never on its CPU
    run_slow(hosts, 0.04, busy=True)
    burnt = _stalls(hosts[-1])
    assert burnt and all(x[1] >= 40.0 for x in burnt), burnt
    # On its CPU for the whole step, less what a loaded machine took from it meanwhile.
    assert sum(x[5] == 'on CPU' for x in burnt) >= len(burnt) // 2, burnt


def test_a_stopped_loop_process_logs_one_stall_of_the_stop(hosts):
    # SIGSTOP of the loop's process for 0.3 s (the soak's injected fault): one stall of at
    # least 300 ms, in which the loop neither ran nor waited to run.
    h = start(hosts, spec_for())
    assert wait_for(lambda: h.snapshot is not None and h.snapshot['cycles_total'] > 200)
    pid = h.snapshot['loop_pid']
    assert pid != os.getpid()
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.3)
    finally:
        os.kill(pid, signal.SIGCONT)
    assert wait_for(lambda: any(x[1] >= 300.0 for x in _stalls(h)))
    (x,) = [x for x in _stalls(h) if x[1] >= 300.0]
    assert x[2] < 0.5 * x[1] and x[3] < 0.5 * x[1], x  # neither on its CPU nor waiting
    assert x[5] in ('neither', 'stolen'), x
