"""belt_sim: the paper scenario, headless, with every controller, next to the paper's claims.

    belt_sim [--duration 10] [--damping physical|as_printed|both] [--ts 0.01]
             [--controllers open,smc:paper,smc:tuned,mpc:paper,mpc:recommended]
             [--no-sweep] [--out DIR]

For each damping convention: the open loop, the SMC (paper, tuned) and the MPC (paper,
recommended) on the paper scenario (model.md 7), plus the MPC on the mu sweep {0.5, 2.5, 6};
prints the metrics side by side and the table against the paper's claims. ``--out DIR`` writes
one ``.npz`` per run (arrays of ``SimResult`` plus JSON of scenario, controller and metrics),
``metrics.json``, ``metrics.csv`` and ``paper_comparison.md``. This is the only core module that
prints.
"""

import argparse
import csv
import json
import os
import sys

import numpy as np

from belt_core.controllers import make_controller
from belt_core.controllers import parse_controller_list
from belt_analysis.metrics import format_table
from belt_analysis.metrics import metric_names
from belt_analysis.metrics import metrics_of
from belt_analysis.paper import compare
from belt_analysis.paper import format_comparison
from belt_analysis.paper import SWEEP_KEYS
from belt_core.scenario import paper_scenario
from belt_core.scenario import PAPER_MUS
from belt_core.simulate import simulate

DEFAULT_CONTROLLERS = ('open', 'smc:paper', 'smc:tuned', 'mpc:paper', 'mpc:recommended')
PAPER_PRESETS = {'smc': 'paper', 'mpc': 'paper'}
ALT_PRESETS = {'smc': 'tuned', 'mpc': 'recommended'}


