"""The tree shows the architecture: what each pure package may import, checked in a fresh process.

belt_core is what runs in the control loop: it must not pull in rclpy, matplotlib or mcap (a
plotting or bag library has no business in a 1 kHz loop, and importing one costs start-up time).
belt_mcap and belt_analysis run after the loop and stay ROS-free too.

Between the workspace packages, imports run only downward through LAYERS: a package imports
only packages of a lower layer, so the node packages never import each other, belt_bringup
(launch, config, the demo) imports no harness, and belt_verify (the fault cases and the soak,
which attack everything below) is imported by nothing.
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


# Lower numbers first; a package may import only packages of a strictly lower layer.
LAYERS = {
    'belt_native': 0,  # the C extension of the core
    'belt_core': 1,  # the loop's maths, ROS-free
    'belt_mcap': 2, 'belt_ros': 2,  # bag I/O (ROS-free); the rclpy helpers of the nodes
    'belt_analysis': 3, 'belt_bag': 3, 'belt_live': 3,
    'belt_plant_node': 3, 'belt_mpc_node': 3, 'belt_smc_node': 3, 'belt_excitation_node': 3,
    'belt_control': 4,  # hosts the node packages' nodes in one loop
    'belt_bringup': 5,  # launch, config, the demo, the supervisor and the probe
    'belt_verify': 6,  # the verification harness: fault cases, soak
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


def _imports_of(path):
    """Every module a file imports, at module level or inside a function (ast)."""
    import ast
    with open(path, encoding='utf-8') as f:
        tree = ast.parse(f.read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f'{node.module}.{a.name}' for a in node.names)
    return out


def test_no_import_cycle_inside_belt_analysis():
    """Each module's belt_analysis imports, as a graph: it has no cycle (sweep and robustness
    imported each other for Progress and write_csv; belt_analysis.runs holds them now)."""
    pkg = 'belt_analysis'
    mods = {m.split('.')[-1] for m in modules_of(pkg)}
    graph = {}
    for m in mods:
        path = os.path.join(harness.REPO, 'src', pkg, pkg, f'{m}.py')
        graph[m] = {i.split('.')[1] for i in _imports_of(path)
                    if i.startswith(pkg + '.') and i.split('.')[1] in mods} - {m}

    def cycle_from(start):
        stack = [(start, [start])]
        while stack:
            node, trail = stack.pop()
            for nxt in graph[node]:
                if nxt == start:
                    return trail + [nxt]
                if nxt not in trail:
                    stack.append((nxt, trail + [nxt]))
        return None
    cycles = [c for c in (cycle_from(m) for m in sorted(graph)) if c]
    assert not cycles, cycles


def workspace_packages():
    src = os.path.join(harness.REPO, 'src')
    return sorted(d for d in os.listdir(src)
                  if os.path.isfile(os.path.join(src, d, 'package.xml')))


def test_every_workspace_package_has_a_layer():
    assert set(workspace_packages()) == set(LAYERS), set(workspace_packages()) ^ set(LAYERS)


def test_workspace_imports_run_only_downward():
    """No module of a package imports a package of its own layer or above (ast, every import,
    also inside functions): belt_verify sits above belt_bringup, nothing imports it."""
    upward = []
    for pkg in workspace_packages():
        root = os.path.join(harness.REPO, 'src', pkg, pkg)
        for dirpath, _, files in os.walk(root):
            for name in sorted(f for f in files if f.endswith('.py')):
                path = os.path.join(dirpath, name)
                for mod in sorted(_imports_of(path)):
                    top = mod.split('.')[0]
                    if top in LAYERS and top != pkg and LAYERS[top] >= LAYERS.get(pkg, -1):
                        upward.append(f'{os.path.relpath(path, harness.REPO)} imports {mod}')
    assert not upward, '\n'.join(sorted(set(upward)))
