"""Tier 3: the ``live:=true`` launch argument (belt_bringup.launch_plan) in every arrangement,
and the 1 kHz control arrangement served live as the launch file would start it."""

import os
import socket
import sys

from belt_bringup import launch_plan
from belt_verify.probe import Probe
import harness
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), 'live_client'))
from rawws import channels_of  # noqa: E402
from rawws import messages  # noqa: E402
from rawws import RawWS  # noqa: E402
from rawws import subscribe  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

CONFIG = os.path.join(harness.REPO, 'config')


def values(**given):
    out = {name: '' for name in launch_plan.ARGUMENT_NAMES}
    out.update(params_file=os.path.join(CONFIG, 'paper.yaml'), record='false', live='false')
    out.update(given)
    return out


@pytest.mark.parametrize('arrangement', launch_plan.ARRANGEMENTS)
def test_live_argument_adds_belt_live_last(arrangement, tmp_path):
    plain = launch_plan.processes(values(arrangement=arrangement))
    assert 'belt_live' not in [p.executable for p in plain]
    v = values(arrangement=arrangement, live='true', live_port='9123')
    override = launch_plan.write_overrides(v, '/', directory=tmp_path)
    plan = launch_plan.processes(v, override)
    assert [p.executable for p in plan[:-1]] == [p.executable for p in plain]
    live = plan[-1]
    assert (live.package, live.executable, live.name) == ('belt_live', 'belt_live', 'belt_live')
    assert live.params_files == (override,)  # its own section only, not the graph's files
    assert launch_plan.override_document(v, '/')['/belt_live'] == {
        'ros__parameters': {'port': 9123}}


@pytest.mark.parametrize('bad', [{'live': 'yes'}, {'live_port': 'http'},
                                 {'live_port': '70000'}])
def test_live_arguments_are_checked(bad):
    with pytest.raises(launch_plan.LaunchArgumentError, match=next(iter(bad))):
        launch_plan.processes(values(**bad))


def launch_ros_argv(proc, namespace=''):
    """The command launch_ros runs for a launch_plan.Process (as test_ros_conventions has it)."""
    argv = [proc.executable, *proc.arguments, '--ros-args', '--log-level', 'info', '--ros-args']
    if proc.name:
        argv += ['-r', f'__node:={proc.name}']
    argv += ['-r', f'__ns:=/{namespace.strip("/")}']
    for f in proc.params_files:
        argv += ['--params-file', f]
    return argv


def free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_control_arrangement_served_live(procs, domain_id, tmp_path):
    """belt_wrist.launch.py live:=true: belt_control at 1 kHz and belt_live; a client gets the
    states and reads the parameters of the nodes belt_control hosts."""
    port = free_port()
    v = values(params_file=os.path.join(CONFIG, 'wrist_belt.yaml'),
               extra_params_file=os.path.join(CONFIG, 'wrist_belt_1khz.yaml'),
               arrangement='control', live='true', live_port=str(port))
    override = launch_plan.write_overrides(v, '/', directory=tmp_path)
    started = [procs.start(launch_ros_argv(p)) for p in launch_plan.processes(v, override)]
    probe = Probe(domain_id=domain_id, watch_states=False, watch_status=False)
    try:
        probe.wait_graph(started, timeout=60.0)
        harness.wait_for(lambda: f'127.0.0.1:{port}' in started[-1].tail(50), 30.0,
                         what='belt_live serving')
    finally:
        probe.close()
    c = RawWS('127.0.0.1', port)
    assert c.accepted, c.status_line
    subscribe(c, channels_of(c), ['/belt/joint_state'])
    assert len(messages(c, 200)) == 200
    c.send_json({'op': 'getParameters', 'id': 'p', 'parameterNames': [
        'belt_plant.plant_set', 'belt_plant.rate_hz', 'belt_mpc.preset']})
    got = {p['name']: p['value'] for p in c.recv_json('parameterValues')['parameters']}
    assert got == {'belt_plant.plant_set': 'wrist_belt', 'belt_plant.rate_hz': 1000.0,
                   'belt_mpc.preset': 'wrist_belt'}
    c.close()
    codes = procs.stop_all()
    assert codes['belt_live'] == 0, codes  # (belt_control's own exit: test_control.py)
