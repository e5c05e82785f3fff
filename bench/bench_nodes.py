"""Benchmark of the ROS 2 loop (a script, no assertions): python bench/bench_nodes.py [--quick].

Plant at 1 kHz, MPC and SMC at 100 / 250 / 1000 Hz, for each arrangement x executor x plant set:

- ``separate``: belt_plant, belt_mpc, belt_smc as three processes (what ``ros2 run`` starts;
  the controllers phase-locked to the state stream);
- ``composed``: the same three node objects in one process on one executor
  (``python -m belt_control.composed``);
- ``control``: ``belt_control``, the controller manager (one process, one loop thread at
  absolute deadlines; its ``belt_control: loop`` status gives cycles, overruns, skipped ticks,
  cycle-start lateness and the time per section of a cycle), measured for ``--control-seconds``;
- plant set ``paper`` (the defaults, MPC preset ``--mpc-preset``) or ``wrist_belt``
  (config/wrist_belt.yaml + config/wrist_belt_1khz.yaml: both controllers' wrist_belt presets);
  ``--horizon`` sets the MPC horizon of every run; ``--recorder`` runs belt_record (every
  topic) beside the nodes in every run (its CPU and its dropped messages are in the tables);
  ``--live`` runs belt_live beside them with a client subscribed to every channel it serves,
  reading all the time (tests/live_client: a bare-socket Foxglove-protocol client), so a
  ``--variant`` pair or two runs with and without it say what watching live costs the loop;
- executor ``single_threaded`` (rclpy SingleThreadedExecutor) or ``events``
  (rclpy.experimental.EventsExecutor), set through the nodes' ``executor`` parameter.

Each run has its own ROS_DOMAIN_ID (localhost discovery only). A probe node in this process
subscribes to both command topics (deep queue) and to /diagnostics; it does not subscribe to the
1 kHz state, to keep its own CPU small. After start-up (commands from both controllers) and a
warm-up, it measures for ``--seconds``:

- rate, period jitter p50/p99, deadline misses: the nodes' own /diagnostics windows (picked
  by the arrays' stamps; totals from the last window published before the interval to the
  first published after it, so a miss near its start counts however late its window
  arrives; 1 s;
  ``belt_core.stats.LoopStats``); rate = ticks/window, jitter = median over the windows of
  each window's p50 and p99; misses = increase of ``deadline_misses_total`` / ticks;
- state-to-command latency p50/p99: arrival of a command at the probe (wall clock) minus its
  header stamp (= the stamp of the state it was computed from, the sample instant);
- lost commands: control instants with no command, from the stamps: the distinct stamps of
  a controller's commands should step by one control period; a step of k periods (rounded)
  counts k - 1 lost instants (a skipped tick, or two ticks on the same state);
- with ``--recorder``, the same count in the recorder's bag over the stamps the probe's window
  spans (the state's too): a second observer in a process of its own, so an instant missing
  at only one of them is that observer's own loss;
- CPU: utime+stime from /proc/<pid>/stat over the window, in % of one core (a process and
  its children: belt_control's loop process counts in belt_control's figure).

- floor: the machine's own floor at the plant's 1 kHz and the run's policy
  (``belt_core.floor``): the project's bare ``Pacer`` loop for the same window just before the
  run, and, where rt-tests is installed, ``cyclictest`` during the measured window itself (C,
  a few us per wake-up: it sees the very stalls the run sees); every missed share is printed
  beside them and as a ratio to them;
- profile: the nodes' ``section_<name>_us`` (mean time per tick of each timed part of a tick,
  belt_core.control_loop.Sections; median over the windows) beside the process CPU per tick;
  the difference is what the timed sections do not cover (executor, DDS threads, diagnostics).

Ratios are against the baseline (``--baseline``, default separate/single_threaded) at the same
rate and plant set, measured in the same run. The load average (1/5/15 min) is printed before
and after. Timings depend on the machine (2 cores here): run it on a quiet one.
"""

import argparse
import itertools
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time

from belt_verify.launcher import Supervisor
from belt_verify.probe import Probe
from belt_core import kinds
from belt_core import floor as floor_probe
from belt_core import procstat
from belt_core import realtime
from belt_core import stats
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
VENV_BIN = os.path.dirname(sys.executable)
ARRANGEMENTS = ('separate', 'composed', 'control')
PLANT_SETS = ('paper', 'wrist_belt')
CONFIG = os.path.join(REPO, 'config')
WRIST_BELT_FILES = ('wrist_belt.yaml', 'wrist_belt_1khz.yaml')  # loaded before the bench's
EXECUTORS = ('single_threaded', 'events')
RATES = (100.0, 250.0, 1000.0)
CONTROLLERS = kinds.FEEDBACK
NODES = ('belt_plant',) + tuple(kinds.node_of(c) for c in CONTROLLERS)
CONTROL = 'belt_control'
LOADAVG = 'load average {:.2f} / {:.2f} / {:.2f} (1/5/15 min)'
DIAG_PERIOD = 0.5  # s, /diagnostics window of every node during a run
_domains = itertools.count(int.from_bytes(os.urandom(1), 'little') % 50)


def loadavg():
    return LOADAVG.format(*os.getloadavg())


