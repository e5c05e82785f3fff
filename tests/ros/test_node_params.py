"""Tier 2: the node shells in-process with real rclpy (a private Context per test).

Parameter validation (a bad value or set is rejected with a reason naming the field, the old
values stay), preset expansion, and the controller lifecycle (configure/activate/deactivate/
cleanup, FAILURE on a bad config, safe torque for missing or non-finite state).
"""

import json
import math
import time

from belt_core import topics
from belt_core.params import PAPER_PLANT
from belt_core.params import ParameterError
from belt_core.status import expand
from belt_mpc_node.mpc_node import MpcNode
from belt_plant_node import plant_node
from belt_core.smc import SMC_PRESETS
from belt_plant_node.plant_node import PlantNode
from belt_smc_node.smc_node import SmcNode
from geometry_msgs.msg import WrenchStamped
import harness
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = pytest.mark.ros


@pytest.fixture
def executor(rclpy_context):
    ex = SingleThreadedExecutor(context=rclpy_context)
    yield ex
    ex.shutdown()


def test_plant_rejects_bad_values_with_reason_and_keeps_old(rclpy_context):
    node = PlantNode(context=rclpy_context)
    try:
        cases = [
            ('active_controller', 'pid', 'active_controller'),
            ('command_timeout', -1.0, 'command_timeout'),
            ('load_step_time', -0.5, 'load_step_time'),
            ('alpha_std', -1.0, 'alpha_std'),
            ('mu', 3.0, 'read-only'),
            ('rate_hz', 10.0, 'read-only'),
        ]
        for name, value, word in cases:
            old = node.get_parameter(name).value
            (res,) = node.set_parameters([Parameter(name, value=value)])
            assert not res.successful, name
            assert word in res.reason, (name, res.reason)
            assert node.get_parameter(name).value == old
        # Good live change: accepted, applied at the next tick (pending until taken).
        (res,) = node.set_parameters([Parameter('load_step_torque', value=0.5)])
        assert res.successful
        cfg = node.bridge.take()
        assert cfg is not None and cfg.disturbance.load_step_torque == 0.5
        # Unknown names are never rejected by our callback (rclpy reports them undeclared).
        assert node.bridge._on_set([Parameter('someone_else', value=1)]).successful
    finally:
        node.destroy_node()


def test_plant_rejects_bad_yaml_at_startup(rclpy_context):
    # k2^2 >= 3 k3 omega0^2: non-monotone stiffness; the core's message names k2.
    # The whole set is checked once every parameter is declared, so the error names k2 (not
    # the parameter rclpy happened to be declaring, issue #13).
    with pytest.raises(ParameterError, match='k2=40.0'):
        PlantNode(context=rclpy_context, parameter_overrides=[
            Parameter('k2', value=40.0), Parameter('k3', value=1.0)])


def test_bad_choice_names_its_own_parameter(rclpy_context):
    # Before: "Invalid parameter value (paper) for parameter plant_set" (declared first).
    with pytest.raises(ParameterError, match="active_controller='bogus'") as info:
        PlantNode(context=rclpy_context, parameter_overrides=[
            Parameter('active_controller', value='bogus')])
    assert 'plant_set' not in str(info.value)


@pytest.mark.parametrize('make,usage', [
    (PlantNode, plant_node.usage), (MpcNode, MpcNode.usage), (SmcNode, SmcNode.usage)])
def test_help_lists_every_declared_parameter(rclpy_context, make, usage):
    """--help is generated from the specs: every parameter the node declares, with the
    description ros2 param describe shows, and nothing it does not declare."""
    node = make(context=rclpy_context)
    try:
        text = usage()
        rclpy_own = ('use_sim_time', 'start_type_description_service')  # rclpy declares them
        own = {n for n in node._parameters if n not in rclpy_own and not n.startswith('qos_')}
        listed = {line.split()[0] for line in text.splitlines()
                  if line.startswith('  ') and not line.startswith('   ') and ' (' in line
                  and not line.lstrip().startswith(('publishes', 'subscribes', 'service'))}
        assert listed == own, listed ^ own
        for name in own:
            desc = node.describe_parameter(name).description
            assert desc in text, name
        assert 'docs/nodes.md' in text
    finally:
        node.destroy_node()


