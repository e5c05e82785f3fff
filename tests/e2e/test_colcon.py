"""The colcon workspace builds, and every executable resolves and starts the way `ros2 run` does.

`ros2 run PKG EXE` looks up PKG's prefix through the ament index marker
share/ament_index/resource_index/packages/PKG, then runs <prefix>/lib/PKG/EXE. We build
ros2_ws with the real colcon into a temp dir, `source install/setup.bash` exactly as a user would,
resolve each executable with ament_index_python in that environment and start it.
"""

import os
import subprocess
import sys

from belt_core import kinds
import pytest

import harness

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

WORKSPACE = os.path.join(harness.REPO, 'ros2_ws')
# The workspace's packages: every src/ folder with a package.xml (what colcon must find).
PACKAGES = tuple(sorted(d for d in os.listdir(os.path.join(harness.REPO, 'src'))
                        if os.path.isfile(os.path.join(harness.REPO, 'src', d, 'package.xml'))))
# (package, executable, node name): started with --ros-args, must appear in the graph: the
# plant, every command source of the registry, the recorder and the loop.
NODE_EXECUTABLES = (
    ('belt_plant_node', 'belt_plant', 'belt_plant'),
    *((k.package, k.executable, k.node) for k in kinds.KINDS.values()),
    ('belt_bag', 'belt_record', 'belt_record'),
    ('belt_control', 'belt_control', 'belt_control'),
)
# Every executable (tools and nodes): --help prints usage and exits 0, starting nothing. Kept
# as a list on purpose: test_help_is_checked_for_every_console_script holds it to setup.py.
CLI_EXECUTABLES = (
    ('belt_analysis', 'belt_sim'),
    ('belt_analysis', 'belt_report'),
    ('belt_analysis', 'belt_sweep'),
    ('belt_analysis', 'belt_identify'),
    ('belt_bag', 'belt_bag_eval'),
    ('belt_bringup', 'belt_demo'),
    ('belt_verify', 'belt_faults'),
    ('belt_verify', 'belt_soak'),
    ('belt_control', 'belt_composed'),
    ('belt_control', 'belt_control'),
    ('belt_plant_node', 'belt_plant'),
    ('belt_mpc_node', 'belt_mpc'),
    ('belt_smc_node', 'belt_smc'),
    ('belt_bag', 'belt_record'),
    ('belt_bag', 'belt_replay'),
    ('belt_bringup', 'belt_excite'),
    ('belt_excitation_node', 'belt_excitation'),
    ('belt_live', 'belt_live'),
)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Build ros2_ws with colcon into a temp dir; return the install base."""
    base = tmp_path_factory.mktemp('colcon')
    cmd = [os.path.join(harness.VENV_BIN, 'colcon'), '--log-base', str(base / 'log'), 'build',
           '--build-base', str(base / 'build'), '--install-base', str(base / 'install'),
           '--event-handlers', 'console_direct-']
    proc = subprocess.run(cmd, cwd=WORKSPACE, capture_output=True, text=True, timeout=300,
                          env=harness.ros_environ(0, base / 'roslog'))
    assert proc.returncode == 0, (
        f'colcon build failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}')
    return base / 'install'


def sourced_env(install, domain_id, log_dir):
    """The environment after `source <install>/setup.bash`, as a dict."""
    env = harness.ros_environ(domain_id, log_dir)
    out = subprocess.run(['bash', '-c', 'source "$1/setup.bash" && env -0', 'bash', str(install)],
                         env=env, capture_output=True, timeout=60, check=True).stdout
    pairs = [item.split('=', 1) for item in out.decode().split('\0') if '=' in item]
    return dict(pairs)


def resolve(env, package, executable):
    """Resolve PKG/EXE exactly like `ros2 run`: ament index prefix, then lib/PKG/EXE."""
    code = ('import sys, ament_index_python as a; '
            'print(a.get_package_prefix(sys.argv[1]))')
    prefix = subprocess.run([sys.executable, '-c', code, package], env=env, capture_output=True,
                            text=True, timeout=60, check=True).stdout.strip()
    return os.path.join(prefix, 'lib', package, executable)


def test_workspace_lists_every_package():
    proc = subprocess.run([os.path.join(harness.VENV_BIN, 'colcon'), 'list', '--names-only'],
                          cwd=WORKSPACE, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert sorted(proc.stdout.split()) == sorted(PACKAGES)


def test_every_package_has_an_ament_marker(colcon_install, tmp_path):
    env = sourced_env(colcon_install, 0, tmp_path)
    for package in PACKAGES:
        marker = os.path.join(colcon_install, package, 'share', 'ament_index',
                              'resource_index', 'packages', package)
        assert os.path.isfile(marker), f'no ament index marker for {package}'
        assert os.path.isfile(os.path.join(colcon_install, package, 'share', package,
                                           'package.xml'))
    assert str(colcon_install) in env['AMENT_PREFIX_PATH']


@pytest.mark.parametrize('package,executable', CLI_EXECUTABLES)
def test_cli_resolves_and_runs(colcon_install, tmp_path, package, executable):
    env = sourced_env(colcon_install, 0, tmp_path)
    path = resolve(env, package, executable)
    assert os.access(path, os.X_OK), f'{path} is not an executable file'
    assert path.startswith(str(colcon_install)), f'{path} resolved outside the colcon install'
    proc = subprocess.run([path, '--help'], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f'{path} --help failed:\n{proc.stderr[-2000:]}'
    assert 'usage' in proc.stdout.lower()


@pytest.mark.parametrize('package,executable,node_name', NODE_EXECUTABLES)
def test_node_resolves_and_starts(colcon_install, tmp_path, domain_id, package, executable,
                                  node_name):
    env = sourced_env(colcon_install, domain_id, tmp_path / 'roslog')
    path = resolve(env, package, executable)
    assert os.access(path, os.X_OK), f'{path} is not an executable file'
    assert path.startswith(str(colcon_install))
    group = harness.ProcGroup(env, tmp_path / 'proc')
    argv = [path, '--ros-args', '-p', 'use_sim_time:=false']
    if executable == 'belt_record':
        argv += ['-p', f'output:={tmp_path / "bag.mcap"}']
    proc = group.start(argv)
    try:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            probe = Node('colcon_probe', context=ctx)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(probe)
            harness.spin_until(
                executor,
                lambda: not proc.alive() or node_name in probe.get_node_names(),
                timeout=30.0, what=f'node {node_name} in the graph')
            assert proc.alive(), f'{executable} exited early:\n{proc.output()[1][-2000:]}'
            executor.shutdown()
            probe.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
    finally:
        rc = proc.stop()
    assert rc == 0, f'{executable} exited with {rc} after SIGINT:\n{proc.output()[1][-2000:]}'


def test_replay_resolves_and_reports_a_missing_bag(colcon_install, tmp_path):
    """belt_replay needs a bag: started without one it says so in one line and exits 2."""
    env = sourced_env(colcon_install, 0, tmp_path)
    path = resolve(env, 'belt_bag', 'belt_replay')
    assert path.startswith(str(colcon_install))
    proc = subprocess.run([path, '--ros-args', '-p', f'bag:={tmp_path / "missing.mcap"}'],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'no such file' in proc.stderr and 'Traceback' not in proc.stderr


def test_help_is_checked_for_every_console_script():
    import glob
    import re
    declared = set()
    for setup in glob.glob(os.path.join(harness.REPO, 'src', '*', 'setup.py')):
        package = os.path.basename(os.path.dirname(setup))
        with open(setup) as f:
            for exe in re.findall(r"'(\w+) = [\w.]+:\w+'", f.read()):
                declared.add((package, exe))
    assert declared and declared == set(CLI_EXECUTABLES), declared ^ set(CLI_EXECUTABLES)