def next_domain():
    """A domain id for one run (1..100, a random start so parallel sessions rarely collide)."""
    return 1 + (50 + next(_domains)) % 100


def params_file(path, rate, mpc_preset, plant_set='paper', horizon=None):
    """A params YAML giving the controllers their rate, preset and horizon."""
    smc_preset = 'wrist_belt' if plant_set == 'wrist_belt' else 'paper'
    mpc = {'rate_hz': rate, 'preset': 'wrist_belt' if plant_set == 'wrist_belt' else mpc_preset}
    if horizon:
        mpc['horizon'] = int(horizon)
    doc = {
        '/**': {'ros__parameters': {'diagnostics_period': DIAG_PERIOD}},
        'belt_mpc': {'ros__parameters': mpc},
        'belt_smc': {'ros__parameters': {'rate_hz': rate, 'preset': smc_preset}},
    }
    with open(path, 'w') as f:
        json.dump(doc, f)  # JSON is YAML
    return path


def node_windows(probe, node):
    """(stamp s, values) of every /diagnostics window of ``node`` the probe received, by the
    array's header stamp (when the node published it: under a parameter storm a window
    arrived late enough to fall outside the interval it covers, and its skipped ticks with
    it)."""
    return [(stamp, values) for _wall, name, _level, _msg, values, stamp in probe.diag_log
            if name.split(':')[0] == node]


def loop_numbers(windows, w0, w1):
    """Rate, jitter, misses of a node over [w0, w1] from its /diagnostics windows."""
    inside, first, last = window_values(windows, w0, w1)
    if not inside or 'ticks_total' not in last:
        return None  # a controller hosted by belt_control has no timer loop of its own

    def col(key):
        return np.array([float(v[key]) for v in inside])

    misses = float(last['deadline_misses_total']) - float(first['deadline_misses_total'])
    ticks = float(last['ticks_total']) - float(first['ticks_total'])
    return {
        'rate': float(np.median(col('rate_achieved_hz'))),
        'j50': float(np.median(col('jitter_p50_ms'))),
        'j99': float(np.median(col('jitter_p99_ms'))),
        'miss_pct': 100.0 * misses / ticks if ticks > 0 else math.nan,
    }


def window_values(windows, w0, w1):
    """(inside, first, last): the windows of one status for the measured interval [w0, w1]
    (wall s), by their stamps. ``inside``: published from a whole window after w0 to one
    after w1 (their statistics are of the interval); ``first``: the last one published at or
    before w0 (the totals before the interval); ``last``: the first one published at or after
    w1 (the totals after it). The totals' difference covers the whole interval, and at most a
    window more on each side."""
    inside = [v for t, v in windows if w0 + DIAG_PERIOD <= t <= w1 + DIAG_PERIOD + 0.1]
    before = [v for t, v in windows if t <= w0]
    after = [v for t, v in windows if t >= w1]
    if not inside:
        return [], None, None
    return inside, (before[-1] if before else inside[0]), (after[0] if after else inside[-1])


def sections_of(windows, w0, w1):
    """{section: median over the windows of its mean us per tick} of one status."""
    inside, _, _ = window_values(windows, w0, w1)
    out = {}
    if inside and 'section_cycles' in inside[-1]:  # ticks per s, as the loop really ran
        out['cycles_per_s'] = float(np.median([float(w['section_cycles']) for w in inside
                                               if 'section_cycles' in w])) / DIAG_PERIOD
    for key in (inside[-1] if inside else {}):
        if key.startswith('section_') and key.endswith('_us'):
            v = [float(w[key]) for w in inside if key in w and w[key] != 'nan']
            v = [x for x in v if math.isfinite(x)]
            out[key[len('section_'):-len('_us')]] = float(np.median(v)) if v else math.nan
    return out


def control_numbers(windows, w0, w1):
    """belt_control's loop over [w0, w1]: cycles, overruns, skipped ticks, lateness, work.

    missed = overruns (cycles that ended past their period) + skipped ticks (deadlines that
    passed meanwhile and got no cycle), in % of the deadlines (cycles + skipped). Lateness and
    work: the windows' p50/p99, median (and max) over the windows; worst: the largest single
    value of any window.
    """
    inside, first, last = window_values(windows, w0, w1)
    if not inside:
        return None

    def delta(key):
        return float(last[key]) - float(first[key])

    def col(key):
        return np.array([float(v[key]) for v in inside])

    cycles, overruns, skipped = delta('cycles_total'), delta('overruns_total'), \
        delta('skipped_ticks_total')
    deadlines = cycles + skipped
    return {
        'cycles': int(cycles), 'overruns': int(overruns), 'skipped': int(skipped),
        'missed_pct': 100.0 * (overruns + skipped) / deadlines if deadlines > 0 else math.nan,
        'late50': float(np.median(col('late_p50_ms'))),
        'late99': float(np.median(col('late_p99_ms'))),
        'late99_max': float(np.max(col('late_p99_ms'))),
        'late_max': float(np.max(col('late_max_ms'))),
        'work50': float(np.median(col('work_p50_ms'))),
        'work99': float(np.median(col('work_p99_ms'))),
        'work_max': float(np.max(col('work_max_ms'))),
        'overrun_worst': float(last['overrun_worst_ms']),
        'scheduling': last.get('scheduling', '?'),
    }


