"""belt_sweep: the headless simulator over a grid of parameters, in parallel; CSV + plots.

    belt_sweep [--preset NAME] [--grid KEY=V1,V2,... ...] [--controllers mpc:paper,...]
               [--duration 10] [--damping physical|as_printed] [--workers N] [--out DIR]
               [--curves | --no-curves] [--list]

Grid keys (the Cartesian product of every ``--grid`` is run for every controller):

- plant: ``mu``, ``omega0_sq``, ``k2``, ``k3``, ``u_max``, ``damping``;
- scenario: ``duration``, ``alpha0``, ``alpha_dot0``;
- controller: any field of its params dataclass (MPC: ``ts``, ``horizon``, ``q_alpha``,
  ``q_alpha_dot``, ``r_du``, ``terminal``, ``f_alpha``, ...; SMC: ``ts``, ``lambda_``, ``eta``,
  ``phi``, ...). A key that belongs to one kind only is ignored for the other kind (its CSV
  cell is empty and duplicate runs are dropped). The MPC's model always uses the plant's
  coefficients (so ``mu`` changes the plant and the MPC together, model.md 9.21).

``--preset robustness`` runs the Monte-Carlo mismatch study of ``belt_analysis.robustness``
(its own options). Presets (``--list`` prints them): ``paper-mu`` (the paper's Figs. 8-10:
MPC over mu = 0.5, 2.5, 6, paper and recommended presets, with time-series curves), ``ts``,
``horizon``, ``weights``, ``smc-gains``. ``--grid`` options add to or replace a preset's keys.

Output in ``--out``: ``sweep.csv`` (one row per point: parameters then every
``metrics.Metrics`` field, then solver statistics and wall time), ``sweep.json`` (the spec),
``sweep_<metric>.png`` (metrics against the first grid key, one line per controller and
combination of the other keys), and with curves ``curves_<signal>.png``. Progress goes to
stderr as one line per update (``belt_sweep: 3/12 points ...``). Workers default to the number
of cores (processes; the runs share nothing).
"""

import argparse
from concurrent.futures import as_completed
from concurrent.futures import ProcessPoolExecutor
import csv
import dataclasses
import itertools
import json
import multiprocessing
import os
import sys
import time

from belt_analysis.runs import Progress
from belt_analysis.runs import write_rows
from belt_core.controller import OK_STATUSES

import numpy as np

PLANT_KEYS = ('mu', 'omega0_sq', 'k2', 'k3', 'u_max', 'damping')
SCENARIO_KEYS = ('duration', 'alpha0', 'alpha_dot0')
CSV_CONTEXT = ('point', 'controller', 'kind', 'preset', 'ts', 'mu', 'damping', 'duration')
PLOT_METRICS = ('settle_alpha_rel', 'settle_alpha_abs', 'settle_alpha_dot_rel', 'overshoot',
                'iae', 'peak_abs_u', 'tv_u')
METRIC_LABELS = {
    'settle_alpha_rel': 'settle alpha 2 % [s]', 'settle_alpha_abs': 'settle alpha 0.01 [s]',
    'settle_alpha_dot_rel': 'settle alpha_dot 2 % [s]', 'overshoot': 'overshoot [rad]',
    'iae': 'IAE [rad*s]', 'peak_abs_u': 'peak |u| [N*m]', 'tv_u': 'TV(u) [N*m]',
    '_group': 'run',
}

