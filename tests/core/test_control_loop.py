"""The controller manager's loop (belt_core.control_loop): simulate() bit for bit, swaps,
the watchdog over missed cycles, overrun accounting and the pacer."""

import math

import numpy as np
import pytest

from belt_core.control_loop import ControlLoop
from belt_core.control_loop import CycleStats
from belt_core.control_loop import Pacer
from belt_core.control_loop import SimJoint
from belt_core.control_loop import SOURCE_SAFE
from belt_core.controller import SAFE_TORQUE
from belt_core.controllers import make_controller
from belt_core.disturbance import MeasurementNoise
from belt_core.plant import PlantSim
from belt_core.scenario import PAPER_SCENARIO
from belt_core.simulate import simulate

SC = PAPER_SCENARIO.replace(duration=1.0)


def joint(sc=SC):
    return SimJoint(PlantSim(sc.plant, np.array(sc.x0), sc.plant_dt, sc.substeps,
                             sc.disturbance, sc.noise, rng=np.random.default_rng(sc.seed)))


def loop_for(sc, kinds, active, keep_hot=True, ts=None):
    ctrls = {}
    ticks = {}
    for kind, preset in kinds:
        over = {'ts': ts} if ts else {}
        ctrls[kind] = make_controller(kind, preset, sc.plant, **over)
        ticks[kind] = round(ctrls[kind].params.ts / sc.plant_dt)
    return ControlLoop(joint(sc), ctrls, ticks, active, keep_hot=keep_hot)


@pytest.mark.parametrize('kind,preset', [('mpc', 'paper'), ('smc', 'tuned')])
def test_one_controller_is_simulate_bit_for_bit(kind, preset):
    loop = loop_for(SC, [(kind, preset)], kind)
    xs = [loop.joint.state.copy()]
    us = []
    for _ in range(SC.n_ticks):
        c = loop.cycle()
        us.append(c.u)
        xs.append(loop.joint.state.copy())
    ref = simulate(SC, make_controller(kind, preset, SC.plant))
    np.testing.assert_array_equal(np.array(xs), ref.x)  # same objects, same operations
    np.testing.assert_array_equal(np.array(us), ref.u[:-1])


def test_hot_second_controller_and_noise_at_loop_rate_keep_simulate_exact():
    # Both controllers at the loop rate share every sample: one noise draw per tick, as in
    # simulate() with the same controller at ts = plant_dt.
    sc = SC.replace(noise=MeasurementNoise(alpha_std=1e-3, alpha_dot_std=1e-2), seed=3)
    loop = loop_for(sc, [('smc', 'tuned'), ('mpc', 'paper')], 'smc', ts=sc.plant_dt)
    for _ in range(sc.n_ticks):
        loop.cycle()
    ref = simulate(sc, make_controller('smc', 'tuned', sc.plant, ts=sc.plant_dt))
    np.testing.assert_array_equal(loop.joint.state, ref.x[-1])


def test_swap_between_hot_controllers_is_bumpless_and_the_new_one_steers():
    loop = loop_for(SC, [('mpc', 'recommended'), ('smc', 'tuned')], 'mpc')
    for _ in range(305):
        before = loop.cycle().u
    loop.set_active('smc')
    after = loop.cycle()
    # At the swap the SMC's command of the same sample instant is applied: both laws steer
    # the same state to zero, so the step is far below the 10 N*m span (README: 0.47 N*m).
    assert after.source == 'smc' and abs(after.u - before) < 1.0
    assert loop.swaps == 1
    for _ in range(1500):
        c = loop.cycle()
        assert c.source == 'smc'
    assert abs(loop.joint.state[0]) < 0.02  # settled under the SMC (in ~0.9 s from rest)


def test_cold_controller_is_reset_to_the_applied_torque_at_the_swap():
    loop = loop_for(SC, [('mpc', 'recommended'), ('smc', 'tuned')], 'smc', keep_hot=False)
    for _ in range(203):
        c = loop.cycle()
        assert 'mpc' not in c.results  # not hot: the MPC never computed while inactive
    held = loop.held.u
    loop.set_active('mpc')
    c = loop.cycle()  # tick 203: not an MPC instant (every 10 ticks): the old command holds
    assert c.u == held and 'mpc' not in c.results
    for _ in range(7):
        c = loop.cycle()
    assert 'mpc' in c.results  # tick 210: the MPC's first step, from the applied torque
    # Its delta-u counts from the SMC's torque (reset(u_applied)): a small du, no jump.
    assert abs(c.results['mpc'].du) <= loop.controllers['mpc'].params.du_max + 1e-9


