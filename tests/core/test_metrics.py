"""Metrics on synthetic signals whose answers are known in closed form."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from belt_analysis.metrics import compute_metrics
from belt_analysis.metrics import direction_reversals
from belt_analysis.metrics import first_entry
from belt_analysis.metrics import format_table
from belt_analysis.metrics import overshoot
from belt_analysis.metrics import settling_time
from belt_analysis.metrics import total_variation

DT = 1e-4
T = np.arange(0.0, 10.0 + DT / 2, DT)
A, SIGMA, OMEGA = 1.0, 0.8, 5.0


def _decaying_cosine(t):
    return A * np.exp(-SIGMA * t) * np.cos(OMEGA * t)


def test_settling_basics():
    t = np.arange(6.0)
    assert settling_time(t, [5, 3, 0.5, 2, 0.1, 0.0], 1.0) == 4.0
    assert settling_time(t, [0, 0, 0, 0, 0, 0], 1.0) == 0.0  # inside from the start
    assert settling_time(t, [5, 0, 0, 0, 0, 2], 1.0) is None  # never settles: None, not 5
    assert settling_time(t, [5, 0, math.nan, 0, 0, 0], 1.0) == 3.0  # NaN counts as outside
    assert first_entry(t, [5, 3, 0.5, 2, 0.1, 0.0], 1.0) == 2.0
    assert first_entry(t, [5, 3, 2, 2, 2, 2], 1.0) is None


def test_decaying_cosine_settling_time_and_overshoot():
    """Settling: the last time |e| = band, found by a root search on the continuous signal."""
    e = _decaying_cosine(T)
    band = 0.02 * A
    # the envelope reaches the band at t_env; the last crossing is the last |e| = band before it
    t_env = math.log(A / band) / SIGMA
    grid = np.arange(t_env - 2 * math.pi / OMEGA, t_env + 1e-9, 1e-3)
    g = np.abs(_decaying_cosine(grid)) - band
    k = np.flatnonzero((g[:-1] > 0) & (g[1:] <= 0))[-1]
    t_star = brentq(lambda t: abs(_decaying_cosine(t)) - band, grid[k], grid[k + 1], xtol=1e-12)
    m = compute_metrics(T, np.column_stack([e, np.zeros_like(e)]), np.zeros_like(e))
    assert t_star <= m.settle_alpha_rel <= t_star + DT + 1e-12
    # overshoot: first negative extremum, tan(w t1) = -sigma/w
    t1 = (math.pi - math.atan(SIGMA / OMEGA)) / OMEGA
    os_exact = A * math.exp(-SIGMA * t1) * OMEGA / math.hypot(OMEGA, SIGMA)
    # a sampled extremum is low by at most |e''| dt^2 / 8 ~ 3e-8
    assert m.overshoot == pytest.approx(os_exact, abs=1e-7)
    assert m.overshoot_pct == pytest.approx(100 * os_exact / A, abs=1e-5)
    assert m.t_min_alpha == pytest.approx(t1, abs=DT)
    assert m.peak_abs_alpha == A and m.t_peak_abs_alpha == 0.0
    assert m.band_alpha_rel == pytest.approx(band)


def test_overshoot_conventions():
    assert overshoot([-1.0, -0.5, 0.3, 0.1]) == 0.3  # opposite side of a negative start
    assert overshoot([1.0, 0.5, 0.1]) == 0.0  # never crosses
    assert overshoot([0.0, 1.0]) is None


def test_integrals_against_closed_forms():
    """e = A e^{-sigma t}: IAE, ISE, ITAE closed forms; trapezoid error ~ dt^2 -> rtol 1e-6."""
    e = A * np.exp(-SIGMA * T)
    te = T[-1]
    m = compute_metrics(T, np.column_stack([e, -SIGMA * e]), np.zeros_like(e))
    ex = math.exp(-SIGMA * te)
    assert m.iae == pytest.approx(A / SIGMA * (1 - ex), rel=1e-6)
    assert m.ise == pytest.approx(A ** 2 / (2 * SIGMA) * (1 - ex ** 2), rel=1e-6)
    assert m.itae == pytest.approx(A * (1 / SIGMA ** 2 - ex * (te / SIGMA + 1 / SIGMA ** 2)),
                                   rel=1e-6)
    assert m.overshoot == 0.0 and m.min_alpha_dot == pytest.approx(-SIGMA * A)


def test_effort_of_a_held_torque_is_exact():
    t = np.arange(0.0, 1.0 + 1e-9, 0.01)  # 101 samples, u[k] held on [t_k, t_k+1)
    u = np.where(t < 0.3, 5.0, -2.0)
    x = np.zeros((t.size, 2))
    x[0, 0] = 1.0
    m = compute_metrics(t, x, u)
    # 30 samples at 5, 70 at -2 (the last sample only closes the run)
    assert m.effort_u2 == pytest.approx(0.3 * 25 + 0.7 * 4, rel=1e-12)
    assert m.effort_abs_u == pytest.approx(0.3 * 5 + 0.7 * 2, rel=1e-12)
    assert m.peak_abs_u == 5.0 and m.max_u == 5.0 and m.min_u == -2.0
    assert m.t_min_u == pytest.approx(0.3)
    assert m.band_u_rel == pytest.approx(0.1)
    assert m.settle_u_rel is None  # |u| = 2 > 0.1 to the end
    assert m.u_initial == 5.0


def test_chattering_measures():
    t = np.linspace(0.0, 1.0, 1001)
    u = np.sin(2 * math.pi * t)  # up 1, down 2, up 1: TV = 4 exactly (extrema are samples)
    assert total_variation(u) == pytest.approx(4.0, rel=1e-12)
    assert direction_reversals(u) == 2
    bang = np.tile([1.0, -1.0], 50)
    assert total_variation(bang) == pytest.approx(2.0 * 99)
    assert direction_reversals(bang) == 98
    assert direction_reversals(np.ones(10)) == 0


def test_constraint_violations_and_step_counts():
    t = np.arange(5.0)
    x = np.array([[4.0, 0.0], [3.0, 6.0], [-3.5, 5.5], [0.0, 0.0], [0.0, -5.0]])
    m = compute_metrics(t, x, np.zeros(5), status=['solved', 'fallback_shifted', 'invalid_state'],
                        source=['qp', 'shifted_plan', 'safe_torque'], slack=[0.0, 0.5, 1e-8])
    assert m.n_alpha_violations == 2 and m.max_alpha_excess == pytest.approx(4.0 - math.pi)
    assert m.n_alpha_dot_violations == 2 and m.max_alpha_dot_excess == pytest.approx(1.0)
    assert (m.n_ctrl_steps, m.n_soft, m.n_fallback, m.n_invalid) == (3, 1, 2, 1)


def test_bands_are_configurable():
    e = _decaying_cosine(T)
    x = np.column_stack([e, np.zeros_like(e)])
    loose = compute_metrics(T, x, np.zeros_like(e), rel_band=0.1, abs_band=(0.1, 0.01, 0.01))
    tight = compute_metrics(T, x, np.zeros_like(e))
    assert loose.settle_alpha_rel < tight.settle_alpha_rel
    assert loose.settle_alpha_abs == pytest.approx(loose.settle_alpha_rel)  # both bands 0.1
    ref = compute_metrics(T, x + [0.3, 0.0], np.zeros_like(e), alpha_ref=0.3)
    assert ref.settle_alpha_rel == tight.settle_alpha_rel and ref.iae == pytest.approx(tight.iae)


def test_shape_errors_and_table():
    with pytest.raises(ValueError, match='shapes'):
        compute_metrics(np.arange(3.0), np.zeros((2, 2)), np.zeros(3))
    t = np.arange(4.0)
    m1 = compute_metrics(t, np.array([[1.0, 0], [0.5, 0], [0.2, 0], [0.3, 0]]), np.zeros(4))
    table = format_table({'run a': m1, 'run b': m1})
    lines = table.splitlines()
    assert lines[0] == '| metric | run a | run b |' and lines[1] == '|---|---|---|'
    assert '| settle alpha 2 % [s] | never | never |' in lines
    # pipes inside labels are escaped, so every row has exactly 3 columns
    assert all(line.replace('\\|', '').count('|') == 4 for line in lines)
    assert '| settle u 2 % of max\\|u\\| [s] | 0.00 | 0.00 |' in lines