def plant_latency(windows, w0, w1):
    """{controller: latency at the plant} over [w0, w1] from its /diagnostics windows: the
    arrival of each accepted command at belt_plant minus its stamp (belt_core.stats
    LatencyWindow), p50 and p99 as the median (and max) over the windows, the largest single
    value, and the commands counted. None where the plant reported none (belt_control's
    hosted loop, lockstep)."""
    inside, _, _ = window_values(windows, w0, w1)
    out = {}
    for c in CONTROLLERS:
        ws = [w for w in inside if f'command_latency_{c}_p99_ms' in w]
        if not ws:
            out[c] = None
            continue

        def col(name, ws=ws, c=c):
            return np.array([float(w[f'command_latency_{c}_{name}']) for w in ws])

        out[c] = {'p50': float(np.median(col('p50_ms'))), 'p99': float(np.median(col('p99_ms'))),
                  'p99_max': float(np.max(col('p99_ms'))), 'max': float(np.max(col('max_ms'))),
                  'n': int(np.sum(col('n')))}
    return out


def recorder_numbers(log_paths):
    """(recorded, dropped) of belt_record's shutdown summary in its logs; None if absent."""
    text = ''
    for path in log_paths:
        try:
            with open(path, errors='replace') as f:
                text += f.read()
        except OSError:
            continue
    drops = re.findall(r'dropped total: (\d+)', text)
    kept = sum(int(n) for n in re.findall(r': (\d+) recorded, \d+ dropped', text))
    return (kept, int(drops[-1])) if drops else None


def command_numbers(cmds, rate):
    """Latency p50/p99 (ms) at the probe and lost control instants of one controller.

    The distinct command stamps of the window, in order, should step by one control period;
    a step of k periods (rounded) means k - 1 control instants got no command. Rounding keeps
    the jitter of the state's age (below half a period) from counting as a loss.
    """
    if not cmds:
        return {'lat50': math.nan, 'lat99': math.nan, 'lost': math.nan, 'lost_pct': math.nan,
                'n': 0}
    a = np.array(cmds, dtype=np.int64)
    lat = (a[:, 1] - a[:, 0]) * 1e-6
    lost, instants = stats.lost_instants(a[:, 0], 1e9 / rate)
    return {'lat50': stats.percentile(lat, 50), 'lat99': stats.percentile(lat, 99),
            'lost': lost, 'lost_pct': 100.0 * lost / instants, 'n': int(a.shape[0]),
            'span': (int(a[:, 0].min()), int(a[:, 0].max()))}


def bag_lost(path, cmd, rate, plant_rate=1000.0):
    """Lost instants in the recorder's bag over the stamps the probe's window spans: each
    command topic's, and the state's (its period the plant's). The probe and the recorder are
    two observers in processes of their own: an instant missing at one only is that one's
    loss (its process stalled: 90-170 ms once in a few parameter storms), one missing at both
    is the graph's. None when the bag cannot be read."""
    from belt_core import topics
    from belt_mcap import bagio
    want = {'/' + topics.torque_cmd(c): c for c in CONTROLLERS}  # the bag's names are absolute
    want['/' + topics.JOINT_STATE] = 'state'
    stamps = {name: [] for name in want.values()}
    try:
        with bagio.BagReader(path) as bag:
            for m in bag.messages(topics=set(want)):
                ns = bagio.header_stamp_ns(m.data)
                if ns is not None:
                    stamps[want[m.topic]].append(ns)
    except (bagio.BagError, OSError) as exc:
        print(f'bench_nodes: {path}: {exc}', file=sys.stderr)
        return None
    spans = [cmd[c]['span'] for c in CONTROLLERS if cmd[c].get('span')]
    if not spans:
        return None
    lo, hi = min(a for a, _ in spans), max(b for _, b in spans)
    out = {}
    for name, values in stamps.items():
        v = np.array(values, dtype=np.int64)
        v = v[(v >= lo) & (v <= hi)]
        period = 1e9 / (plant_rate if name == 'state' else rate)
        out[name] = stats.lost_instants(v, period)[0] if v.size > 1 else math.nan
    return out


def parse_variant(text):
    """'LABEL=NAME:=VALUE,NAME:=VALUE' -> (label, node -p arguments, probe_status, live).

    ``probe_status:=false`` is not a node parameter: the probe then leaves the controllers'
    status topics alone (a status nobody subscribes to is not published). ``live:=true``
    neither: the run has belt_live and a client on every channel (``--live`` for every run)."""
    label_, _, rest = text.partition('=')
    overrides, probe_status, live = [], True, False
    for item in filter(None, rest.split(',')):
        name, sep, value = item.partition(':=')
        if not sep or not name:
            raise ValueError(f'--variant {text!r}: {item!r} is not NAME:=VALUE')
        if name == 'probe_status':
            probe_status = value.lower() not in ('false', '0', 'off')
        elif name == 'live':
            live = value.lower() in ('true', '1', 'on')
        else:
            overrides.append(f'{name}:={value}')
    return label_, overrides, probe_status, live


def run_priority(variant):
    """The SCHED_FIFO priority the run's loop asks for (its -p realtime_priority, else the
    nodes' default)."""
    for override in variant[1]:
        name, _, value = override.partition(':=')
        if name.split(':')[-1] == 'realtime_priority':
            return int(value)
    return realtime.DEFAULT_PRIORITY


