"""Tier 1: offline re-evaluation of a controller against a bag (no ROS)."""

import subprocess
import sys

from belt_bag import evaluate
from belt_mcap import bagio
from belt_core.controller import Reference
from belt_core.controllers import make_controller
from belt_core.params import PAPER_PLANT
import numpy as np
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
JS = 'sensor_msgs/msg/JointState'
WS = 'geometry_msgs/msg/WrenchStamped'


def header(stamp_ns):
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id='')


def make_bag(path, bump_at=None, n=60):
    """States on a decaying oscillation; commands from smc/paper exactly as a node would."""
    ctrl = make_controller('smc', 'paper', PAPER_PLANT)
    ctrl.reset(0.0)
    u = 0.0
    with bagio.BagWriter(path) as w:
        w.add_topic('/belt/joint_state', JS)
        w.add_topic('/belt/smc/torque_cmd', WS)
        for k in range(n):
            stamp = 10**9 + k * 10**7
            alpha = 0.02 * np.exp(-0.05 * k) * np.cos(0.3 * k)
            alpha_dot = -0.01 * np.sin(0.3 * k)
            js = T[JS](header=header(stamp), name=['belt_torsion'], position=np.array([alpha]),
                       velocity=np.array([alpha_dot]), effort=np.array([u]))
            w.write('/belt/joint_state', bytes(TS.serialize_cdr(js, JS)), stamp)
            u = ctrl.compute(stamp * 1e-9, np.array([alpha, alpha_dot]), u, Reference()).u
            sent = u + (0.5 if k == bump_at else 0.0)
            v3 = T['geometry_msgs/msg/Vector3']
            cmd = T[WS](header=header(stamp), wrench=T['geometry_msgs/msg/Wrench'](
                force=v3(x=0.0, y=0.0, z=0.0), torque=v3(x=0.0, y=0.0, z=sent)))
            w.write('/belt/smc/torque_cmd', bytes(TS.serialize_cdr(cmd, WS)), stamp + 10**5)


def test_same_controller_reproduces_the_bag(tmp_path):
    make_bag(tmp_path / 'b')
    ev = evaluate.evaluate_bag(tmp_path / 'b', 'smc', 'paper', tolerance=1e-9)
    assert len(ev.stamps) == 60 and ev.unmatched == 0
    # Same code, same platform, same inputs: equal up to rounding (rtol 1e-12).
    assert np.allclose(ev.recomputed, ev.recorded, rtol=1e-12, atol=1e-15), ev.diff.max()
    assert ev.over == 0
    assert '| 60 |' in evaluate.report_markdown(ev)


def test_a_changed_command_is_reported(tmp_path):
    make_bag(tmp_path / 'b', bump_at=17)
    ev = evaluate.evaluate_bag(tmp_path / 'b', 'smc', 'paper', tolerance=1e-6)
    assert ev.over == 1
    assert abs(ev.diff.max() - 0.5) < 1e-9
    report = evaluate.report_markdown(ev)
    assert f'| {ev.stamps[17] * 1e-9:.6f} |' in report


def test_cli_report_and_errors(tmp_path):
    make_bag(tmp_path / 'b', bump_at=3)
    run = subprocess.run([sys.executable, '-m', 'belt_bag.evaluate', str(tmp_path / 'b'),
                          '--kind', 'smc', '--strict'], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 1, run.stderr
    assert run.stdout.startswith('# Re-evaluation of `smc/paper`')
    run = subprocess.run([sys.executable, '-m', 'belt_bag.evaluate', str(tmp_path / 'none'),
                          '--kind', 'smc'], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert run.stderr.strip() == f'belt_bag_eval: error: {tmp_path / "none"}: no such file or ' \
                                 'directory'
