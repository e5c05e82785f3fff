"""The tree shows the architecture: what each pure package may import, checked in a fresh process.

belt_core is what runs in the control loop: it must not pull in rclpy, matplotlib or mcap (a
plotting or bag library has no business in a 1 kHz loop, and importing one costs start-up time).
belt_mcap and belt_analysis run after the loop and stay ROS-free too.
"""

import json
import os
import pkgutil
import subprocess
import sys

import pytest

import harness

FORBIDDEN = {
    'belt_core': ('rclpy', 'matplotlib', 'mcap', 'mcap_ros2', 'belt_mcap', 'belt_analysis'),
    'belt_mcap': ('rclpy', 'matplotlib', 'belt_analysis'),
    'belt_analysis': ('rclpy',),
}


def modules_of(package):
    path = os.path.join(harness.REPO, 'src', package, package)
    return [f'{package}.{m.name}' for m in pkgutil.iter_modules([path])]


@pytest.mark.parametrize('package', sorted(FORBIDDEN))
def test_package_imports_nothing_forbidden(package):
    mods = modules_of(package)
    assert mods, f'{package} has no modules'
    code = ('import importlib, json, sys\n'
            f'for m in {mods!r}: importlib.import_module(m)\n'
            'print(json.dumps(sorted(sys.modules)))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    loaded = json.loads(out.stdout)
    bad = sorted({m for m in loaded for f in FORBIDDEN[package]
                  if m == f or m.startswith(f + '.')})
    assert not bad, f'importing {package} pulls in {bad}'
