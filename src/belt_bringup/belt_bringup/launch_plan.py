"""What ``ros2 launch belt_bringup belt_demo.launch.py ARG:=VALUE ...`` starts (no launch import).

The launch files (launch/belt_demo.launch.py, launch/belt_wrist.launch.py) only declare the
arguments below and turn ``plan(values)`` into launch_ros ``Node`` actions; everything else is
here, in plain Python, so the tests check it without launch installed (the CI machines cannot
get it).

Why the overrides are a node-qualified YAML file and not a ``{dict}``: launch_ros writes a
``parameters=[file, {dict}]`` dictionary under ``/**`` (or under the full node name when the
node's name and namespace are both given), and a value under a file's node-named section wins
over ``/**`` whatever the order; in the one-process arrangement a ``/**`` dictionary would also
reach all three nodes (``preset`` differs between belt_mpc and belt_smc). So every argument that
is given becomes a value under the FULL node name (``/<namespace>/belt_mpc``) in one small YAML
file passed after ``params_file``: a later value under the same node name wins, and the full
name still matches under a namespace (a file's ``belt_mpc:`` section does not match
``/ns/belt_mpc``; that is why config/*.yaml keep their values under ``/**``, docs/nodes.md).

An argument left empty keeps the value of ``params_file`` (or the node's default).

The command sources (their nodes, executables and ``<kind>_preset`` arguments) come from the
registry ``belt_core.kinds``: a new kind there is a new argument and a new node here.
"""

from dataclasses import dataclass
import os
import tempfile

from belt_core import controllers
from belt_core import kinds
from belt_core import topics

ARRANGEMENTS = ('nodes', 'composed', 'control')
BOOLS = {'true': True, 'false': False}
ACTIVE = kinds.ALL + (topics.OPEN_LOOP,)
_FEEDBACK_NODES = ', '.join((topics.PLANT_NODE,) + tuple(kinds.node_of(c) for c in kinds.FEEDBACK))


def _preset_arguments():
    """``<kind>_preset`` of every kind with presets (registry order)."""
    return tuple(
        (f'{k.name}_preset', '', f'{k.node} preset: ' + ', '.join(controllers.presets(k.name))
         + '; empty: from params_file.')
        for k in kinds.KINDS.values() if k.launch_preset)


# (name, default, description); params_file's default is the launch file's (a package path).
ARGUMENTS = (
    ('params_file', None, 'ROS 2 parameter YAML for every node.'),
    ('extra_params_file', '', 'A second parameter YAML loaded after params_file (e.g. '
     'config/wrist_belt_1khz.yaml); empty: none.'),
    ('arrangement', 'nodes', f'nodes: {_FEEDBACK_NODES} as processes of their own; '
     'composed: all of them in one process (belt_composed); control: one controller-manager '
     'process that owns the loop (belt_control, for 1 kHz; docs/nodes.md, Arrangements).'),
    ('namespace', '', 'Namespace of every node and topic (e.g. joint1: /joint1/belt/joint_state, '
     '/joint1/belt_plant); empty: the root namespace.'),
    ('active_controller', '', 'Controller the plant applies: ' + ', '.join(ACTIVE)
     + ' (one of sources); empty: from params_file.'),
) + _preset_arguments() + (
    ('sources', '', 'Command sources to run, comma-separated, of ' + ', '.join(kinds.ALL)
     + ' (e.g. ' + ','.join(kinds.ALL) + ' adds the excitation source belt_excitation); '
     'empty: ' + ','.join(kinds.DEFAULT_HOSTED) + '.'),
    ('lockstep', '', 'true: the whole graph in deterministic lockstep (the plant and both '
     'controllers; controllers on the /clock of the plant); empty: from params_file.'),
    ('use_sim_time', '', 'true/false: the controllers follow /clock; empty: true in lockstep, '
     'else from params_file.'),
    ('record', 'false', 'true: also run belt_record (every topic) into bag_output.'),
    ('bag_output', '', 'Bag directory belt_record creates (must not exist); empty: '
     'bags/belt_<date>_<time> in the working directory.'),
    ('live', 'false', 'true: also run belt_live, the graph on a Foxglove WebSocket for '
     'Foxglove or Lichtblick (docs/reports.md, Watching live).'),
    ('live_port', '', 'TCP port of belt_live (loopback only); empty: 8765.'),
    ('log_level', 'info', 'Log level of every node (debug, info, warn, error).'),
)
LIVE_NODE = 'belt_live'  # the node and executable of package belt_live
ARGUMENT_NAMES = tuple(a[0] for a in ARGUMENTS)


class LaunchArgumentError(ValueError):
    """A launch argument with a value the nodes would not accept; names the argument."""


@dataclass(frozen=True)
class Process:
    """One process to start: what launch_ros ``Node(...)`` gets."""

    package: str
    executable: str
    name: str = None  # node-name remap; None: the process names its nodes itself
    arguments: tuple = ()  # program arguments (before --ros-args)
    params_files: tuple = ()  # --params-file, in this order


