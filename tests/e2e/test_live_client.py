"""Tier 3: Foxglove's own protocol client (npm @foxglove/ws-protocol, decoding with
@foxglove/cdr, run with the machine's Node.js) against belt_live on a running, recorded graph.

The client (tests/live_client/client.js) subscribes to the state, both commands and
/diagnostics, decodes the CDR and swaps the plant to smc through setParameters; here its
decoded values are checked against the bag belt_record wrote of the same run, and the swap
against the plant's own parameter and the applied torque.

The npm packages install themselves from tests/live_client/package-lock.json (``npm ci``, once
per lock file). Without node or npm on the machine the test is skipped with a loud reason;
Node.js 20 and npm are on the developers' machines and on CI.
"""

import bisect
import fcntl
import hashlib
import json
import os
import re
import shutil
import subprocess

from belt_verify.probe import Probe
from belt_core import topics
from belt_mcap import bagio
import harness
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

pytestmark = [pytest.mark.ros, pytest.mark.e2e]

CLIENT_DIR = os.path.join(harness.REPO, 'tests', 'live_client')
CONFIG = os.path.join(harness.REPO, 'config', 'paper.yaml')
STAMP = os.path.join(CLIENT_DIR, 'node_modules', '.belt-lock-sha256')
BEFORE, AFTER = 1500, 1500  # states the client takes before the swap and after it (1 kHz)


def _loud_skip(what):
    reason = (f'SKIPPED THE FOXGLOVE CLIENT TEST: {what} not found on PATH; belt_live was NOT '
              'checked against a real Foxglove client (install Node.js 20 and npm)')
    print(f'\n*** {reason} ***')
    pytest.skip(reason)


@pytest.fixture(scope='module')
def node_client():
    """The node executable, with tests/live_client/node_modules installed from the lock."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        _loud_skip('node' if node is None else 'npm')
    version = subprocess.run([node, '--version'], capture_output=True, text=True,
                             timeout=30).stdout.strip()
    major = int(re.match(r'v(\d+)', version).group(1))
    assert major >= 18, f'node {version}: @foxglove/ws-protocol needs Node.js 18 or newer'
    with open(os.path.join(CLIENT_DIR, 'package-lock.json'), 'rb') as f:
        want = hashlib.sha256(f.read()).hexdigest()
    # tools/test runs the platforms side by side and `npm ci` starts by deleting node_modules:
    # one session installs while the other waits on the lock, then finds the stamp.
    os.makedirs(harness.DOMAIN_LOCK_DIR, exist_ok=True)
    with open(os.path.join(harness.DOMAIN_LOCK_DIR, 'live_client_npm.lock'), 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        have = open(STAMP).read().strip() if os.path.isfile(STAMP) else ''
        if have != want:
            proc = subprocess.run([npm, 'ci', '--no-audit', '--no-fund', '--ignore-scripts',
                                   '--loglevel=error'], cwd=CLIENT_DIR, capture_output=True,
                                  text=True, timeout=600)
            assert proc.returncode == 0, (
                f'npm ci failed:\n{proc.stdout[-2000:]}{proc.stderr[-3000:]}')
            with open(STAMP, 'w') as f:
                f.write(want + '\n')
    return node


def _bag_values(bag):
    """{stamp ns: (position, velocity, effort)} of the bag's states; {c: {stamp: torque.z}}."""
    from geometry_msgs.msg import WrenchStamped
    states, cmds = {}, {c: {} for c in topics.CONTROLLERS}
    reader = bagio.BagReader(bag)
    for m in reader.messages():
        if m.topic == '/' + topics.JOINT_STATE:
            js = deserialize_message(m.data, JointState)
            s = js.header.stamp.sec * 10 ** 9 + js.header.stamp.nanosec
            states[s] = (js.position[0], js.velocity[0], js.effort[0])
        for c in topics.CONTROLLERS:
            if m.topic == '/' + topics.torque_cmd(c):
                w = deserialize_message(m.data, WrenchStamped)
                s = w.header.stamp.sec * 10 ** 9 + w.header.stamp.nanosec
                cmds[c][s] = w.wrench.torque.z
    return states, cmds


