"""Tier 1: belt_record / belt_replay flags (ros2 bag spelling) -> their ROS parameters."""

from belt_bag import cli
from belt_bag.record_node import PARAMS as RECORD_PARAMS
from belt_bag.replay_node import PARAMS as REPLAY_PARAMS
import pytest


def record(*argv):
    return cli.record_overrides(['belt_record', *argv], RECORD_PARAMS)


def replay(*argv):
    return cli.replay_overrides(['belt_replay', *argv], REPLAY_PARAMS)


def test_record_flags_map_to_parameters():
    assert record('-o', 'bags/run1', '/belt/joint_state', 'belt/mpc/torque_cmd',
                  '-x', 'status$', '-d', '2.5', '-b', '1000000') == {
        'output': 'bags/run1', 'topics': ['/belt/joint_state', 'belt/mpc/torque_cmd'],
        'exclude_regex': 'status$', 'split_duration': 2.5, 'split_size': 1000000}
    assert record('-a', '--include-hidden-topics') == {'topics': [''], 'include_hidden': True}
    assert record('-e', '^/belt/', '--output', 'x.mcap') == {
        'regex': '^/belt/', 'output': 'x.mcap'}
    assert record('--topics', '/a', '/b') == {'topics': ['/a', '/b']}
    assert record() == {}  # the ROS parameters (or their defaults) decide


def test_ros_args_are_not_flags():
    # Inside --ros-args ... -- everything is rcl's, even a value that looks like a flag.
    assert record('--ros-args', '-p', 'output:=--help', '-r', '__ns:=/x', '--',
                  '/t') == {'topics': ['/t']}
    assert replay('--ros-args', '-p', 'rate:=3.0') == {}


def test_replay_flags_map_to_parameters():
    assert replay('bags/run1', '-r', '2', '-l', '--clock', '--topics', '/belt/joint_state',
                  '--start-offset', '0.5', '-m', '/a:=/b', '/c:=/d', '-d', '1') == {
        'bag': 'bags/run1', 'rate': 2.0, 'loop': True, 'clock': cli.ROS2_BAG_CLOCK_HZ,
        'topics': ['/belt/joint_state'], 'start_offset': 0.5, 'remap': ['/a:=/b', '/c:=/d'],
        'delay': 1.0}
    assert replay('b', '--clock', '100') == {'bag': 'b', 'clock': 100.0}


@pytest.mark.parametrize('argv,fragment', [
    (['-a', '/t'], '-a records every topic'),
    (['/t', '-e', 'x'], 'not both'),
    (['-e', '('], 'bad regular expression'),
    (['-d', '0'], 'must be > 0'),
    (['-b', 'big'], 'not a number'),
    (['-s', 'sqlite3'], 'only mcap'),
    (['--max-cache-size', '1'], 'unrecognized arguments'),
])
def test_record_rejects_with_one_line(argv, fragment):
    with pytest.raises(cli.Exit) as info:
        record(*argv)
    assert info.value.code == cli.EXIT_USAGE
    assert fragment in info.value.text and info.value.text.count('\n') == 1, info.value.text
    assert info.value.text.startswith('belt_record: error: ')


@pytest.mark.parametrize('argv,fragment', [
    (['b', '-r', '0'], 'must be > 0'),
    (['b', '-r', '-1'], 'must be > 0'),
    (['b', '--start-offset', '-2'], 'must be >= 0'),
    (['b', '-m', 'a=b'], "expected 'from:=to'"),
    (['b', '--clock', '0'], 'must be > 0'),
    (['a', 'b'], 'unrecognized arguments'),
])
def test_replay_rejects_with_one_line(argv, fragment):
    with pytest.raises(cli.Exit) as info:
        replay(*argv)
    assert info.value.code == cli.EXIT_USAGE
    assert fragment in info.value.text and info.value.text.count('\n') == 1, info.value.text


@pytest.mark.parametrize('parse,params', [(record, RECORD_PARAMS), (replay, REPLAY_PARAMS)])
def test_help_lists_flags_and_every_parameter(parse, params):
    with pytest.raises(cli.Exit) as info:
        parse('--help')
    assert info.value.code == 0 and info.value.text.startswith('usage: ')
    for name in params:
        assert f'  {name} (default ' in info.value.text, name
