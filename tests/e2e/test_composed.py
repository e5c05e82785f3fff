"""Tier 3: belt_plant + belt_mpc + belt_smc composed in one process (belt_bringup.composed).

The process is started as ``python -m belt_bringup.composed`` (the console script
``belt_composed`` runs the same ``main()``). A probe in the test process checks that the state
flows, both controllers answer with commands stamped with a state's stamp, the loop closes
(alpha converges after a reset) and SIGINT ends the process with exit code 0.
"""

import signal
import subprocess
import sys

from belt_core import topics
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


@pytest.mark.quarantine(reason='2026-12-21, py311 CI run: the newest 5 MPC commands carried '
                        'stamps of states the probe had not received yet (fixed: only commands '
                        'no newer than the newest state received are judged); then 1 failure in '
                        '9 local runs, not yet read; find it, then lift')
@pytest.mark.parametrize('executor', ['single_threaded', 'events'])
def test_composed_loop_closes_and_sigint_exits_0(procs, rclpy_context, executor, tmp_path):
    # Per-node parameters through a params file (-p would reach all three nodes).
    params = tmp_path / 'composed.yaml'
    params.write_text('belt_mpc:\n  ros__parameters:\n    preset: recommended\n'
                      'belt_smc:\n  ros__parameters:\n    preset: tuned\n')
    proc = procs.start([sys.executable, '-m', 'belt_bringup.composed', '--ros-args',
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
        # Commands carry the stamp of a state the plant published. (Only commands no newer
        # than the newest state received: the probe may hold a command of a state still on its
        # way to it, seen in a CI run of 2026-12-21.)
        seen = {s[0] for s in states}
        newest = max(seen)
        for c in topics.CONTROLLERS:
            recent = [stamp for stamp, _ in cmds[c] if stamp <= newest][-5:]
            assert recent and set(recent) & seen, f'{c}: not a state stamp'

        # The loop closes: reset, then alpha converges under the MPC (active by default).
        client = node.create_client(Trigger, '/' + topics.RESET_SERVICE)
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        ex.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done() and future.result().success
        n0 = len(states)
        harness.spin_until(ex, lambda: len(states) > n0 + 100, 10.0, 'states after the reset')
        t_reset = states[n0][0]
        assert max(abs(s[1]) for s in states[n0:n0 + 50]) > 0.5, 'reset to alpha = pi/3'
        harness.spin_until(ex, lambda: states[-1][0] - t_reset > 3.0e9, 20.0,
                           '3 s of states after the reset')
        late = [s for s in states[n0:] if s[0] - t_reset > 2.5e9]
        alpha = np.array([s[1] for s in late])
        assert np.max(np.abs(alpha)) < 0.03, f'|alpha| = {np.max(np.abs(alpha)):.4f} rad'
        mpc_torques = {u for _, u in cmds['mpc']}
        assert {s[2] for s in late[-200:]} <= mpc_torques | {0.0}
        assert proc.alive()
    finally:
        ex.remove_node(node)
        node.destroy_node()
    assert stop_with_sigint(proc) == 0
