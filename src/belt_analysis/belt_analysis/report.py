"""belt_report: a self-contained report (Markdown or HTML + PNG) from beltdrive bags.

    belt_report BAG [BAG ...] [--out DIR] [--format md|html] [--events FILE]
                [--no-headless] [--allow-truncated]
    belt_report --paper-figures DIR [--presets paper,recommended] [--damping physical]

Per bag: the topics, the events (swaps, resets, watchdog faults, command gaps; see
``belt_mcap.baglog``), a timeline of alpha, alpha_dot and torque with the events marked, the
transients after each reset overlaid per controller (the paper's Figs. 5-7), by default next to
the headless simulator started from the same state with the same presets (``--no-headless``
skips it), the metrics per segment (``belt_analysis.metrics``), timing per controller (solve time,
loop period, latency state stamp -> command, deadline misses) with histograms, the torque jump at
each swap, and a table against the paper's claims (``belt_analysis.paper``).

``--paper-figures DIR`` writes the paper's Figs. 5-10 from the headless simulator instead (no
bag needed). The library entry point is :func:`write_report`; belt_demo calls it.

Exit status: 0 written, 2 a bag is missing, truncated, foreign or too short (the message names
the file and the problem), 1 other errors.
"""

import argparse
import base64
from dataclasses import dataclass
from dataclasses import field
import html
import json
import math
import os
import re
import sys

import numpy as np

from belt_mcap import baglog
from belt_core.controller import OK_STATUSES
from belt_analysis import plots
from belt_core import kinds
from belt_core import topics
from belt_core.stats import percentile
from belt_analysis.metrics import compute_metrics
from belt_analysis.metrics import format_table
from belt_analysis.paper import compare
from belt_analysis.paper import format_comparison

SWAP_WINDOW = (-0.010, 0.100)  # s around a swap where the applied-torque jump is measured
MIN_SEGMENT_SAMPLES = 10
REPORT_MD = 'report.md'
REPORT_HTML = 'report.html'
SUMMARY_TXT = 'summary.txt'
SUMMARY_JSON = 'summary.json'


@dataclass
class BagAnalysis:
    """Everything the report says about one bag."""

    data: baglog.BagData
    events: list
    segments: list
    metrics: dict  # segment name -> Metrics
    arrays: dict  # segment name -> (t, x, u)
    swaps: list  # per swap: dict t, to, jump, normal, gap
    timing: dict  # per controller: dict of numbers
    seg_timing: dict  # segment name -> dict (latency p50/p99, late ticks)
    claims: list = field(default_factory=list)  # paper.ComparisonRow
    headless: dict = field(default_factory=dict)  # segment name -> (SimResult, Metrics)
    headless_note: str = ''
    info: dict = field(default_factory=dict)  # node -> last diagnostics values
    claim_runs: dict = field(default_factory=dict)  # run key -> segment name


class ReportError(Exception):
    """A report that cannot be written (bad bag, bad arguments); the message says why."""


# --------------------------------------------------------------------------- analysis

def _max(v):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else math.nan


def swap_jumps(data, events):
    """Per swap: the applied-torque jump near it, the largest step elsewhere, command gap."""
    # A command of the new controller up to the plant's watchdog timeout old may still be the
    # one the plant applies at the swap (older ones the watchdog replaces).
    hold = baglog.command_timeout(data)
    s = data.state
    t, effort = s['stamp'], s['effort']
    du = np.abs(np.diff(effort))
    marks = [e for e in events if e.kind in ('swap', 'reset')]
    near_any = np.zeros(du.shape, dtype=bool)
    for e in marks:
        near_any |= (t[1:] >= e.t + SWAP_WINDOW[0]) & (t[1:] <= e.t + SWAP_WINDOW[1])
    normal = float(du[~near_any].max()) if np.any(~near_any) else math.nan
    out = []
    for e in events:
        if e.kind != 'swap':
            continue
        sel = (t[1:] >= e.t + SWAP_WINDOW[0]) & (t[1:] <= e.t + SWAP_WINDOW[1])
        jump = float(du[sel].max()) if np.any(sel) else math.nan
        gap = own = math.nan
        old = e.what.split()[1] if len(e.what.split()) > 1 else ''
        new = e.to
        if new in data.cmds and old in data.cmds:
            a, b = data.cmds[new], data.cmds[old]
            i, j = np.searchsorted(a['stamp'], e.t) - 1, np.searchsorted(b['stamp'], e.t) - 1
            if i >= 0 and j >= 0:
                # The plant applies the newest command of the new controller it has received,
                # which a loaded machine delivers late: any of those of the last ``hold`` s.
                i0 = min(np.searchsorted(a['stamp'], e.t - hold), i)
                gap = float(np.max(np.abs(a['u'][i0:i + 1] - b['u'][j])))
            # The new controller's own largest command step in the window (from its command
            # before the window on): what the applied torque follows once it is in control.
            k0 = max(np.searchsorted(a['stamp'], e.t + SWAP_WINDOW[0]) - 1, 0)
            k1 = np.searchsorted(a['stamp'], e.t + SWAP_WINDOW[1], side='right')
            steps = np.abs(np.diff(a['u'][k0:k1]))
            own = float(steps.max()) if steps.size else 0.0
        out.append({'t': e.t, 'what': e.what, 'jump_nm': jump, 'normal_max_step_nm': normal,
                    'command_gap_nm': gap, 'new_own_step_nm': own})
    return out


