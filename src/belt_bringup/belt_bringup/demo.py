"""belt_demo: the README's main job.

1. The paper scenario headless (belt_core.simulate) for the open loop, SMC and MPC presets,
   printed next to the paper's claims.
2. The same joint as ROS 2 processes: the recorder, the plant and both controllers start as
   separate processes on a private domain (localhost discovery only). Both controllers run hot;
   the demo resets the plant to the paper's initial state and swaps the active controller live
   through the plant's parameter service, in both directions, one swap in mid-transient.
3. Everything is stopped by PID (SIGINT), the MCAP bag is read back and belt_report writes the
   report (plots, metrics per transient, torque jump at each swap, latency, the paper's claims)
   next to it; the summary and both paths are printed.
4. The physical belt (``wrist_belt``, a 69.5 Hz torsion mode) under ``belt_control`` at 1 kHz
   (config/wrist_belt_1khz.yaml: 3 mrad of torsion, a 1 N*m load step): the recorder and
   belt_control run about a second, MPC then SMC each on a reset transient; the bag
   (``physical.mcap``) is summarised (peak torsion after the reset, 20 ms later and at the end
   of each transient, peak torque) with the loop's overruns, skipped ticks and start lateness
   from its /diagnostics, printed and appended to the demo's report as a section (a full second
   report would add about 10 s). ``--skip-physical`` leaves it out.

Timeline (wall seconds after the start; ``--timeline`` changes it): each controller first
runs a whole paper transient alone, then takes over the other's transient in mid-flight.
    0.0  reset   (mpc active)    MPC alone on the paper transient
    2.5  -> smc                  swap at rest
    2.6  reset                   SMC alone on the paper transient
    5.1  reset
    5.9  -> mpc                  mid-transient swap smc -> mpc
    8.0  reset
    8.8  -> smc                  mid-transient swap mpc -> smc
   11.0  end
"""

import argparse
import json
import math
import os
import random
import sys
import time

from belt_core import topics
import numpy as np

from belt_verify.launcher import ros_environ
from belt_verify.launcher import Supervisor
from belt_verify.probe import Probe

DEFAULT_PARAMS = ('paper.yaml', 'demo.yaml')
PHYSICAL_PARAMS = ('paper.yaml', 'wrist_belt.yaml', 'wrist_belt_1khz.yaml')
# (action, wall s to run after it): MPC on a reset transient, a swap to SMC, SMC on a reset
# transient. Durations after each action, not times from the start, so a slow service call (a
# loaded machine) does not shorten a transient.
PHYSICAL_STEPS = (('reset', 0.5), ('smc', 0.05), ('reset', 0.5))
LOOP_STATUS = 'belt_control: loop'
PHYSICAL_SETTLE = 0.02  # s after a reset: about 1.4 periods of the 69.5 Hz mode
PHYSICAL_FLOOR_S = 2.0  # s of each floor probe before the physical run
PHYSICAL_RESET_JUMP = 1e-3  # rad, the state jump that marks a reset in the physical bag
DEFAULT_TIMELINE = '0:reset,2.5:smc,2.6:reset,5.1:reset,5.9:mpc,8.0:reset,8.8:smc,11:end'


