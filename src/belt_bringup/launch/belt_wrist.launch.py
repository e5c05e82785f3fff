"""The physical wrist belt at 1 kHz: the same arguments as belt_demo.launch.py.

    ros2 launch belt_bringup belt_wrist.launch.py
    ros2 launch belt_bringup belt_wrist.launch.py arrangement:=nodes mpc_preset:=recommended
    ros2 launch belt_bringup belt_wrist.launch.py live:=true live_port:=8766   # Foxglove
    ros2 launch belt_bringup belt_wrist.launch.py params_file:=/path/to/my_wrist.yaml

Defaults: params_file config/wrist_belt.yaml (the physical set, docs/model.md 6.2), then
extra_params_file config/wrist_belt_1khz.yaml (1 kHz, the wrist_belt presets, the 3 mrad plus
load-step scenario), arrangement control (belt_control owns the 1 kHz loop; docs/nodes.md,
Arrangements). Give your own files (values under /**, docs/nodes.md) for other presets or rates.
"""

from belt_bringup.launch_description import generate


def generate_launch_description():
    return generate('wrist_belt.yaml', {'extra_params_file': 'wrist_belt_1khz.yaml',
                                        'arrangement': 'control'})