def measure_floor(seconds, priority):
    """The floor probes at 1 kHz (the plant tick) for ``seconds`` each, in a child process
    (its own GIL, as the nodes have)."""
    cmd = [sys.executable, '-m', 'belt_core.floor', '--json', '--rate', '1000', '--seconds',
           f'{seconds:g}', '--priority', str(priority), '--no-cyclictest']
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=3 * seconds + 60)
        return json.loads(p.stdout) if p.returncode == 0 else []
    except (OSError, subprocess.TimeoutExpired, ValueError):
        return []


def vs_floor(x, run):
    """'a / b': ``x`` (%) as a ratio to the run's bare-loop and cyclictest floors ('floor 0'
    where a probe lost nothing)."""
    parts = []
    for name in ('bare loop (before)', 'cyclictest (beside)'):
        base = floor_share(run, name)
        if math.isnan(base) or x is None or math.isnan(x):
            parts.append('n/a')
        elif base == 0.0:
            parts.append('floor 0')
        else:
            parts.append(f'{x / base:.2f}x')
    return ' / '.join(parts)


def floor_share(run, probe_name):
    """The missed share (%) of the run's floor probe ``probe_name``; nan without one."""
    for f in run.get('floor', []):
        if f['probe'] == probe_name and f['deadlines']:
            return 100.0 * f['share']
    return math.nan


def storm_window(probe, seconds, hz):
    """Serve the probe for ``seconds`` while sending ``hz`` set_parameters requests a second
    to /belt_mpc (r_du alternating between two valid values: each accepted one rebuilds the
    MPC). Returns (sent, answered, successful)."""
    from belt_verify.probe import param_msg
    from rcl_interfaces.srv import SetParameters
    client = probe.node.create_client(SetParameters, '/belt_mpc/set_parameters')
    futures = []
    start = time.monotonic()
    end, k = start + seconds, 0
    while time.monotonic() < end:
        if time.monotonic() >= start + k / hz:
            req = SetParameters.Request(parameters=[param_msg('r_du', 0.1 if k % 2 else 0.2)])
            futures.append(client.call_async(req))
            k += 1
        probe.executor.spin_once(timeout_sec=min(0.002, max(0.0, end - time.monotonic())))
    probe.spin_for(1.0)  # the last answers
    done = [f for f in futures if f.done() and f.result() is not None]
    ok = sum(1 for f in done if all(r.successful for r in f.result().results))
    probe.node.destroy_client(client)
    return len(futures), len(done), ok