def config_dir():
    """The parameter YAML directory: the installed share/ copy, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('belt_bringup'), 'config')
        if os.path.isdir(path):
            return path
    except (ImportError, LookupError, KeyError, ValueError):
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.normpath(os.path.join(here, '..', 'config'))


def parse_args(argv):
    """Command line of belt_demo."""
    ap = argparse.ArgumentParser(
        prog='belt_demo',
        description='Run the paper scenario headless and as ROS 2 processes with live '
                    'controller swaps, record it to MCAP and write a report.')
    ap.add_argument('--out', default='out/demo', help='output directory (default: %(default)s)')
    ap.add_argument('--params-file', action='append', default=None,
                    help='ROS parameter YAML for all nodes, repeatable (default: '
                         'config/paper.yaml then config/demo.yaml)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID for the run (default: a random one in 1..100)')
    ap.add_argument('--timeline', default=DEFAULT_TIMELINE,
                    help='comma-separated TIME:ACTION (s after start; ACTION: reset, mpc, smc, '
                         'none, end) (default: %(default)s)')
    ap.add_argument('--skip-headless', action='store_true', help='only the ROS 2 run')
    ap.add_argument('--skip-ros', action='store_true', help='only the headless comparison')
    ap.add_argument('--skip-physical', action='store_true',
                    help='leave out the physical belt under belt_control at 1 kHz')
    args = ap.parse_args(argv)
    try:
        args.timeline = parse_timeline(args.timeline)
    except ValueError as exc:
        ap.error(str(exc))
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        ap.error(f'--domain-id={args.domain_id} is invalid: must be in [0, 101]')
    return args


def parse_timeline(text):
    """'0:reset,2.5:smc,...,11:end' -> [(0.0, 'reset'), (2.5, 'smc'), ...]; checked."""
    actions = ('reset', 'end') + tuple(topics.CONTROLLERS) + (topics.OPEN_LOOP,)
    out = []
    for item in text.split(','):
        when, sep, what = item.strip().partition(':')
        try:
            at = float(when)
        except ValueError:
            at = math.nan
        if not sep or not math.isfinite(at) or at < 0.0 or what not in actions:
            raise ValueError(f'--timeline item {item.strip()!r} is invalid: must be TIME:ACTION '
                             f'with TIME >= 0 s and ACTION one of {", ".join(actions)}')
        if out and at < out[-1][0]:
            raise ValueError(f'--timeline times must not decrease ({at:g} after {out[-1][0]:g})')
        out.append((at, what))
    if out[-1][1] != 'end' or [w for _t, w in out].count('end') != 1:
        raise ValueError('--timeline must finish with one TIME:end item')
    if out[0][1] != 'reset':
        raise ValueError('--timeline must start with a reset (the paper initial state)')
    return out


def run_ros(args, out_dir):
    """Start the graph, drive the timeline, stop everything; return (bag path, events, codes)."""
    domain_id = args.domain_id if args.domain_id is not None else random.randint(1, 100)
    files = args.params_file or [os.path.join(config_dir(), f) for f in DEFAULT_PARAMS]
    for path in files:
        if not os.path.isfile(path):
            raise FileNotFoundError(f'--params-file {path} does not exist')
    log_dir = os.path.join(out_dir, 'logs')
    env = ros_environ(domain_id, log_dir)
    bag_path = os.path.join(out_dir, 'demo.mcap')
    if os.path.exists(bag_path):
        os.remove(bag_path)
    sup = Supervisor(env, log_dir)
    ros_args = ['--ros-args']
    for path in files:
        ros_args += ['--params-file', path]
    print(f'[ros] domain {domain_id}, parameters {" + ".join(files)}, logs {log_dir}',
          flush=True)
    client = None
    try:
        recorder = sup.start(['belt_record', '--ros-args', '-p', f'output:={bag_path}'])
        plant = sup.start(['belt_plant', *ros_args, '-p', 'active_controller:=mpc'])
        mpc = sup.start(['belt_mpc', *ros_args])
        smc = sup.start(['belt_smc', *ros_args])
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        client = Probe(domain_id=domain_id, name='belt_demo', watch_states=False)
        client.wait_graph([recorder, plant, mpc, smc], subscriber=topics.RECORD_NODE)
        print('[ros] graph ready: recorder, plant, mpc, smc', flush=True)
        t0 = time.monotonic()
        for at, what in args.timeline:
            client.spin_for(max(0.0, t0 + at - time.monotonic()))
            if what == 'end':
                break
            if what == 'reset':
                client.reset_plant()
            else:
                client.swap(what)
            print(f'[ros] t={time.monotonic() - t0:5.2f} s  {client.events[-1][1]}', flush=True)
    finally:
        if client is not None:
            client.close()
        # Controllers first (the plant's watchdog then holds the safe torque), recorder last.
        codes = sup.stop_all()
    bad = {k: v for k, v in codes.items() if v != 0}
    if bad:
        for name in bad:
            print(f'[ros] {name} exited with {bad[name]}; log tail:', file=sys.stderr)
            print(next(c for c in sup.procs if c.name == name).tail(), file=sys.stderr)
    events = client.events if client is not None else []
    return bag_path, events, codes


class PhysicalRun:
    """The wrist_belt joint under belt_control at 1 kHz, recorded.

    ``start()`` launches the recorder and belt_control; ``finish()`` waits for the graph,
    drives PHYSICAL_STEPS, stops both by PID and returns (bag, events, loop counters over the
    run, exit codes); ``stop()`` only stops.
    """

    def __init__(self, args, out_dir):
        self.domain_id = args.domain_id if args.domain_id is not None else \
            random.randint(1, 100)
        self.files = [os.path.join(config_dir(), f) for f in PHYSICAL_PARAMS]
        self.bag_path = os.path.join(out_dir, 'physical.mcap')
        self.sup = Supervisor(ros_environ(self.domain_id, os.path.join(out_dir, 'logs')),
                              os.path.join(out_dir, 'logs'))
        self.children = []
        self.client = None
        self.floors = []

    def start(self):
        if os.path.exists(self.bag_path):
            os.remove(self.bag_path)
        # The machine's floor at the loop's rate and policy, in the same minute (2 s each of
        # the bare loop and, where installed, cyclictest), before anything else starts.
        from belt_core import floor
        from belt_core import realtime
        self.floors = [f.as_dict() for f in floor.measure(1000.0, PHYSICAL_FLOOR_S,
                                                          realtime.DEFAULT_PRIORITY)]
        ros_args = ['--ros-args']
        for path in self.files:
            ros_args += ['--params-file', path]
        print(f'[physical] domain {self.domain_id}, parameters {" + ".join(self.files)}',
              flush=True)
        self.children = [
            self.sup.start(['belt_record', '--ros-args', '-p', f'output:={self.bag_path}']),
            self.sup.start(['belt_control', *ros_args, '-p', 'active_controller:=mpc'])]
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.client = Probe(domain_id=self.domain_id, name='belt_demo', watch_states=False)
        return self

    def stop(self):
        if self.client is not None:
            self.client.close()
        return self.sup.stop_all()

    def finish(self):
        from belt_core import floor
        from belt_core import realtime
        client, loop = self.client, {}
        try:
            client.wait_graph(self.children, subscriber=topics.RECORD_NODE)
            print('[physical] graph ready: recorder, belt_control (plant, mpc, smc in one '
                  'loop)', flush=True)
            try:  # the loop's counters before the run (its status comes once a second)
                client.spin_until(lambda: LOOP_STATUS in client.diag, 3.0, 'the loop status')
            except TimeoutError:
                pass  # then the counters below include the start-up
            before = dict(client.diag.get(LOOP_STATUS, (None, '', {}))[2])
            # cyclictest beside the run too: a stall during it shows there, where the floor
            # measured before can only say what the machine allowed a minute earlier.
            beside = floor.start_beside(1000.0, sum(run for _, run in PHYSICAL_STEPS) + 1.1,
                                        realtime.DEFAULT_PRIORITY)
            t0 = time.monotonic()
            for what, run in PHYSICAL_STEPS:
                if what == 'reset':
                    client.reset_plant()
                else:
                    client.swap(what)
                print(f'[physical] t={time.monotonic() - t0:5.2f} s  {client.events[-1][1]}',
                      flush=True)
                client.spin_for(run)
            client.spin_for(1.1)  # a loop status (1 s period) from after the run
            found = floor.finish_beside(beside)
            if found is not None:
                self.floors.append(dict(found.as_dict(), when='beside the run'))
            loop = dict(client.diag.get(LOOP_STATUS, (None, '', {}))[2])
            for key in ('cycles_total', 'overruns_total', 'skipped_ticks_total'):
                if key in loop and key in before:  # counted over the run, not the start-up
                    loop[key] = int(loop[key]) - int(before[key])
        finally:
            codes = self.stop()
        return self.bag_path, client.events, loop, codes


def physical_summary(data, events, loop, floors=()):
    """Lines about each transient of the physical run (from the bag), the loop, and the
    machine's floor measured just before and beside the run (``belt_core.floor`` dicts; a
    ``when`` key says which, default just before).

    The segments are cut where each reset shows in the recorded states (a jump the dynamics
    cannot make, ``baglog.detect_resets``), on the state stamps: cutting at the wall time of
    the reset call put the next reset's first sample at the end of the segment before."""
    from belt_mcap import baglog
    st = data.state
    t, alpha, effort = st['stamp'], st['alpha'], st['effort']
    # wrist_belt: a 3 mrad reset from a settled belt; between samples 1 ms apart the 69.5 Hz
    # mode moves the angle off its trapezoidal prediction by at most ~0.3 mrad.
    starts = [i for _, i in baglog.detect_resets(data, jump_rad=PHYSICAL_RESET_JUMP,
                                                 vel_jump=math.inf)]
    ends = starts[1:] + [len(t)]
    lines = []
    for start, end in zip(starts, ends):
        # the controller in charge: the last swap before this reset, else the starting one
        ctrl = ([what.split('->')[-1] for w, what in events if w <= t[start] and '->' in what]
                or ['mpc'])[-1]
        ts, a, u = t[start:end], alpha[start:end], effort[start:end]
        if ts.size == 0:
            continue
        # The peak torsion in the segment's first 0.2 s: the reset's 3 mrad (a loop that skips
        # cycles may overshoot it).
        early = max(1, int(np.sum(ts < ts[0] + 0.2)))
        i0 = int(np.argmax(np.abs(a[:early])))
        after = ts >= ts[i0] + PHYSICAL_SETTLE - 1e-9  # the first sample 20 ms on (1 ns slack)
        settled = abs(a[after][0]) * 1e3 if after.any() else math.nan
        lines.append(f'{ctrl}: peak torsion {abs(a[i0]) * 1e3:.2f} mrad after the reset, '
                     f'{settled:.3f} '
                     f'mrad {PHYSICAL_SETTLE * 1e3:.0f} ms later, {abs(a[-1]) * 1e3:.3f} mrad '
                     f'at the end ({ts[-1] - ts[i0]:.2f} s); peak torque '
                     f'{np.max(np.abs(u)):.2f} N*m; {ts.size} states recorded')
    if loop:
        try:
            cycles, over, skipped = (int(loop[k]) for k in ('cycles_total', 'overruns_total',
                                                            'skipped_ticks_total'))
            missed = f'{100.0 * (over + skipped) / max(1, cycles + skipped):.2f} % missed'
        except (KeyError, ValueError):
            missed = 'missed share unknown'
        lines.append(
            f"belt_control loop: {loop.get('cycles_total')} cycles, "
            f"{loop.get('overruns_total')} overruns, {loop.get('skipped_ticks_total')} "
            f'skipped ticks ({missed}), start lateness p99 '
            f"{float(loop.get('late_p99_ms', 'nan')):.3f} ms (last window), worst "
            f"{float(loop.get('late_worst_ms', 'nan')):.2f} ms; {loop.get('scheduling')}")
    if floors:
        lines.append("the machine's floor (1 kHz, same policy): " + '; '.join(
            f"{f['probe']} {f.get('when', 'just before')}, {f['policy']}: "
            f"{100.0 * f['share']:.2f} % of {f['deadlines']} deadlines missed" for f in floors))
    return lines


