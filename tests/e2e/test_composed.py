"""Tier 3: belt_plant + belt_mpc + belt_smc composed in one process (belt_control.composed).

The process is started as ``python -m belt_control.composed`` (the console script
``belt_composed`` runs the same ``main()``). A probe in the test process checks that the state
flows, both controllers answer with commands stamped with a state's stamp, the loop closes
(alpha converges after a reset) and SIGINT ends the process with exit code 0.
"""

import bisect
import signal
import subprocess
import sys

from belt_core import topics
from belt_core.controller import SAFE_TORQUE
from geometry_msgs.msg import WrenchStamped
import harness
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                  reliability=ReliabilityPolicy.RELIABLE)


def ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


PLANT_DT_NS = 1_000_000  # the 1 kHz plant


def after_first_state(commands):
    """The commands from the first one that can carry a state's stamp on. Before a controller
    received any state it sends the safe torque stamped with its clock (status ``no_state``:
    controller_node ``_tick``), which falls anywhere between two states (a CI run of
    2026-12-21: one such 0.0 N*m, 0.36 ms after a state); those lead the stream."""
    k = next((i for i, (_, u) in enumerate(commands) if u != SAFE_TORQUE), len(commands))
    return commands[k:]


def assert_state_stamps(states, cmds):
    seen_set = {s[0] for s in states}
    seen = sorted(seen_set)
    newest = seen[-1]
    for c in topics.CONTROLLERS:
        judged = [stamp for stamp, _ in after_first_state(cmds[c]) if stamp <= newest]
        hits = [stamp for stamp in judged if stamp in seen_set]
        wrong = []
        for stamp in judged:
            k = bisect.bisect_left(seen, stamp)
            if seen[k] != stamp and k > 0 and seen[k] - seen[k - 1] <= PLANT_DT_NS:
                wrong.append((seen[k - 1], stamp, seen[k]))
        assert hits and not wrong, (f'{c}: {len(judged)} commands, {len(hits)} with the stamp '
                                    f'of a state received; not a state stamp (between the '
                                    f'states): {wrong[:5]}')


def stop_with_sigint(proc, grace=10.0):
    """SIGINT, wait; one more SIGINT only if OSQP took the first ('Solver interrupted')."""
    proc.signal(signal.SIGINT)
    try:
        proc.popen.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        out, err = proc.output()
        assert 'Solver interrupted' in out + err, 'no exit within 10 s of SIGINT'
        proc.signal(signal.SIGINT)  # OSQP's interrupt listener swallowed the first one
        proc.popen.wait(timeout=grace)
    return proc.stop()


@pytest.mark.parametrize('executor', ['single_threaded', 'events'])
def test_composed_loop_closes_and_sigint_exits_0(procs, rclpy_context, executor, tmp_path):
    # Per-node parameters through a params file (-p would reach all three nodes).
    params = tmp_path / 'composed.yaml'
    params.write_text('belt_mpc:\n  ros__parameters:\n    preset: recommended\n'
                      'belt_smc:\n  ros__parameters:\n    preset: tuned\n')
    proc = procs.start([sys.executable, '-m', 'belt_control.composed', '--ros-args',
                        '--params-file', str(params), '-p', f'executor:={executor}'],
                       name='belt_composed')
    node = Node('belt_test_probe', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    states, cmds = [], {c: [] for c in topics.CONTROLLERS}
    node.create_subscription(JointState, topics.JOINT_STATE, lambda m: states.append(
        (ns(m.header.stamp), m.position[0], m.effort[0])), DEEP)
    for c in topics.CONTROLLERS:
        node.create_subscription(WrenchStamped, topics.torque_cmd(c),
                                 lambda m, c=c: cmds[c].append((ns(m.header.stamp),
                                                                m.wrench.torque.z)), DEEP)
    try:
        harness.spin_until(ex, lambda: len(states) > 100 and all(
            len(v) > 10 for v in cmds.values()), 40.0, 'states and commands from both')
        # Commands carry the stamp of a state the plant published. The probe may miss states
        # (the plant's writer keeps one sample: a loaded reader loses some) and hold commands
        # of states still on their way (a CI run of 2026-12-21): so every command no newer than
        # the newest state received is either the stamp of a state received, or falls where
        # the probe missed states; one between two states received one tick apart is not a
        # state's stamp. And some are seen. A loaded probe takes the 1 kHz states later than
        # the commands: first until each controller has a command no newer than the newest
        # state received (typically at once; 30 s is far over 10x that).
        harness.spin_until(ex, lambda: all(
            cmds[c] and cmds[c][0][0] <= max(s[0] for s in states) for c in topics.CONTROLLERS),
            30.0, 'the states of the first commands')
        assert_state_stamps(states, cmds)

        # The loop closes: reset, then alpha converges under the MPC (active by default).
        client = node.create_client(Trigger, '/' + topics.RESET_SERVICE)
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        ex.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done() and future.result().success
        n0 = len(states)
        # The reset's state (alpha = pi/3) is the first after the call with |alpha| > 0.5 (the
        # loop had settled well below 0.03): the states the probe takes next may be older ones
        # a loaded probe had not taken yet (50 of them were, 2026-12-21). Within 10 s (the
        # reset shows in the next tick, typically taken within 0.1 s).
        harness.spin_until(ex, lambda: any(abs(s[1]) > 0.5 for s in states[n0:]), 10.0,
                           'the reset to alpha = pi/3')
        k = next(i for i in range(n0, len(states)) if abs(states[i][1]) > 0.5)
        t_reset = states[k][0]
        harness.spin_until(ex, lambda: states[-1][0] - t_reset > 3.0e9, 20.0,
                           '3 s of states after the reset')
        late = [s for s in states[k:] if s[0] - t_reset > 2.5e9]
        alpha = np.array([s[1] for s in late])
        assert np.max(np.abs(alpha)) < 0.03, f'|alpha| = {np.max(np.abs(alpha)):.4f} rad'
        # What the plant applied is the MPC's (or the safe 0): every torque is one of the
        # MPC's commands the probe received, or the probe lost the one held (a CI run of
        # 2026-12-24: one of 200 was none it had received). The one held is the command of one
        # of the last three MPC instants at or before the state (its latency is far below two
        # periods); so one of those must be missing at the probe.
        stamps = sorted(st for st, _ in cmds['mpc'])
        period = int(round(float(np.median(np.diff(stamps)))))
        received = set(stamps)
        mpc_torques = {u for _, u in cmds['mpc']}
        unexplained = []
        for st, _, u in late[-200:]:
            if u in mpc_torques or u == 0.0:
                continue
            newest = st - (st - stamps[0]) % period  # the MPC's last instant at or before st
            if all(newest - k * period in received for k in range(3)):
                unexplained.append((st, u))
        assert not unexplained, ('applied torques that are no MPC command, though the probe '
                                 'received the commands of the instants before: '
                                 f'{unexplained[:5]}')
        assert proc.alive()
    finally:
        ex.remove_node(node)
        node.destroy_node()
    assert stop_with_sigint(proc) == 0
