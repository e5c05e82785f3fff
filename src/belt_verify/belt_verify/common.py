"""What every fault case shares: the result rows and their table, the measurement helpers.

A case returns one or more :class:`Result` rows; ``Result.checks`` says which expectations held
(belt_verify.faults prints them as the table of docs/reliability.md, the tests assert them).
The helpers judge what the probe recorded (belt_verify.probe): behaviour, never wall-clock
rates.
"""

from dataclasses import dataclass
from dataclasses import field
import math
import os
import time

from belt_core import kinds
from belt_core import topics
from belt_verify.probe import PLANT_LOOP


SAFE_TORQUE = 0.0  # N*m, belt_core.controller.SAFE_TORQUE (kept here: no rclpy at import)
U_MAX = 5.0  # N*m, paper set
PLANT_DT_NS = 1_000_000  # 1 kHz plant (the default)


# ---------------------------------------------------------------------------------------------
# Results


@dataclass
class Result:
    """One row of the table."""

    fault: str
    expected: str
    happened: str = ''
    detect_s: float = math.nan  # s from injection to the expected reaction
    recover_s: float = math.nan  # s from the end of the fault to normal operation
    lost: str = ''
    checks: list = field(default_factory=list)  # (what, bool)
    details: dict = field(default_factory=dict)

    def check(self, what, ok):
        self.checks.append((what, bool(ok)))
        return bool(ok)

    @property
    def ok(self):
        return bool(self.checks) and all(ok for _, ok in self.checks)

    def failures(self):
        return [what for what, ok in self.checks if not ok]


def ms_cell(s):
    return '' if s is None or not math.isfinite(s) else f'{s * 1e3:.0f} ms'


def table(results):
    """The Markdown table of a list of results."""
    lines = ['| # | fault | expected behaviour | what happened | detection | recovery | '
             'messages lost | checks |', '|---|---|---|---|---|---|---|---|']
    for i, r in enumerate(results, 1):
        checks = 'pass' if r.ok else 'FAIL: ' + '; '.join(r.failures())
        cells = [str(i), r.fault, r.expected, r.happened, ms_cell(r.detect_s),
                 ms_cell(r.recover_s), r.lost, checks]
        lines.append('| ' + ' | '.join(c.replace('|', '/').replace('\n', ' ')
                                       for c in cells) + ' |')
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------------------
# What a case runs with


@dataclass
class Env:
    """What a case runs with: a launcher, a probe (None for ROS-free cases), a scratch dir."""

    procs: object
    probe: object
    tmp: str


# ---------------------------------------------------------------------------------------------
# Measurement helpers


def missing_ticks(stamps, t0=None, t1=None, dt_ns=PLANT_DT_NS):
    """Plant ticks missing between consecutive received stamps (within [t0, t1] ns)."""
    s = sorted(x for x in stamps if (t0 is None or x >= t0) and (t1 is None or x <= t1))
    return sum(max(0, round((b - a) / dt_ns) - 1) for a, b in zip(s, s[1:])), len(s)


def state_rate(probe, wall0, wall1):
    """States received per second in the window (printed, never judged: timing)."""
    n = sum(1 for s in probe.states if wall0 <= s[4] <= wall1)
    return n / max(wall1 - wall0, 1e-9)


# The least share of the nominal state rate a living plant's stream must keep in a window:
# 10x below 1 kHz. Received here typically: 1000 states/s quiet, 860-950/s beside other jobs
# (load average 6-17), 464/s for belt_composed under that load (docs/reliability.md tables).
MIN_STATE_SHARE = 0.1


def plant_kept_publishing(probe, wall0, wall1, dt_ns=PLANT_DT_NS):
    """The plant published throughout the window: states arrived in each of its three thirds,
    their stamps only increased, and there were at least MIN_STATE_SHARE of the nominal count
    (behaviour, not a rate: a dead, blocked or restarted plant leaves a third empty or restarts
    its stamps, a plant ticking 10x too slowly misses the count; a slow machine only thins the
    stream)."""
    got = [s for s in probe.states if wall0 <= s[4] <= wall1]
    if not got or wall1 <= wall0:
        return False
    third = (wall1 - wall0) / 3.0
    thirds = {min(2, int((s[4] - wall0) / third)) for s in got}
    stamps = [s[0] for s in got]
    enough = len(got) >= MIN_STATE_SHARE * (wall1 - wall0) * 1e9 / dt_ns
    return thirds == {0, 1, 2} and enough and all(b > a for a, b in zip(stamps, stamps[1:]))


