"""belt_soak: a long run of the whole system with swaps and injected faults, judged for drift.

    belt_soak [--minutes 3] [--arrangement nodes|control] [--swap-period 20]
              [--fault-period 30] [--fault-length 0.2] [--window S] [--bag DIR]
              [--params-file F ...] [--json FILE]

Arrangements (docs/nodes.md): ``nodes`` starts belt_plant, belt_mpc and belt_smc as separate
processes; ``control`` starts belt_control (the joint and both controllers in one loop). Both
run config/paper.yaml + config/demo.yaml (the demo's rates) unless ``--params-file`` is given,
with belt_record recording every topic (a new file every ``--split-duration`` s), on a domain
of their own (localhost discovery).

Every ``--swap-period`` s the active controller is swapped through belt_plant's parameter
service and the joint reset; every ``--fault-period`` s a fault is injected for
``--fault-length`` s: SIGSTOP of the active controller's process (``nodes``) or of
belt_control's loop process (``control``: its loop stalls), then SIGCONT. Every second the soak
samples RSS and CPU of every process (/proc/<pid>/status, /proc/<pid>/stat) and the machine's
steal time (/proc/stat); a thread of its own records every stall of the soak process over
50 ms, so a stall of a node can be told from one of the whole machine.

Afterwards it reads the bag and prints (``belt_analysis.soak``): per window (``--window``,
default a twelfth of the run, at least 60 s) the deadline misses per minute, watchdog trips at
faults and outside them, missing state ticks, state-to-command latency p50/p99, CPU and RSS
per process and steal; drift tests of misses, latency p99 and missing ticks (slope, first third
against last third); RSS slopes after the warm-up; every trip outside a fault window with its
cause, and every stall of the state stream over ``--stall-ms`` with the process it came from.

Beside the graph runs the machine's floor probe, one per CPU (``belt_core.floor --watch-over
10 --cpu N``: a bare loop at 1 kHz and the loops' SCHED_FIFO priority pinned to CPU N, telling
every wake-up later than 10 ms; on a VM each virtual CPU is stolen on its own, and a probe on
another CPU than the loop's cannot see the loop's stall). Every watchdog trip outside a fault
window is attributed to a wake-up of a probe within the same second late enough to trip it
(the command timeout less one control period: the command held when the stall began may be up
to a period old), the machine's stall, or to nothing.

Exit status 0 (pass) when every process lived and exited cleanly, the bag is complete, nothing
drifts, every watchdog trip outside a fault window has a stall of the floor probe in the same
second, every fault tripped it, every stall over
``--stall-ms`` is the machine's (the soak process stalled with it), and every process's RSS
slope after the warm-up is under ``--max-rss-slope`` kB/min; 1 otherwise; 2 on bad arguments.
"""

import argparse
from dataclasses import asdict
import json
import os
import random
import re
import signal
import sys
import tempfile
import threading
import time

from belt_verify.launcher import ros_environ
from belt_verify.launcher import Supervisor
from belt_verify.probe import PLANT_LOOP
from belt_verify.probe import Probe
from belt_core import kinds
from belt_core import floor
from belt_core import procstat
from belt_core import realtime
from belt_core import topics
from belt_verify.common import PLANT_DT_NS

REPO_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))))), 'config')
SOAK_STALL_S = 0.05  # a stall of the soak process over this is recorded
BEHIND = re.compile(r'\[(\d+\.\d+)\] \[[^\]]*\]: plant fell (\d+) ticks behind')
ARRANGEMENTS = ('nodes', 'control')
COMMAND_TIMEOUT_S = 0.05  # s, the plant's default command_timeout (the floor's stall bound)
FLOOR_WATCH_MS = 10.0  # the floor probes print every wake-up later than this


def proc_sample(pid):
    """(RSS kB, CPU s) of a process, None when it is gone."""
    rss, cpu = procstat.rss_kb(pid), procstat.cpu_seconds(pid)
    return None if rss is None or cpu is None else (rss, cpu)


