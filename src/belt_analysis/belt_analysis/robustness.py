"""belt_sweep --preset robustness: controllers under plant-vs-model mismatch (Monte Carlo).

    belt_sweep --preset robustness [--set paper|wrist_belt] [--draws 200] [--seed 0]
               [--controllers open,mpc:paper,...] [--spread 0.3] [--max-delay 3]
               [--workers N] [--out DIR]

Every controller is designed on the NOMINAL model of the set and run on a plant whose
coefficients are drawn, per draw i (``numpy.random.default_rng([seed, i])``, the same draws for
every controller: paired comparison):

- omega0_sq, mu, k2, k3, b each times a factor uniform in [1 - spread, 1 + spread];
- an input delay uniform in {0, ..., max_delay} plant ticks (``Scenario.input_delay_ticks``);
- a load-torque step of +-``load`` N*m (random sign) on the driven pulley at ``t_load``;
- measurement noise (``alpha_std``, ``alpha_dot_std`` of the set) seeded by the draw.

Per run: the 2 % settling time of alpha in the transient before the load step (none: a failure
to settle), IAE over the whole run, peak |u|, TV(u), constraint excess (how far |alpha| and
|alpha_dot| go beyond the MPC's bounds alpha_max, alpha_dot_max; 0 inside) and the residual
offset after the load step. Output: ``robustness.csv`` (one row per run), ``summary.csv`` and a
Markdown table (median, 90th percentile, failure fraction per controller), box plots
``box_<metric>.png``. Runs go to a process pool with the sweep's progress line.

Controllers: ``open`` and every ``kind:preset`` of ``belt_core.controllers`` (so new presets
appear by themselves); ``kind:preset+dc`` wraps it in the delay compensator of
``belt_core.delay`` (issue #10) when that module exists, told the drawn delay.
"""

import argparse
from concurrent.futures import as_completed
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
import importlib
import json
import math
import os
import sys
import time

from belt_analysis.runs import Progress
from belt_analysis.runs import write_rows
from belt_core.stats import percentile
import numpy as np

FACTORS = ('omega0_sq', 'mu', 'k2', 'k3', 'b')
METRICS = ('settle_alpha_rel', 'iae', 'peak_abs_u', 'tv_u', 'constraint_excess',
           'load_offset')
METRIC_LABELS = {
    'settle_alpha_rel': 'settle alpha 2 % [s]', 'iae': 'IAE [rad*s]',
    'peak_abs_u': 'peak |u| [N*m]', 'tv_u': 'TV(u) [N*m]',
    'constraint_excess': 'constraint excess', 'load_offset': 'offset after load [rad]'}
COMPENSATED = '+dc'
SET_PRESETS = ('wrist_belt',)  # presets designed for one parameter set only


@dataclass(frozen=True)
class StudySet:
    """The scenario of one parameter set."""

    name: str
    x0: tuple  # (rad, rad/s)
    duration: float  # s
    t_load: float  # s, the load step (the transient is judged before it)
    load: float  # N*m, magnitude of the load step on the driven pulley
    ctrl_ts: float  # s, controller sample time used for every preset
    noise: tuple  # (alpha_std rad, alpha_dot_std rad/s)

    def plant(self):
        from belt_core.params import PAPER_PLANT
        from belt_core.params import WRIST_BELT
        return PAPER_PLANT if self.name == 'paper' else WRIST_BELT.to_plant()


SETS = {
    # model.md 7: the paper scenario (its 10 s judge the transient, as in the paper), then a
    # 1 N*m load at 10 s (static twist ~0.04 rad), 6 s more.
    'paper': StudySet('paper', (math.pi / 3.0, -2.0), 16.0, 10.0, 1.0, 0.01, (1e-3, 1e-2)),
    # model.md 6.2: small twists, Ts = 1 ms (14 samples per period): every preset runs at
    # ts = 1 ms (the paper-tuned ones too). 2 mrad start, judged over 1 s; 0.5 N*m load at
    # 1 s (static twist 26 urad), 0.5 s more.
    'wrist_belt': StudySet('wrist_belt', (2e-3, 0.0), 1.5, 1.0, 0.5, 0.001, (1e-5, 1e-3)),
}