def controller_timing(data):
    """Per controller and the plant: counts, solve time, periods, latency, misses (s)."""
    misses = baglog.deadline_misses(data)
    periods = baglog.periods(data)
    out = {}
    plant_p = periods['plant']
    out['plant'] = {
        'messages': int(data.state['stamp'].size),
        'period_p50': percentile(plant_p, 50, finite_only=True),
        'period_p99': percentile(plant_p, 99, finite_only=True),
        'period_max': _max(plant_p), 'late': baglog.late_ticks(plant_p),
        'misses_bag': misses.get(topics.PLANT_NODE, (None, None))[0],
        'misses_total': misses.get(topics.PLANT_NODE, (None, None))[1],
    }
    for c in topics.CONTROLLERS:
        cmd = data.cmds[c]
        st = data.status[c]
        if cmd['stamp'].size == 0 and not st['status']:
            continue
        _, by_stamp, arrive = baglog.latency(data, c)
        per = periods.get(c, np.zeros(0))
        statuses = {}
        for s in st['status']:
            statuses[s] = statuses.get(s, 0) + 1
        node = kinds.node_of(c)
        out[c] = {
            'messages': int(cmd['stamp'].size),
            'solve_p50': percentile(st['solve_time'], 50, finite_only=True),
            'solve_p99': percentile(st['solve_time'], 99, finite_only=True),
            'solve_max': _max(st['solve_time']),
            'period_p50': percentile(per, 50, finite_only=True),
            'period_p99': percentile(per, 99, finite_only=True),
            'period_max': _max(per),
            'late': baglog.late_ticks(per),
            'lat_p50': percentile(by_stamp, 50, finite_only=True),
            'lat_p99': percentile(by_stamp, 99, finite_only=True),
            'lat_max': _max(by_stamp),
            'arr_p50': percentile(arrive, 50, finite_only=True),
            'arr_p99': percentile(arrive, 99, finite_only=True),
            'statuses': statuses,
            'misses_bag': misses.get(node, (None, None))[0],
            'misses_total': misses.get(node, (None, None))[1],
        }
    return out


def _segment_timing(data, seg):
    c = seg.controller
    if c not in data.cmds:
        return {}
    stamp, by_stamp, _ = baglog.latency(data, c)
    sel = (stamp >= seg.start) & (stamp < seg.stop)
    cmd = data.cmds[c]
    csel = (cmd['stamp'] >= seg.start) & (cmd['stamp'] < seg.stop)
    per = np.diff(cmd['log'][csel])
    st = data.status[c]
    ssel = (st['stamp'] >= seg.start) & (st['stamp'] < seg.stop)
    bad = sum(1 for s, k in zip(st['status'], ssel) if k and s not in OK_STATUSES)
    return {'lat_p50': percentile(by_stamp[sel], 50, finite_only=True),
            'lat_p99': percentile(by_stamp[sel], 99, finite_only=True),
            'late': baglog.late_ticks(per), 'commands': int(np.count_nonzero(csel)),
            'solve_p99': percentile(st['solve_time'][ssel], 99, finite_only=True), 'not_ok': bad}


def analyse_bag(path, events=None, allow_truncated=False, headless=True):
    """Read one bag and compute everything the report shows (BagLogError for a bad bag)."""
    data = baglog.load_bag(path, allow_truncated=allow_truncated)
    evs = baglog.find_events(data, events)
    segs = baglog.segments(data)
    metrics, arrays, seg_timing = {}, {}, {}
    for seg in segs:
        t, x, u = baglog.segment_arrays(data, seg)
        if t.size < MIN_SEGMENT_SAMPLES or not np.all(np.isfinite(x)):
            continue
        metrics[seg.name] = compute_metrics(t, x, u)
        arrays[seg.name] = (t, x, u)
        seg_timing[seg.name] = _segment_timing(data, seg)
    an = BagAnalysis(data=data, events=evs, segments=segs, metrics=metrics, arrays=arrays,
                     swaps=swap_jumps(data, evs), timing=controller_timing(data),
                     seg_timing=seg_timing, info=baglog.node_info(data))
    runs = {}
    for seg in transient_segments(an):
        if seg.controller in topics.CONTROLLERS and seg.controller not in runs:
            runs[seg.controller] = metrics[seg.name]
            an.claim_runs[seg.controller] = seg.name
    alt = None
    if headless:
        alt = _headless(an)
    an.claims = compare(runs, alt)
    return an


def transient_segments(an):
    """Segments that start with a reset (the paper's transient), in time order."""
    return [s for s in an.segments if s.after_reset and s.name in an.metrics]


# --------------------------------------------------------------------------- headless

_MODEL_KEYS = ('omega0_sq', 'mu', 'k2', 'k3', 'b', 'b_load', 'u_max')


