"""belt_composed: belt_plant, belt_mpc and belt_smc in ONE process on ONE executor.

The ros2_control arrangement: the plant and both controllers share a process and a
single-threaded executor, so a control step never waits for the OS to schedule another
process. The node classes are the same ones the separate executables run (``PlantNode``,
``MpcNode``, ``SmcNode``), unchanged; topics, services and parameters are the same, so a probe,
``ros2 param set /belt_plant active_controller smc`` or a bag recorder cannot tell the
difference. The separate executables stay as they are.

    python -m belt_bringup.composed --ros-args --params-file config/paper.yaml
    belt_composed --ros-args -p executor:=events       # once registered as a console script

Parameters come from ``--ros-args`` as for any node: ``-p name:=value`` reaches all three nodes
(only use it for shared ones, e.g. the model, ``executor``); give a node its own value through a
params file under its node name (``belt_mpc: ros__parameters: rate_hz: 250.0``).

The executor is belt_plant's ``executor`` parameter (``single_threaded`` | ``events``). The
controllers are configured and activated here when their ``autostart`` is true, as their own
``main()`` would. SIGINT stops the executor; every node is destroyed and the process exits 0.
"""

import sys

from belt_mpc_node.mpc_node import MpcNode
from belt_plant_node.plant_node import PlantNode
from belt_ros.runtime import autostart
from belt_ros.runtime import run_nodes
from belt_ros.usage import ROS_ARGS_USAGE
from belt_smc_node.smc_node import SmcNode

CONTROLLER_CLASSES = (MpcNode, SmcNode)


def main(args=None):
    def build():
        nodes = []
        # Controllers first: the plant's wall-clock timer starts when it is built, so building
        # it last keeps the controllers' construction (the QP set-up) out of its first ticks.
        for cls in CONTROLLER_CLASSES:
            node = cls()
            nodes.append(node)
            autostart(node)
        plant = PlantNode()
        nodes.append(plant)
        kind = plant.get_parameter('executor').value
        for node in nodes[:-1]:
            if node.executor_kind != kind:
                node.get_logger().warn(f'executor={node.executor_kind} ignored: composed, '
                                       f'all nodes share the executor of belt_plant ({kind})')
        plant.get_logger().info(f'belt_composed: {", ".join(n.get_name() for n in nodes)} '
                                f'in one process on one {kind} executor')
        return nodes, kind
    return run_nodes('belt_composed', build, args, usage=usage)


def usage():
    """``--help``: the three nodes' help texts under one usage line."""
    from belt_plant_node import plant_node
    head = ('usage: belt_composed [-h] ' + ROS_ARGS_USAGE + '\n\n'
            'belt_plant, belt_mpc and belt_smc in one process on one executor (the executor '
            "is belt_plant's executor parameter).\nA -p NAME:=VALUE reaches all three nodes; "
            'give one node a value with -p NODE:NAME:=VALUE (e.g. -p belt_mpc:preset:='
            'recommended).\n')
    parts = [plant_node.usage()] + [cls.usage() for cls in CONTROLLER_CLASSES]
    return head + ''.join('\n==== ' + p.split('\n', 1)[1].lstrip('\n') for p in parts)


if __name__ == '__main__':
    sys.exit(main())
