"""Tier 3: belt_plant, belt_mpc and belt_smc as separate processes on real DDS.

Every test runs in its own ROS domain (fixtures in tests/conftest.py); a probe node in the test
process listens to the graph and calls the real parameter/reset services. Assertions are about
behaviour with generous margins (the machine is shared); exact trajectories are checked only in
lockstep, against ``belt_core.simulate``.
"""

import math
import signal
import time

from belt_verify.probe import PLANT_LOOP
from belt_verify.probe import Probe
from belt_core import topics
from belt_core.controllers import make_controller
from belt_core.scenario import PAPER_SCENARIO
from belt_core.simulate import simulate
from belt_plant_node.plant_node import MAX_CATCH_UP
import harness
import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

PLANT_DT = 1e-3  # s, the plant's tick in these tests (1 kHz, the default)

U_MAX = 5.0  # N*m, paper set
SAFE_TORQUE = 0.0  # N*m, belt_core.controller.SAFE_TORQUE


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context, name='belt_test_probe')
    yield p
    p.close()


def start_loop(procs, plant_args=(), smc=True, mpc=True):
    """Plant plus controllers (the fast-converging presets), as ros2 run would start them."""
    started = {'plant': procs.start(['belt_plant', '--ros-args', *plant_args])}
    if smc:
        started['smc'] = procs.start(['belt_smc', '--ros-args', '-p', 'preset:=tuned'])
    if mpc:
        started['mpc'] = procs.start(['belt_mpc', '--ros-args', '-p', 'preset:=recommended'])
    return started


def wait_commands(probe, controllers, timeout=30.0):
    """Until the probe has new commands from each controller and the plant has heard them."""
    start = {c: len(probe.commands[c]) for c in controllers}
    probe.spin_until(lambda: all(len(probe.commands[c]) > start[c] + 5 for c in controllers),
                     timeout, f'commands from {controllers}')
    probe.wait_plant_heard(controllers, timeout)


def states_since(probe, wall):
    return [s for s in probe.states if s[4] >= wall]


@pytest.mark.quarantine(reason='2026-12-21: the watchdog case is fixed (safe ticks its trip log '
                        "explains are left out); then, beside other sessions' runs (load "
                        "average 5-10), 1 of 8 runs received one state stamped off the plant's "
                        '1 ms grid between two on it (a foreign plant on the domain? other runs '
                        'did not lock their domains then); find it, then lift')
def test_state_rate_commands_and_convergence_for_each_controller(procs, probe):
    # Diagnostics every 0.2 s: the watchdog's trip log explains a safe-torque tick (a command a
    # loaded machine delivered late: seen in a py312 CI run of 2026-12-20, quarantined until
    # 2026-12-21), which is the watchdog's behaviour; every other applied torque must be one
    # the controller sent.
    start_loop(procs, plant_args=['-p', 'diagnostics_period:=0.2'])
    probe.spin_until(lambda: len(probe.states) > 100, 30.0, 'joint states')
    wait_commands(probe, topics.CONTROLLERS)

    # The states are stamped one 1 ms tick apart (most of them: the depth-1 probe may miss
    # some, a plant that fell behind resyncs to wall time) and their stamps only increase; how
    # many arrive per second is timing (printed; tools/bench measures it).
    n0, t0 = len(probe.states), time.monotonic()
    probe.spin_for(2.0)
    rate = (len(probe.states) - n0) / (time.monotonic() - t0)
    print(f'state rate {rate:.0f} Hz at the probe, configured 1000 Hz')
    stamps = np.array([s[0] for s in probe.states[n0:]])
    assert stamps.size > 10 and np.all(np.diff(stamps) > 0), 'state stamps must increase'
    assert np.median(np.diff(stamps)) == 1_000_000, 'most states one tick apart'

    for controller in topics.CONTROLLERS:
        assert all(r.successful for r in probe.set_params(topics.PLANT_NODE,
                                                          active_controller=controller))
        t_reset = probe.reset_plant()
        probe.spin_for(3.0)
        window = states_since(probe, t_reset + 2.5)
        assert window, 'no states after the reset'
        alpha = np.array([s[1] for s in window])
        assert np.max(np.abs(alpha)) < 0.03, (
            f'{controller}: |alpha| = {np.max(np.abs(alpha)):.4f} rad 2.5 s after the reset')
        probe.spin_for(0.6)  # the trip log of the window (diagnostics every 0.2 s)
        trips = _watchdog_trip_stamps(probe)
        efforts = {s[3] for s in window if not (
            s[3] == SAFE_TORQUE and any(0 <= s[0] - t <= 0.1e9 for t in trips))}
        cmds = {c[1] for c in probe.commands[controller][-400:]}
        assert efforts <= cmds, (f'{controller}: applied torques that {controller} never '
                                 f'sent: {sorted(efforts - cmds)[:5]}; trips {len(trips)}')