def report_physical(phys, report_path, out_dir):
    """Drive the started physical run, summarise it into the output and the report; status."""
    from belt_mcap import baglog
    print('== ROS 2: the physical belt (wrist_belt) under belt_control at 1 kHz ==', flush=True)
    bag_path, events, loop, codes = phys.finish()
    floors = phys.floors
    try:
        data = baglog.load_bag(bag_path)
    except baglog.BagLogError as exc:
        print(f'belt_demo: error: {exc}', file=sys.stderr)
        return 1
    lines = physical_summary(data, events, loop, floors)
    print('\n'.join(lines))
    with open(report_path, 'a', encoding='utf-8') as f:  # a section of the demo's report
        f.write('\n## The physical belt under belt_control at 1 kHz (belt_demo)\n\n'
                f'Bag `{os.path.basename(bag_path)}` (wrist_belt, config/wrist_belt_1khz.yaml; '
                'MPC then SMC, each on a reset transient).\n\n'
                + ''.join(f'- {line}\n' for line in lines))
    with open(os.path.join(out_dir, 'physical_summary.json'), 'w') as f:
        json.dump({'bag': bag_path, 'events': events, 'exit_codes': codes, 'summary': lines,
                   'loop': loop, 'floor': floors, 'counts': data.topic_counts}, f, indent=2)
    print(f'bag:    {bag_path}\nreport: {report_path} (section "The physical belt")')
    return 1 if any(v != 0 for v in codes.values()) else 0