def plant_from_info(info):
    """(PlantParams, note) from the plant's diagnostics 'model' line; (None, why) if absent."""
    from belt_core.params import PlantParams
    model = info.get(topics.PLANT_NODE, {}).get('model', '')
    if not model:
        return None, 'no plant model in /diagnostics'
    kv = dict(re.findall(r'(\w+)=([^\s]+)', model))
    try:
        vals = {k: float(kv[k]) for k in _MODEL_KEYS}
        damping = kv['damping']
    except (KeyError, ValueError):
        return None, f'cannot parse the plant model {model!r}'
    try:
        return PlantParams(damping=damping, **vals), model
    except ValueError as exc:
        return None, f'plant model {model!r}: {exc}'


def _ctrl_ts(data, c):
    stamps = data.cmds[c]['stamp']
    if stamps.size < 3:
        return None
    ts = float(np.median(np.diff(np.unique(stamps))))
    return round(ts * 1e3) / 1e3 if ts >= 1e-3 else None


def _headless(an):
    """Headless twins of the transients (same start, presets, Ts); and 10 s paper runs."""
    from belt_core.controllers import make_controller
    from belt_core.scenario import Scenario
    from belt_core.simulate import simulate
    plant, note = plant_from_info(an.info)
    if plant is None:
        an.headless_note = f'headless comparison skipped: {note}'
        return None
    notes = [f'plant from /diagnostics: {note}']
    twins = {}
    for seg in transient_segments(an):
        c = seg.controller
        if c not in topics.CONTROLLERS:
            continue
        node = kinds.node_of(c)
        preset = an.info.get(node, {}).get('preset', 'paper')
        ts = _ctrl_ts(an.data, c)
        t, x, _u = an.arrays[seg.name]
        dur = math.floor(t[-1] * 1e3) / 1e3
        if ts is None or dur < 10 * ts:
            continue
        try:
            sc = Scenario(plant=plant, x0=(float(x[0, 0]), float(x[0, 1])), duration=dur,
                          name=f'twin_{c}')
            ctrl = make_controller(c, preset, plant, ts=ts)
            res = simulate(sc, ctrl)
        except (ValueError, ImportError) as exc:
            notes.append(f'{seg.name}: no headless twin ({exc})')
            continue
        from belt_analysis.metrics import metrics_of
        twins[seg.name] = (res, metrics_of(res), preset, ts)
    an.headless = twins
    # the same presets over the paper's full 10 s scenario and its mu sweep (claims' alt)
    from belt_analysis.metrics import metrics_of
    from belt_analysis.paper import SWEEP_KEYS
    from belt_core.scenario import PAPER_X0
    alt = {}
    base = Scenario(plant=plant, x0=PAPER_X0, duration=10.0, name='paper_like')
    for c in topics.CONTROLLERS:
        node = kinds.node_of(c)
        if node not in an.info and not an.data.cmds[c]['stamp'].size:
            continue
        preset = an.info.get(node, {}).get('preset', 'paper')
        ts = _ctrl_ts(an.data, c) or 0.01
        try:
            alt[c] = metrics_of(simulate(base, make_controller(c, preset, plant, ts=ts)))
            if c == 'mpc':
                for mu, key in SWEEP_KEYS.items():
                    sc = base.with_plant(mu=mu)
                    ctrl = make_controller(c, preset, sc.plant, ts=ts)
                    alt[key] = metrics_of(simulate(sc, ctrl))
        except (ValueError, ImportError) as exc:
            notes.append(f'headless {c}: {exc}')
        notes.append(f'headless {c}: preset {preset}, Ts {ts * 1e3:g} ms')
    an.headless_note = '; '.join(notes)
    return alt or None


# --------------------------------------------------------------------------- writing

def _f(v, fmt='.3g', none='-'):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return none
    return format(v, fmt)


def _ms(v):
    return _f(None if v is None else v * 1e3, '.3g')


def _rel(data, t):
    return t - data.t0