def _choice(values, name, choices):
    value = values.get(name, '')
    if value and value not in choices:
        raise LaunchArgumentError(f'launch argument {name}:={value!r}: must be one of '
                                  f'{", ".join(choices)} (or empty)')
    return value


def _bool(values, name, allow_empty=True):
    value = values.get(name, '').strip().lower()
    if value == '' and allow_empty:
        return None
    if value not in BOOLS:
        raise LaunchArgumentError(f'launch argument {name}:={values.get(name)!r}: must be true '
                                  'or false' + (' (or empty)' if allow_empty else ''))
    return BOOLS[value]


def full_name(namespace, node):
    """``/<namespace>/<node>`` as rcl resolves it (the key that matches under a namespace)."""
    ns = namespace.strip('/')
    return f'/{ns}/{node}' if ns else f'/{node}'


def sources(values):
    """The command sources to run (registry order), validated; empty: the default ones."""
    try:
        return kinds.parse_sources(values.get('sources', ''))
    except ValueError as exc:
        raise LaunchArgumentError(f'launch argument sources:={values.get("sources")!r}: '
                                  f'{exc}') from None


def overrides(values):
    """{node name: {parameter: value}} for the arguments that are given (validated)."""
    active = _choice(values, 'active_controller', ACTIVE)
    running = sources(values)
    if active and active != topics.OPEN_LOOP and active not in running:
        raise LaunchArgumentError(f'launch argument active_controller:={active!r}: not among '
                                  f'the sources {",".join(running)} (add it to sources:=)')
    presets = {k: _choice(values, f'{k}_preset', tuple(controllers.presets(k)))
               for k, spec in kinds.KINDS.items() if spec.launch_preset}
    feedback = [kinds.node_of(k) for k in kinds.FEEDBACK]
    lockstep = _bool(values, 'lockstep')
    sim_time = _bool(values, 'use_sim_time')
    if sim_time is None and lockstep:
        sim_time = True  # the lockstep plant's /clock is the controllers' time
    if lockstep and sim_time is False:
        raise LaunchArgumentError('launch arguments lockstep:=true use_sim_time:=false: a '
                                  'lockstep graph runs on the sim time of the plant')
    out = {topics.PLANT_NODE: {}}
    out.update({node: {} for node in feedback})
    if active:
        out[topics.PLANT_NODE]['active_controller'] = active
    for kind, preset in presets.items():
        if preset:
            out[kinds.node_of(kind)]['preset'] = preset
    if lockstep is not None:
        for node in out:
            out[node]['lockstep'] = lockstep
    if sim_time is not None:
        for node in feedback:
            out[node]['use_sim_time'] = sim_time
    port = values.get('live_port', '').strip()
    if port:
        if not port.isdigit() or not 0 <= int(port) <= 65535:
            raise LaunchArgumentError(f'launch argument live_port:={port!r}: must be a TCP '
                                      'port 0-65535 (or empty)')
        out[LIVE_NODE] = {'port': int(port)}
    return {node: params for node, params in out.items() if params}


def override_document(values, namespace=''):
    """The override YAML as a dict: ``{'/ns/node': {'ros__parameters': {...}}}``."""
    return {full_name(namespace, node): {'ros__parameters': params}
            for node, params in overrides(values).items()}


def write_overrides(values, namespace='', directory=None):
    """Write the override YAML (None if no argument is given); return its path."""
    doc = override_document(values, namespace)
    if not doc:
        return None
    import yaml
    fd, path = tempfile.mkstemp(prefix='belt_launch_', suffix='.yaml', dir=directory)
    with os.fdopen(fd, 'w') as f:
        yaml.safe_dump(doc, f, default_flow_style=False)
    return path


def processes(values, override_file=None):
    """The processes of one launch, in start order (validates every argument)."""
    arrangement = _choice(values, 'arrangement', ARRANGEMENTS) or 'nodes'
    record = _bool(values, 'record', allow_empty=False) if values.get('record') else False
    live = _bool(values, 'live', allow_empty=False) if values.get('live') else False
    overrides(values)  # validate before anything starts
    running = sources(values)
    # belt_composed and belt_control host the default sources unless told otherwise.
    hosted = ('--sources', ','.join(running)) if running != kinds.DEFAULT_HOSTED else ()
    files = tuple(f for f in (values.get('params_file'), values.get('extra_params_file'),
                              override_file) if f)
    out = []
    if record:
        out.append(Process('belt_bag', 'belt_record', topics.RECORD_NODE,
                           ('-o', values['bag_output']) if values.get('bag_output') else ()))
    if arrangement == 'composed':
        out.append(Process('belt_control', 'belt_composed', None, hosted, files))
    elif arrangement == 'control':
        out.append(Process('belt_control', 'belt_control', None, hosted, files))
    else:
        out.append(Process('belt_plant_node', 'belt_plant', topics.PLANT_NODE, (), files))
        out += [Process(k.package, k.executable, k.node, (), files)
                for k in (kinds.get(name) for name in running)]
    if live:  # last: it serves what the others publish (only the override file is its own)
        out.append(Process('belt_live', 'belt_live', LIVE_NODE, (),
                           (override_file,) if override_file else ()))
    return out
