"""Fixtures shared by all test tiers (see harness.py for the isolation rules)."""

import os

import pytest

import harness

# rclpy in this process (tier 2) must never leave the machine either.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of this test's own."""
    return harness.next_domain_id()


@pytest.fixture
def ros_env(domain_id, tmp_path):
    """Environment dict for ROS processes of this test."""
    return harness.ros_environ(domain_id, tmp_path / 'roslog')


@pytest.fixture
def procs(ros_env, tmp_path):
    """Start processes with ``procs.start([...])``; all are stopped by PID at teardown."""
    group = harness.ProcGroup(ros_env, tmp_path / 'proc')
    yield group
    group.stop_all()


@pytest.fixture
def rclpy_context(domain_id, tmp_path):
    """A private, initialised rclpy Context on this test's domain (tier 2)."""
    import rclpy
    from rclpy.context import Context
    os.environ['ROS_LOG_DIR'] = str(tmp_path / 'roslog')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def pytest_collection_modifyitems(config, items):
    """Give each multi-process test one retry, visibly.

    Real DDS between processes on a 2-core machine sees scheduler stalls of tens of ms (and,
    rarely, a whole process paused for longer); a test that fails twice in a row is a failure,
    a single retry is listed as 'R' in the summary (-ra) so it is never silent.
    ``BELT_TEST_RERUNS=0`` turns the retry off, to see why a test needed it.
    """
    reruns = int(os.environ.get('BELT_TEST_RERUNS', '1'))
    for item in items:
        if reruns > 0 and (item.get_closest_marker('e2e') is not None
                           or '/e2e/' in str(item.fspath)):
            item.add_marker(pytest.mark.flaky(reruns=reruns, reruns_delay=1))