def test_plant_builds_wrist_belt_set(rclpy_context):
    node = PlantNode(context=rclpy_context, parameter_overrides=[
        Parameter('plant_set', value='wrist_belt'), Parameter('damping', value='as_printed')])
    try:
        p = node.cfg.plant
        assert p.damping == 'as_printed' and p.d == -1.0
        assert p.b == pytest.approx(100.0)  # 1/J1 with J1 = 0.01 kg*m^2
    finally:
        node.destroy_node()


def test_smc_set_validated_as_a_whole(rclpy_context):
    node = SmcNode(context=rclpy_context)
    try:
        old = {n: node.get_parameter(n).value for n in ('eta', 'phi')}
        res = node.set_parameters_atomically([Parameter('eta', value=50.0),
                                              Parameter('phi', value=0.2)])
        assert not res.successful
        assert 'phi' in res.reason, res.reason
        assert {n: node.get_parameter(n).value for n in old} == old
        # Preset expansion: setting the preset rewrites every tuning parameter.
        (res,) = node.set_parameters([Parameter('preset', value='tuned')])
        assert res.successful, res.reason
        tuned = SMC_PRESETS['tuned'](PAPER_PLANT)
        assert node.get_parameter('lambda_').value == tuned.lambda_
        assert node.get_parameter('phi').value == tuned.phi
        assert node.bridge.config.params.eta == tuned.eta
        (res,) = node.set_parameters([Parameter('preset', value='nope')])
        assert not res.successful and 'preset' in res.reason
        # du_max: 0.0 on the ROS side means "no limit" (None) in the core.
        assert node.bridge.config.params.du_max is None
    finally:
        node.destroy_node()


def test_controller_lifecycle_and_safe_outputs(rclpy_context, executor):
    # A status per step (status_rate_hz = rate_hz), so the newest status is the newest step.
    node = SmcNode(context=rclpy_context,
                   parameter_overrides=[Parameter('status_rate_hz', value=100.0)])
    probe = Node('probe', context=rclpy_context)
    cmds, statuses = [], []
    probe.create_subscription(WrenchStamped, topics.torque_cmd('smc'),
                              lambda m: cmds.append(m.wrench.torque.z), 100)
    probe.create_subscription(String, topics.controller_status('smc'),
                              lambda m: statuses.extend(expand(json.loads(m.data))), 100)
    state_pub = probe.create_publisher(JointState, topics.JOINT_STATE, 10)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.controller is not None and node.timer is None
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.timer is not None
        # No state yet: safe torque and an error status.
        harness.spin_until(executor, lambda: statuses, 10.0, 'a status')
        assert statuses[-1]['status'] == 'no_state' and cmds[-1] == 0.0
        # ... warned through the node's own throttle (belt_ros.guard.ThrottledLog): one line,
        # the next steps held back without a look at rclpy's logger (which inspects the
        # caller's frame on every call, throttled or not).
        harness.spin_until(executor, lambda: (node.guard.log.held_back('step:no_state') or 0)
                           >= 3, 10.0, 'no_state steps held back by the throttle')
        # Non-finite state: still a finite (safe) command.
        harness.spin_until(executor, lambda: state_pub.get_subscription_count() > 0, 10.0,
                           'state subscription')

        def publish(alpha):
            m = JointState(name=[topics.JOINT_NAME], position=[alpha], velocity=[0.0],
                           effort=[0.0])
            m.header.stamp = node.get_clock().now().to_msg()
            state_pub.publish(m)
        n = len(statuses)
        publish(math.nan)
        harness.spin_until(executor, lambda: any(s['status'] == 'invalid_state'
                                                 for s in statuses[n:]), 10.0, 'invalid')
        assert all(math.isfinite(u) for u in cmds) and cmds[-1] == 0.0
        n = len(statuses)
        time.sleep(0.011)  # phase-locked: one computation per 10 ms period, so a new period
        publish(0.5)
        harness.spin_until(executor, lambda: any(s['status'] == 'ok' for s in statuses[n:]),
                           10.0, 'a computed command')
        assert cmds[-1] != 0.0
        # Deactivate: timer off and exactly one safe command.
        n = len(cmds)
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.timer is None
        harness.spin_until(executor, lambda: len(cmds) > n, 10.0, 'the safe command')
        assert cmds[-1] == 0.0
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert node.controller is None and node.cmd_pub is None
    finally:
        executor.remove_node(node)
        executor.remove_node(probe)
        probe.destroy_node()
        node.destroy_node()


