"""``--help`` of the beltdrive executables, generated from what they declare.

A node's help lists its parameters straight from the ``ParamSpec`` rows it declares (so the
text cannot drift from the descriptors ``ros2 param describe`` shows), the topics and services
it uses, and a pointer to docs/nodes.md.

Only the program's own arguments are searched for ``-h`` / ``--help``: everything inside a
``--ros-args ... [--]`` section belongs to rcl and is left alone (``split_args``), so
``--ros-args -p output:=--help`` or a remap whose value looks like a flag is never taken for a
request for help.
"""

import sys

HELP_FLAGS = ('-h', '--help')
DOCS = 'docs/nodes.md'
ROS_ARGS_USAGE = ('[--ros-args [--params-file FILE] [-p NAME:=VALUE] [-p NODE:NAME:=VALUE] '
                  '[-r FROM:=TO] [--log-level LEVEL]]')


def split_args(args=None):
    """(program's own arguments, argv for rclpy.init) from ``args`` as for ``rclpy.init``.

    rcl's rule: ``--ros-args`` opens a ROS section, ``--`` closes it, the next ``--ros-args``
    opens another. The ROS sections go to rclpy only, so a program flag whose value contains
    ``:=`` (``--remap a:=b``) is never read by rcl as an old-style remap rule.
    """
    argv = list(sys.argv if args is None else args)
    own, ros = [], argv[:1]
    in_ros = False
    for arg in argv[1:]:
        if arg == '--ros-args':
            in_ros = True
            ros.append(arg)
        elif in_ros and arg == '--':
            in_ros = False
        elif in_ros:
            ros.append(arg)
        else:
            own.append(arg)
    return own, ros


def user_args(args=None):
    """The non-ROS arguments after the program name."""
    return split_args(args)[0]


def ros_args(args=None):
    """argv for ``rclpy.init``: the program name and the ``--ros-args`` sections only."""
    return split_args(args)[1]


def wants_help(args=None):
    """True if the program's own arguments (not the ROS ones) ask for help."""
    return any(a in HELP_FLAGS for a in user_args(args))


def sources_arg(prog, args=None):
    """The ``--sources KIND,...`` of the program's own arguments (belt_composed, belt_control):
    the command-source kinds to host, of the registry (``belt_core.kinds``), in its order;
    absent or empty: its default ones. A bad kind: argparse's error, exit status 2."""
    import argparse
    from belt_core import kinds
    ap = argparse.ArgumentParser(prog=prog, add_help=False)
    ap.add_argument('--sources', default='')
    own, _ = ap.parse_known_args(user_args(args))
    try:
        return kinds.parse_sources(own.sources)
    except ValueError as exc:
        ap.error(f'--sources: {exc}')


def _value(v):
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        return repr(v)
    return str(v)


def _kind(v):
    if isinstance(v, bool):
        return 'bool'
    if isinstance(v, int):
        return 'int'
    if isinstance(v, float):
        return 'double'
    if isinstance(v, str):
        return 'string'
    if isinstance(v, list):
        inner = _kind(v[0]) if v else 'string'
        return inner + '[]'
    return type(v).__name__


def parameter_lines(specs):
    """Lines describing each ``ParamSpec``: name, type, default, range, mutability, and the
    description of its ParameterDescriptor."""
    from belt_ros.params import descriptor
    lines = []
    for s in specs:
        facts = [_kind(s.default), 'default ' + _value(s.default)]
        if (s.low is not None or s.high is not None) and not isinstance(s.default, bool):
            lo = '-inf' if s.low is None else f'{s.low:g}'
            hi = 'inf' if s.high is None else f'{s.high:g}'
            facts.append(f'range [{lo}, {hi}]')
        facts.append('read-only' if s.read_only else 'live')
        lines.append(f'  {s.name} ({", ".join(facts)})')
        lines.append(f'      {descriptor(s).description}')  # as ros2 param describe shows
    return lines


def node_usage(prog, summary, sections, interfaces, notes=()):
    """The help text of a node executable.

    ``sections``: [(title, [ParamSpec, ...])]; ``interfaces``: lines naming topics/services.
    """
    lines = [f'usage: {prog} [-h] {ROS_ARGS_USAGE}', '', summary, '',
             'Parameters (ros2 param describe shows the same text; live = changeable at '
             'runtime with ros2 param set):']
    for title, specs in sections:
        if title:
            lines += ['', title]
        lines += parameter_lines(specs)
    lines += ['', 'Topics and services (relative names: a namespace moves them all):']
    lines += ['  ' + line for line in interfaces]
    lines += ['', 'Precedence: a -p NAME:=VALUE given after --params-file wins over a value '
              "of the file's /** section;", "a value under the file's node-named section "
              'wins over -p NAME:=VALUE: use -p NODE:NAME:=VALUE for it.']
    lines += list(notes)
    lines += [f'See {DOCS} for topics, QoS, lifecycle, presets and lockstep.']
    return '\n'.join(lines) + '\n'


def print_help(text):
    sys.stdout.write(text)
    sys.stdout.flush()
