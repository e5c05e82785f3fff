"""belt_excite: excite the joint with a designed input, record it, identify the model.

The experiment of docs/identify.md; its command source is the node ``belt_excitation``
(package belt_excitation_node: the registry's kind ``excite``, a guarded command source that
every arrangement can host), started here as its own executable.

- ``belt_excite``: the experiment. It starts ``belt_record``, ``belt_plant`` (lockstep, so the
  run is deterministic and the bag has every tick) and ``belt_excitation`` through the project's
  launcher (belt_verify.launcher), waits for the lockstep run to reach ``--duration``, stops
  everything by PID, then identifies the bag (belt_analysis.identify) and writes
  ``identified.yaml`` (loadable by every node after paper.yaml), ``fit.png`` and ``fit.md``.

    belt_excite [--set paper|wrist_belt] [--duration 10] [--alpha-std 0] [--alpha-dot-std 0]
                [--out out/excite] [--no-identify] ...
"""

import argparse
import os
import random
import sys
import time

from belt_core import topics
from belt_core.excitation import ExcitationParams

EXIT_FAILED = 1

# Per parameter set: the parameter files, the free-decay start, the schedule, the command rate,
# the load gain b_load (for the YAML; not identifiable) and u_max.
SETS = {
    'paper': {
        'files': ('paper.yaml',), 'alpha0': 1.0, 'rate_hz': 100.0, 'b_load': 1.0,
        'excite': {'amplitude': 4.0, 'f_min': 0.1, 'f_max': 3.0, 'tones': 20}},
    'wrist_belt': {
        # 0.05 rad = 5 mm belt stretch: where k' and k add 5 % each (model.md 6.2); a torque
        # of 5 N*m alone twists the belt by 2.6 mrad only, too little to see them.
        'files': ('paper.yaml', 'wrist_belt.yaml'), 'alpha0': 0.05, 'rate_hz': 1000.0,
        'b_load': 10.0, 'excite': {'amplitude': 4.0, 'f_min': 5.0, 'f_max': 150.0,
                                   'tones': 30}},
}


# --------------------------------------------------------------------------- the experiment

def parse_args(argv):
    ap = argparse.ArgumentParser(prog='belt_excite', description=(
        'Excite the simulated joint with a designed input, record it and identify the model.'))
    ap.add_argument('--set', choices=tuple(SETS), default='paper',
                    help='parameter set of the plant (config/<set>.yaml)')
    ap.add_argument('--params-file', action='append', default=None,
                    help="plant parameter YAML(s) instead of the set's (repeatable)")
    ap.add_argument('--duration', type=float, default=10.0, help='run length, s (default 10)')
    ap.add_argument('--alpha0', type=float, default=None,
                    help='initial twist of the free decay, rad (default per set)')
    ap.add_argument('--signal', choices=('multisine', 'chirp'), default='multisine')
    ap.add_argument('--amplitude', type=float, default=None, help='peak torque, N*m')
    ap.add_argument('--f-min', type=float, default=None, help='Hz')
    ap.add_argument('--f-max', type=float, default=None, help='Hz')
    ap.add_argument('--tones', type=int, default=None)
    ap.add_argument('--rate-hz', type=float, default=None,
                    help='command rate (control instants of the lockstep plant), Hz')
    ap.add_argument('--alpha-std', type=float, default=0.0,
                    help='plant measurement noise on alpha, rad')
    ap.add_argument('--alpha-dot-std', type=float, default=0.0,
                    help='plant measurement noise on alpha_dot, rad/s')
    ap.add_argument('--noise-seed', type=int, default=0)
    ap.add_argument('--pace', type=float, default=1.0,
                    help='simulated s per wall s at most (default 1: the recorder keeps every '
                         'tick; 0: as fast as the lockstep goes)')
    ap.add_argument('--out', default=os.path.join('out', 'excite'), help='output directory')
    ap.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default random)')
    ap.add_argument('--timeout', type=float, default=None,
                    help='wall seconds allowed for the run (default 60 + 6 per simulated s)')
    ap.add_argument('--no-identify', action='store_true', help='record only')
    return ap.parse_args(argv)


def schedule_of(args):
    """(ExcitationParams, rate_hz) for the command line (raises ValueError if invalid)."""
    s = SETS[args.set]
    rate = args.rate_hz or s['rate_hz']
    kw = dict(s['excite'])
    for k in ('amplitude', 'f_min', 'f_max', 'tones'):
        v = getattr(args, k)
        if v is not None:
            kw[k] = v
    # 20 % free decay, 60 % excitation, 20 % free decay after it.
    return ExcitationParams(signal=args.signal, decay_time=0.2 * args.duration,
                            excite_time=0.6 * args.duration, ts=1.0 / rate, **kw), rate


def overrides_yaml(args, exc, rate):
    """A YAML loaded after the set's files: node-named sections win over theirs."""
    import yaml
    s = SETS[args.set]
    alpha0 = s['alpha0'] if args.alpha0 is None else args.alpha0
    plant = {
        'lockstep': True, 'control_rate_hz': float(rate),
        'lockstep_duration': float(args.duration), 'active_controller': topics.EXCITATION,
        'initial_alpha': float(alpha0), 'initial_alpha_dot': 0.0,
        'alpha_std': float(args.alpha_std), 'alpha_dot_std': float(args.alpha_dot_std),
        'noise_seed': int(args.noise_seed),
        # Lockstep publishes the ticks between two control instants in a burst: a deep
        # publisher history keeps the recorder from missing any (it subscribes reliably).
        'qos_overrides': {'/' + topics.JOINT_STATE: {'publisher': {
            'history': 'keep_last', 'depth': 100}}},
    }
    excite = {k: (float(v) if isinstance(v, float) else v) for k, v in exc.as_dict().items()}
    excite['pace'] = float(args.pace)
    return yaml.safe_dump({topics.PLANT_NODE: {'ros__parameters': plant},
                           topics.EXCITE_NODE: {'ros__parameters': excite}}, sort_keys=False)