def _newest_age(probe, controller):
    """s from the newest command of ``controller`` to the newest state (nan if none)."""
    if not probe.commands[controller] or not probe.states:
        return math.nan
    return (probe.states[-1][0] - probe.commands[controller][-1][0]) * 1e-9


def _watchdog_trip_stamps(probe):
    """Stamps (ns) of every watchdog trip the plant logged in /diagnostics so far."""
    from belt_core.control_loop import parse_trips
    return [stamp for _, name, _, _, values, _ in probe.diag_log if name == PLANT_LOOP
            for stamp, _ in parse_trips(values.get('watchdog_recent_trips', ''))]


def test_swap_is_next_tick_and_bounded(procs, probe):
    # Diagnostics every 0.2 s: the watchdog's trip log explains any safe-torque tick (a command
    # that a loaded machine delivered late), which is the watchdog's behaviour, not the swap's.
    start_loop(procs, plant_args=['-p', 'diagnostics_period:=0.2'])
    wait_commands(probe, topics.CONTROLLERS)
    swaps = []
    for old, new in (('mpc', 'smc'), ('smc', 'mpc'), ('mpc', 'smc'), ('smc', 'mpc')):
        assert all(r.successful for r in probe.set_params(topics.PLANT_NODE,
                                                          active_controller=old))
        t_reset = probe.reset_plant()
        probe.spin_for(0.3)  # mid-transient: the two laws ask for different torques
        t_req = time.time()
        res = probe.set_params(topics.PLANT_NODE, active_controller=new)
        t_resp = time.time()
        assert res[0].successful, (
            f'{old}->{new} refused: {res[0].reason}; the probe saw {len(probe.commands[new])} '
            f'commands of {new}, the newest stamped {_newest_age(probe, new):.3f} s before the '
            f"newest state; the plant's last diagnostics: "
            f'{probe.diag.get(PLANT_LOOP, (None, "", {}))[2]}')
        probe.spin_for(0.3)
        swaps.append((old, new, t_reset, t_req, t_resp))
    probe.spin_for(0.6)  # the trip log of the last swap's window
    trips = _watchdog_trip_stamps(probe)
    jumps = []
    for old, new, t_reset, t_req, t_resp in swaps:
        # Only commands computed since this swap's reset: the rest state's exact 0.0 from the
        # start-up would otherwise be indistinguishable from the safe torque.
        new_cmds = {c[1] for c in probe.commands[new] if c[0] * 1e-9 >= t_reset}
        old_cmds = {c[1] for c in probe.commands[old] if c[0] * 1e-9 >= t_reset}
        window = [s for s in probe.states if t_reset <= s[0] * 1e-9 < t_resp + 0.3]
        tripped = {s[0] for s in window if s[3] == SAFE_TORQUE
                   and any(0 <= s[0] - t <= 0.1e9 for t in trips)}
        after = [s for s in window if s[0] * 1e-9 >= t_resp + 0.002 and s[0] not in tripped]
        # A plant that fell behind steps the missed ticks at once, up to MAX_CATCH_UP of them
        # (then it resyncs its stamps to now): a state stamped before the request may have been
        # stepped after the swap, with the new torque (a CI run of 2026-12-21). So "before" is
        # what was stamped earlier than the oldest tick a catch-up at the request could step.
        t_before = t_req - (MAX_CATCH_UP + 1) * PLANT_DT
        before = [s for s in window if s[0] * 1e-9 < t_before and s[0] not in tripped]
        assert after and before
        # The probe is one more subscriber of writers that keep their newest sample only: on a
        # loaded machine it misses commands the plant applied (one SMC command, with the two
        # platforms' suites side by side). So a state's torque is judged when the probe has
        # it among either controller's commands; unknown ones are counted, and most must be
        # known. Next tick after the parameter service answered: the new controller's torque.
        known_after = [s for s in after[:50] if s[3] in new_cmds or s[3] in old_cmds]
        stray = [s for s in known_after if s[3] not in new_cmds]
        assert not stray, (f'{old}->{new}: applied torques {[s[3] for s in stray[:5]]} right '
                           f'after the swap are not from {new} and no watchdog trip explains '
                           'them')
        assert len(known_after) >= len(after[:50]) // 2, (
            f'{old}->{new}: the probe knows {len(known_after)} of the {len(after[:50])} torques '
            'applied after the swap')
        # Before it: the old controller's, the newest known torque (of the last 20 ticks).
        known_before = [s for s in before[-20:] if s[3] in old_cmds or s[3] in new_cmds]
        assert known_before and known_before[-1][3] in old_cmds, (
            f'{old}->{new}: {known_before[-1][3] if known_before else None!r} N*m applied '
            f'{t_req - before[-1][0] * 1e-9:.3f} s before the request is not a command of {old} '
            f'since the reset ({len(known_before)} of the last 20 torques known)')
        # The torque jump at the swap: the old controller's last applied torque against the new
        # one's first (ticks the watchdog explains are skipped).
        seq = [s for s in window if s[0] * 1e-9 >= t_before and s[0] not in tripped]
        k = next((i for i, s in enumerate(seq) if i > 0 and s[3] in new_cmds
                  and s[3] not in old_cmds), None)
        if k is None:  # both sent the same torques (e.g. both saturated): no jump at all
            jumps.append(0.0)
            continue
        j = next((i for i in range(k - 1, -1, -1) if seq[i][3] in old_cmds), None)
        assert j is not None, f'{old}->{new}: no torque of {old} applied before the swap'
        jumps.append(abs(seq[k][3] - seq[j][3]))
        # The plant kept ticking across the swap: its stamps only increased (how far apart two
        # received states are is timing: a stall of the machine).
        span = [s[0] for s in probe.states if seq[j][0] <= s[0] <= seq[k][0]]
        assert all(b > a for a, b in zip(span, span[1:])), f'{old}->{new}: stamps went back'
    print(f'swap torque jumps (N*m): {[round(j, 4) for j in jumps]}; '
          f'{len(trips)} watchdog trips in the run')
    assert max(jumps) < U_MAX, f'torque jump at swap {max(jumps):.3f} N*m'