PRESETS = {
    'paper-mu': {
        'doc': "the paper's mu sweep (Figs. 8-10): MPC, mu = 0.5, 2.5, 6",
        'controllers': 'mpc:paper,mpc:recommended', 'grid': {'mu': '0.5,2.5,6'},
        'curves': True},
    'ts': {
        'doc': 'sample time 1 / 10 / 100 ms (model.md 7), both controllers',
        'controllers': 'mpc:paper,mpc:recommended,smc:paper,smc:tuned',
        'grid': {'ts': '0.001,0.01,0.1'}, 'curves': False},
    'horizon': {
        'doc': 'MPC horizon N = 5 ... 100 with the paper weights and the Riccati terminal',
        'controllers': 'mpc:paper,mpc:recommended', 'grid': {'horizon': '5,10,20,50,100'},
        'curves': False},
    'weights': {
        'doc': 'MPC weights q_alpha_dot x r_du around the paper values',
        'controllers': 'mpc:paper',
        'grid': {'q_alpha_dot': '1,10,100', 'r_du': '0.01,0.1,1'}, 'curves': False},
    'adaptive': {
        'doc': 'adaptive horizon schedule vs fixed MPC presets over mu (docs/adaptive_mpc.md)',
        'controllers': 'mpc:paper,mpc:recommended,mpc:adaptive',
        'grid': {'mu': '0.5,1,2.5,6'}, 'curves': False},
    'smc-gains': {
        'doc': 'SMC surface slope x reaching gain',
        'controllers': 'smc:paper', 'grid': {'lambda_': '0.5,2,8', 'eta': '2,8,16'},
        'curves': False},
}


ROBUSTNESS = 'robustness'  # Monte-Carlo study with its own options (belt_analysis.robustness)


class SweepError(ValueError):
    """A bad grid or option; the message names it and what is valid."""


# --------------------------------------------------------------------------- spec

def parse_grid_item(text):
    """'mu=0.5,2.5,6' -> ('mu', ['0.5', '2.5', '6'])."""
    key, sep, vals = text.partition('=')
    key = key.strip()
    values = [v.strip() for v in vals.split(',') if v.strip()]
    if not sep or not key or not values:
        raise SweepError(f'--grid {text!r}: use KEY=V1,V2,... (e.g. mu=0.5,2.5,6)')
    return key, values


def parse_controllers(text):
    """'mpc:paper,smc:tuned' -> [('mpc', 'paper'), ('smc', 'tuned')] (checked)."""
    from belt_core.controllers import parse_controller_list
    try:
        return parse_controller_list(text)
    except ValueError as exc:
        raise SweepError(str(exc)) from None


def _params_fields(kind):
    from belt_core.controllers import make_params
    from belt_core.params import PAPER_PLANT
    from belt_core.controllers import presets
    p = make_params(kind, presets(kind)[0], PAPER_PLANT)
    return {f.name: getattr(p, f.name) for f in dataclasses.fields(p)}


def _convert(key, text, like):
    """``text`` as the type of ``like`` (bool, int, float, str; None-able floats)."""
    try:
        if isinstance(like, bool):
            if text.lower() in ('1', 'true', 'yes', 'on'):
                return True
            if text.lower() in ('0', 'false', 'no', 'off'):
                return False
            raise ValueError(text)
        if isinstance(like, int):
            return int(text)
        if isinstance(like, str):
            return text
        if text.lower() in ('none', 'null', ''):
            return None
        return float(text)
    except ValueError:
        raise SweepError(f'--grid {key}={text!r}: not a valid {type(like).__name__}') from None


def build_points(grid, controllers, base=None):
    """Grid points: dicts with 'kind', 'preset', 'plant', 'scenario', 'ctrl' (overrides) and
    'values' (the grid keys' values for the CSV). Raises SweepError for an unknown key."""
    from belt_core.params import PAPER_PLANT
    base = base or {}
    fields_by_kind = {k: _params_fields(k) for k in {k for k, _ in controllers}}
    plant_fields = {f.name: getattr(PAPER_PLANT, f.name) for f in dataclasses.fields(PAPER_PLANT)}
    typed = {}
    for key, values in grid.items():
        if key in PLANT_KEYS:
            like = plant_fields[key]
        elif key in SCENARIO_KEYS:
            like = 0.0
        else:
            likes = [f[key] for f in fields_by_kind.values() if key in f]
            if not likes:
                valid = sorted(set(PLANT_KEYS) | set(SCENARIO_KEYS)
                               | {k for f in fields_by_kind.values() for k in f})
                raise SweepError(f'--grid key {key!r} is not a plant, scenario or '
                                 f'{"/".join(sorted(fields_by_kind))} parameter; valid: '
                                 + ', '.join(valid))
            like = likes[0] if likes[0] is not None else 0.0
        typed[key] = [_convert(key, v, like) for v in values]
    keys = list(typed)
    points, seen = [], set()
    for kind, preset in controllers:
        for combo in itertools.product(*(typed[k] for k in keys)):
            values = dict(zip(keys, combo))
            plant = {k: v for k, v in values.items() if k in PLANT_KEYS}
            scen = {k: v for k, v in values.items() if k in SCENARIO_KEYS}
            ctrl = {k: v for k, v in values.items() if k in fields_by_kind[kind]}
            shown = dict(plant, **scen, **ctrl)
            ident = (kind, preset, tuple(sorted(shown.items(), key=lambda kv: kv[0])))
            if ident in seen:
                continue
            seen.add(ident)
            points.append({'kind': kind, 'preset': preset, 'plant': plant, 'scenario': scen,
                           'ctrl': ctrl, 'values': {k: shown.get(k) for k in keys},
                           'base': base})
    for i, p in enumerate(points):
        p['point'] = i
    return points