def test_missed_cycles_hold_the_command_then_the_watchdog_applies_the_safe_torque():
    loop = loop_for(SC, [('smc', 'tuned')], 'smc')
    loop.command_timeout = 0.012  # s, above the SMC's 10 ms period
    for _ in range(11):  # ticks 0..10; the SMC (every 10 ticks) last computed at tick 10
        loop.cycle()
    held = loop.held.u
    assert held != SAFE_TORQUE
    applied = []
    for _ in range(19):  # ticks 11..29 missed (the SMC instant 20 among them)
        loop.cycle(compute=False)
        applied.append(loop.joint.u)
    # Ages 1..12 ms are within the 12 ms timeout: held. From 13 ms on: safe torque, one trip.
    assert applied[:12] == [held] * 12 and applied[12:] == [SAFE_TORQUE] * 7
    assert loop.watchdog.tripped and loop.watchdog.trips == 1 and loop.source == SOURCE_SAFE
    loop.cycle()  # tick 30 is an SMC instant: control is back
    assert not loop.watchdog.tripped and loop.source == 'smc'


def test_a_control_instant_in_skipped_ticks_is_served_by_the_first_cycle_that_runs():
    # SMC every 10 ticks. Ticks 15..24 skipped: the instant 20 among them. The first cycle
    # that runs (25) computes for period 2 from its own sample, once; 26..29 do not; 30 does.
    loop = loop_for(SC, [('smc', 'tuned')], 'smc')
    computed = []
    for _ in range(15):  # ticks 0..14
        c = loop.cycle()
        computed += [c.tick] if 'smc' in c.results else []
    loop.skip(10)  # ticks 15..24
    for _ in range(11):  # ticks 25..35
        c = loop.cycle()
        if 'smc' in c.results:
            computed.append(c.tick)
            assert loop.held.stamp == c.t  # the command carries the sample it came from
    assert computed == [0, 10, 25, 30]
    # A run of such skips, each holding an instant, ages the held command by at most the
    # skip, not by a period per skip: five in a row keep it under 10 ms + the skip here.
    loop.command_timeout = 0.017  # s: a 10 ms period + a 6-tick skip + 1 ms
    for _ in range(5):
        while loop.tick % 10 != 8:
            loop.cycle()
        loop.skip(6)  # ticks 8..13 of each period: the instant 10 inside
    assert loop.watchdog.trips == 0


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now

    def sleep(self, s):
        self.now += s


