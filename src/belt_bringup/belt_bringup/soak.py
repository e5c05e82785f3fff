"""belt_soak: a bounded soak run of the whole system, with swaps and injected faults, recorded.

    python -m belt_bringup.soak [--minutes 3] [--swap-period 20] [--fault-period 30]
                                [--fault-length 0.2] [--bag DIR] [--params-file F ...]

Starts belt_plant, belt_mpc, belt_smc (config/paper.yaml, plus config/demo.yaml if present:
the demo's rates) and belt_record (every topic) as separate processes on a domain of its own;
swaps the active controller every ``--swap-period`` s through the plant's parameter service and
hangs the active controller (SIGSTOP for ``--fault-length`` s, then SIGCONT) every
``--fault-period`` s; samples VmRSS of every process from /proc/<pid>/status every second.
Afterwards it reads the bag and prints:

- state samples: count, missing ticks (gaps in the 1 kHz stamps), inside / outside fault windows;
- watchdog trips (expected: one per injected fault) and swaps done;
- memory per process: RSS at 1 min and at the end, least-squares slope over the second half
  (kB/min);
- deadline misses per minute of each controller (from its /diagnostics in the bag), first half
  against second half (drift).

Exit status: 0 when no state gap lies outside the fault windows beyond ``--max-gap-ticks``, no
process grew faster than ``--max-rss-slope`` kB/min over the second half and the deadline-miss
rate of the second half is at most twice that of the first plus one per minute; 1 otherwise.
Not part of the default test suite (minutes long).
"""

import argparse
import os
import random
import signal
import sys
import tempfile
import time

from belt_bringup import faults
from belt_bringup.launcher import ros_environ
from belt_bringup.launcher import Supervisor
from belt_bringup.probe import Probe

REPO_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))))), 'config')


