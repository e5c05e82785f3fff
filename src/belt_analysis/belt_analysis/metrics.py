"""Closed-loop metrics with the definitions of model.md section 7 ("Metrics to compute").

- Settling time: the first sample t_k after which the signal stays inside its band until the end
  of the run (None when the last sample is outside: "never settles", never the run length).
  Bands: relative (``rel_band`` x |alpha0 - alpha_ref|, x |alpha0'|, x max|u|) and absolute
  (``abs_band`` in rad, rad/s, N*m); defaults 2 % and 0.01.
- First entry: the first sample inside the absolute band (it may leave again), None if never.
- Peaks: peak |e| (e = alpha - alpha_ref), max/min of alpha, alpha_dot and u with their times;
  overshoot = the largest excursion of e past zero on the side opposite e(0), in rad and in %
  of |e(0)| (0 when it never crosses; None when e(0) = 0).
- Integrals (trapezoid on the plant samples): IAE = int|e|, ISE = int e^2, ITAE = int t|e|.
  The torque is held between samples (``u[k]`` acts on [t_k, t_k+1)), so its integrals
  int u^2 and int |u| use the left-rectangle rule, which is exact for that signal.
- Chattering: total variation sum |u[k+1] - u[k]| (N*m) and the number of sign reversals of
  torque increments larger than ``reversal_eps`` (1e-3 N*m: smaller changes are solver noise).
- Constraint violations: samples with |alpha| > alpha_max (pi) or |alpha_dot| > alpha_dot_max
  (5), and the largest excess.
- Controller steps: soft steps (slack > ``slack_tol``), fallback steps (source not the primary
  law/QP), invalid-state steps.
"""

from dataclasses import asdict
from dataclasses import dataclass
from dataclasses import fields
import math
from typing import Optional

import numpy as np
from scipy.integrate import trapezoid

from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT

_PRIMARY_SOURCES = ('law', 'qp')
_DU_EPS = 1e-3  # N*m, torque changes below this (QP solver noise at eps ~1e-5) are ignored


def settling_time(t, y, band):
    """First t_k after which |y| <= band up to the end; None if the last sample is outside."""
    t = np.asarray(t, dtype=float)
    y = np.abs(np.asarray(y, dtype=float))
    outside = np.flatnonzero(~(y <= band))  # NaN counts as outside
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    if last == y.size - 1:
        return None
    return float(t[last + 1])


def first_entry(t, y, band):
    """First t_k with |y| <= band (it may leave again); None if never."""
    inside = np.flatnonzero(np.abs(np.asarray(y, dtype=float)) <= band)
    return None if inside.size == 0 else float(np.asarray(t, dtype=float)[inside[0]])


def overshoot(e):
    """Largest excursion of e past zero opposite to e[0] (>= 0); None when e[0] == 0."""
    e = np.asarray(e, dtype=float)
    if e[0] == 0.0:
        return None
    opposite = -np.sign(e[0]) * e
    return float(max(0.0, np.max(opposite)))


def total_variation(u):
    """Sum of |u[k+1] - u[k]|."""
    u = np.asarray(u, dtype=float)
    return float(np.sum(np.abs(np.diff(u)))) if u.size > 1 else 0.0


def direction_reversals(u, eps=_DU_EPS):
    """Number of sign changes between successive non-negligible increments of u."""
    du = np.diff(np.asarray(u, dtype=float))
    du = du[np.abs(du) > eps]
    if du.size < 2:
        return 0
    return int(np.count_nonzero(np.sign(du[1:]) != np.sign(du[:-1])))


@dataclass
class Metrics:
    """All metrics of one run (times in s, angles in rad, rates in rad/s, torques in N*m)."""

    # settling (None: never settles within the run)
    settle_alpha_rel: Optional[float]
    settle_alpha_abs: Optional[float]
    settle_alpha_dot_rel: Optional[float]
    settle_alpha_dot_abs: Optional[float]
    settle_u_rel: Optional[float]
    settle_u_abs: Optional[float]
    enter_alpha_abs: Optional[float]  # first entry into the absolute band (may leave again)
    enter_alpha_dot_abs: Optional[float]
    # peaks and their times
    peak_abs_alpha: float
    t_peak_abs_alpha: float
    max_alpha: float
    t_max_alpha: float
    min_alpha: float
    t_min_alpha: float
    max_alpha_dot: float
    t_max_alpha_dot: float
    min_alpha_dot: float
    t_min_alpha_dot: float
    max_u: float
    t_max_u: float
    min_u: float
    t_min_u: float
    peak_abs_u: float
    u_initial: float  # u[0], the first applied torque
    t_peak_abs_u: float
    overshoot: Optional[float]  # rad
    overshoot_pct: Optional[float]  # % of |e(0)|
    # integrals
    iae: float
    ise: float
    itae: float
    effort_u2: float  # int u^2 dt, N^2 m^2 s
    effort_abs_u: float  # int |u| dt, N m s
    # chattering
    tv_u: float
    du_reversals: int
    # constraints
    n_alpha_violations: int
    max_alpha_excess: float
    n_alpha_dot_violations: int
    max_alpha_dot_excess: float
    # controller steps
    n_ctrl_steps: int
    n_soft: int
    n_fallback: int
    n_invalid: int
    final_abs_alpha: float
    final_abs_alpha_dot: float
    # definitions used
    rel_band: float
    abs_band: float
    band_alpha_rel: float
    band_alpha_dot_rel: float
    band_u_rel: float

    def as_dict(self):
        """Plain dict (JSON-ready: None stays None)."""
        return asdict(self)


