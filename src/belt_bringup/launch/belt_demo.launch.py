"""The simulated belt: belt_plant, belt_mpc, belt_smc (for a real Jazzy install with launch_ros).

    ros2 launch belt_bringup belt_demo.launch.py
    ros2 launch belt_bringup belt_demo.launch.py active_controller:=smc mpc_preset:=recommended \
        smc_preset:=tuned
    ros2 launch belt_bringup belt_demo.launch.py lockstep:=true       # the whole graph
    ros2 launch belt_bringup belt_demo.launch.py arrangement:=composed namespace:=joint1 \
        record:=true bag_output:=bags/run1
    ros2 launch belt_bringup belt_demo.launch.py live:=true           # watch in Foxglove
    ros2 launch belt_bringup belt_demo.launch.py --show-args          # every argument

Every argument that is given wins over params_file (default config/paper.yaml); an argument
left empty keeps the file's value. How: belt_bringup.launch_plan passes the given arguments as
a second parameter file, under each node's full name, after params_file (docs/nodes.md,
"Parameter precedence").
"""

from belt_bringup.launch_description import generate


def generate_launch_description():
    return generate('paper.yaml')
