"""Tier 3: what a ROS user's habits rely on: parameter layering, launch arguments, start-up errors.

The launch path is checked without launch installed (CI cannot get it): ``launch_ros_argv``
below builds the exact command launch_ros runs for a ``Node(...)`` (read from launch_ros jazzy
0.26.6, ``launch_ros/actions/node.py``: the executable, ``arguments``, ``--ros-args`` +
``ros_arguments``, ``--ros-args -r __node:=NAME``, ``-r __ns:=/NS``, then one
``--params-file`` per entry of ``parameters`` in order, a dict becoming a temporary YAML under
``/**``). The processes are the real executables; the values are read back through their
``get_parameters`` services, as ``ros2 param get`` does.
"""

import os

from belt_bringup import launch_plan
from belt_verify.probe import Probe
from belt_core import topics
from belt_mcap import bagio
import harness
import pytest
from std_srvs.srv import Trigger
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

CONFIG = os.path.join(harness.REPO, 'config')
PAPER = os.path.join(CONFIG, 'paper.yaml')
DEMO = os.path.join(CONFIG, 'demo.yaml')


def launch_ros_argv(proc, namespace, log_level='info'):
    """The command of launch_ros for ``Node(package, executable, name, namespace, arguments,
    ros_arguments=['--log-level', log_level], parameters=list(proc.params_files))``."""
    ns = '/' + namespace.strip('/')
    argv = [proc.executable, *proc.arguments, '--ros-args', '--log-level', log_level,
            '--ros-args']
    if proc.name:
        argv += ['-r', f'__node:={proc.name}']
    argv += ['-r', f'__ns:={ns}']
    for f in proc.params_files:
        argv += ['--params-file', f]
    return argv


def launch_ros_dict_file(path, params):
    """What launch_ros writes for a ``{dict}`` in ``parameters`` of a Node without namespace."""
    with open(path, 'w') as f:
        yaml.safe_dump({'/**': {'ros__parameters': params}}, f)
    return str(path)


def write_yaml(path, doc):
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f)
    return str(path)


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context, name='belt_test_probe')
    yield p
    p.close()


def params_when_up(probe, node, *names, timeout=60.0):
    """get_parameters of ``node`` once its service answers (bounded wait)."""
    from rcl_interfaces.srv import GetParameters
    client = probe.node.create_client(GetParameters, f'/{node}/get_parameters')
    try:
        probe.spin_until(client.service_is_ready, timeout, f'/{node}/get_parameters')
    finally:
        probe.node.destroy_client(client)
    return probe.get_params(node, *names)


def test_command_line_after_params_file_wins(procs, probe, tmp_path):
    """`-p` and a launch_ros `/**` dict after config/paper.yaml win; NODE:NAME beats demo.yaml."""
    launch_dict = launch_ros_dict_file(tmp_path / 'launch_params.yaml',
                                       {'active_controller': 'smc'})
    procs.start(['belt_plant', '--ros-args', '--params-file', PAPER,
                 '--params-file', launch_dict])
    procs.start(['belt_mpc', '--ros-args', '--params-file', PAPER,
                 '-p', 'preset:=recommended', '-p', 'state_timeout:=0.2'])
    procs.start(['belt_smc', '--ros-args', '--params-file', PAPER, '--params-file', DEMO,
                 '-p', 'belt_smc:preset:=paper'])
    assert params_when_up(probe, 'belt_plant', 'active_controller') == {
        'active_controller': 'smc'}
    assert params_when_up(probe, 'belt_mpc', 'preset', 'state_timeout', 'horizon') == {
        'preset': 'recommended', 'state_timeout': 0.2, 'horizon': 20}  # recommended: N = 20
    assert params_when_up(probe, 'belt_smc', 'preset') == {'preset': 'paper'}  # demo: tuned


# Quarantined until 2026-12-21 (beside other jobs the bag held an empty /belt/joint_state
# channel in the root namespace): every run drew its domain ids from 1-100 unlocked, and a
# graph of another run on the same domain is such a publisher (two probes of 2026-12-21 beside
# other sessions' runs received states off their plant's grid). Domains are locked now
# (tests/harness.py).
def test_launch_arguments_win_under_a_namespace(procs, probe, tmp_path):
    """Separate nodes under /joint1 with a recorder: given arguments win, empty ones keep the
    file's /** values, and every topic and service resolves under the namespace."""
    params = write_yaml(tmp_path / 'site.yaml', {'/**': {'ros__parameters': {
        'active_controller': 'none', 'state_timeout': 0.2, 'preset': 'paper'}}})
    bag = tmp_path / 'bag'
    values = {'params_file': params, 'arrangement': 'nodes', 'namespace': 'joint1',
              'mpc_preset': 'recommended', 'smc_preset': '', 'active_controller': '',
              'lockstep': '', 'use_sim_time': '', 'record': 'true', 'bag_output': str(bag)}
    override = launch_plan.write_overrides(values, '/joint1', directory=tmp_path)
    plan = launch_plan.processes(values, override)
    assert [p.executable for p in plan] == ['belt_record', *harness.GRAPH_EXES]
    started = [procs.start(launch_ros_argv(p, 'joint1')) for p in plan]

    assert params_when_up(probe, 'joint1/belt_plant', 'active_controller') == {
        'active_controller': 'none'}  # argument empty: the file's value
    assert params_when_up(probe, 'joint1/belt_mpc', 'preset', 'state_timeout') == {
        'preset': 'recommended', 'state_timeout': 0.2}
    assert params_when_up(probe, 'joint1/belt_smc', 'preset', 'state_timeout') == {
        'preset': 'paper', 'state_timeout': 0.2}
    res = probe.call(Trigger, '/joint1/' + topics.RESET_SERVICE, Trigger.Request())
    assert res.success, res.message
    wanted = ['/joint1/' + topics.JOINT_STATE] + [
        '/joint1/' + topics.torque_cmd(c) for c in topics.CONTROLLERS]
    probe.spin_until(lambda: all(probe.node.count_publishers(t) > 0 for t in wanted), 60.0,
                     'namespaced topics')
    # The recorder (started first) picks the topics up and records them under /joint1.
    harness.wait_for(lambda: bag.is_dir() and any(bag.iterdir()), 30.0, what='bag files')
    probe.spin_for(3.0)
    assert started[0].stop(grace=15.0) == 0
    with bagio.BagReader(str(bag)) as r:
        counts = {t: info.count for t, info in r.topics.items()}
    assert set(wanted) <= set(counts), counts
    assert '/' + topics.JOINT_STATE not in counts  # nothing left in the root namespace
    assert counts['/joint1/' + topics.JOINT_STATE] > 0, counts