def run_one(arrangement, executor, rate, seconds, warmup, mpc_preset, log_root,
            plant_set='paper', horizon=None, recorder=False, variant=('', [], True, False),
            floor=True, storm=0.0, live=False):
    domain = next_domain()
    log_dir = tempfile.mkdtemp(prefix=f'{arrangement}_{executor}_{plant_set}_{int(rate)}_',
                               dir=log_root)
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'ROS_LOG_DIR': os.path.join(log_dir, 'roslog'), 'PYTHONUNBUFFERED': '1',
                'RCUTILS_COLORIZED_OUTPUT': '0',
                'PATH': VENV_BIN + os.pathsep + env.get('PATH', '')})
    env.pop('ROS_LOCALHOST_ONLY', None)
    pfile = params_file(os.path.join(log_dir, 'params.yaml'), rate, mpc_preset, plant_set,
                        horizon)
    common = ['--ros-args']
    if plant_set == 'wrist_belt':
        for name in WRIST_BELT_FILES:
            common += ['--params-file', os.path.join(CONFIG, name)]
    common += ['--params-file', pfile, '-p', f'executor:={executor}']
    for override in variant[1]:
        common += ['-p', override]
    procs = Supervisor(env, log_dir)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    probe = Probe(domain_id=domain, name='belt_bench_probe', watch_states=False,
                  watch_status=variant[2])
    out = {'arrangement': arrangement, 'executor': executor, 'rate': rate,
           'variant': variant[0],
           'plant_set': plant_set, 'ok': False, 'load_before': os.getloadavg()}
    nodes = NODES + ((CONTROL,) if arrangement == 'control' else ())
    live = live or variant[3]
    viewer = None
    try:
        pids = {}
        if live:
            live_child = procs.start([os.path.join(VENV_BIN, 'belt_live'), '--ros-args', '-p',
                                      'port:=0'], name='live')
            pids['live'] = live_child.pid
        if recorder:
            pids['record'] = procs.start([
                os.path.join(VENV_BIN, 'belt_record'), '--ros-args', '-p',
                f'output:={os.path.join(log_dir, "bench.mcap")}'], name='record').pid
        if arrangement == 'separate':
            pids.update({
                'plant': procs.start([os.path.join(VENV_BIN, 'belt_plant')] + common,
                                     name='plant').pid,
                'mpc': procs.start([os.path.join(VENV_BIN, 'belt_mpc')] + common, name='mpc').pid,
                'smc': procs.start([os.path.join(VENV_BIN, 'belt_smc')] + common, name='smc').pid,
            })
        elif arrangement == 'composed':
            pids['all'] = procs.start([sys.executable, '-m', 'belt_control.composed'] + common,
                                      name='composed').pid
        else:
            pids['all'] = procs.start([os.path.join(VENV_BIN, 'belt_control')] + common,
                                      name='control').pid
        try:
            probe.spin_until(lambda: all(len(probe.commands[c]) > 20 for c in CONTROLLERS)
                             and all(node_windows(probe, n) for n in nodes), 40.0, 'the loop')
        except TimeoutError:
            # The dict is built outside the f-string: Python 3.12 tokenises f-strings, and
            # pycodestyle then flags the `{ {` spacing a dict literal inside one needs.
            counts = {c: len(probe.commands[c]) for c in CONTROLLERS}
            out['error'] = (f'no loop within 40 s (commands {counts}, diagnostics '
                            f'from {[n for n in nodes if node_windows(probe, n)]})')
            return out
        probe.spin_for(warmup)
        if live:
            sys.path.insert(0, os.path.join(REPO, 'tests', 'live_client'))
            from bench_live import Viewer
            from bench_live import wait_port
            viewer = Viewer(wait_port(live_child))
            probe.spin_for(1.0)  # the subscriptions reach the graph
        cyc = floor_probe.start_beside(1000.0, seconds, run_priority(variant)) \
            if floor else None
        cpu0 = {k: procstat.cpu_seconds(p, children=True) for k, p in pids.items()}
        own0 = time.process_time()
        w0 = time.time()
        i0 = {c: len(probe.commands[c]) for c in CONTROLLERS}
        if storm > 0:
            out['storm'] = storm_window(probe, seconds, storm)
        else:
            probe.spin_for(seconds)
        i1 = {c: len(probe.commands[c]) for c in CONTROLLERS}
        w1 = time.time()
        cpu1 = {k: procstat.cpu_seconds(p, children=True) for k, p in pids.items()}
        own1 = time.process_time()
        probe.spin_for(DIAG_PERIOD + 0.2)  # the diagnostics window that ends inside the run
        beside = floor_probe.finish_beside(cyc)
        if beside is not None:
            out['floor_beside'] = beside.as_dict()
        wall = w1 - w0
        out['wall'] = wall
        out['cpu'] = {k: (100.0 * (cpu1[k] - cpu0[k]) / wall
                          if cpu0[k] is not None and cpu1[k] is not None else math.nan)
                      for k in pids}
        out['cpu']['probe'] = 100.0 * (own1 - own0) / wall
        if viewer is not None:
            out['live'] = (viewer.channels, viewer.messages)
        out['loop'] = {n: loop_numbers(node_windows(probe, n), w0, w1) for n in NODES}
        out['sections'] = {n: sections_of(node_windows(probe, n), w0, w1) for n in nodes}
        if arrangement == 'control':
            out['control'] = control_numbers(node_windows(probe, CONTROL), w0, w1)
        else:
            out['plant_latency'] = plant_latency(node_windows(probe, 'belt_plant'), w0, w1)
        out['cmd'] = {c: command_numbers(
            [(stamp, int(wall_s * 1e9)) for stamp, _u, wall_s in probe.commands[c][i0[c]:i1[c]]],
            rate) for c in CONTROLLERS}
        out['ok'] = True
        return out
    finally:
        if viewer is not None:
            viewer.close()
        probe.close()
        # SIGINT to all at once; OSQP's interrupt listener can take a SIGINT that arrives
        # during a solve ('Solver interrupted' in the log), so an MPC may need a second one.
        codes = procs.stop_all(grace=4.0, together=True)
        out['exit_codes'] = codes
        out['sigint_resent'] = [c.name for c in procs.procs if c.resent]
        out['log_dir'] = log_dir
        out['load_after'] = os.getloadavg()
        if recorder:
            out['recorder'] = recorder_numbers([os.path.join(log_dir, f'record.{ext}')
                                                for ext in ('err', 'out')])
            if out.get('cmd'):
                out['bag_lost'] = bag_lost(os.path.join(log_dir, 'bench.mcap'), out['cmd'],
                                           rate)


def fmt(x, digits=2):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return 'n/a'
    return f'{x:.{digits}f}'


def ratio(x, base):
    if x is None or base is None or not base or math.isnan(x) or math.isnan(base):
        return 'n/a'
    return f'{x / base:.2f}x'


def label(r):
    arrangement = r['arrangement'] + (f" ({r['variant']})" if r.get('variant') else '')
    return f"{arrangement} | {r['executor']} | {r.get('plant_set', 'paper')} | {r['rate']:g}"


HEAD = '| arrangement | executor | plant set | ctrl Hz |'
RULE = '|---|---|---|---|'


def key(r):
    return (r['rate'], r.get('plant_set', 'paper'))