def default_controllers(study):
    """'open' and every kind:preset the factory knows (plus +dc variants when available); a
    preset made for another parameter set (``wrist_belt`` on the paper set) is left out."""
    from belt_core.controllers import CONTROLLER_KINDS
    from belt_core.controllers import presets
    out = ['open']
    others = [n for n in SET_PRESETS if n != study.name]
    for kind in CONTROLLER_KINDS:
        out += [f'{kind}:{p}' for p in presets(kind) if p not in others]
    if _compensator() is not None:
        out += [c + COMPENSATED for c in out if c != 'open']
    return out


def _compensator():
    """belt_core.delay.compensated if that module exists (issue #10), else None."""
    try:
        mod = importlib.import_module('belt_core.delay')
    except ImportError:
        return None
    return getattr(mod, 'compensated', None)


def parse_controllers(text):
    """'open,mpc:paper,smc:tuned+dc' -> checked list of names."""
    from belt_core.controllers import parse_controller_list
    out = []
    for item in (s.strip() for s in text.split(',') if s.strip()):
        base = item[:-len(COMPENSATED)] if item.endswith(COMPENSATED) else item
        if item.endswith(COMPENSATED) and _compensator() is None:
            raise ValueError(f'controller {item!r}: delay compensation needs belt_core.delay '
                             '(not in this tree)')
        parse_controller_list(base, allow_open=True)
        out.append(item)
    if not out:
        raise ValueError('no controller given')
    return out


def draw(study, seed, i, spread, max_delay):
    """The i-th mismatch draw: {factors, delay_ticks, load_sign, noise_seed}."""
    rng = np.random.default_rng([seed, i])
    f = rng.uniform(1.0 - spread, 1.0 + spread, len(FACTORS))
    delay = int(rng.integers(0, max_delay + 1))
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return {'draw': i, 'factors': dict(zip(FACTORS, f.tolist())), 'delay_ticks': delay,
            'load': sign * study.load, 'noise_seed': int(rng.integers(0, 2 ** 31 - 1))}


def scenario_of(study, d):
    """The Scenario of draw d: mismatched plant, delay, load step, noise."""
    from belt_core.disturbance import Disturbance
    from belt_core.disturbance import MeasurementNoise
    from belt_core.scenario import Scenario
    nominal = study.plant()
    plant = nominal.replace(**{k: getattr(nominal, k) * v for k, v in d['factors'].items()})
    return Scenario(plant=plant, x0=study.x0, duration=study.duration,
                    disturbance=Disturbance(load_step_torque=d['load'],
                                            load_step_time=study.t_load),
                    noise=MeasurementNoise(*study.noise), seed=d['noise_seed'],
                    input_delay_ticks=d['delay_ticks'],
                    name=f'{study.name}_draw{d["draw"]}')


def controller_of(name, study, d, plant_dt, substeps):
    """The controller ``name`` designed on the nominal model (None for the open loop)."""
    from belt_core.controllers import make_controller
    if name == 'open':
        return None
    base = name[:-len(COMPENSATED)] if name.endswith(COMPENSATED) else name
    kind, _, preset = base.partition(':')
    model = study.plant()
    ctrl = make_controller(kind, preset, model, ts=study.ctrl_ts)
    if name.endswith(COMPENSATED):
        ctrl = _compensator()(ctrl, model, d['delay_ticks'], plant_dt, substeps)
    return ctrl


