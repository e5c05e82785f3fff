"""The physical wrist belt (config/wrist_belt.yaml): the same arguments as belt_demo.launch.py.

    ros2 launch belt_bringup belt_wrist.launch.py
    ros2 launch belt_bringup belt_wrist.launch.py params_file:=/path/to/my_wrist.yaml

params_file defaults to config/wrist_belt.yaml of belt_bringup (the physical set, docs/model.md
6.2); give your own file (its values under /**, docs/nodes.md) for other presets or rates.
"""

from belt_bringup.launch_description import generate


def generate_launch_description():
    return generate('wrist_belt.yaml')
