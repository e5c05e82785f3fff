"""The flags of ``belt_record`` / ``belt_replay``, as ``ros2 bag record`` / ``play`` spell them.

Each flag is a short way to set one of the node's ROS parameters (``PARAMS`` of record_node /
replay_node), so both ways work and the flag wins when both are given:

    belt_record -o bags/run1 /belt/joint_state /diagnostics
    belt_record --ros-args -p output:=bags/run1 -p topics:="['/belt/joint_state']"

Only the program's own arguments are parsed here; ``--ros-args ... [--]`` belongs to rcl
and only that part reaches ``rclpy.init`` (``belt_ros.usage.split_args``). A bad flag or
value ends the program before rclpy starts, with one line ``<prog>: error: ...`` on stderr
and exit code 2; ``-h`` / ``--help`` prints the usage and the ROS parameters and exits 0.
"""

import argparse
import re
import sys

from belt_ros.usage import ROS_ARGS_USAGE
from belt_ros.usage import ros_args  # noqa: F401 (main() passes it to rclpy.init)
from belt_ros.usage import user_args

EXIT_USAGE = 2
ROS2_BAG_CLOCK_HZ = 40.0  # ros2 bag play --clock without a value publishes at 40 Hz


class Exit(Exception):
    """End the program before rclpy starts: ``text`` to stdout (code 0) or stderr."""

    def __init__(self, code, text):
        super().__init__(text)
        self.code = code
        self.text = text

    def emit(self):
        (sys.stdout if self.code == 0 else sys.stderr).write(self.text)
        return self.code


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise Exit(EXIT_USAGE, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


def _positive(kind, what):
    def convert(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{what}: {text!r} is not a number') from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f'{what}: {text!r} must be > 0')
        return value
    return convert


def _non_negative(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f'{text!r} must be >= 0')
    return value


def _regex(text):
    try:
        re.compile(text)
    except re.error as exc:
        raise argparse.ArgumentTypeError(f'bad regular expression {text!r}: {exc}') from None
    return text


def _remap(text):
    src, sep, dst = text.partition(':=')
    if not sep or not src or not dst:
        raise argparse.ArgumentTypeError(f"remap {text!r}: expected 'from:=to'")
    return text


def _params_help(params):
    lines = ['', 'ROS parameters (--ros-args -p NAME:=VALUE; a flag above wins over the same '
             'parameter):']
    for name, (default, desc) in params.items():
        lines.append(f'  {name} (default {default!r}): {desc}')
    lines.append('See docs/bags.md.')
    return '\n'.join(lines) + '\n'


def _parse(parser, params, args):
    ns = parser.parse_intermixed_args(user_args(args))
    if ns.help:
        raise Exit(0, parser.format_help() + _params_help(params))
    return ns


def record_parser():
    ap = _Parser(prog='belt_record', add_help=False,
                 usage=f'belt_record [-h] [-o DIR] [-a | TOPIC ... | -e REGEX] [-x REGEX] '
                       f'[-d S] [-b BYTES] {ROS_ARGS_USAGE}',
                 description='Record topics into a rosbag2-compatible MCAP bag (the flags of '
                             'ros2 bag record -s mcap). Without topic names, -a or -e, every '
                             'topic is recorded. SIGINT finishes the bag.')
    ap.add_argument('-h', '--help', action='store_true', help='print this help and exit')
    ap.add_argument('topic_names', nargs='*', metavar='TOPIC', help='topics to record')
    ap.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                    help='topics to record (same as the positional names)')
    ap.add_argument('-a', '--all', action='store_true', help='record every topic')
    ap.add_argument('-e', '--regex', type=_regex, metavar='REGEX',
                    help='record the topics matching REGEX (re.search)')
    ap.add_argument('-x', '--exclude-regex', type=_regex, metavar='REGEX',
                    help='do not record the topics matching REGEX')
    ap.add_argument('--include-hidden-topics', action='store_true',
                    help='also record hidden topics (a name token starting with _)')
    ap.add_argument('-o', '--output', metavar='DIR',
                    help='bag directory to create (must not exist or be empty), or a .mcap '
                         'file path; default bags/belt_<date>_<time>')
    ap.add_argument('-s', '--storage', default='mcap', metavar='ID',
                    help='storage plugin: mcap (the only one)')
    ap.add_argument('-d', '--max-bag-duration', type=_positive(float, '--max-bag-duration'),
                    metavar='S', help='start a new file after S seconds')
    ap.add_argument('-b', '--max-bag-size', type=_positive(int, '--max-bag-size'),
                    metavar='BYTES', help='start a new file after BYTES bytes')
    return ap


def record_overrides(args, params):
    """Parameter overrides {name: value} from belt_record's flags (raises Exit)."""
    ap = record_parser()
    ns = _parse(ap, params, args)
    names = list(ns.topic_names) + list(ns.topics)
    if ns.storage != 'mcap':
        ap.error(f'--storage {ns.storage!r}: only mcap is written')
    if ns.all and (names or ns.regex):
        ap.error('-a records every topic: give -a, topic names or -e, not two of them')
    if names and ns.regex:
        ap.error('give topic names or -e REGEX, not both')
    out = {}
    if names:
        out['topics'] = names
    elif ns.all:
        out['topics'] = ['']
    if ns.regex:
        out['regex'] = ns.regex
    if ns.exclude_regex:
        out['exclude_regex'] = ns.exclude_regex
    if ns.include_hidden_topics:
        out['include_hidden'] = True
    if ns.output:
        out['output'] = ns.output
    if ns.max_bag_duration:
        out['split_duration'] = float(ns.max_bag_duration)
    if ns.max_bag_size:
        out['split_size'] = int(ns.max_bag_size)
    return out


def replay_parser():
    ap = _Parser(prog='belt_replay', add_help=False,
                 usage=f'belt_replay [-h] [BAG] [-r RATE] [-l] [--clock [HZ]] '
                       f'[--topics TOPIC ...] [--start-offset S] [-m FROM:=TO ...] [-d S] '
                       f'{ROS_ARGS_USAGE}',
                 description="Publish a bag's messages with their original timing (the flags "
                             'of ros2 bag play). Exit 0 done, 2 unreadable bag or bad '
                             'arguments, 3 replayed up to a truncated part.')
    ap.add_argument('-h', '--help', action='store_true', help='print this help and exit')
    ap.add_argument('bag_path', nargs='?', metavar='BAG', help='bag directory or .mcap file')
    ap.add_argument('-r', '--rate', type=_positive(float, '--rate'), metavar='RATE',
                    help='playback speed factor (2.0 = twice as fast)')
    ap.add_argument('-l', '--loop', action='store_true', help='start over at the end')
    ap.add_argument('--clock', nargs='?', const=ROS2_BAG_CLOCK_HZ,
                    type=_positive(float, '--clock'), metavar='HZ',
                    help=f'publish /clock with the bag time at HZ (default '
                         f'{ROS2_BAG_CLOCK_HZ:g})')
    ap.add_argument('--topics', nargs='+', metavar='TOPIC', help='replay only these topics')
    ap.add_argument('--start-offset', type=_non_negative, metavar='S',
                    help='start S seconds into the bag')
    ap.add_argument('-m', '--remap', '--remappings', nargs='+', type=_remap,
                    metavar='FROM:=TO', help='publish bag topic FROM as TO')
    ap.add_argument('-d', '--delay', type=_non_negative, metavar='S',
                    help='wait S seconds after creating the publishers')
    return ap


def replay_overrides(args, params):
    """Parameter overrides {name: value} from belt_replay's flags (raises Exit)."""
    ns = _parse(replay_parser(), params, args)
    out = {}
    if ns.bag_path:
        out['bag'] = ns.bag_path
    if ns.rate is not None:
        out['rate'] = float(ns.rate)
    if ns.loop:
        out['loop'] = True
    if ns.clock is not None:
        out['clock'] = float(ns.clock)
    if ns.topics:
        out['topics'] = list(ns.topics)
    if ns.start_offset is not None:
        out['start_offset'] = float(ns.start_offset)
    if ns.remap:
        out['remap'] = list(ns.remap)
    if ns.delay is not None:
        out['delay'] = float(ns.delay)
    return out


def as_parameters(overrides):
    """rclpy Parameters for ``Node(parameter_overrides=...)``."""
    from rclpy.parameter import Parameter
    return [Parameter(name, value=value) for name, value in overrides.items()]
