"""The tree shows the architecture: what each pure package may import, checked in a fresh process.

belt_core is what runs in the control loop: it must not pull in rclpy, matplotlib or mcap (a
plotting or bag library has no business in a 1 kHz loop, and importing one costs start-up time).
belt_mcap and belt_analysis run after the loop and stay ROS-free too.

Between the workspace packages, imports run only downward through LAYERS: a package imports
only packages of a lower layer, so the node packages never import each other, belt_verify (the
fault cases, the soak, the probe and the supervisor, which attack everything below) imports no
launch file, and belt_bringup (launch, config and the demo, which drives the graph with the
probe) is imported by nothing.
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
    'belt_verify': 5,  # the verification harness: fault cases, soak, probe, supervisor
    'belt_bringup': 6,  # launch, config, the demo (it drives the graph with the probe)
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


def workspace_packages():
    src = os.path.join(harness.REPO, 'src')
    return sorted(d for d in os.listdir(src)
                  if os.path.isfile(os.path.join(src, d, 'package.xml')))


@pytest.mark.parametrize('pkg', workspace_packages())
def test_no_import_cycle_inside_a_package(pkg):
    """Each module's imports of its own package, as a graph: no cycle, in any package (sweep
    and robustness imported each other for Progress and write_csv; belt_verify's inputs and
    lifecycle for the lifecycle state and the arrangements: belt_analysis.runs and
    belt_verify.common hold those now)."""
    mods = {m.split('.')[-1] for m in modules_of(pkg)}
    graph = {}
    for m in mods:
        path = os.path.join(harness.REPO, 'src', pkg, pkg, f'{m}.py')
        if not os.path.isfile(path):  # a subpackage: its modules are not checked here
            continue
        graph[m] = {i.split('.')[1] for i in _imports_of(path)
                    if i.startswith(pkg + '.') and i.split('.')[1] in mods} - {m}

    def cycle_from(start):
        stack = [(start, [start])]
        while stack:
            node, trail = stack.pop()
            for nxt in graph.get(node, ()):
                if nxt == start:
                    return trail + [nxt]
                if nxt not in trail:
                    stack.append((nxt, trail + [nxt]))
        return None
    cycles = [c for c in (cycle_from(m) for m in sorted(graph)) if c]
    assert not cycles, cycles


def test_every_workspace_package_has_a_layer():
    assert set(workspace_packages()) == set(LAYERS), set(workspace_packages()) ^ set(LAYERS)


def test_workspace_imports_run_only_downward():
    """No module of a package imports a package of its own layer or above (ast, every import,
    also inside functions): belt_bringup sits above belt_verify, nothing imports it."""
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


def _declared(pkg):
    """The packages ``pkg``'s package.xml depends on (any kind of depend tag)."""
    import xml.etree.ElementTree as ET
    root = ET.parse(os.path.join(harness.REPO, 'src', pkg, 'package.xml')).getroot()
    return {e.text.strip() for e in root if e.tag.endswith('depend') and e.text}


# The packages that start other packages' executables by name (elsewhere a node's name, the
# same string as its executable, is only a name).
STARTERS = ('belt_verify', 'belt_bringup')


def test_package_xml_declares_every_workspace_package_it_uses():
    """What a package imports of the workspace (ast, as above) and, for the packages that
    start processes (STARTERS: a harness, a launch plan, a demo), the packages of the
    executables they name, are in its package.xml, so colcon orders and installs them
    (belt_verify started belt_excitation, the launch plan belt_live, undeclared)."""
    import re
    exe_pkg = {}  # console script -> its package, from every setup.py
    for pkg in workspace_packages():
        with open(os.path.join(harness.REPO, 'src', pkg, 'setup.py'), encoding='utf-8') as f:
            for name in re.findall(r"'(belt_\w+) = belt_core\.entry:", f.read()):
                exe_pkg[name] = pkg
    missing = []
    for pkg in workspace_packages():
        used = set()
        root = os.path.join(harness.REPO, 'src', pkg, pkg)
        for dirpath, _, files in os.walk(root):
            for name in (f for f in files if f.endswith('.py')):
                path = os.path.join(dirpath, name)
                used.update(m.split('.')[0] for m in _imports_of(path))
                if pkg in STARTERS:
                    with open(path, encoding='utf-8') as f:
                        names = re.findall(r"'(belt_\w+)'", f.read())
                    used.update(exe_pkg[e] for e in names if e in exe_pkg)
        used = {u for u in used if u in LAYERS and u != pkg}
        for dep in sorted(used - _declared(pkg)):
            missing.append(f'{pkg}/package.xml lacks {dep}')
    assert not missing, '\n'.join(missing)