def _plots(an, out_dir, prefix):
    """Write the bag's PNGs; returns [(caption, file name)]."""
    data = an.data
    s = data.state
    figs = []
    # timeline
    runs = [plots.Run('state / applied torque', s['stamp'] - data.t0,
                      np.column_stack((s['alpha'], s['alpha_dot'])), s['effort'], color='k')]
    for c, cmd in data.cmds.items():
        if cmd['stamp'].size:
            r = plots.Run(f'{c} command', cmd['stamp'] - data.t0,
                          np.full((cmd['u'].size, 2), np.nan), cmd['u'],
                          color=plots.COLORS.get(c), style='-')
            runs.append(r)
    evs = []
    for e in an.events:
        label = e.what if e.kind != 'fault' else e.what.split(' (')[0]
        evs.append((_rel(data, e.t), e.kind, label))
    spans = [(_rel(data, sg.start), _rel(data, sg.stop), plots.COLORS.get(sg.controller, 'gray'),
              sg.controller) for sg in an.segments]
    for e in an.events:
        if e.kind == 'fault' and e.t_end is not None:
            spans.append((_rel(data, e.t), _rel(data, e.t_end), 'red', 'fault'))
    name = f'{prefix}timeline.png'
    plots.plot_stack(runs, os.path.join(out_dir, name),
                     f'{os.path.basename(data.path)}: whole run (t = 0 at the first state)',
                     events=evs, spans=spans, xlabel='time since the first state [s]')
    figs.append(('Whole run: alpha, alpha_dot and the applied torque (black) with both '
                 "controllers' commands; background = active controller (red = fault span); "
                 'lines: swaps (purple), resets (dashed), faults (red dotted)', name))
    # transients (paper Figs. 5-7)
    trans = transient_segments(an)
    if trans:
        truns = []
        for i, seg in enumerate(trans):
            t, x, u = an.arrays[seg.name]
            truns.append(plots.Run(f'{seg.controller} (bag, {seg.name.split(":")[0]})', t, x, u,
                                   color=plots.COLORS.get(seg.controller)))
            if seg.name in an.headless:
                res, _m, preset, ts = an.headless[seg.name]
                truns.append(plots.Run(f'{seg.controller} headless twin ({preset}, '
                                       f'{ts * 1e3:g} ms)', res.t, res.x, res.u,
                                       color=plots.COLORS.get(seg.controller), style='--'))
        for signal, fig_no, what in (('alpha', 5, 'angle'), ('alpha_dot', 6, 'velocity'),
                                     ('u', 7, 'torque')):
            name = f'{prefix}transient_{signal}.png'
            plots.plot_signal(truns, signal, os.path.join(out_dir, name),
                              f'{what} after each reset (paper Fig. {fig_no} style)',
                              xlabel='time since reset [s]')
            figs.append((f'Transient {what} after each reset, per controller (paper Fig. '
                         f'{fig_no}); dashed: the headless simulator from the same state', name))
    # histograms
    solve = {c: data.status[c]['solve_time'] for c in topics.CONTROLLERS
             if data.status[c]['status']}
    name = f'{prefix}solve_time_hist.png'
    plots.plot_hist(solve, os.path.join(out_dir, name), 'controller solve time (status topic)',
                    'solve time [ms]', scale=1e3, log_x=True)
    figs.append(('Solve time per control step (from /belt/<c>/status, solve_time_s)', name))
    per = baglog.periods(data)
    name = f'{prefix}loop_period_hist.png'
    plots.plot_hist({('plant (joint_state)' if k == 'plant' else f'{k} command'): v
                     for k, v in per.items()}, os.path.join(out_dir, name),
                    'loop period (arrival times at the recorder)', 'period [ms]', scale=1e3,
                    log_x=True)
    figs.append(('Loop period: intervals between arrivals at the recorder of the state '
                 "(plant loop) and of each controller's commands", name))
    lat = {}
    for c in topics.CONTROLLERS:
        _, by_stamp, arrive = baglog.latency(data, c)
        if by_stamp.size:
            lat[c] = by_stamp if data.wall_clock else arrive
    name = f'{prefix}latency_hist.png'
    what = ('state stamp -> command at the recorder' if data.wall_clock
            else 'state arrival -> command arrival (recorder clock; sim-time stamps)')
    plots.plot_hist(lat, os.path.join(out_dir, name), f'latency: {what}', 'latency [ms]',
                    scale=1e3, log_x=True)
    figs.append((f'Latency {what}', name))
    return figs