class StallWatch(threading.Thread):
    """Records every stall of this process over SOAK_STALL_S as (start wall ns, length s)."""

    def __init__(self):
        super().__init__(daemon=True, name='soak-stall-watch')
        self.stalls = []
        self._done = threading.Event()

    def run(self):
        last = time.monotonic()
        while not self._done.wait(0.005):
            now = time.monotonic()
            if now - last > SOAK_STALL_S:
                self.stalls.append((time.time_ns() - int((now - last) * 1e9), now - last))
            last = now

    def stop(self):
        self._done.set()
        self.join(2.0)


def build_parser():
    ap = argparse.ArgumentParser(prog='belt_soak', description=__doc__.split('\n')[0])
    ap.add_argument('--minutes', type=float, default=3.0, help='length of the soak, min')
    ap.add_argument('--arrangement', choices=ARRANGEMENTS, default='nodes',
                    help='separate node processes, or belt_control (default: %(default)s)')
    ap.add_argument('--swap-period', type=float, default=20.0, help='s between swaps')
    ap.add_argument('--fault-period', type=float, default=30.0, help='s between faults')
    ap.add_argument('--fault-length', type=float, default=0.2, help='s of SIGSTOP')
    ap.add_argument('--window', type=float, default=None,
                    help='s per window of the report (default: minutes*60/12, at least 60)')
    ap.add_argument('--bag', default='', help='bag directory (default: a temp dir)')
    ap.add_argument('--split-duration', type=float, default=300.0,
                    help='s per bag file (belt_record split_duration; 0: one file). An MCAP '
                         'file keeps an index entry per chunk in memory until it closes, so an '
                         'unsplit recording grows by about 1 kB per chunk (default: '
                         '%(default)s)')
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID of the run, 1-100 (default: a random one)')
    ap.add_argument('--params-file', action='append', default=None,
                    help='parameter file for the nodes (repeatable; default: config/paper.yaml '
                         'and config/demo.yaml)')
    ap.add_argument('--stall-ms', type=float, default=100.0,
                    help='a gap in the state stream longer than this is a stall, ms')
    ap.add_argument('--max-rss-slope', type=float, default=10.0,
                    help='kB/min of RSS growth allowed after the warm-up')
    ap.add_argument('--rss-warmup', type=float, default=None,
                    help='s before RSS slopes are judged (default: a quarter of the run, at '
                         'most 300)')
    ap.add_argument('--floor-priority', type=int, default=realtime.DEFAULT_PRIORITY,
                    help='SCHED_FIFO priority of the floor probe beside the graph (the '
                         "loops' own default; 0: SCHED_OTHER)")
    ap.add_argument('--json', default=None,
                    help='write the per-window figures, drift tests, trips and stalls here')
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
    if args.domain is not None and not 1 <= args.domain <= 100:
        print('belt_soak: error: --domain must be within 1-100', file=sys.stderr)
        return 2
    if args.minutes <= 0 or args.swap_period <= 0 or args.fault_period <= 0 \
            or not 0 < args.fault_length < args.fault_period:
        print('belt_soak: error: --minutes, --swap-period and --fault-period must be > 0 and '
              '0 < --fault-length < --fault-period', file=sys.stderr)
        return 2
    # SIGTERM as Ctrl-C: the processes started are stopped by PID either way (finally).
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        (run, collector), alive, rc = soak(args, files)
    except (TimeoutError, RuntimeError) as exc:
        print(f'belt_soak: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('belt_soak: interrupted; every process it started was stopped', file=sys.stderr)
        return 130
    return report(args, run, collector, alive, rc)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def loop_pid(pid):
    """belt_control's loop process (``belt_core.loop_process``, its child), or ``pid`` itself
    when the loop runs in a thread (``loop_process:=false``)."""
    for child in procstat.child_pids(pid):
        if b'belt_core.loop_process' in procstat.cmdline(child):
            return child
    return pid


def soak(args, files):
    ros_args = ['--ros-args'] + [a for f in files for a in ('--params-file', f)]
    tmp = tempfile.mkdtemp(prefix='belt_soak_')
    bag = args.bag or os.path.join(tmp, 'soak_bag')
    domain = args.domain or 1 + random.Random().randrange(100)
    procs = Supervisor(ros_environ(domain, os.path.join(tmp, 'roslog')),
                       os.path.join(tmp, 'proc'))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_LOG_DIR'] = os.path.join(tmp, 'roslog')
    probe = Probe(domain_id=domain, watch_states=False)
    samples = {}
    steal = []
    fault_windows, events = [], []
    watch = StallWatch()
    extra_pids = {}  # processes sampled beside the supervised ones (belt_control's loop)
    try:
        if args.arrangement == 'nodes':
            plant = procs.start(['belt_plant', *ros_args, '-p', 'active_controller:=mpc'])
            ctrls = {c: procs.start([kinds.get(c).executable, *ros_args]) for c in kinds.FEEDBACK}
            watched = {'belt_plant': plant, **{kinds.node_of(c): ctrls[c] for c in ctrls}}
        else:
            plant = procs.start(['belt_control', *ros_args])
            watched = {'belt_control': plant}
        probe.wait_commands(kinds.FEEDBACK, timeout=60.0)
        # The fault stalls the loop: a controller's process, or belt_control's loop process
        # (stopping belt_control itself leaves its loop running, which is the point of it).
        if args.arrangement == 'nodes':
            fault_pids = {c: ctrls[c].pid for c in ctrls}
        else:
            loop = loop_pid(plant.pid)
            fault_pids = {c: loop for c in kinds.FEEDBACK}
            extra_pids = {'belt_control loop': loop} if loop != plant.pid else {}
        # The machine's floor beside the graph: a bare loop at the plant's rate and the loops'
        # priority, telling every wake-up later than the watchdog's timeout (belt_core.floor).
        floor_procs = [procs.start([sys.executable, '-m', 'belt_core.floor', '--rate', '1000',
                                    '--priority', str(args.floor_priority), '--watch-over',
                                    f'{FLOOR_WATCH_MS:g}', '--cpu', str(cpu)],
                                   name=f'floor_cpu{cpu}')
                       for cpu in sorted(os.sched_getaffinity(0))]
        rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={bag}', '-p',
                           f'split_duration:={float(args.split_duration)}'])
        watched['belt_record'] = rec
        probe.spin_until(lambda: any('recording /belt/joint_state' in line for line in
                                     rec.output()[1].splitlines()), 30.0, 'the recorder')
        probe.spin_for(1.0)
        # From here the probe only drives (swaps, resets): the bag has every sample, and the
        # probe decoding commands and statuses took a third of a core the graph should have.
        probe.unwatch()
        active = 'mpc'
        watch.start()
        t0_ns = time.time_ns()
        t0 = time.monotonic()
        end = t0 + args.minutes * 60.0
        next_swap, next_fault, next_sample = args.swap_period, args.fault_period / 2, 0.0
        print(f'belt_soak: {args.minutes:g} min, arrangement {args.arrangement}, bag {bag}, '
              f'domain {domain}', file=sys.stderr, flush=True)
        while time.monotonic() < end:
            el = time.monotonic() - t0
            if el >= next_sample:
                next_sample += 1.0
                now = time.time_ns()
                pids = {name: pr.pid for name, pr in watched.items()}
                pids.update(extra_pids)
                for name, pid in pids.items():
                    s = proc_sample(pid)
                    if s is not None:
                        samples.setdefault(name, []).append((now, s[0], s[1]))
                steal.append((now, procstat.steal_seconds()))
            if el >= next_swap:
                next_swap += args.swap_period
                ring = topics.CONTROLLERS  # the next controller, round the registry's list
                new = ring[(ring.index(active) + 1) % len(ring)]
                (res,) = probe.set_params('belt_plant', active_controller=new)
                if res.successful:
                    active = new
                    events.append((time.time_ns(), f'swap to {new}'))
                probe.reset_plant()
                events.append((time.time_ns(), 'reset'))
            if el >= next_fault:
                next_fault += args.fault_period
                a = time.time_ns()
                os.kill(fault_pids[active], signal.SIGSTOP)
                time.sleep(args.fault_length)
                os.kill(fault_pids[active], signal.SIGCONT)
                fault_windows.append((a, time.time_ns()))
            probe.spin_for(0.05)
        t1_ns = time.time_ns()
        probe.spin_for(1.5)
        watch.stop()
        plant_log = plant.output()[1]
        alive = {n: p.alive() for n, p in watched.items()}
        floor_stalls = []
        for fp in floor_procs:
            fp.stop(grace=5.0)
            floor_stalls += floor.parse_watch(fp.output()[0])
        floor_stalls.sort()
        rc = {'belt_record': rec.stop(grace=30.0)}
    finally:
        procs.stop_all()
        probe.close()
    rc.update({n: p.returncode for n, p in watched.items() if n != 'belt_record'})
    behind = [(int(float(m.group(1)) * 1e9), int(m.group(2)))
              for m in BEHIND.finditer(plant_log)]
    run, collector = read_run(args, bag, t0_ns, t1_ns, fault_windows, events, samples, steal,
                              watch.stalls, behind)
    run.floor_stalls = [(t, d) for t, d in floor_stalls if t0_ns <= t <= t1_ns]
    run.command_timeout_s = COMMAND_TIMEOUT_S
    return (run, collector), alive, rc


