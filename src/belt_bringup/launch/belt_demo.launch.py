"""Plant, MPC and SMC as three processes (for a real Jazzy install with launch_ros).

    ros2 launch belt_bringup belt_demo.launch.py
    ros2 launch belt_bringup belt_demo.launch.py params_file:=/path/wrist_belt.yaml \
        active_controller:=smc

The parameter file comes first, the launch arguments after it (navigation2 nav2_loopback_sim
style), so an argument overrides the file.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch.substitutions import PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    params_file = LaunchConfiguration('params_file')
    active = LaunchConfiguration('active_controller')
    use_sim_time = LaunchConfiguration('use_sim_time')
    lockstep = LaunchConfiguration('lockstep')
    mpc_preset = LaunchConfiguration('mpc_preset')
    smc_preset = LaunchConfiguration('smc_preset')
    log_level = LaunchConfiguration('log_level')
    args = [
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution(
                [FindPackageShare('belt_bringup'), 'config', 'paper.yaml']),
            description='ROS 2 parameter YAML for all three nodes (config/paper.yaml).'),
        DeclareLaunchArgument('active_controller', default_value='mpc',
                              description='Controller the plant applies: mpc, smc or none.'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description='Deterministic lockstep plant and controllers.'),
        # Declared after lockstep: its default is the lockstep value (lockstep needs sim time).
        DeclareLaunchArgument('use_sim_time', default_value=lockstep,
                              description='Controllers follow /clock (default: the value of '
                                          'lockstep).'),
        DeclareLaunchArgument('mpc_preset', default_value='paper',
                              description='MPC preset: paper or recommended.'),
        DeclareLaunchArgument('smc_preset', default_value='paper',
                              description='SMC preset: paper or tuned.'),
        DeclareLaunchArgument('log_level', default_value='info',
                              description='Log level of every node.'),
    ]
    lockstep_value = ParameterValue(lockstep, value_type=bool)
    sim_time_value = ParameterValue(use_sim_time, value_type=bool)
    ros_args = ['--log-level', log_level]
    plant = Node(package='belt_plant_node', executable='belt_plant', name='belt_plant',
                 output='screen', arguments=['--ros-args', *ros_args],
                 parameters=[params_file, {'active_controller': active,
                                           'lockstep': lockstep_value}])
    mpc = Node(package='belt_mpc_node', executable='belt_mpc', name='belt_mpc',
               output='screen', arguments=['--ros-args', *ros_args],
               parameters=[params_file, {'preset': mpc_preset, 'lockstep': lockstep_value,
                                         'use_sim_time': sim_time_value}])
    smc = Node(package='belt_smc_node', executable='belt_smc', name='belt_smc',
               output='screen', arguments=['--ros-args', *ros_args],
               parameters=[params_file, {'preset': smc_preset, 'lockstep': lockstep_value,
                                         'use_sim_time': sim_time_value}])
    return LaunchDescription(args + [plant, mpc, smc])
