"""Benchmark of the ROS 2 loop (a script, no assertions): python bench/bench_nodes.py [--quick].

Plant at 1 kHz, MPC and SMC at 100 / 250 / 1000 Hz, for each arrangement x executor:

- ``separate``: belt_plant, belt_mpc, belt_smc as three processes (what ``ros2 run`` starts);
- ``composed``: the same three node objects in one process on one executor
  (``python -m belt_bringup.composed``);
- executor ``single_threaded`` (rclpy SingleThreadedExecutor) or ``events``
  (rclpy.experimental.EventsExecutor), set through the nodes' ``executor`` parameter.

Each run has its own ROS_DOMAIN_ID (localhost discovery only). A probe node in this process
subscribes to both command topics (deep queue) and to /diagnostics; it does not subscribe to the
1 kHz state, to keep its own CPU small. After start-up (commands from both controllers) and a
warm-up, it measures for ``--seconds``:

- rate, period jitter p50/p99, deadline misses: the nodes' own /diagnostics windows (1 s;
  ``belt_ros.diagnostics.LoopStats``); rate = ticks/window, jitter = median over the windows of
  each window's p50 and p99; misses = increase of ``deadline_misses_total`` / ticks;
- state-to-command latency p50/p99: arrival of a command at the probe (wall clock) minus its
  header stamp (= the stamp of the state it was computed from, the sample instant);
- lost commands: control instants with no command, from the stamps: the distinct stamps of
  a controller's commands should step by one control period; a step of k periods (rounded)
  counts k - 1 lost instants (a skipped tick, or two ticks on the same state);
- CPU: utime+stime from /proc/<pid>/stat over the window, in % of one core.

Ratios are against the baseline (separate processes, single_threaded) at the same rate, measured
in the same run. Timings depend on the machine (2 cores here): run it on a quiet one.
"""

import argparse
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time

from belt_bringup.probe import Probe
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
VENV_BIN = os.path.dirname(sys.executable)
ARRANGEMENTS = ('separate', 'composed')
EXECUTORS = ('single_threaded', 'events')
RATES = (100.0, 250.0, 1000.0)
CONTROLLERS = ('mpc', 'smc')
NODES = ('belt_plant', 'belt_mpc', 'belt_smc')
CLK_TCK = os.sysconf('SC_CLK_TCK')
DIAG_PERIOD = 0.5  # s, /diagnostics window of every node during a run
_domains = itertools.count(int.from_bytes(os.urandom(1), 'little') % 50)


def next_domain():
    """A domain id for one run (1..100, a random start so parallel sessions rarely collide)."""
    return 1 + (50 + next(_domains)) % 100


