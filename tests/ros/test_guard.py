"""Tier 2: belt_ros.guard with real rclpy in-process (no DDS peer needed), and its pure parts."""

from belt_bag.record_node import pick_type
from belt_core.cdr import read_joint_state
from belt_ros.controller_node import parse_joint_state
from belt_ros.guard import GuardedNode
from belt_ros.guard import Rejected
from belt_ros.guard import ThrottledLog
from belt_verify.inputs import mutate
from builtin_interfaces.msg import Time
import pytest
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros


class _Lines:
    """Collects what ThrottledLog writes (our own class under test, not a ROS stand-in)."""

    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)

    info = error = warning


def test_throttled_log_says_how_many_it_held_back():
    now = [0.0]
    out = _Lines()
    log = ThrottledLog(out, period=2.0, clock=lambda: now[0])
    for k in range(50):  # 50 trips in 1 s: one line
        now[0] = k * 0.02
        log('trip', 'warning', 'watchdog')
    assert out.lines == ['watchdog']
    now[0] = 2.5
    log('trip', 'warning', 'watchdog')
    assert len(out.lines) == 2 and '49 more like this' in out.lines[1]
    assert log.held_back('trip') == 0 and log.held_back('never') is None
    now[0] = 2.6
    log('trip', 'warning', 'watchdog')
    assert log.held_back('trip') == 1
    log('other', 'error', 'a different key is not held back')
    assert len(out.lines) == 3


class _Victim(GuardedNode, Node):
    def __init__(self, context):
        super().__init__('guard_victim', context=context)
        self.got = []
        self.sub = self.create_subscription(JointState, 'js', self.on_state, 10)
        self.srv = self.create_service(Trigger, 'boom', self.on_boom)
        self.guard_existing()

    def on_state(self, msg):
        if not msg.name:
            raise Rejected('no_name', 'state without names')
        if msg.name == ['crash']:
            raise ZeroDivisionError('a bug met by input')
        self.got.append(msg)

    def on_boom(self, request, response):
        raise RuntimeError('handler bug')


def test_guarded_callbacks_count_and_survive(rclpy_context):
    node = _Victim(rclpy_context)
    try:
        good = serialize_message(JointState(name=['belt_torsion'], position=[0.1],
                                            velocity=[0.0], effort=[0.0]))
        call = node.sub.callback  # what the executor calls with the raw bytes
        for data in (b'\x00\x01\x00\x00\xff\xff', good,
                     serialize_message(JointState()), serialize_message(JointState(
                         name=['crash']))):
            call(data)
        assert len(node.got) == 1
        v = node.guard.values()
        assert v['rejected_malformed_total'] == 1 and v['rejected_no_name_total'] == 1
        assert v['callback_errors_total'] == 1
        response = node.srv.callback(Trigger.Request(), Trigger.Response())
        assert response.success is False  # the default response, not an exception
        assert node.guard.values()['callback_errors_total'] == 2
    finally:
        node.destroy_node()


@pytest.mark.parametrize('msg, key', [
    (JointState(), 'malformed_state'),
    (JointState(name=['wrist'], position=[0.1], velocity=[0.0], effort=[0.0]),
     'malformed_state'),
    (JointState(name=['belt_torsion'], position=[0.1, 0.2], velocity=[0.0], effort=[0.0]),
     'malformed_state'),
    (JointState(header=Header(stamp=Time(sec=-1)), name=['belt_torsion'], position=[0.1],
                velocity=[0.0], effort=[0.0]), 'bad_stamp'),
    (JointState(header=Header(stamp=Time(sec=1, nanosec=10**9)), name=['belt_torsion'],
                position=[0.1], velocity=[0.0], effort=[0.0]), 'bad_stamp'),
])
def test_parse_joint_state_rejects_malformed_with_the_reason(msg, key):
    with pytest.raises(Rejected) as err:
        parse_joint_state(read_joint_state(serialize_message(msg)))
    assert err.value.key == key


def test_parse_joint_state_uses_the_joint_by_name():
    msg = JointState(name=['other', 'belt_torsion'], position=[9.0, 0.1],
                     velocity=[9.0, -2.0], effort=[9.0, 0.5])
    stamp, x, effort = parse_joint_state(read_joint_state(serialize_message(msg)))
    assert list(x) == [0.1, -2.0] and effort == 0.5


def test_pick_type_prefers_the_project_type():
    js = 'sensor_msgs/msg/JointState'
    assert pick_type('/belt/joint_state', ['std_msgs/msg/String', js]) == js
    assert pick_type('/belt/joint_state', ['std_msgs/msg/String']) is None
    assert pick_type('/other', ['std_msgs/msg/String']) == 'std_msgs/msg/String'
    assert pick_type('/other', ['std_msgs/msg/String', js]) is None


def test_mutations_stay_non_empty_and_most_do_not_decode():
    import random
    rng = random.Random(0)
    good = serialize_message(JointState(name=['belt_torsion'], position=[0.1],
                                        velocity=[0.0], effort=[0.0]))
    fails = 0
    for _ in range(300):
        _, data = mutate(good, rng)
        assert data  # an empty payload would stall the sender's own reliable stream
        try:
            deserialize_message(data, JointState)
        except Exception:  # noqa: B902 - RMWError
            fails += 1
    assert fails > 100, fails  # most mutations are malformed; some decode (flipped values)


def test_gc_pauses_count_and_time_each_generation():
    """belt_core.gcpause against the collector itself: gc.collect(g) runs exactly one collection
    of generation g (its callbacks fire once), timed with a clock that advances 2 ms a call."""
    import gc
    from belt_core import gcpause
    ticks = iter(range(0, 10**6, 2))
    pauses = gcpause.GcPauses(clock=lambda: next(ticks) * 1e-3).install()
    try:
        gc.collect(0)
        gc.collect(2)
        gc.collect(2)
    finally:
        pauses.uninstall()
    assert pauses.count[0] >= 1 and pauses.count[2] == 2  # gen 0 may also run on its own
    assert pauses.max_s[2] == pytest.approx(2e-3)
    values = pauses.report()
    assert values['gc_full_collections_total'] == 2
    assert values['gc_full_pause_max_ms'] == pytest.approx(2.0)
    assert pauses._callback not in gc.callbacks


def test_gc_freeze_moves_the_heap_out_of_the_scans():
    import gc
    from belt_core import gcpause
    assert gcpause.freeze_wanted({}) and gcpause.freeze_wanted({'BELT_GC_FREEZE': '1'})
    assert not gcpause.freeze_wanted({'BELT_GC_FREEZE': ' Off '})
    before = gc.get_freeze_count()
    try:
        frozen = gcpause.freeze()
        assert frozen > before and frozen == gc.get_freeze_count()
        assert len(gc.get_objects()) < frozen  # a full collection now walks only the rest
        # report() gives the count freeze() saw, without walking the frozen heap again
        assert gcpause.GcPauses().report()['gc_frozen_objects'] == frozen
    finally:
        gc.unfreeze()