def _bag_section(an, index, out_dir, prefix):
    data = an.data
    lines = [f'## Bag {index}: `{data.path}`', '']
    dur = data.t_end - data.t0
    lines += [f'- files: {", ".join(os.path.basename(f) for f in data.files)}',
              f'- state samples: {data.state["stamp"].size} over {dur:.3f} s; clock: '
              f'{"wall time" if data.wall_clock else "sim time (/clock)"}',
              f'- active controller at the start: {getattr(data, "initial_controller", "?")}']
    plant = an.info.get(topics.PLANT_NODE, {})
    if plant.get('model'):
        lines.append(f'- plant (from /diagnostics): `{plant["model"]}`')
    for c, node in ((c, kinds.node_of(c)) for c in topics.CONTROLLERS):
        if an.info.get(node, {}).get('preset'):
            lines.append(f'- {c}: preset `{an.info[node]["preset"]}`')
    for p in data.problems:
        lines.append(f'- **problem**: {p}')
    lines += ['', '### Topics', '', '| topic | type | messages |', '|---|---|---:|']
    lines += [f'| `{n}` | {data.topic_types[n]} | {data.topic_counts[n]} |'
              for n in sorted(data.topic_types)]
    lines += ['', '### Events', '']
    if an.events:
        lines += ['| t [s] | kind | what | until [s] | source |', '|---:|---|---|---:|---|']
        for e in an.events:
            until = '' if e.t_end is None else f'{e.t_end - data.t0:.3f}'
            lines.append(f'| {e.t - data.t0:.3f} | {e.kind} | {e.what} | {until} | '
                         f'{e.source} |')
    else:
        lines.append('No swaps, resets or faults in this bag.')
    figs = _plots(an, out_dir, prefix)
    lines += ['', '### Plots', '']
    for caption, name in figs:
        lines += [f'![{caption}]({name})', '', f'*{caption}.*', '']
    lines += ['### Metrics per segment', '',
              'Each segment runs from one swap/reset to the next; times are from its start. '
              'Settling = the first sample after which the signal stays in the band (2 % of '
              '|x(0)| or of max|u|; or 0.01 abs) up to the segment end; "never" if it does '
              'not settle before the segment ends. Torque: the applied torque (JointState '
              'effort).', '']
    if an.metrics:
        names = {}
        for seg in an.segments:
            if seg.name in an.metrics:
                names[seg.name] = an.metrics[seg.name]
        for name, (_r, m, _p, _ts) in an.headless.items():
            names[f'{name} headless'] = m
        lines.append(format_table(names))
        lines += ['', '| segment | controller | duration [s] | commands | latency p50 / p99 '
                  '[ms] | late ticks | solve p99 [ms] | not-ok steps |',
                  '|---|---|---:|---:|---:|---:|---:|---:|']
        for seg in an.segments:
            if seg.name not in an.metrics:
                continue
            st = an.seg_timing.get(seg.name, {})
            lines.append(f'| {seg.name} | {seg.controller} | {seg.stop - seg.start:.3f} | '
                         f'{st.get("commands", "-")} | {_ms(st.get("lat_p50"))} / '
                         f'{_ms(st.get("lat_p99"))} | {st.get("late", "-")} | '
                         f'{_ms(st.get("solve_p99"))} | {st.get("not_ok", "-")} |')
        for name, (res, _m, preset, ts) in an.headless.items():
            t, x, _u = an.arrays[name]
            sel = t <= res.t[-1]
            da = np.abs(x[sel, 0] - np.interp(t[sel], res.t, res.x[:, 0]))
            dv = np.abs(x[sel, 1] - np.interp(t[sel], res.t, res.x[:, 1]))
            lines.append(f'\nROS run vs headless twin, segment {name} ({preset}, Ts '
                         f'{ts * 1e3:g} ms, same initial state): max |delta alpha| = '
                         f'{float(da.max()):.3g} rad, max |delta alpha_dot| = '
                         f'{float(dv.max()):.3g} rad/s.')
    else:
        lines.append('No segment long enough for metrics.')
    lines += ['', '### Timing per node', '',
              'Periods: between arrivals at the recorder. Late ticks: periods > 1.5 x the '
              "median. Deadline misses: the nodes' own count (/diagnostics "
              '`deadline_misses_total`; within the bag / since the node started). Latency: '
              'state stamp -> command arrival at the recorder (wall-clock stamps only); '
              'arrival: state arrival -> command arrival, both at the recorder.', '',
              '| node | messages | period p50 / p99 / max [ms] | late ticks | deadline misses '
              '(bag / total) | solve p50 / p99 / max [ms] | latency p50 / p99 / max [ms] | '
              'arrival p50 / p99 [ms] | statuses |',
              '|---|---:|---:|---:|---:|---:|---:|---:|---|']
    for node, tm in an.timing.items():
        misses = f'{_f(tm.get("misses_bag"), "d")} / {_f(tm.get("misses_total"), "d")}'
        row = (f'| {node} | {tm["messages"]} | {_ms(tm["period_p50"])} / '
               f'{_ms(tm["period_p99"])} / {_ms(tm["period_max"])} | {tm["late"]} | {misses} |')
        if node == 'plant':
            row += ' - | - | - | - |'
        else:
            sts = ', '.join(f'{k} {v}' for k, v in sorted(tm['statuses'].items())) or '-'
            row += (f' {_ms(tm["solve_p50"])} / {_ms(tm["solve_p99"])} / '
                    f'{_ms(tm["solve_max"])} | {_ms(tm["lat_p50"])} / {_ms(tm["lat_p99"])} / '
                    f'{_ms(tm["lat_max"])} | {_ms(tm["arr_p50"])} / {_ms(tm["arr_p99"])} | '
                    f'{sts} |')
        lines.append(row)
    if an.swaps:
        lines += ['', '### Swaps', '',
                  f'Applied-torque jump: the largest tick-to-tick change of the applied torque '
                  f'within [{SWAP_WINDOW[0] * 1e3:+.0f}, {SWAP_WINDOW[1] * 1e3:+.0f}] ms of the '
                  'swap; next to the largest such change away from swaps and resets (what the '
                  'controllers do by themselves), the gap between the two commands at the '
                  "swap (what a naive switch would apply as a step; the new controller's "
                  "commands up to the plant's command_timeout old count, as the plant may "
                  'still hold one of them) and the largest step of the '
                  "new controller's own commands in the same window (what the applied torque "
                  'follows once it is in control).', '',
                  '| t [s] | swap | torque jump [N*m] | largest step elsewhere [N*m] | '
                  "command gap [N*m] | new controller's own step [N*m] |",
                  '|---:|---|---:|---:|---:|---:|']
        lines += [f'| {j["t"] - data.t0:.3f} | {j["what"]} | {_f(j["jump_nm"], ".4f")} | '
                  f'{_f(j["normal_max_step_nm"], ".4f")} | {_f(j["command_gap_nm"], ".4f")} | '
                  f'{_f(j.get("new_own_step_nm", math.nan), ".4f")} |'
                  for j in an.swaps]
    lines += ['', "### Against the paper's claims", '']
    if an.claim_runs:
        used = ', '.join(f'{k}: segment {v}' for k, v in an.claim_runs.items())
        lines += [f'Measured on the first transient after a reset per controller ({used}). '
                  "The paper's runs last 10 s; a bag segment ends at the next event, so a "
                  'time beyond its end reads "never". '
                  + ('The second column of ours is the headless simulator with the same '
                     'presets and Ts over the full 10 s paper scenario (and the mu sweep). '
                     if an.headless_note and 'skipped' not in an.headless_note else ''), '']
    else:
        lines += ['No transient after a reset in this bag, so no column of ours comes from '
                  'the bag.', '']
    if an.headless_note:
        lines += [f'Headless: {an.headless_note}.', '']
    lines.append(format_comparison(an.claims, alt_label='headless, same presets, 10 s',
                                   ours_label='this bag'))
    counts = {v: sum(1 for r in an.claims if r.verdict == v) for v in ('yes', 'partly', 'no',
                                                                       'n/a')}
    lines += ['', f'Bag: {counts["yes"]} yes, {counts["partly"]} partly, {counts["no"]} no, '
              f'{counts["n/a"]} not measurable from this bag, of {len(an.claims)} claims.', '']
    return lines, figs