def parse_controllers(text):
    """'open,smc:paper,...' -> [(kind, preset)], with ('open', '') for the open loop."""
    try:
        return parse_controller_list(text, allow_open=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser():
    """The argument parser of belt_sim."""
    ap = argparse.ArgumentParser(prog='belt_sim', description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='run length, s (default 10)')
    ap.add_argument('--damping', choices=('physical', 'as_printed', 'both'), default='physical',
                    help='damping convention (model.md 3); default physical (d = +1)')
    ap.add_argument('--ts', type=float, default=None,
                    help='override every controller sample time, s (multiple of 1 ms)')
    ap.add_argument('--controllers', type=parse_controllers,
                    default=parse_controllers(','.join(DEFAULT_CONTROLLERS)),
                    help='comma list of kind:preset or open (default: all five)')
    ap.add_argument('--no-sweep', action='store_true', help='skip the MPC mu sweep')
    ap.add_argument('--out', default=None, help='directory for .npz, metrics.json/.csv')
    return ap


def _run_name(kind, preset):
    return 'open_loop' if kind == 'open' else f'{kind}_{preset}'


def _one(scenario, kind, preset, ts):
    """(SimResult, Metrics) of one controller on one scenario."""
    if kind == 'open':
        ctrl = None
    else:
        overrides = {} if ts is None else {'ts': ts}
        ctrl = make_controller(kind, preset, scenario.plant, **overrides)
    res = simulate(scenario, ctrl)
    return res, metrics_of(res)


def _ts_text(res):
    return 'open loop' if res.ctrl_ts is None else f'{res.ctrl_ts * 1e3:g} ms'


def _save(out, scenario, name, res, met):
    """One .npz per run: arrays plus JSON strings of scenario, controller and metrics."""
    arrays = res.as_arrays()
    arrays['scenario_json'] = np.array(json.dumps(scenario.as_dict()))
    arrays['controller_json'] = np.array(json.dumps(res.controller))
    arrays['metrics_json'] = np.array(json.dumps(met.as_dict()))
    np.savez(os.path.join(out, f'{scenario.name}__{name}.npz'), **arrays)


def main(argv=None):
    """Entry point of the belt_sim console script."""
    args = build_parser().parse_args(argv)
    dampings = ('physical', 'as_printed') if args.damping == 'both' else (args.damping,)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    base = paper_scenario(duration=args.duration)
    p = base.plant
    print('belt_sim: headless paper scenario (docs/model.md section 7)')
    print(f'plant: paper set omega0^2 = {p.omega0_sq:g} 1/s^2, mu = {p.mu:g} 1/s, k2 = {p.k2:g}, '
          f'k3 = {p.k3:g}, b = {p.b:g}, u_max = {p.u_max:g} N*m; x0 = [{base.x0[0]:.4f} rad, '
          f'{base.x0[1]:g} rad/s]; {base.duration:g} s')
    print(f'plant integration: RK4, plant dt = {base.plant_dt * 1e3:g} ms, {base.substeps} '
          'substeps per tick; command held between control ticks')
    all_json = {}
    csv_rows = []
    comparisons = []
    for damping in dampings:
        sc = paper_scenario(damping=damping, duration=args.duration)
        d = sc.plant.d
        print(f'\n## damping: {damping} (d = {d:+g}), scenario {sc.name}\n')
        runs = {}
        results = {}
        skipped = []
        for kind, preset in args.controllers:
            name = _run_name(kind, preset)
            try:
                res, met = _one(sc, kind, preset, args.ts)
            except ImportError as exc:  # e.g. OSQP missing: report, keep the other runs
                skipped.append(f'{name} ({exc})')
                continue
            runs[name] = met
            results[name] = (sc, res, met)
        print('Ts: ' + ', '.join(f'{n} {_ts_text(r)}' for n, (_, r, _) in results.items()))
        if skipped:
            print('skipped: ' + '; '.join(skipped))
        print()
        print(format_table(runs))
        sweep = {}
        mpc_presets = [pr for k, pr in args.controllers if k == 'mpc']
        if not args.no_sweep and mpc_presets:
            for mu in PAPER_MUS:
                scm = paper_scenario(damping=damping, mu=mu, duration=args.duration)
                for preset in mpc_presets:
                    name = f'mpc_{preset}_mu{mu:g}'
                    try:
                        res, met = _one(scm, 'mpc', preset, args.ts)
                    except ImportError:
                        continue
                    sweep[name] = met
                    results[name] = (scm, res, met)
            if sweep:
                print(f'\n### MPC mu sweep (Figs. 8-10), damping {damping}\n')
                print(format_table(sweep))
        paper_runs = {}
        alt_runs = {}
        for kind in ('smc', 'mpc'):  # the paper's two controllers (not the registry's list)
            for table, presets in ((paper_runs, PAPER_PRESETS), (alt_runs, ALT_PRESETS)):
                name = f'{kind}_{presets[kind]}'
                if name in runs:
                    table[kind] = runs[name]
        for mu, key in SWEEP_KEYS.items():
            for table, presets in ((paper_runs, PAPER_PRESETS), (alt_runs, ALT_PRESETS)):
                name = f'mpc_{presets["mpc"]}_mu{mu:g}'
                if name in sweep:
                    table[key] = sweep[name]
        rows = compare(paper_runs, alt_runs or None)
        table = format_comparison(rows)
        comparisons.append((damping, table, rows))
        print(f"\n### Against the paper's claims (model.md 7), damping {damping}\n")
        print(table)
        counts = {v: sum(1 for r in rows if r.verdict == v) for v in ('yes', 'partly', 'no')}
        print(f'\npaper-faithful presets: {counts["yes"]} yes, {counts["partly"]} partly, '
              f'{counts["no"]} no of {len(rows)} claims')
        for name, (scn, res, met) in results.items():
            key = f'{scn.name}__{name}'
            all_json[key] = {'scenario': scn.as_dict(), 'damping': damping,
                             'controller': res.controller, 'ts': res.ctrl_ts,
                             'metrics': met.as_dict()}
            csv_rows.append([scn.name, name, damping, scn.plant.mu,
                             res.controller['kind'], res.controller['preset'], res.ctrl_ts]
                            + [met.as_dict()[f] for f in metric_names()])
            if args.out:
                _save(args.out, scn, name, res, met)
    if args.out:
        with open(os.path.join(args.out, 'metrics.json'), 'w') as fh:
            json.dump(all_json, fh, indent=1)
        with open(os.path.join(args.out, 'metrics.csv'), 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['scenario', 'run', 'damping', 'mu', 'kind', 'preset', 'ts']
                       + metric_names())
            w.writerows(csv_rows)
        with open(os.path.join(args.out, 'paper_comparison.md'), 'w') as fh:
            for damping, table, _ in comparisons:
                fh.write(f'## damping {damping}\n\n{table}\n\n')
        print(f'\nwrote {len(csv_rows)} runs to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
