"""Adaptive MPC schedule vs fixed settings (a script, no assertions): docs/adaptive_mpc.md.

    python bench/eval_adaptive.py [--jobs 2] [--repeats 3] [--duration 10] [--as-printed-all]

Runs the paper scenario (x0 = [pi/3, -2], Ts = 10 ms, 10 s) over mu in {0.5, 1, 2.5, 6} with
physical damping, and with damping as printed at mu = 0.5 (the only mu at which any of these
controllers recovers from x0 under the torque limit; ``--as-printed-all`` adds the others), for

- ``paper``: MPC_PRESETS['paper'] (fixed, N = 5, model.md 7);
- ``recommended``: MPC_PRESETS['recommended'] (fixed, N = 20, Riccati terminal);
- ``rec. N=5``: recommended with N = 5 fixed (the adaptive schedule's near entry alone);
- ``adaptive``: MPC_PRESETS['adaptive'] (far N = 20 / near N = 5, hysteresis on rho),

and prints a Markdown table: settling times (2 % and 0.01 rad), IAE, peak |u|, chattering (TV(u)
and du sign reversals), step time (mean / p99 of compute(), each step's minimum over
``--repeats`` identical runs, which removes most interference of other processes; indicative
only), mean OSQP iterations, share of steps in the near entry and the switch time.
Runs go in parallel over ``--jobs`` processes.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'src',
                                'belt_core'))

from belt_core.controllers import make_controller  # noqa: E402
from belt_analysis.metrics import metrics_of  # noqa: E402
from belt_core.scenario import paper_scenario  # noqa: E402
from belt_core.simulate import simulate  # noqa: E402
from belt_core.stats import percentile  # noqa: E402

MUS = (0.5, 1.0, 2.5, 6.0)
CONTROLLERS = (
    ('paper', 'paper', {}),
    ('recommended', 'recommended', {}),
    ('rec. N=5', 'recommended', {'horizon': 5}),
    ('adaptive', 'adaptive', {}),
)


class _Recorder:
    """Wraps a controller for simulate(): records the schedule entry after each step."""

    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.params = ctrl.params
        self.name = ctrl.name
        self.preset = getattr(ctrl, 'preset', '')
        self.entries = []

    def reset(self, u_applied=0.0):
        self.ctrl.reset(u_applied)
        self.entries = []

    def compute(self, t, x, u_prev, ref):
        res = self.ctrl.compute(t, x, u_prev, ref)
        self.entries.append(self.ctrl.schedule_entry)
        return res


def run_one(task):
    """One (scenario, controller) point: metrics and step statistics (plain dict)."""
    damping, mu, duration, label, preset, overrides, repeats = task
    sc = paper_scenario(damping=damping, mu=mu, duration=duration)
    times = []
    for _ in range(repeats):
        ctrl = make_controller('mpc', preset, sc.plant, **overrides)
        rec = _Recorder(ctrl)
        res = simulate(sc, rec)
        times.append(res.solve_time)
    step = np.min(np.array(times), axis=0) * 1e6  # us, per step the fastest of the repeats
    m = metrics_of(res)
    near = np.array([e == 'near' for e in rec.entries])
    switch_t = None
    if near.any():
        switch_t = float(res.t_ctrl[int(np.argmax(near))])
    return {
        'damping': damping, 'mu': mu, 'label': label,
        'settle_rel': m.settle_alpha_rel, 'settle_abs': m.settle_alpha_abs, 'iae': m.iae,
        'peak_u': m.peak_abs_u, 'tv_u': m.tv_u, 'reversals': m.du_reversals,
        'mean_us': float(step.mean()), 'p99_us': percentile(step, 99),
        'max_us': float(step.max()), 'iters': float(res.iterations.mean()),
        'near_pct': 100.0 * float(near.mean()) if rec.entries[0] is not None else None,
        'switches': ctrl.switch_count, 'switch_t': switch_t,
        'n_soft': m.n_soft, 'n_fallback': m.n_fallback, 'final': m.final_abs_alpha,
    }


def _t(v):
    return 'never' if v is None else f'{v:.2f}'


def table(rows):
    """Markdown table of the run dicts."""
    head = ('| damping | mu | controller | settle 2 % [s] | settle 0.01 rad [s] | IAE [rad*s] | '
            'peak \\|u\\| [N*m] | TV(u) [N*m] | du reversals | step mean / p99 [us] | '
            'OSQP iter (mean) | near steps [%] | switch at [s] | soft / fallback |')
    lines = [head, '|' + '---|' * 14]
    for r in rows:
        near = '-' if r['near_pct'] is None else f"{r['near_pct']:.0f}"
        sw = '-' if r['switch_t'] is None else f"{r['switch_t']:.2f} ({r['switches']}x)"
        lines.append(
            f"| {r['damping']} | {r['mu']:g} | {r['label']} | {_t(r['settle_rel'])} | "
            f"{_t(r['settle_abs'])} | {r['iae']:.4f} | {r['peak_u']:.2f} | {r['tv_u']:.2f} | "
            f"{r['reversals']} | {r['mean_us']:.0f} / {r['p99_us']:.0f} | {r['iters']:.1f} | "
            f"{near} | {sw} | {r['n_soft']} / {r['n_fallback']} |")
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--jobs', type=int, default=2, help='worker processes (default 2)')
    ap.add_argument('--repeats', type=int, default=3,
                    help='identical runs per point; step time = per-step minimum (default 3)')
    ap.add_argument('--duration', type=float, default=10.0, help='scenario length, s')
    ap.add_argument('--as-printed-all', action='store_true',
                    help='damping as printed at every mu, not only mu = 0.5')
    args = ap.parse_args(argv)
    scen = [('physical', mu) for mu in MUS]
    scen += [('as_printed', mu) for mu in (MUS if args.as_printed_all else (0.5,))]
    tasks = [(d, mu, args.duration, label, preset, ov, max(1, args.repeats))
             for d, mu in scen for label, preset, ov in CONTROLLERS]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = list(pool.map(run_one, tasks))
    else:
        rows = [run_one(t) for t in tasks]
    print(f'Paper scenario, Ts = 10 ms, {args.duration:g} s; step time = per-step minimum of '
          f'{args.repeats} runs, {args.jobs} worker process(es) (indicative only).\n')
    print(table(rows))


if __name__ == '__main__':
    main()