def scenario_of(point):
    """The Scenario of a grid point (the paper scenario with the point's changes)."""
    from belt_core.scenario import paper_scenario
    base = point.get('base', {})
    sc = paper_scenario(damping=base.get('damping', 'physical'),
                        duration=base.get('duration', 10.0))
    if point['plant']:
        sc = sc.with_plant(**point['plant'])
    s = point['scenario']
    if 'duration' in s:
        sc = sc.replace(duration=s['duration'])
    if 'alpha0' in s or 'alpha_dot0' in s:
        sc = sc.replace(x0=(s.get('alpha0', sc.x0[0]), s.get('alpha_dot0', sc.x0[1])))
    return sc


def run_point(point, curves=False):
    """Simulate one grid point; returns (CSV row dict, (t, x, u) or None)."""
    from belt_core.controllers import make_controller
    from belt_analysis.metrics import metrics_of
    from belt_core.simulate import simulate
    t0 = time.perf_counter()
    row = {'point': point['point'], 'controller': f'{point["kind"]}:{point["preset"]}',
           'kind': point['kind'], 'preset': point['preset']}
    try:
        sc = scenario_of(point)
        ctrl = make_controller(point['kind'], point['preset'], sc.plant, **point['ctrl'])
        res = simulate(sc, ctrl)
    except (ValueError, ImportError) as exc:
        row.update({k: v for k, v in point['values'].items()})
        row['error'] = str(exc)
        return row, None
    m = metrics_of(res)
    row.update({'ts': res.ctrl_ts, 'mu': sc.plant.mu, 'damping': sc.plant.damping,
                'duration': sc.duration})
    row.update({k: v for k, v in point['values'].items()})
    row.update(m.as_dict())
    row['n_not_ok'] = int(sum(1 for s in res.status if s not in OK_STATUSES))
    row['solve_p50_ms'] = float(np.median(res.solve_time)) * 1e3 if res.solve_time.size else None
    row['solve_max_ms'] = float(np.max(res.solve_time)) * 1e3 if res.solve_time.size else None
    row['wall_s'] = time.perf_counter() - t0
    row['error'] = ''
    return row, ((res.t, res.x, res.u) if curves else None)


# --------------------------------------------------------------------------- running

def run_sweep(points, workers=None, curves=False, progress=None):
    """Rows (sorted by point) and {point: (t, x, u)} curves; ``workers`` processes (1: here)."""
    workers = workers or os.cpu_count() or 1
    prog = progress if progress is not None else Progress(len(points))
    rows, arrays = [], {}
    if workers == 1 or len(points) <= 1:
        for p in points:
            row, arr = run_point(p, curves)
            rows.append(row)
            if arr is not None:
                arrays[p['point']] = arr
            prog.update()
    else:
        # Workers come from a fork server, not a fork of this process: the caller may have
        # threads (BLAS, rclpy, a test runner), and a fork of a multi-threaded process can
        # deadlock in the child (Python 3.12 warns about it; 3.14 makes forkserver the default).
        ctx = multiprocessing.get_context('forkserver')
        with ProcessPoolExecutor(max_workers=min(workers, len(points)), mp_context=ctx) as pool:
            futs = {pool.submit(run_point, p, curves): p for p in points}
            for fut in as_completed(futs):
                row, arr = fut.result()
                rows.append(row)
                if arr is not None:
                    arrays[row['point']] = arr
                prog.update()
    rows.sort(key=lambda r: r['point'])
    return rows, arrays