def test_killing_active_controller_goes_safe_then_recovers(procs, probe):
    started = start_loop(procs, plant_args=['-p', 'active_controller:=smc',
                                            '-p', 'command_timeout:=0.05'], mpc=False)
    wait_commands(probe, ['smc'])
    probe.reset_plant()
    probe.spin_for(0.2)
    assert probe.states[-1][3] != 0.0
    t_kill = time.time()
    started['smc'].signal(signal.SIGKILL)
    probe.spin_until(lambda: any(s[3] == 0.0 and s[4] > t_kill for s in probe.states), 5.0,
                     'safe torque after the kill')
    first_safe = next(s for s in probe.states if s[4] > t_kill and s[3] == 0.0)
    delay = first_safe[0] * 1e-9 - t_kill
    print(f'kill -> safe torque after {delay * 1e3:.1f} ms (timeout 50 ms)')
    # The rule, not the time: the first safe state is stamped more than command_timeout after
    # the newest SMC command (by stamp) that reached the plant. The probe may have received one
    # more command than the plant did (SIGKILL between the deliveries to the two readers: a CI
    # run of 2026-12-21 saw 42 ms), so against the probe's newest the bound is command_timeout
    # less one control period of the SMC (100 Hz).
    last_cmd = max(c[0] for c in probe.commands['smc'] if c[0] <= first_safe[0])
    assert first_safe[0] - last_cmd > 0.05e9 - 0.01e9, 'safe torque before the command went stale'
    probe.spin_until(lambda: probe.diag.get('belt_plant: loop', (None, '', {}))[2].get(
        'watchdog_tripped') == 'True', 5.0, 'watchdog on /diagnostics')
    assert 'watchdog' in probe.diag['belt_plant: loop'][1]

    t_restart = time.time()
    procs.start(['belt_smc', '--ros-args', '-p', 'preset:=tuned'])
    probe.spin_until(lambda: any(s[3] != 0.0 and s[4] > t_restart for s in probe.states),
                     30.0, 'control after the restart')
    probe.reset_plant()
    probe.spin_for(2.5)
    assert abs(probe.states[-1][1]) < 0.03
    probe.spin_until(lambda: probe.diag['belt_plant: loop'][2].get('watchdog_tripped')
                     == 'False', 5.0, 'watchdog cleared on /diagnostics')