def print_tables(results, baseline=('separate', 'single_threaded')):
    base = {key(r): r for r in results
            if r['ok'] and (r['arrangement'], r['executor']) == tuple(baseline)
            and not r.get('variant')}
    for r in results:  # no baseline run for this rate and set: the first run that worked
        if r['ok']:
            base.setdefault(key(r), r)
    print(f'\nRatios ("vs base") are against {baseline[0]} | {baseline[1]} at the same rate and '
          'plant set (else the first run of that rate and set), measured in this run.')

    print('\n### Loop: achieved rate, period jitter, deadline misses (from /diagnostics)\n')
    print(HEAD + ' plant Hz | plant jitter p50/p99 ms | '
          'plant misses % | mpc Hz | mpc jitter p50/p99 ms | mpc misses % | smc Hz | '
          'smc misses % |')
    print(RULE + '---|---|---|---|---|---|---|---|')
    for r in results:
        if not r['ok']:
            print(f"| {label(r)} | failed: {r.get('error', '?')} ||||||||")
            continue
        p, m, s = (r['loop'][n] or {} for n in NODES)
        print(f"| {label(r)} | {fmt(p.get('rate'), 0)} | {fmt(p.get('j50'))} / "
              f"{fmt(p.get('j99'))} | {fmt(p.get('miss_pct'))} | {fmt(m.get('rate'), 0)} | "
              f"{fmt(m.get('j50'))} / {fmt(m.get('j99'))} | {fmt(m.get('miss_pct'))} | "
              f"{fmt(s.get('rate'), 0)} | {fmt(s.get('miss_pct'))} |")

    print('\n### Commands: state-to-command latency at the probe, lost control instants\n')
    print(HEAD + ' mpc latency p50/p99 ms | mpc p99 vs base | '
          'mpc lost (%) | mpc lost vs floor (bare before / cyclictest beside) | '
          'smc latency p50/p99 ms | smc p99 vs base | smc lost (%) |')
    print(RULE + '---|---|---|---|---|---|---|')
    for r in results:
        if not r['ok']:
            continue
        b = base.get(key(r))
        m, s = r['cmd']['mpc'], r['cmd']['smc']
        bm = b['cmd']['mpc']['lat99'] if b else None
        bs = b['cmd']['smc']['lat99'] if b else None
        print(f"| {label(r)} | {fmt(m['lat50'])} / {fmt(m['lat99'])} | "
              f"{ratio(m['lat99'], bm)} | {m['lost']} ({fmt(m['lost_pct'])}) | "
              f"{vs_floor(m['lost_pct'], r)} | {fmt(s['lat50'])} / {fmt(s['lat99'])} | "
              f"{ratio(s['lat99'], bs)} | {s['lost']} ({fmt(s['lost_pct'])}) |")

    bagged = [r for r in results if r['ok'] and r.get('bag_lost')]
    if bagged:
        print("\n### Lost instants at the probe and in the recorder's bag (the same stamps)\n")
        print("Over the stamps the probe's window spans. Two observers in their own processes: "
              "an instant missing in one only is that observer's loss (its process stalled; "
              "the recorder counts its own in 'dropped', in the CPU table), one missing in "
              "both is the graph's.\n")
        print(HEAD + ' mpc at probe | mpc in bag | smc at probe | smc in bag | states in bag |')
        print(RULE + '---|---|---|---|---|')
        for r in bagged:
            g, m, s = r['bag_lost'], r['cmd']['mpc'], r['cmd']['smc']
            print(f"| {label(r)} | {m['lost']} | {fmt(g.get('mpc'), 0)} | {s['lost']} | "
                  f"{fmt(g.get('smc'), 0)} | {fmt(g.get('state'), 0)} |")

    at_plant = [r for r in results if r['ok'] and r.get('plant_latency')]
    if at_plant:
        print('\n### Commands at the plant: state-to-command latency where it is applied\n')
        print('belt_plant (SCHED_FIFO like the controllers) times every command it accepts: '
              'arrival minus the stamp of the state it was computed from. p50 / p99: median '
              '(max) over the 0.5 s /diagnostics windows; max: the largest single value.\n')
        print(HEAD + ' mpc p50 / p99 (max p99) ms | mpc max ms | mpc commands | '
              'smc p50 / p99 (max p99) ms | smc max ms | smc commands |')
        print(RULE + '---|---|---|---|---|---|')
        for r in at_plant:
            cells = []
            for c in CONTROLLERS:
                x = r['plant_latency'].get(c)
                cells += (['n/a'] * 3 if x is None else [
                    f"{fmt(x['p50'], 3)} / {fmt(x['p99'], 3)} ({fmt(x['p99_max'], 3)})",
                    fmt(x['max']), str(x['n'])])
            print('| ' + label(r) + ' | ' + ' | '.join(cells) + ' |')

    print('\n### CPU over the window (% of one core; utime+stime from /proc/<pid>/stat)\n')
    print(HEAD + ' plant | mpc | smc | one process (all 3) | '
          'nodes total | total vs base | recorder | recorder recorded / dropped | probe | '
          'belt_live |')
    print(RULE + '---|---|---|---|---|---|---|---|---|---|')

    def nodes_cpu(run):
        return sum(v for k, v in run['cpu'].items() if k not in ('probe', 'record', 'live'))

    for r in results:
        if not r['ok']:
            continue
        c = r['cpu']
        total = nodes_cpu(r)
        r['cpu_total'] = total
        b = base.get(key(r))
        rec = r.get('recorder')
        rec_text = f'{rec[0]} / {rec[1]}' if rec else 'n/a'
        print(f"| {label(r)} | {fmt(c.get('plant'), 0)} | {fmt(c.get('mpc'), 0)} | "
              f"{fmt(c.get('smc'), 0)} | {fmt(c.get('all'), 0)} | {fmt(total, 0)} | "
              f"{ratio(total, nodes_cpu(b) if b else None)} | {fmt(c.get('record'), 0)} | "
              f"{rec_text} | {fmt(c['probe'], 0)} | {fmt(c.get('live'), 0)} |")

    floored = [r for r in results if r.get('floor')]
    if floored:
        print("\n### The machine's floor before each run (belt_core.floor, 1 kHz, the run's "
              'policy, the same window)\n')
        print('The bare loop runs just before the run for the same window; cyclictest runs '
              'beside it, during the measured window. A deadline is missed by the bare loop '
              'when its wake-up is later than half a period (a cycle working half its period '
              'would overrun) or when it passed during a stall; cyclictest: wake-ups later '
              'than half a period.\n')
        print(HEAD + ' probe | policy | deadlines | missed | missed % | late p50 / p99 / max ms |')
        print(RULE + '---|---|---|---|---|---|')
        for r in floored:
            for f in r['floor']:
                print(f"| {label(r)} | {f['probe']} | {f['policy']} | {f['deadlines']} | "
                      f"{f['missed']} | {fmt(100 * f['share'], 3)} | "
                      f"{fmt(f['late_p50_ms'], 3)} / {fmt(f['late_p99_ms'], 3)} / "
                      f"{fmt(f['late_max_ms'])} |")
    ctl = [r for r in results if r['ok'] and r.get('control')]
    if ctl:
        print('\n### belt_control loop (from its `belt_control: loop` /diagnostics)\n')
        print('missed = overruns (a cycle ended past its period) + skipped ticks (deadlines '
              'that got no cycle), % of the deadlines; lateness = cycle start - deadline; '
              'p99: median (max) over the 0.5 s windows; worst: largest single value.\n')
        print(HEAD + ' deadlines | missed % | vs floor (bare loop before / cyclictest beside) '
              '| overruns | skipped | start lateness p50 / p99 (max p99) ms | lateness worst ms | '
              'work p50 / p99 ms | work worst ms | scheduling |')
        print(RULE + '---|---|---|---|---|---|---|---|---|---|')
        for r in ctl:
            k = r['control']
            vs = vs_floor(k['missed_pct'], r)
            print(f"| {label(r)} | {k['cycles'] + k['skipped']} | {fmt(k['missed_pct'], 3)} | "
                  f"{vs} | {k['overruns']} | {k['skipped']} | {fmt(k['late50'], 3)} / "
                  f"{fmt(k['late99'], 3)} ({fmt(k['late99_max'], 3)}) | {fmt(k['late_max'])} | "
                  f"{fmt(k['work50'], 3)} / {fmt(k['work99'], 3)} | {fmt(k['work_max'])} | "
                  f"{k['scheduling']} |")
    print_profile(results)

    bad = {label(r): r['exit_codes'] for r in results
           if any(rc != 0 for rc in r.get('exit_codes', {}).values())}
    print('\nExit codes after SIGINT: ' + ('all 0' if not bad else f'NOT all 0: {bad}'))
    resent = {label(r): r['sigint_resent'] for r in results if r.get('sigint_resent')}
    print('Processes that needed a second SIGINT (OSQP took the first): '
          + (str(resent) if resent else 'none'))