def test_controller_bad_config_fails_configure(rclpy_context):
    node = SmcNode(context=rclpy_context, parameter_overrides=[
        Parameter('eta', value=50.0), Parameter('phi', value=0.2)])
    try:
        assert 'phi' in node.bridge.problem
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
        # Fix it live (a whole set), then configure succeeds.
        res = node.set_parameters_atomically([Parameter('eta', value=2.0)])
        assert res.successful, res.reason
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    finally:
        node.destroy_node()


@pytest.mark.parametrize('first,second', [('paper', 'adaptive'), ('adaptive', 'paper'),
                                          ('recommended', 'paper')])
def test_mpc_preset_change_applies_whole_or_nothing(rclpy_context, first, second):
    """`ros2 param set /belt_mpc preset X`: the pre-set callback expands X into its tuning
    values and rclpy applies the expansion as one set, so the node ends with exactly X's
    values even where an item alone would be invalid against the old ones."""
    from belt_core.mpc import MPC_PRESETS
    from belt_mpc_node.mpc_node import MpcNode
    node = MpcNode(context=rclpy_context,
                   parameter_overrides=[Parameter('preset', value=first)])
    try:
        if first == 'adaptive':
            # A tuned value that only the whole target makes consistent again: with N = 5
            # (paper) a near_horizon of 10 is invalid while schedule is still 'adaptive'.
            (res,) = node.set_parameters([Parameter('near_horizon', value=10)])
            assert res.successful, res.reason
        results = node.set_parameters([Parameter('preset', value=second)])
        assert all(r.successful for r in results), [r.reason for r in results]
        want = MPC_PRESETS[second](PAPER_PLANT)
        for name in ('horizon', 'terminal', 'q_alpha_dot', 'schedule', 'near_horizon'):
            assert node.get_parameter(name).value == getattr(want, name), (second, name)
        cfg = node.bridge.config
        assert cfg.preset == second and cfg.params == want.replace(ts=cfg.params.ts)
    finally:
        node.destroy_node()


def test_mpc_solver_parameter_is_validated_and_live(rclpy_context):
    """`solver` lists its allowed values, rejects others with a reason, and rebuilds live."""
    from belt_core.mpc_params import SOLVERS
    from belt_mpc_node.mpc_node import MpcNode
    node = MpcNode(context=rclpy_context, parameter_overrides=[Parameter('autostart',
                                                                         value=False)])
    try:
        desc = node.describe_parameter('solver')
        assert all(s in desc.additional_constraints for s in SOLVERS), desc
        assert node.get_parameter('solver').value == 'daqp'  # the presets' default
        (res,) = node.set_parameters([Parameter('solver', value='quadprog')])
        assert not res.successful and 'solver' in res.reason, res.reason
        assert node.get_parameter('solver').value == 'daqp'  # the old value stays
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.controller.qp.name == 'daqp'
        (res,) = node.set_parameters([Parameter('solver', value='osqp')])
        assert res.successful, res.reason
        node.apply_pending()  # what the next tick does first
        assert node.controller.params.solver == 'osqp' and node.controller.qp.name == 'osqp'
    finally:
        node.destroy_node()