def read_run(args, bag, t0_ns, t1_ns, fault_windows, events, samples, steal, soak_stalls,
             behind):
    """The soak's ``belt_analysis.soak.Run`` from its bag and its own samples, and the newest
    garbage-collector figures of each loop's /diagnostics (``belt_core.gcpause``)."""
    from belt_analysis.soak import Run
    from belt_core import topics
    from belt_mcap import bagio
    from belt_core import gcpause
    from belt_core.control_loop import parse_trips
    from belt_core import stalls as loop_stalls
    states, commands, misses, trips = [], {c: [] for c in topics.CONTROLLERS}, {}, []
    stalled = []  # belt_control's loop: its own stalls with what it did (belt_core.stalls)
    rates = set()  # Hz, the controllers' nominal rates (their /diagnostics)
    totals = []  # (log_ns, the plant's watchdog_trips_total, trips logged with it)
    collector = {}  # diagnostics status -> its newest garbage-collector values (gcpause)
    cmd_topics = {'/' + topics.torque_cmd(c): c for c in topics.CONTROLLERS}
    state_topic = '/' + topics.JOINT_STATE  # as recorded (the nodes run in the root namespace)
    with bagio.BagReader(bag) as r:
        complete = r.complete
        for m in r.messages(topics=[state_topic, *cmd_topics]):
            if m.topic == state_topic:
                states.append((m.publish_time, m.log_time))
            else:
                commands[cmd_topics[m.topic]].append((m.publish_time, m.log_time))
    with bagio.BagReader(bag) as r:
        for m in r.messages(topics=[topics.DIAGNOSTICS], decode=True):
            for st in m.decoded.status:
                v = {kv.key: kv.value for kv in st.values}
                if 'gc_full_collections_total' in v:
                    collector[st.name] = {k: float(v[k]) for k in gcpause.KEYS if k in v}
                if st.name.endswith(': control loop') and 'rate_nominal_hz' in v:
                    rates.add(float(v['rate_nominal_hz']))
                if st.name == PLANT_LOOP:
                    logged = parse_trips(v.get('watchdog_recent_trips', ''))
                    trips += logged
                    if 'watchdog_trips_total' in v:
                        totals.append((m.log_time, int(v['watchdog_trips_total']), len(logged)))
                elif st.name.endswith(': control loop') and 'deadline_misses_total' in v:
                    misses.setdefault(st.name.split(':')[0], []).append(
                        (m.log_time, int(v['deadline_misses_total'])))
                elif st.name == 'belt_control: loop' and 'overruns_total' in v:
                    misses.setdefault('belt_control', []).append(
                        (m.log_time, int(v['overruns_total'])
                         + int(v.get('skipped_ticks_total', 0))))
                    stalled += loop_stalls.parse(v.get('loop_recent_stalls', ''))
    if not complete:
        raise RuntimeError(f'the bag {bag} is not complete (no summary): the recorder did not '
                           'close it')
    # Inside the run only (the recorder starts before it: start-up trips are not the soak's).
    trips = [(s, w) for s, w in trips if t0_ns <= s <= t1_ns]
    # Trips the bounded log lost: the count's increase against the entries logged with it.
    lost = sum(max(0, b[1] - a[1] - b[2]) for a, b in zip(totals, totals[1:]))
    trips_total = len(trips) + lost
    run = Run(arrangement=args.arrangement, t0_ns=t0_ns, t1_ns=t1_ns,
              plant_dt_ns=PLANT_DT_NS, faults=fault_windows, events=events,
              states=states, commands=commands, misses=misses, trips=trips,
              trips_total=trips_total, procs=samples, steal=steal,
              soak_stalls=soak_stalls, behind=behind, cpus=os.cpu_count() or 1,
              control_period_s=1.0 / min(rates) if rates else 0.0)
    run.loop_stalls = [x for x in stalled if t0_ns <= x[0] <= t1_ns]
    return run, collector