def test_grid_floor_is_the_latest_grid_instant_not_after_now():
    from belt_core.control_loop import grid_floor
    period = 1_000_000
    for on_grid in (0, 685_168, 10**18 + 3, -2_500_001):
        for now in (on_grid, on_grid + 1, on_grid + period - 1, on_grid + period,
                    on_grid - 1, on_grid - 7 * period - 5, on_grid + 123 * period + 999_999):
            g = grid_floor(now, on_grid, period)
            # independent truth: the grid instants near now, listed
            near = [on_grid + k * period for k in range((now - on_grid) // period - 2,
                                                        (now - on_grid) // period + 3)]
            assert g == max(x for x in near if x <= now)
            assert g <= now < g + period and (g - on_grid) % period == 0


def test_pacer_hits_absolute_deadlines_and_stats_count_overruns():
    clock = FakeClock()
    pacer = Pacer(0.001, spin=0.0, clock=clock, sleep=clock.sleep)
    stats = CycleStats(0.001)
    pacer.begin()
    works = [0.0002, 0.0002, 0.0035, 0.0002, 0.0016, 0.0002]  # s; two slow cycles
    k = 0
    for work in works:
        late = pacer.wait(k)
        clock.now += work  # the cycle's work (a slow controller at cycles 2 and 4)
        stats.add(k, late, work)
        k += 1
        due = pacer.due()
        if due >= k:  # deadlines already passed: those cycles are skipped
            stats.add_skipped(due - k)
            k = due
    # Cycle 2 ends at 5.5 ms, 2.5 ms past its period: 3 and 4 are skipped, 5 starts 0.5 ms
    # late; cycle 6 (1.6 ms) overruns by 0.6 ms, so 7 starts 0.6 ms late but is no overrun.
    assert stats.overruns_total == 2
    assert stats.overrun_worst == pytest.approx(0.0025)  # float sums of ms: 1e-6 relative
    assert stats.overrun_last == pytest.approx(0.0006) and stats.overrun_last_tick == 6
    assert stats.skipped_total == 2
    assert stats.late_worst == pytest.approx(0.0006)
    assert stats.take()['cycles'] == 6


def test_sections_report_the_mean_per_cycle_of_each_section_and_start_a_new_window():
    from belt_core.control_loop import Sections
    sec = Sections(('a', 'b'))
    for ns in (1000, 3000):  # two cycles: a takes 1 us then 3 us, b 5 us each time
        sec.add('a', ns)
        sec.add('b', 5000)
        sec.cycle()
    assert sec.report() == {'section_a_us': 2.0, 'section_b_us': 5.0, 'section_cycles': 2}
    means, n = sec.take()  # the window started again: no cycles, NaN means
    assert n == 0 and all(math.isnan(v) for v in means.values())


def test_the_loop_times_read_each_compute_and_write_without_changing_the_run():
    from belt_core.control_loop import Sections
    kinds = [('mpc', 'paper'), ('smc', 'tuned')]
    loops = [loop_for(SC, kinds, 'mpc') for _ in range(2)]
    sec = Sections(loops[1].section_names())
    loops[1].sections = sec
    for _ in range(30):
        a, b = (lp.cycle() for lp in loops)
        sec.cycle()
        assert a.u == b.u  # timing is bookkeeping only: bit-for-bit the same torques
    means, n = sec.take()
    assert n == 30
    assert set(means) == {'read', 'compute_mpc', 'compute_smc', 'write'}
    assert all(math.isfinite(v) and v >= 0.0 for v in means.values())
    assert means['compute_mpc'] > 0.0  # an OSQP/DAQP solve takes CPU time (ns clock)


def test_the_one_watchdog_trips_once_per_stale_stretch_and_says_why():
    from belt_core.control_loop import Watchdog
    wd = Watchdog(0.05)
    assert not wd.fresh(0, None, None) and wd.just_tripped == 'no command yet'
    assert not wd.fresh(1, None, None) and wd.just_tripped is None  # the same stretch
    assert wd.fresh(2, 1.0, 0.0) and wd.just_cleared and not wd.tripped
    assert wd.fresh(3, 1.0, 0.05) and not wd.just_cleared  # exactly the timeout: still fresh
    assert not wd.fresh(4, 1.0, 0.0501) and wd.just_tripped == 'command 0.050 s old'
    assert wd.fresh(5, -1.0, 0.01)
    assert not wd.fresh(6, 1.0, -0.001) and wd.just_tripped == 'command stamped in the future'
    assert wd.fresh(7, 1.0, 0.0)
    assert not wd.fresh(8, math.nan, 0.0) and wd.just_tripped == 'non-finite command'
    assert wd.trips == 4
    assert [k for k, _ in wd.trip_log] == [0, 4, 6, 8]


def test_the_watchdog_trips_drain_into_one_value_that_parses_back():
    """The one 'stamp_ns:why;...' format both belt_plant and belt_control publish: drained by
    ``take_trips`` (keys turned into stamps by the caller's clock), read by ``parse_trips``."""
    from belt_core.control_loop import parse_trips
    from belt_core.control_loop import Watchdog
    wd = Watchdog(0.05)
    wd.fresh(5, None, None)
    wd.fresh(6, 1.0, 0.0)
    wd.fresh(9, 1.0, 0.06)
    assert wd.take_trips() == '5:no command yet;9:command 0.060 s old'
    assert not wd.trip_log and wd.take_trips() == ''  # drained
    wd.fresh(10, 1.0, 0.0)
    wd.fresh(12, math.inf, 0.0)  # keyed by tick, stamped by the caller's clock
    assert parse_trips(wd.take_trips(lambda tick: 1000 + tick)) == [
        (1012, 'non-finite command')]
    assert parse_trips('5:no command yet;9:command 0.060 s old') == [
        (5, 'no command yet'), (9, 'command 0.060 s old')]
    assert parse_trips('x:y;;7:ok') == [(7, 'ok')]  # malformed items are skipped
