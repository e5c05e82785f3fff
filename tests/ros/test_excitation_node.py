"""Tier 2: the excitation source as a guarded command source, and the hosted node classes, with
real rclpy in-process (a private Context; no DDS peer needed)."""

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