def main(argv=None):
    """Entry point of belt_demo: one line and exit 1 when the graph does not come up in time
    (a loaded machine) or a step of the run fails, never a traceback; every process it started
    is stopped by then (``run_ros``, ``PhysicalRun``: by PID in their ``finally``)."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return _run(args)
    except (TimeoutError, RuntimeError, FileNotFoundError) as exc:
        print(f'belt_demo: error: {exc}', file=sys.stderr)
        return 1


def _run(args):
    out_dir = os.path.abspath(args.out)
    os.makedirs(out_dir, exist_ok=True)
    status = 0
    if not args.skip_headless:
        from belt_analysis import cli
        print('== headless: the paper scenario, every controller (belt_sim) ==', flush=True)
        status = cli.main(['--out', os.path.join(out_dir, 'headless')]) or 0
    if args.skip_ros:
        return status
    print('== ROS 2: plant + MPC + SMC as processes, live swaps, recorded to MCAP ==',
          flush=True)
    bag_path, events, codes = run_ros(args, out_dir)
    from belt_mcap import baglog
    from belt_analysis import report
    print('== report (belt_report) ==', flush=True)
    try:
        path = report.write_report([bag_path], out_dir, events=events)
    except (baglog.BagLogError, report.ReportError) as exc:
        print(f'belt_demo: error: {exc}', file=sys.stderr)
        return 1
    print(report.summary_of(out_dir))
    data = baglog.load_bag(bag_path)
    summary = {'bag': bag_path, 'report': path, 'events': events, 'exit_codes': codes,
               'counts': data.topic_counts}
    with open(os.path.join(out_dir, 'ros_summary.json'), 'w') as f:
        json.dump(summary, f, indent=2)
    print(f'bag:    {bag_path}\nreport: {path}')
    if any(v != 0 for v in codes.values()):
        status = 1
    if not args.skip_physical:
        # After the report, not during it: the loop thread and the report compete for the two
        # cores (an overlapped trial took 148 s at load average 18; in sequence 46 s at 10).
        status = report_physical(PhysicalRun(args, out_dir).start(), path, out_dir) or status
    return status


if __name__ == '__main__':
    sys.exit(main())