def cpu_seconds(pid):
    """utime + stime of a process (all its threads), s; None once it is gone."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # fields 14, 15 of stat(5)


class Procs:
    """Node processes of one run, each in its own session; stopped by PID."""

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = log_dir
        self.procs = {}

    def start(self, name, argv):
        out = open(os.path.join(self.log_dir, f'{name}.log'), 'wb')
        p = subprocess.Popen(argv, env=self.env, stdout=out, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[name] = (p, out)
        return p

    def stop_all(self, grace=4.0):
        """SIGINT each (once more if OSQP swallowed it), then SIGKILL the group; {name: rc}.

        OSQP's interrupt listener takes a SIGINT that arrives during a solve ('Solver
        interrupted' in the log) and does not pass it on, so an MPC process may need a second
        one; ``self.resent`` lists the processes that did.
        """
        self.resent = []
        for p, _ in self.procs.values():
            if p.poll() is None:
                os.kill(p.pid, signal.SIGINT)
        codes = {}
        for name, (p, out) in self.procs.items():
            for attempt in range(3):
                try:
                    p.wait(timeout=grace if attempt < 2 else 2.0)
                    break
                except subprocess.TimeoutExpired:
                    if attempt == 0:
                        self.resent.append(name)
                        os.kill(p.pid, signal.SIGINT)
                    else:
                        try:
                            os.killpg(p.pid, signal.SIGKILL)
                        except ProcessLookupError:
                            pass
            p.wait(timeout=5.0)
            codes[name] = p.returncode
            out.close()
        return codes


def params_file(path, rate, mpc_preset):
    """A params YAML giving the controllers (only) their rate."""
    doc = {
        '/**': {'ros__parameters': {'diagnostics_period': DIAG_PERIOD}},
        'belt_mpc': {'ros__parameters': {'rate_hz': rate, 'preset': mpc_preset}},
        'belt_smc': {'ros__parameters': {'rate_hz': rate}},
    }
    with open(path, 'w') as f:
        json.dump(doc, f)  # JSON is YAML
    return path


def node_windows(probe, node):
    """(arrival wall s, values) of every /diagnostics window of ``node`` the probe received."""
    return [(wall, values) for wall, name, _level, _msg, values in probe.diag_log
            if name.split(':')[0] == node]


def loop_numbers(windows, t0, t1):
    """Rate, jitter, misses of a node from its /diagnostics windows received in [t0, t1]."""
    inside = [v for t, v in windows if t0 <= t <= t1]
    before = [v for t, v in windows if t < t0]
    if len(inside) < 1:
        return None

    def col(key):
        return np.array([float(v[key]) for v in inside])

    first = before[-1] if before else inside[0]
    misses = float(inside[-1]['deadline_misses_total']) - float(first['deadline_misses_total'])
    ticks = float(inside[-1]['ticks_total']) - float(first['ticks_total'])
    return {
        'rate': float(np.median(col('rate_achieved_hz'))),
        'j50': float(np.median(col('jitter_p50_ms'))),
        'j99': float(np.median(col('jitter_p99_ms'))),
        'miss_pct': 100.0 * misses / ticks if ticks > 0 else math.nan,
    }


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
    period = 1e9 / rate
    stamps = np.unique(a[:, 0])
    steps = np.rint(np.diff(stamps) / period).astype(np.int64)
    lost = int(np.sum(np.maximum(steps - 1, 0)))
    instants = max(1, int(np.sum(np.maximum(steps, 1))))
    return {'lat50': float(np.percentile(lat, 50)), 'lat99': float(np.percentile(lat, 99)),
            'lost': lost, 'lost_pct': 100.0 * lost / instants, 'n': int(a.shape[0])}


def run_one(arrangement, executor, rate, seconds, warmup, mpc_preset, log_root):
    domain = next_domain()
    log_dir = tempfile.mkdtemp(prefix=f'{arrangement}_{executor}_{int(rate)}_', dir=log_root)
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'ROS_LOG_DIR': os.path.join(log_dir, 'roslog'), 'PYTHONUNBUFFERED': '1',
                'RCUTILS_COLORIZED_OUTPUT': '0',
                'PATH': VENV_BIN + os.pathsep + env.get('PATH', '')})
    env.pop('ROS_LOCALHOST_ONLY', None)
    pfile = params_file(os.path.join(log_dir, 'params.yaml'), rate, mpc_preset)
    common = ['--ros-args', '--params-file', pfile, '-p', f'executor:={executor}']
    procs = Procs(env, log_dir)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    probe = Probe(domain_id=domain, name='belt_bench_probe', watch_states=False)
    out = {'arrangement': arrangement, 'executor': executor, 'rate': rate, 'ok': False}
    try:
        if arrangement == 'separate':
            pids = {
                'plant': procs.start('plant', [os.path.join(VENV_BIN, 'belt_plant')] + common).pid,
                'mpc': procs.start('mpc', [os.path.join(VENV_BIN, 'belt_mpc')] + common).pid,
                'smc': procs.start('smc', [os.path.join(VENV_BIN, 'belt_smc')] + common).pid,
            }
        else:
            pids = {'all': procs.start('composed', [sys.executable, '-m',
                                                    'belt_bringup.composed'] + common).pid}
        try:
            probe.spin_until(lambda: all(len(probe.commands[c]) > 20 for c in CONTROLLERS)
                             and all(node_windows(probe, n) for n in NODES), 40.0, 'the loop')
        except TimeoutError:
            # The dict is built outside the f-string: Python 3.12 tokenises f-strings, and
            # pycodestyle then flags the `{ {` spacing a dict literal inside one needs.
            counts = {c: len(probe.commands[c]) for c in CONTROLLERS}
            out['error'] = (f'no loop within 40 s (commands {counts}, diagnostics '
                            f'from {[n for n in NODES if node_windows(probe, n)]})')
            return out
        probe.spin_for(warmup)
        cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
        own0 = time.process_time()
        w0 = time.time()
        i0 = {c: len(probe.commands[c]) for c in CONTROLLERS}
        probe.spin_for(seconds)
        i1 = {c: len(probe.commands[c]) for c in CONTROLLERS}
        w1 = time.time()
        cpu1 = {k: cpu_seconds(p) for k, p in pids.items()}
        own1 = time.process_time()
        probe.spin_for(DIAG_PERIOD + 0.2)  # the diagnostics window that ends inside the run
        wall = w1 - w0
        out['cpu'] = {k: (100.0 * (cpu1[k] - cpu0[k]) / wall
                          if cpu0[k] is not None and cpu1[k] is not None else math.nan)
                      for k in pids}
        out['cpu']['probe'] = 100.0 * (own1 - own0) / wall
        out['loop'] = {n: loop_numbers(node_windows(probe, n), w0 + DIAG_PERIOD,
                                       w1 + DIAG_PERIOD + 0.1) for n in NODES}
        out['cmd'] = {c: command_numbers(
            [(stamp, int(wall_s * 1e9)) for stamp, _u, wall_s in probe.commands[c][i0[c]:i1[c]]],
            rate) for c in CONTROLLERS}
        out['ok'] = True
        return out
    finally:
        probe.close()
        codes = procs.stop_all()
        out['exit_codes'] = codes
        out['sigint_resent'] = procs.resent
        out['log_dir'] = log_dir


def fmt(x, digits=2):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return 'n/a'
    return f'{x:.{digits}f}'


def ratio(x, base):
    if x is None or base is None or not base or math.isnan(x) or math.isnan(base):
        return 'n/a'
    return f'{x / base:.2f}x'


def label(r):
    return f"{r['arrangement']} | {r['executor']} | {r['rate']:g}"


def print_tables(results):
    base = {r['rate']: r for r in results
            if r['ok'] and r['arrangement'] == 'separate' and r['executor'] == 'single_threaded'}

    print('\n### Loop: achieved rate, period jitter, deadline misses (from /diagnostics)\n')
    print('| arrangement | executor | ctrl Hz | plant Hz | plant jitter p50/p99 ms | '
          'plant misses % | mpc Hz | mpc jitter p50/p99 ms | mpc misses % | smc Hz | '
          'smc misses % |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    for r in results:
        if not r['ok']:
            print(f"| {label(r)} | failed: {r.get('error', '?')} |||||||||")
            continue
        p, m, s = (r['loop'][n] or {} for n in NODES)
        print(f"| {label(r)} | {fmt(p.get('rate'), 0)} | {fmt(p.get('j50'))} / "
              f"{fmt(p.get('j99'))} | {fmt(p.get('miss_pct'))} | {fmt(m.get('rate'), 0)} | "
              f"{fmt(m.get('j50'))} / {fmt(m.get('j99'))} | {fmt(m.get('miss_pct'))} | "
              f"{fmt(s.get('rate'), 0)} | {fmt(s.get('miss_pct'))} |")

    print('\n### Commands: state-to-command latency at the probe, lost control instants\n')
    print('| arrangement | executor | ctrl Hz | mpc latency p50/p99 ms | mpc p99 vs base | '
          'mpc lost (%) | smc latency p50/p99 ms | smc p99 vs base | smc lost (%) |')
    print('|---|---|---|---|---|---|---|---|---|')
    for r in results:
        if not r['ok']:
            continue
        b = base.get(r['rate'])
        m, s = r['cmd']['mpc'], r['cmd']['smc']
        bm = b['cmd']['mpc']['lat99'] if b else None
        bs = b['cmd']['smc']['lat99'] if b else None
        print(f"| {label(r)} | {fmt(m['lat50'])} / {fmt(m['lat99'])} | "
              f"{ratio(m['lat99'], bm)} | {m['lost']} ({fmt(m['lost_pct'])}) | "
              f"{fmt(s['lat50'])} / {fmt(s['lat99'])} | {ratio(s['lat99'], bs)} | "
              f"{s['lost']} ({fmt(s['lost_pct'])}) |")

    print('\n### CPU over the window (% of one core; utime+stime from /proc/<pid>/stat)\n')
    print('| arrangement | executor | ctrl Hz | plant | mpc | smc | composed (all 3) | '
          'nodes total | total vs base | probe |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for r in results:
        if not r['ok']:
            continue
        c = r['cpu']
        total = sum(v for k, v in c.items() if k != 'probe')
        r['cpu_total'] = total
        b = base.get(r['rate'])
        btotal = sum(v for k, v in b['cpu'].items() if k != 'probe') if b else None
        print(f"| {label(r)} | {fmt(c.get('plant'), 0)} | {fmt(c.get('mpc'), 0)} | "
              f"{fmt(c.get('smc'), 0)} | {fmt(c.get('all'), 0)} | {fmt(total, 0)} | "
              f"{ratio(total, btotal)} | {fmt(c['probe'], 0)} |")

    bad = {label(r): r['exit_codes'] for r in results
           if any(rc != 0 for rc in r.get('exit_codes', {}).values())}
    print('\nExit codes after SIGINT: ' + ('all 0' if not bad else f'NOT all 0: {bad}'))
    resent = {label(r): r['sigint_resent'] for r in results if r.get('sigint_resent')}
    print('Processes that needed a second SIGINT (OSQP took the first): '
          + (str(resent) if resent else 'none'))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=8.0, help='measurement window per run, s')
    ap.add_argument('--warmup', type=float, default=1.0, help='warm-up per run, s')
    ap.add_argument('--quick', action='store_true',
                    help='1.5 s windows, controller rates 250 and 1000 Hz only')
    ap.add_argument('--arrangements', default=','.join(ARRANGEMENTS))
    ap.add_argument('--executors', default=','.join(EXECUTORS))
    ap.add_argument('--rates', default=None, help='controller rates, Hz, comma separated')
    ap.add_argument('--mpc-preset', default='paper')
    ap.add_argument('--json', default=None, help='also write the raw results here')
    args = ap.parse_args()
    rates = RATES
    seconds, warmup = args.seconds, args.warmup
    if args.quick:
        rates, seconds, warmup = (250.0, 1000.0), 1.5, 0.3
    if args.rates:
        rates = tuple(float(x) for x in args.rates.split(','))
    log_root = tempfile.mkdtemp(prefix='bench_nodes_')
    results = []
    t_start = time.monotonic()
    print(f'bench_nodes: plant 1 kHz; window {seconds:g} s per run; MPC preset '
          f'{args.mpc_preset}; {os.cpu_count()} CPUs; load average '
          f'{os.getloadavg()[0]:.2f}; logs in {log_root}')
    for rate in rates:
        for arrangement in args.arrangements.split(','):
            for executor in args.executors.split(','):
                t = time.monotonic()
                r = run_one(arrangement, executor, rate, seconds, warmup, args.mpc_preset,
                            log_root)
                results.append(r)
                print(f'  {label(r)}: {"ok" if r["ok"] else r.get("error")} '
                      f'({time.monotonic() - t:.1f} s, exit {r["exit_codes"]}, second SIGINT '
                      f'{r["sigint_resent"] or "none"})', flush=True)
    print(f'\nTotal {time.monotonic() - t_start:.0f} s; load average after '
          f'{os.getloadavg()[0]:.2f}.')
    print_tables(results)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(results, f, indent=1, default=str)


if __name__ == '__main__':
    main()
