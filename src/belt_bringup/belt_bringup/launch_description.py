"""The launch description shared by launch/belt_demo.launch.py and launch/belt_wrist.launch.py.

Imported only by those launch files (launch and launch_ros exist where ``ros2 launch`` does);
what gets started, with which parameters, is decided by ``belt_bringup.launch_plan`` (plain
Python, tested without launch).
"""

from belt_bringup import launch_plan
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch.substitutions import PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare
from launch_ros.utilities import make_namespace_absolute
from launch_ros.utilities import prefix_namespace


def _nodes(context):
    values = {name: LaunchConfiguration(name).perform(context)
              for name in launch_plan.ARGUMENT_NAMES}
    # A parent launch file's PushRosNamespace prefixes ours, as launch_ros does for the nodes.
    base = context.launch_configurations.get('ros_namespace', None)
    namespace = make_namespace_absolute(prefix_namespace(base, values['namespace'])) or '/'
    override_file = launch_plan.write_overrides(values, namespace)
    ros_args = ['--log-level', values['log_level']]
    return [Node(package=p.package, executable=p.executable, name=p.name,
                 namespace=values['namespace'], output='screen', arguments=list(p.arguments),
                 ros_arguments=ros_args, parameters=list(p.params_files))
            for p in launch_plan.processes(values, override_file)]


def _config(name):
    return PathJoinSubstitution([FindPackageShare('belt_bringup'), 'config', name])


def generate(default_params_file, defaults=None):
    """LaunchDescription: the arguments of launch_plan.ARGUMENTS, then the nodes.

    ``defaults`` changes the default of other arguments ({name: value}); a value ending in
    ``.yaml`` is a file of belt_bringup's config/.
    """
    defaults = dict(defaults or {}, params_file=default_params_file)
    args = []
    for name, default, description in launch_plan.ARGUMENTS:
        if name in defaults:
            default = defaults[name]
            if default.endswith('.yaml'):
                description += f' Default: config/{default} of belt_bringup.'
                default = _config(default)
        args.append(DeclareLaunchArgument(name, default_value=default,
                                          description=description))
    return LaunchDescription(args + [OpaqueFunction(function=_nodes)])
