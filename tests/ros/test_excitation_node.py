"""Tier 2: the excitation source as a guarded command source, and the hosted node classes, with
real rclpy in-process (a private Context; no DDS peer needed)."""

import math

from belt_core import kinds
from belt_core import topics
from belt_core.excitation import ExcitationController
from belt_core.excitation import ExcitationParams
from belt_core.params import PAPER_PLANT
from belt_excitation_node.excitation_node import ExcitationNode
from belt_mpc_node.mpc_node import MpcNode
from builtin_interfaces.msg import Time
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

pytestmark = pytest.mark.ros

SCHEDULE = {'decay_time': 0.02, 'excite_time': 0.5, 'ts': 0.01}


def _state(ns):
    return serialize_message(JointState(
        header=Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)),
        name=[topics.JOINT_NAME], position=[0.1], velocity=[0.0], effort=[0.0]))


def _overrides():
    return [Parameter(k, value=v) for k, v in SCHEDULE.items()]


def test_the_registry_names_this_class():
    assert kinds.node_class(topics.EXCITATION) is ExcitationNode
    assert kinds.node_class('mpc') is MpcNode


def test_excitation_node_guards_its_input_and_keeps_the_schedule(rclpy_context):
    node = ExcitationNode(context=rclpy_context, parameter_overrides=_overrides())
    try:
        sent = []
        node.pub.publish = sent.append  # the node's own publisher, read back (no DDS peer)
        call = node.sub.callback  # what the executor calls with the raw bytes
        t0 = 5_000_000_000
        for k in range(60):  # 0.6 s of states at 1 kHz, every 10th one a control instant
            call(_state(t0 + k * 1_000_000))
        call(_state(t0 - 1_000_000))  # before the first one
        call(b'\x00\x01\x00\x00\xff')  # no JointState
        v = node.guard.values()
        assert v['rejected_early_stamp_total'] == 1 and v['rejected_malformed_total'] == 1
        assert v['callback_errors_total'] == 0
        ref = ExcitationController(PAPER_PLANT, ExcitationParams(**SCHEDULE))
        want = [ref.compute(k * 0.01, None, 0.0).u for k in range(6)]
        assert [m.wrench.torque.z for m in sent] == want
        assert [m.header.stamp.nanosec for m in sent] == [k * 10_000_000 for k in range(6)]
        values, _ = node.step_values()
        assert values['commands_total'] == 6 and values['safe_commands_total'] == 0
        assert node.recipe().build().schedule.params == ExcitationParams(**SCHEDULE)
    finally:
        node.destroy_node()


def test_hosted_nodes_have_no_loop_of_their_own(rclpy_context):
    hosted = ExcitationNode.hosted('belt_control')
    exc = hosted(context=rclpy_context, parameter_overrides=_overrides())
    mpc = MpcNode.hosted('belt_control')(context=rclpy_context)
    try:
        assert exc.sub is None and exc.diag_timer is None and exc.timer is None
        assert exc.get_name() == topics.EXCITE_NODE and exc.active
        assert mpc.diag_timer is None and mpc.executor_priority() == 0
        assert mpc.get_parameter('delay_compensation').value == 0.0
        mpc.trigger_configure()
        mpc.trigger_activate()
        assert mpc.active and mpc.state_sub is None and mpc.timer is None
        assert mpc.controller is not None
    finally:
        exc.destroy_node()
        mpc.destroy_node()


@pytest.mark.parametrize('hosted', [False, True], ids=['separate', 'hosted'])
def test_a_controller_reports_the_same_counts_and_level_hosted_or_not(rclpy_context, hosted):
    """One post-step path (``finish_step``) and one diagnostics builder
    (``diagnostic_status``) for the node on its own and for the node belt_control hosts: the
    same steps give the same counts (safe commands, fallbacks, statuses) and the same level
    and message. The steps: a good solve, a shifted fallback, a step with no state (the safe
    torque), a non-finite torque (the safe torque)."""
    from belt_core.controller import ControlResult
    from belt_core.controller import SOURCE_QP
    from belt_core.controller import SOURCE_SHIFTED_PLAN
    from belt_core.controller import STATUS_FALLBACK_SHIFTED
    from belt_core.controller import STATUS_SOLVED
    from belt_ros import diagnostics
    cls = MpcNode.hosted('belt_control') if hosted else MpcNode
    mpc = cls(context=rclpy_context)
    try:
        mpc.trigger_configure()
        mpc.trigger_activate()
        sent = []
        mpc.cmd_pub.publish = sent.append  # the node's own publisher, read back (no DDS peer)
        ns = 7_000_000_000

        def level_and_message():
            st = mpc.diagnostic_status({'hosted_by': 'belt_control'} if hosted else None)
            return st.level, st.message, dict(st.values)

        mpc.finish_step(ns, ControlResult(0.5, 0.5, STATUS_SOLVED, SOURCE_QP), STATUS_SOLVED,
                        '', ns)
        level, message, values = level_and_message()
        assert (level, message) == (diagnostics.OK[0], 'active')
        assert values['status_solved'] == '1' and values['safe_commands_total'] == '0'
        shifted = ControlResult(0.4, -0.1, STATUS_FALLBACK_SHIFTED, SOURCE_SHIFTED_PLAN)
        mpc.finish_step(ns + 1, shifted, STATUS_FALLBACK_SHIFTED, 'QP late', ns)
        level, message, values = level_and_message()
        assert (level, message) == (diagnostics.WARN[0], 'active: solver fallbacks')
        assert values['fallbacks_total'] == '1' and values['safe_commands_total'] == '0'
        mpc.finish_step(ns + 2, None, 'no_state', 'no state received yet', ns)
        mpc.finish_step(ns + 3, ControlResult(math.nan, 0.0, STATUS_SOLVED, SOURCE_QP),
                        STATUS_SOLVED, '', ns)
        level, message, values = level_and_message()
        assert (level, message) == (diagnostics.ERROR[0],
                                    'active: no usable state, sending safe torque')
        assert values['safe_commands_total'] == '2' and values['fallbacks_total'] == '1'
        assert values['status_total_solved'] == '2' and values['status_total_no_state'] == '1'
        assert ('hosted_by' in values) is hosted and ('state_publishers' in values) is not hosted
        assert len(sent) == 4  # every step published, the last two as the safe torque
    finally:
        mpc.destroy_node()