def watchdog_violations(probe, c, wall0, wall1, timeout_s=0.05):
    """States in the window that applied a torque although ``c``'s newest command was stale.

    A state stamped more than timeout + one tick after the newest command of ``c`` (by stamp)
    must carry SAFE_TORQUE: the watchdog rule, independent of how loaded the machine is.
    """
    import bisect
    cmd_stamps = sorted(x[0] for x in probe.commands[c])
    limit = timeout_s * 1e9 + 2 * PLANT_DT_NS
    bad = []
    for s in probe.states:
        if not wall0 <= s[4] <= wall1 or s[3] == SAFE_TORQUE:
            continue
        k = bisect.bisect_right(cmd_stamps, s[0])
        if k == 0 or s[0] - cmd_stamps[k - 1] > limit:
            bad.append(s)
    return bad


def first_of(seq, pred):
    return next((x for x in seq if pred(x)), None)


def start_loop(procs, controller='smc', timeout='0.05', extra=()):
    """Plant with ``controller`` active plus that controller (fast-converging preset)."""
    plant = procs.start(['belt_plant', '--ros-args', '-p', f'active_controller:={controller}',
                         '-p', f'command_timeout:={timeout}', *extra])
    return plant, start_controller(procs, controller)


def start_controller(procs, kind, *ros_args):
    """The node of ``kind`` (belt_core.kinds) on its tuned preset, ``ros_args`` after it."""
    k = kinds.get(kind)
    return procs.start([k.executable, '--ros-args', '-p', f'preset:={k.tuned_preset}',
                        *ros_args])


def safe_after(probe, wall):
    return first_of(probe.states, lambda s: s[4] > wall and s[3] == SAFE_TORQUE)


def controlled_after(probe, c, wall):
    """First state after ``wall`` whose applied torque is a command ``c`` sent after ``wall``."""
    sent = {x[1] for x in probe.commands[c] if x[2] > wall}
    return first_of(probe.states, lambda s: s[4] > wall and s[3] != SAFE_TORQUE and s[3] in sent)


def exit_times(procs, timeout):
    """Wall time at which each process exited (polled every 20 ms; None if still running)."""
    done = {}
    end = time.monotonic() + timeout
    while len(done) < len(procs) and time.monotonic() < end:
        for pr in procs:
            if id(pr) not in done and not pr.alive():
                done[id(pr)] = time.time()
        time.sleep(0.02)
    return {id(pr): done.get(id(pr)) for pr in procs}


# ---------------------------------------------------------------------------------------------
# Reading the graph


def loop_name(node):
    """The /diagnostics status of ``node`` (belt_control's own: its loop)."""
    if node == 'belt_plant':
        return PLANT_LOOP
    return 'belt_control: loop' if node == 'belt_control' else f'{node}: control loop'


def next_diag(p, node, timeout=5.0):
    """Serve callbacks until ``node`` published /diagnostics again; its newest values."""
    name = loop_name(node)
    n0 = sum(1 for d in p.diag_log if d[1] == name)
    p.spin_until(lambda: sum(1 for d in p.diag_log if d[1] == name) > n0, timeout,
                 f'{name} diagnostics')
    return p.diag[name]


def cdr_of(msg):
    from rclpy.serialization import serialize_message
    return serialize_message(msg)


def log_lines(child, *words):
    out, err = child.output()
    return [ln for ln in (err + out).splitlines() if all(w in ln for w in words)]


def composed_yaml(tmp):
    path = os.path.join(tmp, 'composed.yaml')
    with open(path, 'w') as f:
        f.write('belt_plant:\n  ros__parameters:\n    active_controller: smc\n'
                'belt_smc:\n  ros__parameters:\n    preset: tuned\n'
                'belt_mpc:\n  ros__parameters:\n    preset: recommended\n')
    return path


def lifecycle_state(p, node):
    from lifecycle_msgs.srv import GetState
    return p.call(GetState, f'/{node}/get_state', GetState.Request()).current_state.label


ARRANGEMENTS = {'nodes': 'separate processes', 'composed': 'belt_composed (one process)',
                'control': 'belt_control (one process, one loop)'}


def start_arrangement(env, arrangement):
    """The plant (SMC active) and both controllers in ``arrangement``: node name -> process.

    'nodes': three processes; 'composed': belt_composed; 'control': belt_control, whose nodes
    are named as the separate ones and take the same parameter file (belt_plant, belt_mpc,
    belt_smc; its own node belt_control is not in the map)."""
    if arrangement == 'nodes':
        plant, smc = start_loop(env.procs)
        mpc = start_controller(env.procs, 'mpc')
        return {'belt_plant': plant, 'belt_smc': smc, 'belt_mpc': mpc}
    exe = {'composed': 'belt_composed', 'control': 'belt_control'}[arrangement]
    child = env.procs.start([exe, '--ros-args', '--params-file', composed_yaml(env.tmp)])
    nodes = (topics.PLANT_NODE,) + tuple(kinds.node_of(c) for c in topics.CONTROLLERS)
    return {n: child for n in nodes}