def rss_kb(pid):
    """VmRSS of a process in kB (None if gone)."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def slope(points):
    """Least-squares slope of [(t_s, y)] in y per minute."""
    if len(points) < 3:
        return float('nan')
    n = len(points)
    mt = sum(t for t, _ in points) / n
    my = sum(y for _, y in points) / n
    var = sum((t - mt) ** 2 for t, _ in points)
    if var == 0:
        return float('nan')
    return 60.0 * sum((t - mt) * (y - my) for t, y in points) / var


def build_parser():
    ap = argparse.ArgumentParser(prog='belt_soak', description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=3.0)
    ap.add_argument('--swap-period', type=float, default=20.0, help='s between swaps')
    ap.add_argument('--fault-period', type=float, default=30.0, help='s between faults')
    ap.add_argument('--fault-length', type=float, default=0.2, help='s of SIGSTOP')
    ap.add_argument('--bag', default='', help='bag directory (default: a temp dir)')
    ap.add_argument('--params-file', action='append', default=None)
    ap.add_argument('--max-gap-ticks', type=int, default=200,
                    help='missing state ticks allowed outside the fault windows (load stalls)')
    ap.add_argument('--max-rss-slope', type=float, default=1024.0,
                    help='kB/min of RSS growth allowed over the second half')
    return ap


def main(argv=None):
    args = build_parser().parse_args(argv)
    files = args.params_file
    if files is None:
        files = [os.path.join(REPO_CONFIG, f) for f in ('paper.yaml', 'demo.yaml')
                 if os.path.exists(os.path.join(REPO_CONFIG, f))]
    for f in files:
        if not os.path.exists(f):
            print(f'belt_soak: error: --params-file {f} does not exist', file=sys.stderr)
            return 2
    ros_args = ['--ros-args'] + [a for f in files for a in ('--params-file', f)]
    tmp = tempfile.mkdtemp(prefix='belt_soak_')
    bag = args.bag or os.path.join(tmp, 'soak_bag')
    domain = 1 + random.Random().randrange(100)
    procs = Supervisor(ros_environ(domain, os.path.join(tmp, 'roslog')),
                       os.path.join(tmp, 'proc'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_LOG_DIR'] = os.path.join(tmp, 'roslog')
    probe = Probe(domain_id=domain)
    rss = {}
    faults_at = []  # (stamp_ns start, stamp_ns end) of each injected fault (plant clock)
    swaps = 0
    try:
        plant = procs.start(['belt_plant', *ros_args, '-p', 'active_controller:=mpc'])
        ctrls = {c: procs.start([f'belt_{c}', *ros_args]) for c in ('mpc', 'smc')}
        probe.wait_commands(['mpc', 'smc'], timeout=60.0)
        rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={bag}'])
        probe.spin_until(lambda: any('recording /belt/joint_state' in line for line in
                                     rec.output()[1].splitlines()), 30.0,
                         'the recorder')
        probe.spin_for(1.0)
        watched = {'belt_plant': plant, 'belt_mpc': ctrls['mpc'], 'belt_smc': ctrls['smc'],
                   'belt_record': rec}
        active = 'mpc'
        t0 = time.monotonic()
        end = t0 + args.minutes * 60.0
        next_swap, next_fault, next_sample = args.swap_period, args.fault_period / 2, 0.0
        trips0 = int(probe.diag_value(faults.PLANT_LOOP, 'watchdog_trips_total', 0) or 0)
        print(f'belt_soak: {args.minutes:g} min, bag {bag}, domain {domain}', file=sys.stderr,
              flush=True)
        while time.monotonic() < end:
            el = time.monotonic() - t0
            if el >= next_sample:
                next_sample += 1.0
                for name, pr in watched.items():
                    kb = rss_kb(pr.pid)
                    if kb is not None:
                        rss.setdefault(name, []).append((el, kb))
                probe.clear()  # keep the probe's own memory flat
            if el >= next_swap:
                next_swap += args.swap_period
                new = 'smc' if active == 'mpc' else 'mpc'
                (res,) = probe.set_params('belt_plant', active_controller=new)
                if res.successful:
                    active, swaps = new, swaps + 1
                probe.reset_plant()
            if el >= next_fault:
                next_fault += args.fault_period
                a = probe.now_ns()
                ctrls[active].signal(signal.SIGSTOP)
                probe.spin_for(args.fault_length)
                ctrls[active].signal(signal.SIGCONT)
                faults_at.append((a, probe.now_ns()))
            probe.spin_for(0.05)
        probe.spin_for(1.5)
        trips = int(probe.diag_value(faults.PLANT_LOOP, 'watchdog_trips_total', 0) or 0) - trips0
        alive = {n: p.alive() for n, p in watched.items()}
        rc_rec = rec.stop(grace=30.0)
    finally:
        procs.stop_all()
        probe.close()
    return report(args, bag, rss, faults_at, swaps, trips, alive, rc_rec)


def report(args, bag, rss, faults_at, swaps, trips, alive, rc_rec):
    from belt_mcap import bagio
    stamps, diag = [], {}
    with bagio.BagReader(bag) as r:
        for m in r.messages(topics=['/belt/joint_state', '/diagnostics'], decode=True):
            if m.topic == '/belt/joint_state':
                stamps.append(m.publish_time)
                continue
            for st in m.decoded.status:
                if st.name.endswith('control loop'):
                    v = {kv.key: kv.value for kv in st.values}
                    if 'deadline_misses' in v:
                        diag.setdefault(st.name, []).append((m.log_time * 1e-9,
                                                             int(v['deadline_misses'])))
        complete = r.complete
    stamps.sort()
    dt = faults.PLANT_DT_NS
    gaps_in, gaps_out, worst = 0, 0, 0
    for a, b in zip(stamps, stamps[1:]):
        miss = max(0, round((b - a) / dt) - 1)
        if not miss:
            continue
        worst = max(worst, miss)
        if any(fa - 10**8 <= b and a <= fb + 10**8 for fa, fb in faults_at):
            gaps_in += miss
        else:
            gaps_out += miss
    span = (stamps[-1] - stamps[0]) * 1e-9 if stamps else 0.0
    lines = [f'# soak: {args.minutes:g} min, swaps every {args.swap_period:g} s, SIGSTOP '
             f'{args.fault_length:g} s of the active controller every {args.fault_period:g} s',
             '',
             f'- bag complete: {complete}; recorder exit {rc_rec}; processes alive at the end: '
             f'{alive}',
             f'- state samples in the bag: {len(stamps)} over {span:.1f} s '
             f'({len(stamps) / max(span, 1e-9):.1f} Hz); missing ticks: {gaps_out} outside '
             f'fault windows, {gaps_in} inside; longest gap {worst} ticks',
             f'- swaps: {swaps}; injected faults: {len(faults_at)}; watchdog trips: {trips}',
             '', '| process | RSS at 1 min (MB) | RSS at end (MB) | slope 2nd half (kB/min) |',
             '|---|---|---|---|']
    ok = gaps_out <= args.max_gap_ticks and all(alive.values()) and rc_rec == 0
    for name, pts in sorted(rss.items()):
        at1 = next((kb for t, kb in pts if t >= 60.0), pts[0][1])
        half = [(t, kb) for t, kb in pts if t >= pts[-1][0] / 2]
        s = slope(half)
        ok = ok and not (s > args.max_rss_slope)
        lines.append(f'| {name} | {at1 / 1024:.1f} | {pts[-1][1] / 1024:.1f} | {s:.0f} |')
    lines += ['', '| controller | deadline misses/min, 1st half | 2nd half |', '|---|---|---|']
    for name, pts in sorted(diag.items()):
        if len(pts) < 4:
            continue
        mid = (pts[0][0] + pts[-1][0]) / 2
        first = [n for t, n in pts if t < mid]
        second = [n for t, n in pts if t >= mid]
        period = (pts[-1][0] - pts[0][0]) / max(len(pts) - 1, 1)
        r1 = 60.0 * sum(first) / max(len(first) * period, 1e-9)
        r2 = 60.0 * sum(second) / max(len(second) * period, 1e-9)
        ok = ok and r2 <= 2.0 * r1 + 1.0
        lines.append(f'| {name} | {r1:.1f} | {r2:.1f} |')
    lines += ['', f'result: {"pass" if ok else "FAIL"}']
    print('\n'.join(lines))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