def run_one(task):
    """One (controller, draw): the metrics row (or the error)."""
    from belt_analysis.metrics import compute_metrics
    from belt_core.simulate import simulate
    name, study, d = task
    t0 = time.perf_counter()
    row = {'controller': name, 'draw': d['draw'], 'delay_ticks': d['delay_ticks'],
           'load': d['load']}
    row.update({f'f_{k}': v for k, v in d['factors'].items()})
    try:
        sc = scenario_of(study, d)
        ctrl = controller_of(name, study, d, sc.plant_dt, sc.substeps)
        res = simulate(sc, ctrl, ctrl_ts=study.ctrl_ts if ctrl is None else None)
    except (ValueError, ImportError) as exc:
        row['error'] = str(exc)
        return row
    k_load = int(round(study.t_load / sc.plant_dt))
    a_max, v_max = math.pi, 5.0
    params = getattr(ctrl, 'params', None)
    a_max = getattr(params, 'alpha_max', a_max)
    v_max = getattr(params, 'alpha_dot_max', v_max)
    pre = compute_metrics(res.t[:k_load + 1], res.x[:k_load + 1], res.u[:k_load + 1])
    whole = compute_metrics(res.t, res.x, res.u)
    x = res.x
    excess = max(0.0, float(np.max(np.abs(x[:, 0]))) - a_max,
                 float(np.max(np.abs(x[:, 1]))) - v_max)
    tail = max(1, int(round(0.1 * (study.duration - study.t_load) / sc.plant_dt)))
    row.update({
        'settle_alpha_rel': pre.settle_alpha_rel,
        'iae': whole.iae, 'peak_abs_u': whole.peak_abs_u, 'tv_u': whole.tv_u,
        'constraint_excess': excess,
        'load_offset': float(np.mean(np.abs(x[-tail:, 0]))),
        'diverged': bool(not np.all(np.isfinite(x))),
        'wall_s': time.perf_counter() - t0, 'error': ''})
    return row


def tasks_of(study, controllers, draws, seed, spread, max_delay):
    ds = [draw(study, seed, i, spread, max_delay) for i in range(draws)]
    return [(c, study, d) for c in controllers for d in ds]


def run_study(tasks, workers=1, progress=None):
    """Rows in task order (controller, draw); ``workers`` processes."""
    prog = progress if progress is not None else Progress(len(tasks))
    rows = [None] * len(tasks)
    if workers <= 1 or len(tasks) <= 1:
        for i, t in enumerate(tasks):
            rows[i] = run_one(t)
            prog.update()
        return rows
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
        futs = {pool.submit(run_one, t): i for i, t in enumerate(tasks)}
        for fut in as_completed(futs):
            rows[futs[fut]] = fut.result()
            prog.update()
    return rows


def summarize(rows, controllers):
    """Per controller: n, failures to settle, median and p90 of every metric."""
    out = []
    for c in controllers:
        rs = [r for r in rows if r['controller'] == c and not r.get('error')]
        s = {'controller': c, 'runs': len(rs),
             'errors': sum(1 for r in rows if r['controller'] == c and r.get('error'))}
        settle = np.array([np.nan if r['settle_alpha_rel'] is None else r['settle_alpha_rel']
                           for r in rs], dtype=float)
        s['fail_fraction'] = float(np.mean(~np.isfinite(settle))) if rs else math.nan
        for m in METRICS:
            v = np.array([np.nan if r[m] is None else r[m] for r in rs], dtype=float)
            v = v[np.isfinite(v)]
            s[f'{m}_median'] = float(np.median(v)) if v.size else math.nan
            s[f'{m}_p90'] = percentile(v, 90)
        out.append(s)
    return out


def format_summary(summary):
    """Markdown table of ``summarize``."""
    cols = ['controller', 'fails to settle', 'settle 2 % med / p90 [s]', 'IAE med / p90',
            'peak |u| med / p90', 'TV(u) med / p90', 'excess p90', 'offset med']
    lines = ['| ' + ' | '.join(cols) + ' |', '|' + '---|' * len(cols)]

    def pair(s, m, fmt='{:.3g}'):
        a, b = s[f'{m}_median'], s[f'{m}_p90']
        f = (lambda v: '-' if not math.isfinite(v) else fmt.format(v))
        return f'{f(a)} / {f(b)}'
    for s in summary:
        lines.append('| ' + ' | '.join([
            f'`{s["controller"]}`', f'{100 * s["fail_fraction"]:.1f} % of {s["runs"]}',
            pair(s, 'settle_alpha_rel', '{:.2f}'), pair(s, 'iae'), pair(s, 'peak_abs_u'),
            pair(s, 'tv_u'), f'{s["constraint_excess_p90"]:.3g}',
            f'{s["load_offset_median"]:.3g}']) + ' |')
    return '\n'.join(lines)


def write_csv(path, rows):
    """Every key of every row, in first-seen order."""
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    return write_rows(path, rows, cols)


