"""Filter `pip freeze --all` into requirements.lock (used by tools/lock).

The ROS wheels (ros-<pkg>) also register the bare Python distribution inside them (e.g.
`rclpy` inside `ros-rclpy`); those bare names are not installable on their own, so drop a line
when a `ros-<name>` line exists. pip is left to the venv; wheel stays (editable installs need it).
"""
import re
import sys

lines = [ln.strip() for ln in sys.stdin if ln.strip() and not ln.startswith('#')]
names = {re.split(r'[=<>\s]', ln, maxsplit=1)[0].lower().replace('_', '-') for ln in lines}
print('# Exact versions the bootstrap installs (pip freeze --all of a venv built from')
print('# requirements.in, filtered by tools/lockfilter.py). Regenerate with: tools/lock')
for ln in lines:
    name = re.split(r'[=<>\s]', ln, maxsplit=1)[0].lower().replace('_', '-')
    if name == 'pip' or (not name.startswith('ros-') and 'ros-' + name in names):
        continue
    print(ln)