def compute_metrics(t, x, u, alpha_ref=0.0, rel_band=0.02, abs_band=0.01, alpha_max=math.pi,
                    alpha_dot_max=5.0, status=None, source=None, slack=None, slack_tol=1e-6,
                    u_hold=True, reversal_eps=_DU_EPS):
    """Metrics of a run: t (K,), x (K, 2), u (K,) applied torque; per-step arrays optional.

    ``abs_band`` is a float (same number in rad, rad/s, N*m) or a triple (alpha, alpha_dot, u).
    ``u_hold``: u[k] is held on [t_k, t_k+1) (left-rectangle integrals); False: trapezoid.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if t.ndim != 1 or x.shape != (t.size, 2) or u.shape != t.shape or t.size < 2:
        raise ValueError(f'shapes t {t.shape}, x {x.shape}, u {u.shape}: need (K,), (K, 2), '
                         '(K,) with K >= 2')
    if np.isscalar(abs_band):
        abs_a = abs_v = abs_u = float(abs_band)
    else:
        abs_a, abs_v, abs_u = (float(b) for b in abs_band)
    e = x[:, ALPHA] - alpha_ref
    v = x[:, ALPHA_DOT]
    band_a = rel_band * abs(e[0])
    band_v = rel_band * abs(v[0])
    band_u = rel_band * float(np.max(np.abs(u)))

    def arg(fn, y):
        i = int(fn(y))
        return float(y[i]), float(t[i])

    peak_a, t_peak_a = arg(np.argmax, np.abs(e))
    max_a, t_max_a = arg(np.argmax, x[:, ALPHA])
    min_a, t_min_a = arg(np.argmin, x[:, ALPHA])
    max_v, t_max_v = arg(np.argmax, v)
    min_v, t_min_v = arg(np.argmin, v)
    max_u, t_max_u = arg(np.argmax, u)
    min_u, t_min_u = arg(np.argmin, u)
    peak_u, t_peak_u = arg(np.argmax, np.abs(u))
    os_ = overshoot(e)
    os_pct = None if os_ is None else 100.0 * os_ / abs(e[0])

    if u_hold:
        dt = np.diff(t)
        eff2 = float(np.sum(u[:-1] ** 2 * dt))
        eff1 = float(np.sum(np.abs(u[:-1]) * dt))
    else:
        eff2 = float(trapezoid(u ** 2, t))
        eff1 = float(trapezoid(np.abs(u), t))

    ex_a = np.abs(x[:, ALPHA]) - alpha_max
    ex_v = np.abs(v) - alpha_dot_max

    n_steps = 0 if status is None else len(status)
    n_soft = 0 if slack is None else int(np.count_nonzero(np.asarray(slack) > slack_tol))
    n_fallback = 0
    n_invalid = 0
    if source is not None:
        n_fallback = int(sum(1 for s in source if str(s) not in _PRIMARY_SOURCES))
    if status is not None:
        n_invalid = int(sum(1 for s in status if str(s) == 'invalid_state'))

    return Metrics(
        settle_alpha_rel=settling_time(t, e, band_a),
        settle_alpha_abs=settling_time(t, e, abs_a),
        settle_alpha_dot_rel=settling_time(t, v, band_v),
        settle_alpha_dot_abs=settling_time(t, v, abs_v),
        settle_u_rel=settling_time(t, u, band_u),
        settle_u_abs=settling_time(t, u, abs_u),
        enter_alpha_abs=first_entry(t, e, abs_a),
        enter_alpha_dot_abs=first_entry(t, v, abs_v),
        peak_abs_alpha=peak_a, t_peak_abs_alpha=t_peak_a,
        max_alpha=max_a, t_max_alpha=t_max_a, min_alpha=min_a, t_min_alpha=t_min_a,
        max_alpha_dot=max_v, t_max_alpha_dot=t_max_v,
        min_alpha_dot=min_v, t_min_alpha_dot=t_min_v,
        max_u=max_u, t_max_u=t_max_u, min_u=min_u, t_min_u=t_min_u,
        peak_abs_u=peak_u, t_peak_abs_u=t_peak_u, u_initial=float(u[0]),
        overshoot=os_, overshoot_pct=os_pct,
        iae=float(trapezoid(np.abs(e), t)),
        ise=float(trapezoid(e ** 2, t)),
        itae=float(trapezoid(t * np.abs(e), t)),
        effort_u2=eff2, effort_abs_u=eff1,
        tv_u=total_variation(u), du_reversals=direction_reversals(u, reversal_eps),
        n_alpha_violations=int(np.count_nonzero(ex_a > 0.0)),
        max_alpha_excess=float(max(0.0, np.max(ex_a))),
        n_alpha_dot_violations=int(np.count_nonzero(ex_v > 0.0)),
        max_alpha_dot_excess=float(max(0.0, np.max(ex_v))),
        n_ctrl_steps=n_steps, n_soft=n_soft, n_fallback=n_fallback, n_invalid=n_invalid,
        final_abs_alpha=float(abs(e[-1])), final_abs_alpha_dot=float(abs(v[-1])),
        rel_band=float(rel_band), abs_band=float(abs_a),
        band_alpha_rel=float(band_a), band_alpha_dot_rel=float(band_v), band_u_rel=float(band_u),
    )


def metrics_of(result, **kwargs):
    """``compute_metrics`` of a ``simulate.SimResult`` (uses its reference and step arrays)."""
    ref = result.scenario.reference.alpha if result.scenario is not None else 0.0
    return compute_metrics(result.t, result.x, result.u, alpha_ref=ref, status=result.status,
                           source=result.source, slack=result.slack, **kwargs)


# (label, Metrics field, format) rows of the default side-by-side table
TABLE_ROWS = (
    ('settle alpha 2 % [s]', 'settle_alpha_rel', 't'),
    ('settle alpha 0.01 rad [s]', 'settle_alpha_abs', 't'),
    ('settle alpha_dot 2 % [s]', 'settle_alpha_dot_rel', 't'),
    ('settle alpha_dot 0.01 rad/s [s]', 'settle_alpha_dot_abs', 't'),
    ('settle u 2 % of max|u| [s]', 'settle_u_rel', 't'),
    ('settle u 0.01 N*m [s]', 'settle_u_abs', 't'),
    ('max alpha [rad] @ t', ('max_alpha', 't_max_alpha'), 'at'),
    ('min alpha [rad] @ t', ('min_alpha', 't_min_alpha'), 'at'),
    ('overshoot [rad]', 'overshoot', '.4f'),
    ('overshoot [% of |alpha0|]', 'overshoot_pct', '.1f'),
    ('max alpha_dot [rad/s] @ t', ('max_alpha_dot', 't_max_alpha_dot'), 'at'),
    ('min alpha_dot [rad/s] @ t', ('min_alpha_dot', 't_min_alpha_dot'), 'at'),
    ('max u [N*m] @ t', ('max_u', 't_max_u'), 'at'),
    ('min u [N*m] @ t', ('min_u', 't_min_u'), 'at'),
    ('peak |u| [N*m]', 'peak_abs_u', '.3f'),
    ('IAE [rad*s]', 'iae', '.4f'),
    ('ISE [rad^2*s]', 'ise', '.4f'),
    ('ITAE [rad*s^2]', 'itae', '.4f'),
    ('int u^2 [N^2*m^2*s]', 'effort_u2', '.3f'),
    ('int |u| [N*m*s]', 'effort_abs_u', '.3f'),
    ('TV(u) chattering [N*m]', 'tv_u', '.2f'),
    ('du sign reversals', 'du_reversals', 'd'),
    ('|alpha|>pi samples (max excess)', ('n_alpha_violations', 'max_alpha_excess'), 'nx'),
    ('|alpha_dot|>5 samples (max excess)', ('n_alpha_dot_violations', 'max_alpha_dot_excess'),
     'nx'),
    ('soft / fallback / invalid steps', ('n_soft', 'n_fallback', 'n_invalid'), 'n3'),
    ('|alpha(T)| [rad]', 'final_abs_alpha', '.2e'),
)


def format_value(value, fmt):
    """One table cell: 'never' for an unsettled time, '-' for None otherwise."""
    if fmt == 't':
        return 'never' if value is None else f'{value:.2f}'
    if value is None:
        return '-'
    if fmt == 'at':
        return f'{value[0]:.3f} @ {value[1]:.2f}'
    if fmt == 'nx':
        return f'{value[0]} ({value[1]:.3g})'
    if fmt == 'n3':
        return ' / '.join(str(v) for v in value)
    return format(value, fmt)


def md_cell(text):
    """A Markdown table cell: pipes escaped."""
    return str(text).replace('|', '\\|')


def format_table(metrics_by_name, rows=TABLE_ROWS):
    """Markdown table: one column per run (dict name -> Metrics), one row per metric."""
    names = list(metrics_by_name)
    lines = ['| metric | ' + ' | '.join(md_cell(n) for n in names) + ' |',
             '|---|' + '---|' * len(names)]
    for label, key, fmt in rows:
        cells = []
        for n in names:
            m = metrics_by_name[n]
            if isinstance(key, tuple):
                val = tuple(getattr(m, k) for k in key)
                if any(v is None for v in val):
                    val = None
            else:
                val = getattr(m, key)
            cells.append(format_value(val, fmt))
        lines.append(f'| {md_cell(label)} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def metric_names():
    """Field names of ``Metrics`` in order (CSV header)."""
    return [f.name for f in fields(Metrics)]