def plot_boxes(out_dir, rows, controllers, study_name):
    """One box plot per metric, one box per controller (failures to settle left out)."""
    from belt_analysis import plots
    names = []
    for m in METRICS:
        fig, (ax,) = plots.figure(1, width=max(8.0, 1.1 * len(controllers)), height=3.6)
        data, labels = [], []
        for c in controllers:
            v = np.array([np.nan if r.get(m) is None else r[m] for r in rows
                          if r['controller'] == c and not r.get('error')], dtype=float)
            v = v[np.isfinite(v)]
            data.append(v if v.size else np.array([np.nan]))
            labels.append(c)
        ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={'markersize': 2})
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, rotation=20, fontsize=8)
        ax.set_ylabel(METRIC_LABELS[m])
        ax.set_title(f'robustness ({study_name}): {METRIC_LABELS[m]}, whiskers 5-95 %')
        ax.grid(True, axis='y', alpha=0.3)
        name = f'box_{m}.png'
        plots.save(fig, os.path.join(out_dir, name))
        names.append(name)
    return names


def build_parser():
    ap = argparse.ArgumentParser(prog='belt_sweep --preset robustness',
                                 description=__doc__.split('\n')[0])
    ap.add_argument('--set', choices=tuple(SETS), default='paper')
    ap.add_argument('--draws', type=int, default=200)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--controllers', default=None,
                    help='comma list (default: open and every preset)')
    ap.add_argument('--spread', type=float, default=0.3, help='+- fraction of each coefficient')
    ap.add_argument('--max-delay', type=int, default=3, help='plant ticks')
    ap.add_argument('--workers', type=int, default=None)
    ap.add_argument('--out', default=os.path.join('out', 'robustness'))
    return ap


def main(argv=None):
    """Entry point (through ``belt_sweep --preset robustness``)."""
    args = build_parser().parse_args(argv)
    try:
        if args.draws < 1 or args.seed < 0 or args.max_delay < 0:
            raise ValueError('--draws >= 1, --seed >= 0 and --max-delay >= 0 are required')
        if not 0.0 <= args.spread < 1.0:
            raise ValueError(f'--spread {args.spread}: must be in [0, 1)')
        study = SETS[args.set]
        controllers = (parse_controllers(args.controllers) if args.controllers
                       else default_controllers(study))
        out = os.path.join(args.out, study.name)
        os.makedirs(out, exist_ok=True)
        tasks = tasks_of(study, controllers, args.draws, args.seed, args.spread, args.max_delay)
        workers = args.workers or os.cpu_count() or 1
        print(f'belt_sweep robustness: {study.name}, {len(controllers)} controllers x '
              f'{args.draws} draws = {len(tasks)} runs on {workers} worker(s) -> {out}',
              file=sys.stderr)
        t0 = time.monotonic()
        cpu0 = os.times()
        rows = run_study(tasks, workers)
        wall = time.monotonic() - t0
        cpu1 = os.times()
        cpu = (cpu1.children_user + cpu1.children_system + cpu1.user + cpu1.system
               - cpu0.children_user - cpu0.children_system - cpu0.user - cpu0.system)
        summary = summarize(rows, controllers)
        write_csv(os.path.join(out, 'robustness.csv'), rows)
        write_csv(os.path.join(out, 'summary.csv'), summary)
        table = format_summary(summary)
        load = os.getloadavg()
        meta = {'set': study.name, 'draws': args.draws, 'seed': args.seed,
                'spread': args.spread, 'max_delay_ticks': args.max_delay,
                'controllers': controllers, 'study': study.__dict__, 'wall_s': wall,
                'cpu_s': cpu, 'workers': workers, 'loadavg_end': load}
        with open(os.path.join(out, 'robustness.json'), 'w', encoding='utf-8') as f:
            json.dump(meta, f, indent=1, default=str)
        with open(os.path.join(out, 'summary.md'), 'w', encoding='utf-8') as f:
            f.write(table + '\n')
        names = plot_boxes(out, rows, controllers, study.name)
    except (ValueError, OSError) as exc:
        print(f'belt_sweep: error: {exc}', file=sys.stderr)
        return 2
    print(table)
    print(f'\n{len(rows)} runs in {wall:.0f} s wall, {cpu:.0f} s CPU, {workers} worker(s), '
          f'load average at the end {load[0]:.1f}; wrote robustness.csv, summary.csv, '
          + ', '.join(names) + f' in {out}')
    errors = [r for r in rows if r.get('error')]
    return 1 if errors and len(errors) == len(rows) else 0