def csv_columns(rows, grid_keys):
    """Context columns, the grid keys, every metric, then the run statistics."""
    from belt_analysis.metrics import metric_names
    cols = list(CSV_CONTEXT)
    cols += [k for k in grid_keys if k not in cols]
    cols += metric_names()
    cols += ['n_not_ok', 'solve_p50_ms', 'solve_max_ms', 'wall_s', 'error']
    return cols


def write_csv(path, rows, grid_keys=None, cols=None):
    """One row per point; None -> empty cell; floats as repr (exact round trip).

    Columns: ``cols`` if given, else the sweep's (``csv_columns(rows, grid_keys)``)."""
    return write_rows(path, rows, csv_columns(rows, grid_keys) if cols is None else cols)


def read_csv(path):
    """Rows of a sweep CSV as dicts of strings."""
    with open(path, newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


def write_plots(out_dir, rows, grid_keys, arrays=None, points=None, metrics=PLOT_METRICS):
    """Metric-vs-first-key plots (+ curves); returns the file names."""
    from belt_analysis import plots
    names = []
    good = [r for r in rows if not r.get('error')]
    if not good:
        return names
    x_key = grid_keys[0] if grid_keys else 'controller'
    others = [k for k in grid_keys[1:]]
    for r in good:
        r['_group'] = r['controller'] + ''.join(f', {k}={r.get(k)}' for k in others)
        if x_key == 'controller':
            r['_x'] = 0
    xk = '_x' if x_key == 'controller' else x_key
    name = 'sweep_metrics.png'
    plots.plot_sweep(good, xk, list(metrics), os.path.join(out_dir, name),
                     f'belt_sweep: metrics against {x_key}', group_key='_group',
                     labels=METRIC_LABELS)
    names.append(name)
    if arrays and points:
        by_id = {p['point']: p for p in points}
        runs = []
        for pid, (t, x, u) in sorted(arrays.items()):
            p = by_id[pid]
            label = f'{p["kind"]}:{p["preset"]}' + ''.join(
                f', {k}={v:g}' if isinstance(v, float) else f', {k}={v}'
                for k, v in p['values'].items())
            runs.append(plots.Run(label, t, x, u))
        for signal, what in (('alpha', 'angle'), ('alpha_dot', 'velocity'), ('u', 'torque')):
            name = f'curves_{signal}.png'
            plots.plot_signal(runs, signal, os.path.join(out_dir, name),
                              f'belt_sweep: {what} of every point', inset=(1.0, 6.0))
            names.append(name)
    for r in good:
        r.pop('_group', None)
        r.pop('_x', None)
    return names


# --------------------------------------------------------------------------- CLI

def build_parser():
    """The argument parser of belt_sweep."""
    ap = argparse.ArgumentParser(prog='belt_sweep', description=__doc__.split('\n')[0])
    ap.add_argument('--preset', choices=sorted(PRESETS), default=None,
                    help='a named sweep (see --list)')
    ap.add_argument('--grid', action='append', default=[], metavar='KEY=V1,V2,...',
                    help='one grid dimension (repeatable)')
    ap.add_argument('--controllers', default=None,
                    help="comma list of kind:preset (default: the preset's, else mpc:paper)")
    ap.add_argument('--duration', type=float, default=10.0, help='run length, s')
    ap.add_argument('--damping', choices=('physical', 'as_printed'), default='physical')
    ap.add_argument('--workers', type=int, default=None,
                    help='parallel processes (default: the number of cores)')
    ap.add_argument('--out', default='out/sweep', help='output directory (default: %(default)s)')
    ap.add_argument('--curves', dest='curves', action='store_true', default=None,
                    help='also plot alpha, alpha_dot and u of every point')
    ap.add_argument('--no-curves', dest='curves', action='store_false')
    ap.add_argument('--list', action='store_true', help='print the presets and exit')
    return ap


def _robustness_argv(argv):
    """The other arguments when ``--preset robustness`` is given (its own study), else None."""
    for i, a in enumerate(argv):
        if a == '--preset' and i + 1 < len(argv) and argv[i + 1] == ROBUSTNESS:
            return argv[:i] + argv[i + 2:]
        if a == f'--preset={ROBUSTNESS}':
            return argv[:i] + argv[i + 1:]
    return None


def main(argv=None):
    """Entry point of the belt_sweep console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    rest = _robustness_argv(argv)
    if rest is not None:
        from belt_analysis import robustness
        return robustness.main(rest)
    args = build_parser().parse_args(argv)
    if args.list:
        for name, p in PRESETS.items():
            grid = ' '.join(f'--grid {k}={v}' for k, v in p['grid'].items())
            print(f'{name:10s} {p["doc"]}\n{"":10s} --controllers {p["controllers"]} {grid}')
        print(f'{ROBUSTNESS:10s} Monte Carlo over plant-vs-model mismatch, delay, load step '
              'and noise\n{"":10s} (its own options: belt_sweep --preset robustness --help)')
        return 0
    try:
        preset = PRESETS.get(args.preset, {})
        grid = dict((k, v.split(',')) for k, v in preset.get('grid', {}).items())
        for item in args.grid:
            k, vals = parse_grid_item(item)
            grid[k] = vals
        controllers = parse_controllers(args.controllers or preset.get('controllers',
                                                                       'mpc:paper'))
        if args.workers is not None and args.workers < 1:
            raise SweepError(f'--workers {args.workers}: must be >= 1')
        curves = preset.get('curves', False) if args.curves is None else args.curves
        points = build_points(grid, controllers,
                              base={'duration': args.duration, 'damping': args.damping})
        if not points:
            raise SweepError('the grid is empty')
        os.makedirs(args.out, exist_ok=True)
        workers = args.workers or os.cpu_count() or 1
        print(f'belt_sweep: {len(points)} points on {min(workers, len(points))} worker(s) -> '
              f'{args.out}', file=sys.stderr)
        rows, arrays = run_sweep(points, workers=workers, curves=curves)
        keys = list(grid)
        csv_path = write_csv(os.path.join(args.out, 'sweep.csv'), rows, keys)
        with open(os.path.join(args.out, 'sweep.json'), 'w', encoding='utf-8') as f:
            json.dump({'preset': args.preset, 'grid': grid, 'controllers': controllers,
                       'duration': args.duration, 'damping': args.damping,
                       'points': len(points)}, f, indent=1)
        names = write_plots(args.out, rows, keys, arrays, points)
    except SweepError as exc:
        print(f'belt_sweep: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'belt_sweep: error: {exc}', file=sys.stderr)
        return 1
    errors = [r for r in rows if r.get('error')]
    print(f'wrote {csv_path} ({len(rows)} rows' + (f', {len(errors)} failed' if errors else '')
          + ') and ' + ', '.join(names))
    for r in errors:
        print(f'  point {r["point"]} ({r["controller"]}): {r["error"]}')
    _print_table(rows, keys)
    return 1 if errors and len(errors) == len(rows) else 0


def _print_table(rows, keys):
    from belt_analysis.metrics import format_value
    cols = ['controller'] + keys + ['settle_alpha_rel', 'settle_alpha_abs', 'overshoot', 'iae',
                                    'peak_abs_u']
    print('| ' + ' | '.join(cols) + ' |')
    print('|' + '---|' * len(cols))
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            if c.startswith('settle'):
                cells.append(format_value(v, 't') if not r.get('error') else 'error')
            elif isinstance(v, float):
                cells.append(f'{v:.4g}')
            else:
                cells.append('' if v is None else str(v))
        print('| ' + ' | '.join(cells) + ' |')


if __name__ == '__main__':
    sys.exit(main())