def report(args, run, collector, alive, rc):
    from belt_analysis.soak import analyse
    from belt_analysis.soak import Limits
    minutes = (run.t1_ns - run.t0_ns) / 1e9 / 60.0
    window = args.window or max(60.0, minutes * 60.0 / 12.0)
    warmup = args.rss_warmup if args.rss_warmup is not None else min(300.0, minutes * 15.0)
    limits = Limits(window_s=window, stall_ms=args.stall_ms,
                    max_rss_slope_kb_min=args.max_rss_slope, rss_warmup_s=warmup)
    rep = analyse(run, limits)
    failures = list(rep.failures)
    dead = [n for n, a in alive.items() if not a]
    bad_rc = {n: c for n, c in rc.items() if c not in (0, None)}
    if dead:
        failures.insert(0, f'processes died: {dead}')
    if bad_rc:
        failures.insert(0, f'exit codes: {bad_rc}')
    span = (max(s for s, _ in run.states) - min(s for s, _ in run.states)) / 1e9 \
        if run.states else 0.0
    head = [f'# soak: {minutes:.1f} min, arrangement {run.arrangement}, swaps every '
            f'{args.swap_period:g} s, a {args.fault_length:g} s SIGSTOP of the '
            f'{"active controller" if run.arrangement == "nodes" else "belt_control process"} '
            f'every {args.fault_period:g} s', '',
            f'- processes alive at the end: {alive}; exit codes {rc}',
            f'- state samples in the bag: {len(run.states)} over {span:.1f} s '
            f'({len(run.states) / max(span, 1e-9):.1f} Hz); injected faults '
            f'{len(run.faults)}; swaps and resets {len(run.events)}', '']
    ok = not failures
    gc_lines = ['', "Python's garbage collector per loop (belt_core.gcpause; totals over the "
                'run, longest pauses in ms):', '']
    gc_lines += [f'- {name}: {v.get("gc_full_collections_total", 0):.0f} full collections '
                 f'(longest {v.get("gc_full_pause_max_ms", 0):.1f} ms), '
                 f'{v.get("gc_collections_total", 0):.0f} in all (longest '
                 f'{v.get("gc_pause_max_ms", 0):.1f} ms, {v.get("gc_pause_ms_total", 0):.0f} ms '
                 f'together); {v.get("gc_frozen_objects", 0):.0f} objects frozen at start-up'
                 for name, v in sorted(collector.items())]
    tail = gc_lines + ['', 'result: ' + ('pass' if ok else 'FAIL: ' + '; '.join(failures))]
    print('\n'.join(head + rep.lines + tail), flush=True)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'ok': ok, 'failures': failures, 'alive': alive, 'exit_codes': rc,
                       'minutes': minutes, 'arrangement': run.arrangement,
                       'faults': len(run.faults), 'events': len(run.events),
                       'windows': rep.windows, 'drifts': [asdict(d) for d in rep.drifts],
                       'rss_slopes_kb_min': rep.rss_slopes,
                       'trips': {'total': run.trips_total, 'logged': len(run.trips),
                                 'outside': [list(t) for t in rep.trips_outside]},
                       'stalls': rep.stalls, 'soak_stalls': run.soak_stalls,
                       'garbage_collector': collector}, f, indent=1,
                      default=str)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
