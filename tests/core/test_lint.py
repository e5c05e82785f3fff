"""flake8 with ament_flake8's settings (.flake8) over every Python file of the project.

On a real ROS install the packages' `colcon test` would run ament_flake8; here the same rules
run as one test so style never drifts.
"""

import os
import subprocess
import sys

import harness


def test_flake8_is_clean():
    paths = [os.path.join(harness.REPO, d) for d in ('src', 'tests', 'bench', 'tools')]
    proc = subprocess.run([sys.executable, '-m', 'flake8', *paths], cwd=harness.REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f'flake8 found problems:\n{proc.stdout[-4000:]}{proc.stderr}'
