"""PNG plots of runs, bags and sweeps (matplotlib, Agg canvas, no pyplot global state).

Every function takes plain arrays and writes one PNG, returning its path; nothing is shown.
``Run`` is one curve set: a label, time (s), state (K, 2) and torque (K,) arrays.
"""

from dataclasses import dataclass
import math
import struct
from typing import Optional

from belt_core import kinds
from belt_core.stats import percentile
import numpy as np

SIGNALS = {
    'alpha': ('torsion angle alpha [rad]', 0),
    'alpha_dot': ('angular velocity alpha_dot [rad/s]', 1),
    'u': ('torque u [N*m]', None),
}
# One colour per command source, in the registry's order (mpc blue, smc orange, excite green).
_PALETTE = ('tab:blue', 'tab:orange', 'tab:green', 'tab:brown', 'tab:pink', 'tab:olive')
COLORS = {k: _PALETTE[i % len(_PALETTE)] for i, k in enumerate(kinds.ALL)}
COLORS.update({'none': 'tab:gray', '?': 'tab:gray'})
EVENT_STYLE = {'swap': ('tab:purple', '-'), 'reset': ('black', '--'), 'fault': ('tab:red', ':')}
DPI = 100
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


@dataclass
class Run:
    """One set of curves: alpha, alpha_dot (columns of x) and u against t."""

    label: str
    t: np.ndarray  # s
    x: np.ndarray  # (K, 2) [alpha, alpha_dot]
    u: np.ndarray  # N*m
    color: Optional[str] = None
    style: str = '-'
    u_step: bool = True  # u is held between samples (drawn as steps)


