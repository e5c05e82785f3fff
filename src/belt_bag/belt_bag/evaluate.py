"""Offline re-evaluation of a controller against a bag (no ROS needed).

The recorded state stream (``/belt/joint_state``: position = alpha, velocity = alpha_dot,
effort = applied torque) is fed through a controller configuration, and its commands are
compared with the recorded ones (``/belt/<c>/torque_cmd``, WrenchStamped torque.z), matched by
header stamp (a command carries the stamp of the state it was computed from). Only states that
have a recorded command are fed, in stamp order, with ``u_prev`` = the recorded effort, so the
controller sees what the recorded one saw. Output: a short Markdown report.

    python -m belt_bag.evaluate BAG --kind smc --preset paper [--recorded smc] [--tol 1e-6]
"""

import argparse
import dataclasses
import sys

from belt_mcap import bagio
from belt_core import topics
from belt_core.stats import percentile
import numpy as np


@dataclasses.dataclass
class Evaluation:
    """Recorded vs recomputed commands of one bag."""

    bag: str
    kind: str
    preset: str
    command_topic: str
    tolerance: float  # N*m
    stamps: np.ndarray  # ns, matched samples
    recorded: np.ndarray  # N*m
    recomputed: np.ndarray  # N*m
    statuses: list
    unmatched: int  # recorded commands without a state of the same stamp
    states: int  # state messages in the bag

    @property
    def diff(self):
        return np.abs(self.recomputed - self.recorded)

    @property
    def over(self):
        return int(np.count_nonzero(self.diff > self.tolerance))


def _stamp(header):
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def evaluate_bag(path, kind, preset, plant=None, recorded=None, tolerance=1e-6,
                 ref=None, state_topic=None, **overrides):
    """Re-run ``make_controller(kind, preset, plant, **overrides)`` on a bag's states."""
    from belt_core.controller import Reference
    from belt_core.controllers import make_controller
    from belt_core.params import PAPER_PLANT
    plant = PAPER_PLANT if plant is None else plant
    ref = Reference() if ref is None else ref
    recorded = recorded or kind
    state_topic = '/' + (state_topic or topics.JOINT_STATE).lstrip('/')
    cmd_topic = '/' + topics.torque_cmd(recorded).lstrip('/')
    states, cmds = {}, {}
    with bagio.BagReader(path) as bag:
        for want in (state_topic, cmd_topic):
            if want not in bag.topics:
                raise bagio.BagError(f'{bag.path}: no topic {want} (has: '
                                     f'{", ".join(sorted(bag.topics)) or "none"})')
        for m in bag.messages(topics={state_topic, cmd_topic}, decode=True):
            if m.topic == state_topic:
                d = m.decoded
                if d.position and d.velocity:
                    states[_stamp(d.header)] = (d.position[0], d.velocity[0],
                                                d.effort[0] if d.effort else 0.0)
            else:
                cmds[_stamp(m.decoded.header)] = m.decoded.wrench.torque.z
    ctrl = make_controller(kind, preset, plant, **overrides)
    matched = sorted(s for s in cmds if s in states)
    out_stamps, rec, new, statuses = [], [], [], []
    for i, stamp in enumerate(matched):
        alpha, alpha_dot, effort = states[stamp]
        if i == 0:
            ctrl.reset(effort)
        res = ctrl.compute(stamp * 1e-9, np.array([alpha, alpha_dot]), effort, ref)
        out_stamps.append(stamp)
        rec.append(cmds[stamp])
        new.append(res.u)
        statuses.append(res.status)
    return Evaluation(str(path), kind, preset, cmd_topic, tolerance,
                      np.array(out_stamps, dtype=np.int64), np.array(rec, dtype=float),
                      np.array(new, dtype=float), statuses, len(cmds) - len(matched),
                      len(states))


def report_markdown(ev, worst=5):
    """A short Markdown report of the differences."""
    d = ev.diff
    lines = [f'# Re-evaluation of `{ev.kind}/{ev.preset}` on `{ev.bag}`', '',
             f'Recorded commands: `{ev.command_topic}`; states in the bag: {ev.states}; '
             f'matched by stamp: {len(d)}; commands without a state: {ev.unmatched}.', '',
             '| matched | max abs diff (N*m) | p99 abs diff (N*m) | mean abs diff (N*m) '
             '| tolerance (N*m) | over tolerance |',
             '| --- | --- | --- | --- | --- | --- |']
    if len(d):
        lines.append(f'| {len(d)} | {d.max():.3e} | {percentile(d, 99):.3e} | '
                     f'{d.mean():.3e} | {ev.tolerance:.1e} | {ev.over} |')
        idx = np.argsort(-d)[:worst]
        lines += ['', 'Largest differences:', '',
                  '| stamp (s) | recorded (N*m) | recomputed (N*m) | status |',
                  '| --- | --- | --- | --- |']
        for i in idx:
            lines.append(f'| {ev.stamps[i] * 1e-9:.6f} | {ev.recorded[i]:.6g} | '
                         f'{ev.recomputed[i]:.6g} | {ev.statuses[i]} |')
    else:
        lines.append(f'| 0 | - | - | - | {ev.tolerance:.1e} | - |')
    return '\n'.join(lines) + '\n'


def main(argv=None):
    ap = argparse.ArgumentParser(prog='belt_bag_eval', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='bag directory or .mcap file')
    ap.add_argument('--kind', required=True, help='controller kind: mpc or smc')
    ap.add_argument('--preset', default='paper', help='preset of that kind')
    ap.add_argument('--recorded', default=None,
                    help='controller whose recorded commands to compare (default: --kind)')
    ap.add_argument('--tol', type=float, default=1e-6, help='N*m: tolerance per command')
    ap.add_argument('--alpha-ref', type=float, default=0.0, help='rad: torsion setpoint')
    ap.add_argument('--output', default=None, help='write the report here (default: stdout)')
    ap.add_argument('--strict', action='store_true',
                    help='exit 1 if any command differs by more than --tol')
    args = ap.parse_args(argv)
    try:
        from belt_core.controller import Reference
        ev = evaluate_bag(args.bag, args.kind, args.preset, recorded=args.recorded,
                          tolerance=args.tol, ref=Reference(alpha=args.alpha_ref))
    except (bagio.BagError, ValueError) as exc:
        sys.stderr.write(f'belt_bag_eval: error: {exc}\n')
        return 2
    text = report_markdown(ev)
    if args.output:
        with open(args.output, 'w', encoding='utf-8') as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 1 if args.strict and ev.over else 0


if __name__ == '__main__':
    sys.exit(main())