def test_bad_parameter_sets_rejected_with_reason(procs, probe):
    start_loop(procs, mpc=False)
    wait_commands(probe, ['smc'])
    bad = [
        ({'active_controller': 'pid'}, 'active_controller'),
        ({'command_timeout': -1.0}, 'command_timeout'),
        ({'mu': 2.0}, 'read-only'),
        ({'drive_sine_frequency': -3.0}, 'drive_sine_frequency'),
    ]
    before = probe.get_params(topics.PLANT_NODE, 'active_controller', 'command_timeout', 'mu',
                              'drive_sine_frequency')
    for change, word in bad:
        (res,) = probe.set_params(topics.PLANT_NODE, **change)
        assert not res.successful, change
        assert word in res.reason, (change, res.reason)
    assert probe.get_params(topics.PLANT_NODE, *before) == before

    # A whole set judged together: eta*ts/phi >= 2 is unstable; the reason names phi.
    old = probe.get_params(topics.SMC_NODE, 'eta', 'phi')
    res = probe.set_params(topics.SMC_NODE, atomically=True, eta=50.0, phi=0.2)
    assert not res.successful and 'phi' in res.reason, res.reason
    assert probe.get_params(topics.SMC_NODE, 'eta', 'phi') == old
    # A good live change is accepted and the loop keeps running.
    res = probe.set_params(topics.SMC_NODE, atomically=True, eta=6.0, phi=0.2)
    assert res.successful, res.reason
    n = len(probe.commands['smc'])
    probe.spin_until(lambda: len(probe.commands['smc']) > n + 20, 10.0, 'commands after change')


@pytest.mark.parametrize('kind,preset', [('smc', 'paper'), ('mpc', 'paper')])
def test_lockstep_reproduces_simulate(procs, probe, kind, preset):
    duration = 2.0
    plant = procs.start(['belt_plant', '--ros-args', '-p', 'lockstep:=true',
                         '-p', f'active_controller:={kind}',
                         '-p', f'lockstep_duration:={duration}'])
    # The plant republishes its initial state while it waits: once the probe hears it, it
    # is matched and will see the whole run.
    probe.spin_until(lambda: probe.states, 30.0, 'the waiting lockstep plant')
    procs.start([f'belt_{kind}', '--ros-args', '-p', 'lockstep:=true',
                 '-p', 'use_sim_time:=true', '-p', f'preset:={preset}'])
    end_ns = int(duration * 1e9)
    probe.spin_until(lambda: probe.states and probe.states[-1][0] >= end_ns, 60.0,
                     f'lockstep run to {duration} s')
    assert plant.alive()
    ref = simulate(PAPER_SCENARIO.replace(duration=duration),
                   make_controller(kind, preset, PAPER_SCENARIO.plant))
    got = {s[0]: s for s in probe.states}
    ks = sorted(k // 1_000_000 for k in got)
    assert len(ks) > 100, f'only {len(ks)} states received'
    x_node = np.array([[got[k * 1_000_000][1], got[k * 1_000_000][2]] for k in ks])
    x_ref = ref.x[ks]
    err = np.max(np.abs(x_node - x_ref))
    print(f'lockstep {kind}: {len(ks)} samples compared, max |x - x_sim| = {err:.3g}')
    # Same PlantSim, same controller, same loop: identical up to float round-off of the
    # stamp-derived time; 1e-9 leaves room for OSQP warm-start differences.
    assert err < 1e-9, f'lockstep differs from simulate by {err:.3g}'
    assert math.isclose(got[end_ns][1], ref.x[-1, 0], abs_tol=1e-9)


@pytest.mark.parametrize('files', [['paper.yaml'], ['paper.yaml', 'wrist_belt.yaml']])
def test_config_files_start_all_nodes(procs, probe, files):
    args = []
    for f in files:
        args += ['--params-file', f'{harness.REPO}/config/{f}']
    for exe in harness.GRAPH_EXES:
        procs.start([exe, '--ros-args', *args])
    wait_commands(probe, topics.CONTROLLERS)
    probe.spin_until(lambda: 'belt_plant: loop' in probe.diag, 10.0, 'plant diagnostics')
    model = probe.diag['belt_plant: loop'][2]['model']
    assert f'plant_set={"wrist_belt" if len(files) > 1 else "paper"}' in model
    assert 'damping=physical' in model
    from belt_core import kinds
    for name in (f'{kinds.node_of(c)}: control loop' for c in topics.CONTROLLERS):
        probe.spin_until(lambda: name in probe.diag and float(
            probe.diag[name][2].get('rate_achieved_hz', 'nan')) > 0, 15.0, name)
        values = probe.diag[name][2]
        for key in ('jitter_p99_ms', 'deadline_misses', 'solve_time_p50_ms',
                    'solve_time_p99_ms', 'solve_time_max_ms', 'fallbacks_total'):
            assert key in values, (name, key)
        # The rate reached is timing (docs/benchmarks_nodes.md measures it); the behaviour is
        # that the node runs at the configured nominal rate.
        assert float(values['rate_nominal_hz']) == 100.0, values
    for p in procs.procs:
        assert p.alive(), (p.name, p.output()[1][-2000:])


def test_launch_file_compiles(tmp_path):
    import py_compile
    py_compile.compile(f'{harness.REPO}/src/belt_bringup/launch/belt_demo.launch.py',
                       cfile=str(tmp_path / 'belt_demo.pyc'), doraise=True)
