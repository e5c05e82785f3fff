"""belt_control (the controller manager) as a process on real DDS.

Lockstep equals ``belt_core.simulate`` bit for bit; a live swap through ``belt_plant``'s
``active_controller`` is bumpless. (An injected slow controller's overruns and watchdog trips
are the loop's own bookkeeping: tests/core/test_loop_process.py.)
"""

import os
import signal
import time

from belt_verify.probe import Probe
from belt_core import stalls
from belt_core import topics
from belt_core.controllers import make_controller
from belt_core.excitation import ExcitationController
from belt_core.excitation import ExcitationParams
from belt_core.scenario import PAPER_SCENARIO
from belt_core.simulate import simulate
import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.e2e]


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context, name='belt_test_probe')
    yield p
    p.close()


def presets_file(tmp_path, extra=''):
    path = tmp_path / 'control.yaml'
    path.write_text('belt_mpc:\n  ros__parameters:\n    preset: recommended\n'
                    'belt_smc:\n  ros__parameters:\n    preset: tuned\n' + extra)
    return str(path)


def test_lockstep_reproduces_simulate_bit_for_bit(procs, probe):
    duration = 2.0
    procs.start(['belt_control', '--ros-args', '-p', 'lockstep:=true',
                 '-p', 'active_controller:=mpc', '-p', f'lockstep_duration:={duration}'])
    end_ns = int(duration * 1e9)
    probe.spin_until(lambda: probe.states and probe.states[-1][0] >= end_ns, 60.0,
                     f'lockstep run to {duration} s')
    ref = simulate(PAPER_SCENARIO.replace(duration=duration),
                   make_controller('mpc', 'paper', PAPER_SCENARIO.plant))
    got = {s[0]: s for s in probe.states}
    ks = sorted(k // 1_000_000 for k in got)
    assert len(ks) > 100, f'only {len(ks)} states received'
    x_node = np.array([[got[k * 1_000_000][1], got[k * 1_000_000][2]] for k in ks])
    # The same PlantSim and controller objects in the same order of operations (the SMC kept
    # hot beside it reads the same noise-free sample): identical floats.
    np.testing.assert_array_equal(x_node, ref.x[ks])
    effort = np.array([got[k * 1_000_000][3] for k in ks if k > 0])
    np.testing.assert_array_equal(effort, ref.u[[k - 1 for k in ks if k > 0]])


# The excitation source's schedule over a short run (belt_excitation's parameters).
EXCITE = {'decay_time': 0.2, 'excite_time': 3.6, 'ts': 0.01, 'f_max': 20.0, 'tones': 10}


def excite_args(node='belt_excitation'):
    return [a for k, v in EXCITE.items() for a in ('-p', f'{node}:{k}:={v}')]


@pytest.mark.parametrize('exe', ['belt_control', 'belt_composed'])
def test_hosted_excitation_reproduces_simulate(procs, probe, exe):
    """--sources mpc,smc,excite: the excitation source hosted by belt_control (its schedule
    computed in the loop process from the node's recipe) and by belt_composed (the node class
    of belt_excitation beside the plant): a lockstep run applying it is simulate()'s."""
    duration = 4.0
    # pace 1: the node holds each command to real time, so the separate lockstep plant (which,
    # unlike belt_control, does not wait for a listener) runs at real time and the probe hears
    # most states once it has discovered the plant; belt_control's loop ignores pace (it starts
    # once the probe listens, and its ring waits for the publisher: every state is published).
    procs.start([exe, '--sources', 'mpc,smc,excite', '--ros-args', '-p', 'lockstep:=true',
                 '-p', f'active_controller:={topics.EXCITATION}',
                 '-p', f'lockstep_duration:={duration}', *excite_args(),
                 '-p', 'belt_excitation:pace:=1.0'])
    end_ns = int(duration * 1e9)
    probe.spin_until(lambda: probe.states and probe.states[-1][0] >= end_ns, 60.0,
                     f'lockstep run to {duration} s')
    sc = PAPER_SCENARIO.replace(duration=duration)
    ref = simulate(sc, ExcitationController(sc.plant, ExcitationParams(**EXCITE)))
    got = {s[0]: s for s in probe.states}
    ks = sorted(k // 1_000_000 for k in got)
    assert len(ks) > 100, f'only {len(ks)} states received'
    effort = np.array([got[k * 1_000_000][3] for k in ks if k > 0])
    x_node = np.array([[got[k * 1_000_000][1], got[k * 1_000_000][2]] for k in ks])
    assert np.max(np.abs(effort)) > 1.0  # the schedule ran, not the safe torque
    if exe == 'belt_control':  # the loop's time is the simulator's: identical floats
        np.testing.assert_array_equal(effort, ref.u[[k - 1 for k in ks if k > 0]])
        np.testing.assert_array_equal(x_node, ref.x[ks])
    else:  # the node's time is the stamp's, k * 1e6 ns * 1e-9: equal to within an ulp of t
        np.testing.assert_allclose(effort, ref.u[[k - 1 for k in ks if k > 0]], rtol=0,
                                   atol=1e-9)
        np.testing.assert_allclose(x_node, ref.x[ks], rtol=0, atol=1e-9)


def test_live_swap_is_bumpless_and_both_controllers_publish(procs, probe, tmp_path):
    procs.start(['belt_control', '--ros-args', '--params-file', presets_file(tmp_path)])
    probe.wait_graph()
    probe.wait_commands(topics.CONTROLLERS)
    # the excitation source belongs to belt_plant + belt_excite: refused here with a reason
    res = probe.set_params(topics.PLANT_NODE, active_controller=topics.EXCITATION)
    assert not res[0].successful and 'hosts no excitation' in res[0].reason
    for old, new in (('mpc', 'smc'), ('smc', 'mpc')):
        assert all(r.successful for r in probe.set_params(topics.PLANT_NODE,
                                                          active_controller=old))
        probe.reset_plant()
        probe.spin_for(0.3)  # mid-transient: the laws ask for different torques
        t_req = time.time()
        res = probe.set_params(topics.PLANT_NODE, active_controller=new)
        t_resp = time.time()
        assert res[0].successful
        probe.spin_for(0.8)  # past the saturated start of the transient (both laws at -5)
        new_cmds = {c[1] for c in probe.commands[new]}
        old_cmds = {c[1] for c in probe.commands[old]}
        # The torque source switches once, old to new, at a tick after the request: each state's
        # effort (the torque of the tick before it) is a command of the old law up to a tick k
        # and of the new one from k on. Efforts both laws sent (equal, e.g. saturated) tell
        # nothing; one that neither sent is a command the probe lost (0.01-0.08 % measured).
        seq = [s for s in probe.states if t_req - 0.05 <= s[0] * 1e-9 <= t_resp + 0.75]
        labels = [('both' if s[3] in old_cmds else 'new') if s[3] in new_cmds
                  else 'old' if s[3] in old_cmds else 'lost' for s in seq]
        told = [lab for lab in labels if lab in ('old', 'new')]
        runs = []  # (label, first stamp - t_req ms, count): what the probe saw, for a failure
        for s_, lab in zip(seq, labels):
            if runs and runs[-1][0] == lab:
                runs[-1][2] += 1
            else:
                runs.append([lab, round(s_[0] * 1e-6 - t_req * 1e3, 1), 1])
        # (Saturated, both laws ask for the same torque: the old law may show no own value
        # before the switch, so only the new one's is required.)
        assert told and told[-1] == 'new', \
            f'{old}->{new}: answer after {1e3 * (t_resp - t_req):.0f} ms; {runs[:12]}'
        i_new = told.index('new')
        assert 'old' not in told[i_new:], f'{old}->{new}: the old law came back: {runs}'
        assert labels.count('lost') <= 5, labels.count('lost')
        k_new = labels.index('new')
        k_old = len(labels) - 1 - labels[::-1].index('old') if 'old' in labels else None
        first_new = seq[k_new][0] * 1e-9
        last_old = seq[k_old][0] * 1e-9 if k_old is not None else t_req - 0.05
        # When: the new law after the request, the old one no later than 0.1 s after the answer
        # (the mailbox path takes 1-3 ms on a quiet machine: a 30x margin; while both laws ask
        # for the same saturated torque the switch cannot be seen, hence two bounds).
        assert first_new >= t_req - 0.001, (first_new - t_req, runs)
        assert last_old <= t_resp + 0.1, (last_old - t_resp, runs)
        print(f'{old}->{new}: switched between {1e3 * (last_old - t_resp):+.1f} and '
              f'{1e3 * (first_new - t_resp):+.1f} ms after the parameter answer')
        k = next((i for i, s in enumerate(seq) if i > 0 and s[3] in new_cmds
                  and s[3] not in old_cmds), None)
        jump = 0.0 if k is None else abs(seq[k][3] - seq[k - 1][3])
        # Both laws regulate the same sample and the hot controller's command of it is
        # applied: the jump is the laws' disagreement, below the torque limit (as the
        # separate nodes' test asserts; README: 0.47 N*m at most there).
        assert jump < 5.0, f'torque jump at the swap {jump:.3f} N*m'
        if k is not None:  # the joint ticked on across the swap, on its tick grid: belt_control
            # stamps tick k at origin + k * dt, always (how far apart two received samples are
            # is timing: the depth-1 probe may miss one, skipped ticks are not published)
            step = seq[k][0] - seq[k - 1][0]
            assert step > 0 and step % 1_000_000 == 0, step
    # The newest diagnostics may still be from before the first swap (active mpc, 0 swaps):
    # wait for one that counts both swaps.
    probe.spin_until(lambda: int(probe.diag_value('belt_plant: loop', 'swaps_total', 0)) >= 2,
                     5.0, 'diagnostics after the swaps')
    assert probe.diag_value('belt_plant: loop', 'active_controller') == 'mpc'
    probe.spin_for(2.0)
    assert abs(probe.states[-1][1]) < 0.05  # the MPC settled the reset transient (1.1 s)
    # The loop tells its own stalls and what it did meanwhile (belt_core.stalls): its process
    # stopped for 0.2 s (SIGSTOP, by the PID /diagnostics gives) is one stall of 200 ms and
    # more in which it neither ran nor waited to run.
    pid = int(probe.diag_value('belt_control: loop', 'loop_pid'))
    n0 = len(probe.diag_log)
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.2)
    finally:
        os.kill(pid, signal.SIGCONT)

    def logged():
        return [x for _, name, _, _, values, _ in probe.diag_log[n0:]
                if name == 'belt_control: loop'
                for x in stalls.parse(values.get('loop_recent_stalls', ''))]
    probe.spin_until(lambda: any(x[1] >= 200.0 for x in logged()), 10.0,
                     "the stop in the loop's stall log")
    (x,) = [x for x in logged() if x[1] >= 200.0]
    assert x[5] in ('neither', 'stolen') and x[2] < 100.0, x
    assert int(probe.diag_value('belt_control: loop', 'loop_stalls_total')) >= 1


def test_phase_locked_controller_computes_once_per_control_instant(procs, probe):
    # Separate processes: the 1 kHz plant drives the 100 Hz SMC. Every command carries the
    # stamp of the state it was computed from: one per 10 ms control period, never two.
    procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=smc'])
    procs.start(['belt_smc', '--ros-args', '-p', 'preset:=tuned'])
    probe.wait_commands(['smc'], n=50)
    probe.spin_for(2.0)
    # Computations are the steps with the law's status; a state gone stale under load gets
    # a safe-torque step from the watchdog timer instead (status stale_state), not counted.
    stamps = [s[0] for s in probe.status['smc'][5:] if s[1] == 'ok']
    buckets = [s // 10_000_000 for s in stamps]
    assert len(stamps) > 100
    assert len(set(buckets)) == len(buckets), 'two computations in one control period'
    # Which state of its period a computation comes from (the first, or a later one when the
    # depth-1 subscription dropped it or the scheduler was late) is timing, not behaviour:
    # printed, not asserted (README.md, Tests). Every period computed has exactly one.
    offsets = [s % 10_000_000 for s in stamps]
    first = min(offsets)
    share = sum(o == first for o in offsets) / len(offsets)
    print(f'phase-locked: {share:.1%} of the computations from the first state of the period')