ASSUMPTIONS = """## Assumptions and definitions

- The paper states no omega0, k2, k3, Ts or SMC design (docs/model.md 9.22); ours are
  assumptions, so an exact match is not expected. The paper-faithful presets are not tuned to
  hit the claims.
- The abstract's "2 s / 1 s faster" contradicts Sec. IV's own numbers (4.9 s / 2.5 s,
  model.md 9.23); both are in the table. The SMC "peak 1.5 rad at 0.90 s" is read as
  |min alpha| and is an uncertain target (model.md 9.24).
- Verdicts (belt_analysis.paper): a value within max(tolerance, 20 %) is "yes", within 2.5x that
  "partly"; an upper bound on a time is "yes" up to 1.1x, "partly" up to 2x; "never settles" is
  always "no".
- Bag times are the plant's stamps; segment metrics start at the segment's first sample.
"""


def _md_to_html(text, out_dir):
    """Minimal Markdown -> HTML (headings, tables, lists, images embedded as base64)."""
    out = []
    lines = text.split('\n')
    i = 0

    def inline(s):
        s = html.escape(s, quote=False)
        s = re.sub(r'`([^`]+)`', r'<code>\1</code>', s)
        s = re.sub(r'\*\*([^*]+)\*\*', r'<b>\1</b>', s)
        s = re.sub(r'(?<![\w*])\*([^*]+)\*(?![\w*])', r'<i>\1</i>', s)
        return s
    while i < len(lines):
        line = lines[i]
        m = re.match(r'^(#{1,4}) (.*)', line)
        img = re.match(r'^!\[([^\]]*)\]\(([^)]+)\)$', line)
        if m:
            n = len(m.group(1))
            out.append(f'<h{n}>{inline(m.group(2))}</h{n}>')
        elif img:
            with open(os.path.join(out_dir, img.group(2)), 'rb') as f:
                b64 = base64.b64encode(f.read()).decode('ascii')
            out.append(f'<p><img alt="{html.escape(img.group(1))}" '
                       f'src="data:image/png;base64,{b64}" style="max-width:100%"></p>')
        elif line.startswith('|'):
            rows = []
            while i < len(lines) and lines[i].startswith('|'):
                cells = re.split(r'(?<!\\)\|', lines[i].strip()[1:-1])
                rows.append([c.strip().replace('\\|', '|') for c in cells])
                i += 1
            out.append('<table border="1" cellspacing="0" cellpadding="3">')
            for k, r in enumerate(rows):
                if k == 1 and all(re.fullmatch(r':?-+:?', c) for c in r):
                    continue
                tag = 'th' if k == 0 else 'td'
                out.append('<tr>' + ''.join(f'<{tag}>{inline(c)}</{tag}>' for c in r)
                           + '</tr>')
            out.append('</table>')
            continue
        elif line.startswith('- '):
            out.append('<ul>')
            while i < len(lines) and (lines[i].startswith('- ') or lines[i].startswith('  ')):
                item = lines[i][2:]
                i += 1
                while i < len(lines) and lines[i].startswith('  ') and lines[i].strip():
                    item += ' ' + lines[i].strip()
                    i += 1
                out.append(f'<li>{inline(item)}</li>')
            out.append('</ul>')
            continue
        elif line.strip():
            out.append(f'<p>{inline(line)}</p>')
        i += 1
    body = '\n'.join(out)
    return ('<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>beltdrive report'
            '</title><style>body{font-family:sans-serif;max-width:1100px;margin:auto}'
            'td,th{font-size:12px}</style></head><body>\n' + body + '\n</body></html>\n')