def test_foxglove_client_sees_the_bagged_values_and_swaps(node_client, tmp_path):
    domain = harness.next_domain_id()
    group = harness.ProcGroup(harness.ros_environ(domain, tmp_path / 'roslog'),
                              tmp_path / 'proc')
    bag = tmp_path / 'bag'
    out = tmp_path / 'client.json'
    probe = None
    try:
        recorder = group.start(['belt_record', '-o', str(bag)])
        children = [group.start([exe, '--ros-args', '--params-file', CONFIG])
                    for exe in harness.GRAPH_EXES]
        live = group.start(['belt_live', '--ros-args', '-p', 'port:=0'])
        probe = Probe(domain_id=domain, watch_states=False, watch_status=False)
        probe.wait_graph(children + [live, recorder], timeout=60.0, subscriber='belt_record')
        probe.wait_plant_heard(topics.CONTROLLERS, timeout=30.0)
        url = harness.wait_for(
            lambda: re.search(r'serving \d+ topics on (ws://[\d.]+:\d+)', live.tail(50)),
            30.0, what='belt_live to log its url').group(1)
        proc = subprocess.run([node_client, os.path.join(CLIENT_DIR, 'client.js'), url,
                               str(out), str(BEFORE), str(AFTER), '120'],
                              capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, f'client exited {proc.returncode}:\n{proc.stderr[-3000:]}'
        active = probe.get_params(topics.PLANT_NODE, 'active_controller')
    finally:
        if probe is not None:
            probe.close()
        codes = group.stop_all()
    assert codes.get('belt_record') == 0 and codes.get('belt_live') == 0, codes
    seen = json.loads(out.read_text())

    # What a viewer is told: ROS 2 channels, the Foxglove layout's topics, the reset service.
    assert seen['protocol'] == 'foxglove.sdk.v1'
    for t in ('/belt/joint_state', '/belt/mpc/torque_cmd', '/belt/smc/torque_cmd',
              '/belt/mpc/status', '/belt/smc/status', '/diagnostics', '/parameter_events'):
        assert seen['channels'][t]['encoding'] == 'cdr'
        assert seen['channels'][t]['schemaEncoding'] == 'ros2msg'
    assert [s['name'] for s in seen['services']] == ['/belt_plant/reset']

    # The decoded states and commands are the bag's, to the last bit (the same CDR bytes,
    # decoded by two independent readers). The state and command publishers keep only their
    # newest sample (KEEP_LAST 1), so the recorder and belt_live, two subscribers, may each
    # miss a sample the other got on a loaded machine (the bag lacked 1,090 of the client's
    # 3,826 states with the two platforms' suites side by side): every stamp in both has the
    # same values, over at least a tenth of the client's states (hundreds of samples: what
    # is compared is bits, not a share).
    states, cmds = _bag_values(str(bag))
    got = seen['states']
    assert len(got) >= BEFORE + AFTER
    both = [s for s in got if int(s['stamp']) in states]
    assert len(both) >= 0.1 * len(got), f'{len(got) - len(both)} of {len(got)} not in the bag'
    for s in got:
        assert s['name'] == [topics.JOINT_NAME]
    for s in both:
        assert (s['position'][0], s['velocity'][0], s['effort'][0]) == states[int(s['stamp'])]
    n_cmds = 0
    for c in topics.CONTROLLERS:
        for w in seen['commands'][c]:
            if int(w['stamp']) in cmds[c]:
                assert w['torque'][2] == cmds[c][int(w['stamp'])]
                n_cmds += 1
    assert n_cmds > 100
    names = {st['name'] for d in seen['diagnostics'] for st in d['status']}
    assert 'belt_live: server' in names and any(n.startswith('belt_plant') for n in names)

    # The swap: the answer and the read-back name smc, the node itself has it, and the torque
    # the plant applies is the SMC's command once the swap went through (and MPC's before).
    assert seen['swap']['answer'] == [{'name': 'belt_plant.active_controller', 'value': 'smc'}]
    assert seen['readBack'] == [{'name': 'belt_plant.active_controller', 'value': 'smc'}]
    assert active == {'active_controller': 'smc'}
    # Commands from both readers: the plant may have applied one that only one of them got.
    for c in topics.CONTROLLERS:
        cmds[c].update({int(w['stamp']): w['torque'][2] for w in seen['commands'][c]})
    first = got[:BEFORE // 2]  # well before the swap
    last = got[-AFTER // 2:]  # well after it
    # The watchdog's safe torque (a late command on a loaded machine) matches neither, and the
    # two agree where both saturate: the active one's share is large and beats the other's.
    before_mpc, before_smc = _share_applied(first, cmds['mpc']), _share_applied(first, cmds['smc'])
    after_mpc, after_smc = _share_applied(last, cmds['mpc']), _share_applied(last, cmds['smc'])
    assert before_mpc > 0.5 and before_mpc > before_smc, (before_mpc, before_smc)
    assert after_smc > 0.5 and after_smc > after_mpc, (after_mpc, after_smc)


def _share_applied(states, cmds):
    """Share of ``states`` whose effort is exactly a command of ``cmds`` of the last 50 ms (the
    plant applies the newest command it holds, unchanged while it is within |u| <= u_max)."""
    stamps = sorted(cmds)
    hits = 0
    for s in states:
        t = int(s['stamp'])
        i = bisect.bisect_right(stamps, t)
        recent = {cmds[k] for k in stamps[max(0, i - 10):i] if t - k <= 50_000_000}
        hits += s['effort'][0] in recent
    return hits / len(states)