def print_profile(results):
    """Where the CPU goes: each process's timed sections beside its CPU, per ms of wall."""
    print("\n### Where each cycle's CPU goes (us of CPU per ms of wall = per plant tick)\n")
    print("Sections: the nodes' `section_<name>_us` (mean thread CPU per tick of their own "
          'loop, median over the windows) times the ticks per ms that really ran (their '
          '`section_cycles` per window). "other" = process CPU - the timed sections: '
          'executor and DDS threads, the work between ticks, diagnostics, GC.\n')
    print(HEAD + ' process | timed sections (us per ms) | timed | process CPU | other |')
    print(RULE + '---|---|---|---|---|')
    procs = {'separate': (('plant', ('belt_plant',)), ('mpc', ('belt_mpc',)),
                          ('smc', ('belt_smc',))),
             'composed': (('all', NODES),),
             'control': (('all', (CONTROL,)),)}
    for r in results:
        if not r['ok']:
            continue
        for pid_key, nodes in procs[r['arrangement']]:
            parts, timed = [], 0.0
            for node in nodes:
                sec = dict(r['sections'].get(node, {}))
                per_ms = sec.pop('cycles_per_s', math.nan) / 1000.0  # ticks that really ran
                for name, us in sec.items():
                    if math.isfinite(us) and math.isfinite(per_ms):
                        parts.append(f'{node.replace("belt_", "")}.{name} {us * per_ms:.1f}')
                        timed += us * per_ms
            cpu = r['cpu'].get(pid_key, math.nan) * 10.0  # % of a core -> us per ms
            text = ', '.join(parts) or 'n/a'
            print(f'| {label(r)} | {pid_key} | {text} | {fmt(timed, 1)} | {fmt(cpu, 1)} | '
                  f'{fmt(cpu - timed, 1)} |')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=8.0, help='measurement window per run, s')
    ap.add_argument('--warmup', type=float, default=1.0, help='warm-up per run, s')
    ap.add_argument('--quick', action='store_true',
                    help='1.5 s windows, controller rates 250 and 1000 Hz only')
    ap.add_argument('--arrangements', default=','.join(ARRANGEMENTS))
    ap.add_argument('--executors', default=','.join(EXECUTORS))
    ap.add_argument('--rates', default=None, help='controller rates, Hz, comma separated')
    ap.add_argument('--mpc-preset', default='paper', help='MPC preset of the paper set runs')
    ap.add_argument('--plant-sets', default='paper',
                    help='comma separated among ' + ', '.join(PLANT_SETS)
                    + ' (wrist_belt: both controllers on their wrist_belt presets)')
    ap.add_argument('--horizon', type=int, default=None,
                    help="MPC horizon N of every run (default: the preset's)")
    ap.add_argument('--recorder', action='store_true',
                    help='run belt_record (every topic) beside the nodes in every run')
    ap.add_argument('--control-seconds', type=float, default=None,
                    help='measurement window of the control arrangement, s (default: '
                         '--seconds)')
    ap.add_argument('--baseline', default='separate/single_threaded',
                    help='ARRANGEMENT/EXECUTOR the ratios are against (default: %(default)s)')
    ap.add_argument('--variant', action='append', default=None, metavar='LABEL=NAME:=VALUE,...',
                    help='run every arrangement once per variant, with these node parameters '
                         '(-p); probe_status:=false keeps the probe off the status topics; '
                         'live:=true adds belt_live and a client on every channel; '
                         "repeatable; 'base=' is the plain run")
    ap.add_argument('--live', action='store_true',
                    help='run belt_live beside the nodes in every run, with a client on every '
                         'channel')
    ap.add_argument('--storm', type=float, default=0.0, metavar='HZ',
                    help='send HZ set_parameters requests a second to belt_mpc during every '
                         'measured window (r_du alternating: each rebuilds the MPC)')
    ap.add_argument('--no-floor', dest='floor', action='store_false',
                    help="skip the machine's floor probes before each run")
    ap.add_argument('--json', default=None, help='also write the raw results here')
    args = ap.parse_args()
    try:
        variants = [parse_variant(v) for v in (args.variant or ['='])]
    except ValueError as exc:
        ap.error(str(exc))
    rates = RATES
    seconds, warmup = args.seconds, args.warmup
    if args.quick:
        rates, seconds, warmup = (250.0, 1000.0), 1.5, 0.3
    if args.rates:
        rates = tuple(float(x) for x in args.rates.split(','))
    arrangements = args.arrangements.split(',')
    plant_sets = args.plant_sets.split(',')
    baseline = tuple(args.baseline.split('/'))
    for name, got, allowed in (('--arrangements', arrangements, ARRANGEMENTS),
                               ('--executors', args.executors.split(','), EXECUTORS),
                               ('--plant-sets', plant_sets, PLANT_SETS)):
        bad = [x for x in got if x not in allowed]
        if bad:
            ap.error(f'{name}: {bad} not among {allowed}')
    if len(baseline) != 2:
        ap.error('--baseline must be ARRANGEMENT/EXECUTOR')
    log_root = tempfile.mkdtemp(prefix='bench_nodes_')
    results = []
    t_start = time.monotonic()
    control_seconds = args.control_seconds if args.control_seconds else seconds
    print(f'bench_nodes: plant 1 kHz; window {seconds:g} s per run ({control_seconds:g} s for '
          f'control); MPC preset {args.mpc_preset} (paper set), horizon '
          f'{args.horizon or "of the preset"}; recorder {"on" if args.recorder else "off"}; '
          f'{os.cpu_count()} CPUs; before: {loadavg()}; logs in {log_root}')
    print('command: bench/bench_nodes.py ' + ' '.join(sys.argv[1:]))
    for rate in rates:
        for plant_set in plant_sets:
            for arrangement in arrangements:
                for executor, variant in itertools.product(args.executors.split(','),
                                                           variants):
                    t = time.monotonic()
                    floors = measure_floor(control_seconds if arrangement == 'control'
                                           else seconds, run_priority(variant)) \
                        if args.floor else []
                    r = run_one(arrangement, executor, rate,
                                control_seconds if arrangement == 'control' else seconds,
                                warmup, args.mpc_preset, log_root, plant_set, args.horizon,
                                args.recorder, variant, args.floor, args.storm, args.live)
                    r['floor'] = [dict(f, probe=f['probe'] + ' (before)') for f in floors] \
                        + ([dict(r['floor_beside'], probe='cyclictest (beside)')]
                           if r.get('floor_beside') else [])
                    results.append(r)
                    if r.get('live'):
                        print('  live client: {} channels, {} messages'.format(*r['live']))
                    if r.get('storm'):
                        print('  parameter storm: {} requests sent, {} answered, {} '
                              'accepted'.format(*r['storm']))
                    print(f'  {label(r)}: {"ok" if r["ok"] else r.get("error")} '
                          f'({time.monotonic() - t:.1f} s, exit {r["exit_codes"]}, second '
                          f'SIGINT {r["sigint_resent"] or "none"}, load '
                          f'{r["load_before"][0]:.2f} -> {r["load_after"][0]:.2f})', flush=True)
    print(f'\nTotal {time.monotonic() - t_start:.0f} s; after: {loadavg()}.')
    print_tables(results, baseline)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(results, f, indent=1, default=str)


if __name__ == '__main__':
    main()