def _summary(analyses, path):
    lines = [f'belt_report: {len(analyses)} bag(s) -> {path}']
    for an in analyses:
        d = an.data
        ev = {}
        for e in an.events:
            ev[e.kind] = ev.get(e.kind, 0) + 1
        evtext = ', '.join(f'{v} {k}(s)' for k, v in ev.items()) or 'no events'
        lines.append(f'  {os.path.basename(d.path)}: {d.state["stamp"].size} states over '
                     f'{d.t_end - d.t0:.2f} s; {evtext}')
        for seg in transient_segments(an):
            m = an.metrics[seg.name]
            settle = 'never' if m.settle_alpha_rel is None else f'{m.settle_alpha_rel:.2f} s'
            lines.append(f'    {seg.name}: settle alpha 2 % {settle}'
                         f', peak |u| {m.peak_abs_u:.2f} N*m, IAE {m.iae:.3f}')
        for j in an.swaps:
            lines.append(f'    {j["what"]} at {j["t"] - d.t0:.2f} s: torque jump '
                         f'{_f(j["jump_nm"], ".4f")} N*m (largest step elsewhere '
                         f'{_f(j["normal_max_step_nm"], ".4f")})')
        for node, tm in an.timing.items():
            if node == 'plant':
                continue
            lines.append(f'    {node}: {tm["messages"]} commands, latency p50 '
                         f'{_ms(tm["lat_p50"])} ms p99 {_ms(tm["lat_p99"])} ms, solve p99 '
                         f'{_ms(tm["solve_p99"])} ms, deadline misses '
                         f'{_f(tm.get("misses_bag"), "d")}')
        c = {v: sum(1 for r in an.claims if r.verdict == v) for v in ('yes', 'partly', 'no')}
        lines.append(f'    paper claims from the bag: {c["yes"]} yes, {c["partly"]} partly, '
                     f'{c["no"]} no')
    return '\n'.join(lines)


def write_report(bags, out_dir, events=None, fmt='md', allow_truncated=False, headless=True):
    """Analyse ``bags`` and write the report into ``out_dir``; return the report's path.

    ``events``: optional ``[(wall time s, 'reset' | 'swap-><controller>')]`` (what belt_demo
    logs), applied to every bag, or ``{bag path: [...]}``. ``fmt``: 'md' (report.md + PNGs) or
    'html' (report.html with the images embedded; report.md and the PNGs are written too).
    Also writes summary.txt (a few lines, what belt_report prints) and summary.json.
    Raises :class:`baglog.BagLogError` for a bad bag, before anything is written.
    """
    if isinstance(bags, (str, os.PathLike)):
        bags = [bags]
    if not bags:
        raise ReportError('no bag given')
    if fmt not in ('md', 'html'):
        raise ReportError(f'format {fmt!r}: use md or html')
    analyses = []
    for b in bags:
        ev = events.get(str(b)) if isinstance(events, dict) else events
        analyses.append(analyse_bag(b, ev, allow_truncated=allow_truncated, headless=headless))
    os.makedirs(out_dir, exist_ok=True)
    lines = ['# beltdrive run report', '',
             f'{len(analyses)} bag(s), written by `belt_report` (docs/reports.md explains '
             'every plot and table).', '']
    all_figs = []
    for i, an in enumerate(analyses, 1):
        prefix = f'bag{i}_' if len(analyses) > 1 else ''
        sec, figs = _bag_section(an, i, out_dir, prefix)
        lines += sec
        all_figs += figs
    lines += [ASSUMPTIONS]
    md = '\n'.join(lines)
    md_path = os.path.join(out_dir, REPORT_MD)
    with open(md_path, 'w', encoding='utf-8') as f:
        f.write(md)
    path = md_path
    if fmt == 'html':
        path = os.path.join(out_dir, REPORT_HTML)
        with open(path, 'w', encoding='utf-8') as f:
            f.write(_md_to_html(md, out_dir))
    summary = _summary(analyses, path)
    with open(os.path.join(out_dir, SUMMARY_TXT), 'w', encoding='utf-8') as f:
        f.write(summary + '\n')
    with open(os.path.join(out_dir, SUMMARY_JSON), 'w', encoding='utf-8') as f:
        json.dump(_summary_json(analyses, path, all_figs), f, indent=1, default=_json_default)
    return path


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)


def _summary_json(analyses, path, figs):
    out = {'report': path, 'figures': [f for _, f in figs], 'bags': []}
    for an in analyses:
        out['bags'].append({
            'bag': an.data.path,
            'events': [{'t': e.t - an.data.t0, 'kind': e.kind, 'what': e.what,
                        'source': e.source} for e in an.events],
            'segments': {n: m.as_dict() for n, m in an.metrics.items()},
            'swaps': an.swaps, 'timing': an.timing,
            'claims': [{'key': r.claim.key, 'paper': r.claim.value, 'ours': r.ours,
                        'verdict': r.verdict, 'headless': r.ours_alt} for r in an.claims],
        })
    return out


def summary_of(out_dir):
    """The summary lines a report in ``out_dir`` ended with (for belt_demo to print)."""
    with open(os.path.join(out_dir, SUMMARY_TXT), encoding='utf-8') as f:
        return f.read().rstrip('\n')


# --------------------------------------------------------------------------- paper figures