def test_launch_lockstep_composed_is_the_whole_graph(procs, probe, tmp_path):
    """lockstep:=true in the one-process arrangement: plant and both controllers lockstep,
    controllers on sim time, presets from the arguments over demo.yaml's node-named ones."""
    values = {'params_file': DEMO, 'arrangement': 'composed', 'namespace': '',
              'mpc_preset': 'adaptive', 'smc_preset': 'paper', 'active_controller': 'smc',
              'lockstep': 'true', 'use_sim_time': '', 'record': 'false'}
    override = launch_plan.write_overrides(values, '/', directory=tmp_path)
    (proc,) = launch_plan.processes(values, override)
    procs.start(launch_ros_argv(proc, ''))
    assert params_when_up(probe, 'belt_plant', 'active_controller', 'lockstep') == {
        'active_controller': 'smc', 'lockstep': True}
    for node, preset in (('belt_mpc', 'adaptive'), ('belt_smc', 'paper')):
        assert params_when_up(probe, node, 'preset', 'lockstep', 'use_sim_time') == {
            'preset': preset, 'lockstep': True, 'use_sim_time': True}
    # Lockstep advances sim time only when the active controller answers each control
    # instant: stamps start at sim time 0 (not the wall clock) and pass 2 s.
    probe.spin_until(lambda: probe.states and probe.states[-1][0] > 2 * 10**9, 60.0,
                     'lockstep sim time past 2 s')
    assert probe.states[0][0] < 60 * 10**9, 'stamps are wall-clock time, not sim time'


def test_launch_wrist_belt_control_arrangement(procs, probe):
    """belt_wrist.launch.py's defaults: wrist_belt.yaml, then wrist_belt_1khz.yaml, run by
    belt_control; the hosted nodes carry the physical set, 1 kHz and the wrist_belt presets,
    and an argument (smc_preset) still wins over both files."""
    values = {'params_file': os.path.join(CONFIG, 'wrist_belt.yaml'),
              'extra_params_file': os.path.join(CONFIG, 'wrist_belt_1khz.yaml'),
              'arrangement': 'control', 'namespace': '', 'mpc_preset': '',
              'smc_preset': 'paper', 'active_controller': '', 'lockstep': '',
              'use_sim_time': '', 'record': 'false'}
    override = launch_plan.write_overrides(values, '/')
    try:
        (proc,) = launch_plan.processes(values, override)
        assert proc.executable == 'belt_control'
        procs.start(launch_ros_argv(proc, ''))
        assert params_when_up(probe, 'belt_plant', 'plant_set', 'rate_hz') == {
            'plant_set': 'wrist_belt', 'rate_hz': 1000.0}
        assert params_when_up(probe, 'belt_mpc', 'preset', 'rate_hz') == {
            'preset': 'wrist_belt', 'rate_hz': 1000.0}
        assert params_when_up(probe, 'belt_smc', 'preset') == {'preset': 'paper'}
        probe.spin_until(lambda: len(probe.states) > 100, 60.0, 'joint states')
    finally:
        os.remove(override)


@pytest.mark.parametrize('argv,named', [
    (['belt_plant', '--ros-args', '-p', 'active_controller:=bogus'], "active_controller='bogus'"),
    (['belt_plant', '--ros-args', '-p', 'active_controller:=--help'],
     "active_controller='--help'"),  # a ROS value that looks like a flag is not a --help
    (['belt_plant', '--ros-args', '-p', 'command_timeout:=-1.0'], 'command_timeout'),
])
def test_bad_start_up_parameter_names_itself(procs, argv, named):
    proc = procs.start(argv)
    harness.wait_for(lambda: not proc.alive(), 60.0, what=f'{argv[0]} to exit')
    out, err = proc.output()
    assert proc.popen.returncode == 2, err
    assert named in err and 'plant_set' not in err, err
    assert 'usage:' not in out