def test_plant_stamps_are_on_its_timers_phase_and_a_resync_keeps_the_grid(rclpy_context):
    # The first wake-up puts the tick grid on the timer's own phase: the sample it steps is
    # stamped with the instant the timer was due (rcl keeps a timer's calls on start +
    # k*period), at most one tick before now. A stall of 0.2 s (200 ticks, beyond
    # MAX_CATCH_UP): one tick is stepped, the stamps jump by a whole number of ticks and stay
    # on the timer's phase, the new sample again at most one tick behind wall time.
    node = PlantNode(context=rclpy_context)
    try:
        dt = node.dt_ns

        def timer_phase():  # now + the timer's time until its next call, modulo dt, read
            for _ in range(20):  # between two clock reads less than 20 us apart
                before = node.get_clock().now().nanoseconds
                until = node.timer.time_until_next_call()
                if node.get_clock().now().nanoseconds - before < 20_000:
                    return (before + until) % dt
            raise AssertionError('no clock reads within 20 us of each other in 20 tries')

        def off(stamp):  # |stamp - the timer's phase|, modulo dt, ns
            return abs((stamp - timer_phase() + dt // 2) % dt - dt // 2)

        time.sleep(0.0004)  # so a grid put on the wake-up's own clock would be >= 0.4 ms off
        node._on_timer()
        assert node.ticks == 1
        # the plant and the check each read the phase to 20 us
        assert off(node.stamp_ns()) < 40_000
        assert 0 <= node.get_clock().now().nanoseconds - node.stamp_ns() < dt + 50_000_000
        for _ in range(3):  # woken again at once (a test, not the timer): a sample is never
            node._on_timer()  # stepped before its instant
            assert node.stamp_ns() <= node.get_clock().now().nanoseconds
        # The stall: wall time ran on 0.2 s (the grid's and the stamps' origins move back)
        node._grid0_ns -= 200_000_000
        node.origin_ns -= 200_000_000
        before = node.stamp_ns()
        ticks = node.ticks
        node._on_timer()
        after, now = node.stamp_ns(), node.get_clock().now().nanoseconds
        assert node.ticks == ticks + 1  # resynced: stepped once, not 200 times
        assert (after - before) % dt == 0 and after - before >= 150 * dt
        assert off(after) < 40_000
        assert 0 <= now - after < dt + 50_000_000  # the check's own run time on a slow day
    finally:
        node.destroy_node()


def test_a_change_is_built_once_and_applied_as_validated(rclpy_context):
    """ParameterBridge builds the config of a change once: _on_set's validation build is the
    one applied (a storm of requests cost the executor two builds each). A change another
    callback refuses after the bridge accepted it is not applied, and the next one is built
    from the values in force."""
    from belt_ros.params import ParameterBridge
    from belt_ros.params import ParamSpec
    from rcl_interfaces.msg import SetParametersResult
    node = Node('bridge_probe', context=rclpy_context)
    builds = []

    def build(values):
        if values['gain'] > 10.0:
            raise ParameterError('gain', values['gain'], '<= 10')
        builds.append(dict(values))
        return ('cfg', values['gain'], values['offset'])

    try:
        # rclpy calls the newest callback first: the bridge's, then this veto.
        veto = {'on': False}
        node.add_on_set_parameters_callback(
            lambda params: SetParametersResult(successful=not veto['on'], reason='vetoed'))
        bridge = ParameterBridge(node, [ParamSpec('gain', 1.0, 'A gain, 1.'),
                                        ParamSpec('offset', 0.0, 'An offset, m.')], build)
        builds.clear()
        (res,) = node.set_parameters([Parameter('gain', value=2.0)])
        assert res.successful and len(builds) == 1
        assert bridge.take() == ('cfg', 2.0, 0.0) and bridge.take() is None
        (res,) = node.set_parameters([Parameter('gain', value=20.0)])
        assert not res.successful and 'gain' in res.reason and len(builds) == 1
        veto['on'] = True  # the bridge accepts, another callback refuses: nothing applied
        (res,) = node.set_parameters([Parameter('offset', value=3.0)])
        assert not res.successful and bridge.take() is None
        assert node.get_parameter('offset').value == 0.0 and bridge.config[2] == 0.0
        veto['on'] = False
        (res,) = node.set_parameters([Parameter('gain', value=4.0)])
        assert res.successful and bridge.take() == ('cfg', 4.0, 0.0)  # offset still 0.0
        (res,) = node.set_parameters([Parameter('offset', value=3.0)])
        assert res.successful and bridge.take() == ('cfg', 4.0, 3.0)
        assert len(builds) == 4  # one per change the bridge accepted (2, 3 vetoed, 4, 3)
    finally:
        node.destroy_node()