def _wait(probe, predicate, children, timeout, what):
    """Serve the probe until ``predicate()``; RuntimeError when a child exits first,
    TimeoutError (an OSError) after ``timeout`` s."""
    def done():
        dead = [c.name for c in children if not c.alive()]
        if dead:
            raise RuntimeError(f'{", ".join(dead)} exited while waiting for {what}')
        return predicate()
    probe.spin_until(done, timeout, what)


def _recorder_subscribed(probe):
    return any(i.node_name == topics.RECORD_NODE for i in
               probe.node.get_subscriptions_info_by_topic('/' + topics.JOINT_STATE))


def _last_stamp(probe):
    """s, the stamp of the last state the probe received (-1 before the first; a lockstep
    plant publishes its stamps in order)."""
    return probe.states[-1][0] * 1e-9 if probe.states else -1.0


def run_experiment(args, out_dir):
    """Record the excited lockstep run; return the bag path (raises RuntimeError)."""
    from belt_bringup.demo import config_dir
    from belt_verify.launcher import ros_environ
    from belt_verify.launcher import Supervisor
    from belt_verify.probe import Probe
    exc, rate = schedule_of(args)
    files = args.params_file or [os.path.join(config_dir(), f) for f in SETS[args.set]['files']]
    for path in files:
        if not os.path.isfile(path):
            raise FileNotFoundError(f'--params-file {path} does not exist')
    over = os.path.join(out_dir, 'excite_params.yaml')
    with open(over, 'w', encoding='utf-8') as f:
        f.write(overrides_yaml(args, exc, rate))
    domain_id = args.domain_id if args.domain_id is not None else random.randint(1, 100)
    log_dir = os.path.join(out_dir, 'logs')
    bag = os.path.join(out_dir, 'excite.mcap')
    if os.path.exists(bag):
        os.remove(bag)
    ros_args = ['--ros-args']
    for path in list(files) + [over]:
        ros_args += ['--params-file', path]
    sup = Supervisor(ros_environ(domain_id, log_dir), log_dir)
    slow = max(1.0, 1.0 / args.pace) if args.pace > 0.0 else 1.0
    timeout = args.timeout or 60.0 + 6.0 * args.duration * slow
    print(f'belt_excite: domain {domain_id}, {exc.signal} {exc.f_min:g}-{exc.f_max:g} Hz '
          f'|u| <= {exc.amplitude:g} N*m at {rate:g} Hz, {args.duration:g} s lockstep, '
          f'parameters {" + ".join(os.path.basename(p) for p in files + [over])}', flush=True)
    watch = None
    t_start = time.monotonic()
    try:
        recorder = sup.start(['belt_record', '--ros-args', '-p', f'output:={bag}', '-p',
                              f'topics:=["/{topics.JOINT_STATE}", "{topics.DIAGNOSTICS}"]'])
        plant = sup.start(['belt_plant', *ros_args])
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        # The project's one probe watches the run (the states' stamps, the recorder's
        # subscription); nothing of its records is used but the newest stamp.
        watch = Probe(domain_id=domain_id, name='belt_excite_watch', watch_status=False)
        _wait(watch, lambda: _recorder_subscribed(watch), [recorder, plant], 60.0,
              'the recorder to subscribe to the joint state')
        # The lockstep plant waits for the first command: nothing is lost before this point.
        node = sup.start(['belt_excitation', *ros_args])
        children = [recorder, plant, node]
        _wait(watch, lambda: _last_stamp(watch) >= args.duration - 1e-9, children, timeout,
              f'the lockstep run to reach {args.duration:g} s')
        watch.spin_for(0.5)  # the recorder takes the last samples meanwhile
    finally:
        if watch is not None:
            watch.close()
        codes = sup.stop_all()
    bad = {k: v for k, v in codes.items() if v != 0}
    for name in bad:
        print(f'belt_excite: {name} exited with {bad[name]}; log tail:\n'
              + next(c for c in sup.procs if c.name == name).tail(), file=sys.stderr)
    if bad:
        raise RuntimeError(f'processes failed: {bad}')
    print(f'belt_excite: recorded {bag} in {time.monotonic() - t_start:.1f} s (wall)',
          flush=True)
    return bag


def main(argv=None):
    """Entry point of belt_excite: 0 with the identified YAML written, 1 with one line why."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    out_dir = os.path.abspath(args.out)
    try:
        if not args.duration > 0.0:
            raise ValueError(f'--duration {args.duration}: must be > 0')
        schedule_of(args)  # validates the schedule before anything starts
        os.makedirs(out_dir, exist_ok=True)
        bag = run_experiment(args, out_dir)
    except (ValueError, OSError, RuntimeError) as exc:
        print(f'belt_excite: error: {exc}', file=sys.stderr)
        return EXIT_FAILED
    if args.no_identify:
        return 0
    from belt_analysis import identify
    s = SETS[args.set]
    return identify.main([bag, '--out', out_dir, '--b-load', repr(s['b_load'])])


if __name__ == '__main__':
    sys.exit(main())
