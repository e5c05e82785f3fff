"""belt_composed: belt_plant, belt_mpc and belt_smc in ONE process on ONE executor.

The ros2_control arrangement: the plant and both controllers share a process and a
single-threaded executor, so a control step never waits for the OS to schedule another
process. The node classes are the same ones the separate executables run (``PlantNode``,
``MpcNode``, ``SmcNode``), unchanged; topics, services and parameters are the same, so a probe,
``ros2 param set /belt_plant active_controller smc`` or a bag recorder cannot tell the
difference. The separate executables stay as they are.

``--sources mpc,smc,excite`` chooses the command sources hosted, of the registry's kinds
(``belt_core.kinds``; default: the feedback controllers mpc, smc); ``excite`` adds the
excitation source ``belt_excitation`` (its node class, the one its executable runs).

    python -m belt_control.composed --ros-args --params-file config/paper.yaml
    belt_composed --ros-args -p executor:=events       # once registered as a console script
    belt_composed --sources mpc,smc,excite --ros-args --params-file config/paper.yaml

Parameters come from ``--ros-args`` as for any node: ``-p name:=value`` reaches all three nodes
(only use it for shared ones, e.g. the model, ``executor``); give a node its own value through a
params file under its node name (``belt_mpc: ros__parameters: rate_hz: 250.0``).

The executor is belt_plant's ``executor`` parameter (``single_threaded`` | ``events``). The
controllers are configured and activated here when their ``autostart`` is true, as their own
``main()`` would. SIGINT stops the executor; every node is destroyed and the process exits 0.
"""

import sys

from belt_core import kinds
from belt_core import topics
from belt_plant_node.plant_node import PlantNode
from belt_ros.runtime import autostart
from belt_ros.runtime import run_nodes
from belt_ros.usage import ROS_ARGS_USAGE
from belt_ros.usage import sources_arg
from belt_ros.usage import wants_help


def node_classes(sources):
    """The node classes of ``sources`` (imported now, from the node packages)."""
    return [kinds.node_class(k) for k in sources]


def main(args=None):
    sources = kinds.DEFAULT_HOSTED if wants_help(args) else sources_arg('belt_composed', args)

    def build():
        nodes = []
        # Controllers first: the plant's wall-clock timer starts when it is built, so building
        # it last keeps the controllers' construction (the QP set-up) out of its first ticks.
        for kind, cls in zip(sources, node_classes(sources)):
            node = cls()
            nodes.append(node)
            if kinds.get(kind).lifecycle:
                autostart(node)
        plant = PlantNode()
        nodes.append(plant)
        kind = plant.get_parameter('executor').value
        for node in nodes[:-1]:
            if getattr(node, 'executor_kind', None) not in (None, kind):
                node.get_logger().warn(f'executor={node.executor_kind} ignored: composed, '
                                       f'all nodes share the executor of belt_plant ({kind})')
        plant.get_logger().info(f'belt_composed: {", ".join(n.get_name() for n in nodes)} '
                                f'in one process on one {kind} executor')
        return nodes, kind
    return run_nodes('belt_composed', build, args, usage=usage)


def usage():
    """``--help``: the three nodes' help texts under one usage line."""
    from belt_plant_node import plant_node
    nodes = ', '.join((topics.PLANT_NODE,) + tuple(kinds.node_of(k) for k in kinds.DEFAULT_HOSTED))
    head = ('usage: belt_composed [-h] [--sources KIND,...] ' + ROS_ARGS_USAGE + '\n\n'
            f'{nodes} in one process on one executor (the executor '
            "is belt_plant's executor parameter).\nA -p NAME:=VALUE reaches every node; "
            'give one node a value with -p NODE:NAME:=VALUE (e.g. -p belt_mpc:preset:='
            'recommended).\n--sources: the command sources hosted, of '
            + ', '.join(kinds.ALL) + ' (default: ' + ','.join(kinds.DEFAULT_HOSTED) + '; '
            + ','.join(kinds.ALL) + ' adds the excitation source).\n')
    parts = [plant_node.usage()] + [cls.usage() for cls in node_classes(kinds.DEFAULT_HOSTED)]
    return head + ''.join('\n==== ' + p.split('\n', 1)[1].lstrip('\n') for p in parts)


if __name__ == '__main__':
    sys.exit(main())