def figure(rows=1, width=8.0, height=3.0):
    """A figure of ``rows`` axes stacked (inches: ``width`` by ``height`` per row), drawn off
    screen (Agg); (figure, [axes]). Every figure of the project starts here."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height * rows), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def save(fig, path):
    """Lay out ``fig`` and write it as PNG to ``path``; the path (str)."""
    fig.tight_layout()
    fig.savefig(str(path), format='png', dpi=DPI)
    return str(path)


def _signal(run, signal):
    col = SIGNALS[signal][1]
    return run.u if col is None else run.x[:, col]


def _draw(ax, run, signal):
    y = _signal(run, signal)
    kw = {'label': run.label, 'linestyle': run.style, 'linewidth': 1.3}
    if run.color:
        kw['color'] = run.color
    if signal == 'u' and run.u_step:
        ax.step(run.t, y, where='post', **kw)
    else:
        ax.plot(run.t, y, **kw)


def plot_signal(runs, signal, path, title, xlabel='time [s]', inset=None):
    """One signal of several runs on one axis (the paper's Figs. 5-10 style).

    ``inset``: optional (t0, t1) to add a zoomed panel below (small late-time deviations).
    """
    rows = 2 if inset else 1
    fig, axes = figure(rows, height=3.2 if rows == 1 else 2.6)
    for ax in axes:
        for r in runs:
            _draw(ax, r, signal)
        ax.axhline(0.0, color='0.6', linewidth=0.6)
        ax.set_ylabel(SIGNALS[signal][0])
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc='best', fontsize=8)
    if inset:
        t0, t1 = inset
        ax = axes[1]
        ax.set_xlim(t0, t1)
        vals = [_signal(r, signal)[(r.t >= t0) & (r.t <= t1)] for r in runs]
        vals = np.concatenate([v for v in vals if v.size]) if any(v.size for v in vals) else []
        if len(vals):
            lo, hi = float(np.min(vals)), float(np.max(vals))
            pad = 0.1 * max(hi - lo, 1e-4)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(f'zoom: {t0:g} s to {t1:g} s', fontsize=9)
    axes[-1].set_xlabel(xlabel)
    return save(fig, path)


def plot_stack(runs, path, title, events=(), spans=(), xlabel='time [s]'):
    """alpha, alpha_dot and u of several runs, three stacked axes sharing the time axis.

    ``events``: [(t, kind, label)] drawn as vertical lines (kind in EVENT_STYLE);
    ``spans``: [(t0, t1, color, label)] shaded backgrounds (e.g. the active controller).
    """
    fig, axes = figure(3, width=10.0, height=2.5)
    for ax, signal in zip(axes, ('alpha', 'alpha_dot', 'u')):
        for t0, t1, color, _label in spans:
            ax.axvspan(t0, t1, color=color, alpha=0.08, linewidth=0)
        for r in runs:
            _draw(ax, r, signal)
        for t, kind, label in events:
            color, ls = EVENT_STYLE.get(kind, ('k', '-'))
            ax.axvline(t, color=color, linestyle=ls, linewidth=1.0)
        ax.axhline(0.0, color='0.6', linewidth=0.6)
        ax.set_ylabel(SIGNALS[signal][0], fontsize=8)
        ax.grid(True, alpha=0.3)
    ymax = axes[0].get_ylim()[1]
    for t, kind, label in events:
        axes[0].annotate(label, (t, ymax), xytext=(2, -2), textcoords='offset points',
                         fontsize=7, rotation=90, va='top',
                         color=EVENT_STYLE.get(kind, ('k', '-'))[0])
    from matplotlib.patches import Patch
    handles, labels = axes[2].get_legend_handles_labels()
    seen = set()
    for _t0, _t1, color, label in spans:
        if label not in seen:
            seen.add(label)
            handles.append(Patch(color=color, alpha=0.25))
            labels.append(f'active: {label}')
    for kind, (color, ls) in EVENT_STYLE.items():
        if any(k == kind for _, k, _ in events):
            from matplotlib.lines import Line2D
            handles.append(Line2D([], [], color=color, linestyle=ls))
            labels.append(kind)
    axes[2].legend(handles, labels, loc='best', fontsize=7, ncol=2)
    axes[0].set_title(title)
    axes[-1].set_xlabel(xlabel)
    return save(fig, path)


def plot_hist(series, path, title, xlabel, scale=1.0, log_x=False, bins=50):
    """Histograms of {label: samples} (multiplied by ``scale``) on one axis.

    Empty or all-NaN series are listed in the legend as 'no data'.
    """
    fig, (ax,) = figure(1, height=3.2)
    finite = {k: np.asarray(v, dtype=float) * scale for k, v in series.items()}
    finite = {k: v[np.isfinite(v)] for k, v in finite.items()}
    allv = np.concatenate([v for v in finite.values() if v.size]) if any(
        v.size for v in finite.values()) else np.zeros(0)
    if allv.size:
        lo, hi = float(allv.min()), float(allv.max())
        if log_x:
            lo = max(lo, 1e-6 * max(hi, 1e-12))
            edges = np.geomspace(max(lo, 1e-12), max(hi, lo * 1.01), bins + 1)
            ax.set_xscale('log')
        else:
            edges = np.linspace(lo, hi if hi > lo else lo + 1e-9, bins + 1)
    for label, v in finite.items():
        color = COLORS.get(label.split()[0])
        if v.size:
            p50, p99 = percentile(v, 50), percentile(v, 99)
            ax.hist(np.clip(v, edges[0], edges[-1]), bins=edges, alpha=0.55, color=color,
                    label=f'{label} (n={v.size}, p50 {p50:.3g}, p99 {p99:.3g})')
        else:
            ax.plot([], [], label=f'{label}: no data', color=color)
    ax.set_xlabel(xlabel)
    ax.set_ylabel('count')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return save(fig, path)


def plot_sweep(rows, x_key, y_keys, path, title, group_key=None, labels=None):
    """Metrics against one swept parameter, one panel per metric, one line per group.

    ``rows``: dicts (CSV rows) holding ``x_key``, the ``y_keys`` and optionally ``group_key``;
    None / NaN values (e.g. 'never settles') are drawn as gaps and marked at the top.
    """
    labels = labels or {}
    fig, axes = figure(len(y_keys), width=7.0, height=2.4)
    groups = {}
    for r in rows:
        groups.setdefault(r.get(group_key, '') if group_key else '', []).append(r)
    for ax, y in zip(axes, y_keys):
        for g, rs in groups.items():
            rs = sorted(rs, key=lambda r: _num(r[x_key]))
            xs = np.array([_num(r[x_key]) for r in rs])
            ys = np.array([_num(r.get(y)) for r in rs])
            line = ax.plot(xs, ys, marker='o', label=str(g) if g != '' else None)[0]
            miss = ~np.isfinite(ys)
            if np.any(miss):
                ax.plot(xs[miss], np.full(miss.sum(), np.nanmax(ys) if np.any(~miss) else 0),
                        linestyle='none', marker='x', color=line.get_color())
        ax.set_ylabel(labels.get(y, y), fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title + ('  (x: never / not defined)' if rows else ''))
    if group_key and len(groups) > 1:
        axes[0].legend(fontsize=7, title=labels.get(group_key, group_key), title_fontsize=7)
    axes[-1].set_xlabel(x_key)
    return save(fig, path)


def _num(v):
    if v is None or v == '':
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def png_size(path):
    """(width, height) of a PNG file from its IHDR; ValueError if it is not a PNG."""
    with open(path, 'rb') as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != PNG_MAGIC or head[12:16] != b'IHDR':
        raise ValueError(f'{path}: not a PNG file')
    return struct.unpack('>II', head[16:24])