def paper_figures(out_dir, presets=('paper', 'recommended'), smc_presets=('paper', 'tuned'),
                  damping='physical', duration=10.0):
    """The paper's Figs. 5-10 from the headless simulator as PNGs; returns the file names.

    Figs. 5-7 (mu = 1): SMC and MPC per preset pair (paper/paper and tuned/recommended).
    Figs. 8-10: the MPC per preset over mu = 0.5, 2.5, 6.
    """
    from belt_core.controllers import make_controller
    from belt_core.scenario import mu_sweep
    from belt_core.scenario import paper_scenario
    from belt_core.simulate import simulate
    os.makedirs(out_dir, exist_ok=True)
    sc = paper_scenario(damping=damping, duration=duration)
    written = []
    sims = {}

    def run(scn, kind, preset):
        key = (scn.name, kind, preset)
        if key not in sims:
            sims[key] = simulate(scn, make_controller(kind, preset, scn.plant))
        return sims[key]
    pairs = list(zip(smc_presets, presets))
    for smc_p, mpc_p in pairs:
        rs = []
        for kind, preset in (('smc', smc_p), ('mpc', mpc_p)):
            r = run(sc, kind, preset)
            rs.append(plots.Run(f'{kind.upper()} ({preset}, Ts {r.ctrl_ts * 1e3:g} ms)', r.t,
                                r.x, r.u, color=plots.COLORS[kind]))
        tag = 'paper' if (smc_p, mpc_p) == ('paper', 'paper') else f'{smc_p}_{mpc_p}'
        for signal, n, what in (('alpha', 5, 'angle'), ('alpha_dot', 6, 'velocity'),
                                ('u', 7, 'torque')):
            name = f'fig{n}_{what}_{tag}.png'
            plots.plot_signal(rs, signal, os.path.join(out_dir, name),
                              f'Fig. {n}: {what}, SMC vs MPC, mu = 1 ({damping} damping; '
                              f'presets smc:{smc_p}, mpc:{mpc_p})')
            written.append(name)
    for preset in presets:
        rs = []
        for mu, scm in mu_sweep(sc).items():
            r = run(scm, 'mpc', preset)
            rs.append(plots.Run(f'mu = {mu:g}', r.t, r.x, r.u))
        for signal, n, what in (('alpha', 8, 'angle'), ('alpha_dot', 9, 'velocity'),
                                ('u', 10, 'torque')):
            name = f'fig{n}_{what}_mu_sweep_{preset}.png'
            plots.plot_signal(rs, signal, os.path.join(out_dir, name),
                              f'Fig. {n}: {what}, MPC ({preset}) over mu ({damping} damping)',
                              inset=(1.0, min(6.0, duration)) if duration > 2.0 else None)
            written.append(name)
    return written


# --------------------------------------------------------------------------- CLI

def _read_events(path):
    """Events file: JSON [[t_wall, what], ...] or lines 't_wall what'."""
    with open(path, encoding='utf-8') as f:
        text = f.read()
    try:
        doc = json.loads(text)
        return [(float(t), str(w)) for t, w in doc]
    except ValueError:
        pass
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith('#'):
            continue
        parts = line.split()
        try:
            out.append((float(parts[0]), parts[1]))
        except (IndexError, ValueError):
            raise ReportError(f'{path}:{n}: expected "t_wall what", got {line!r}') from None
    return out


def build_parser():
    """The argument parser of belt_report."""
    ap = argparse.ArgumentParser(prog='belt_report', description=__doc__.split('\n')[0])
    ap.add_argument('bags', nargs='*', help='bag directories or .mcap files')
    ap.add_argument('--out', default='out/report', help='output directory (default: '
                    '%(default)s)')
    ap.add_argument('--format', choices=('md', 'html'), default='md',
                    help='md: report.md + PNGs; html: also report.html with embedded images')
    ap.add_argument('--events', default=None,
                    help='optional events file (JSON [[t_wall, "reset"|"swap->smc"], ...])')
    ap.add_argument('--no-headless', action='store_true',
                    help='skip the headless-simulator twins and 10 s runs')
    ap.add_argument('--allow-truncated', action='store_true',
                    help='report the readable part of a bag without summary (writer killed)')
    ap.add_argument('--paper-figures', metavar='DIR', default=None,
                    help="write the paper's Figs. 5-10 from the headless simulator to DIR")
    ap.add_argument('--presets', default='paper,recommended',
                    help='MPC presets of --paper-figures (default: %(default)s)')
    ap.add_argument('--smc-presets', default='paper,tuned',
                    help='SMC presets of --paper-figures, paired with --presets')
    ap.add_argument('--damping', choices=('physical', 'as_printed'), default='physical',
                    help='damping convention of --paper-figures')
    return ap


def main(argv=None):
    """Entry point of the belt_report console script."""
    args = build_parser().parse_args(argv)
    if args.paper_figures is None and not args.bags:
        print('belt_report: error: give at least one BAG or --paper-figures DIR',
              file=sys.stderr)
        return 2
    try:
        if args.paper_figures is not None:
            presets = tuple(p for p in args.presets.split(',') if p)
            smc = tuple(p for p in args.smc_presets.split(',') if p)
            if len(smc) != len(presets):
                raise ReportError('--smc-presets needs as many entries as --presets')
            names = paper_figures(args.paper_figures, presets, smc, args.damping)
            print(f'belt_report: wrote {len(names)} figures to {args.paper_figures}')
            for n in names:
                print(f'  {n}')
        if args.bags:
            events = _read_events(args.events) if args.events else None
            path = write_report(args.bags, args.out, events=events, fmt=args.format,
                                allow_truncated=args.allow_truncated,
                                headless=not args.no_headless)
            print(summary_of(args.out))
            print(f'report: {path}')
    except baglog.BagLogError as exc:
        print(f'belt_report: error: {exc}', file=sys.stderr)
        return 2
    except (ReportError, OSError, ValueError) as exc:
        print(f'belt_report: error: {exc}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
