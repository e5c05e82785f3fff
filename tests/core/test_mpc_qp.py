"""The MPC's sparse OSQP QP against independent formulations of the same problem.

Reference: the condensed delta-u QP of model.md 4.4 (predictions by powers of Abar, decision
vector [dU, s]), built here from scratch, solved (a) by a plain linear solve where no
constraint is active and (b) by cvxpy with CLARABEL (an interior-point solver) with active
constraints. Only the discretisation (linearize.discretize, tested on its own) is shared.
"""

import cvxpy as cp
import numpy as np
import pytest

from belt_core.controller import Reference
from belt_core.model import disturbance_accel
from belt_core.mpc import augmented_model
from belt_core.mpc import lqr_delta_u
from belt_core.mpc import MpcController
from belt_core.mpc import MpcParams
from belt_core.mpc import reference_input
from belt_core.params import PAPER_PLANT

# Tight OSQP settings for comparisons (style.md 5: eps 1e-8, assert ~1e-5).
TIGHT = dict(eps_abs=1e-8, eps_rel=1e-8, max_iter=200000, polishing=True)


def condensed(plant, params, x, u_prev, alpha_ref=0.0, load=0.0):
    """Condensed QP: minimise 0.5 z'Hz + f'z + c s.t. lo <= A z <= hi, z = [dU (N), s (2N)]."""
    n_h = params.horizon
    w = disturbance_accel(plant, load_torque=load)
    ab, bb, eb = augmented_model(plant, params.ts, np.asarray(x, float), w, params.discretization)
    xi0 = np.array([x[0], x[1], u_prev])
    xf = np.zeros(3 * n_h)
    gx = np.zeros((3 * n_h, n_h))
    powers = [np.eye(3)]
    for _ in range(n_h):
        powers.append(ab @ powers[-1])
    xi = xi0.copy()
    for i in range(1, n_h + 1):
        xi = ab @ xi + eb
        xf[3 * (i - 1):3 * i] = xi
        for j in range(i):
            gx[3 * (i - 1):3 * i, j] = powers[i - 1 - j] @ bb
    wm = np.zeros((3 * n_h, 3 * n_h))
    for i in range(1, n_h):
        wm[3 * (i - 1), 3 * (i - 1)] = params.q_alpha
        wm[3 * (i - 1) + 1, 3 * (i - 1) + 1] = params.q_alpha_dot
    last = slice(3 * (n_h - 1), 3 * n_h)
    if params.terminal == 'weights':
        wm[last, last] = np.diag([params.f_alpha, params.f_alpha_dot, 0.0])
    else:
        wm[last, last] = lqr_delta_u(plant, params, alpha_ref)[0]
    xr = np.tile([alpha_ref, 0.0, reference_input(plant, alpha_ref, load)], n_h)
    rho = params.soft_penalty
    nz = 3 * n_h
    h = np.zeros((nz, nz))
    f = np.zeros(nz)
    h[:n_h, :n_h] = 2.0 * (gx.T @ wm @ gx + params.r_du * np.eye(n_h))
    f[:n_h] = 2.0 * gx.T @ wm @ (xf - xr)
    h[n_h:, n_h:] = 2.0 * rho * np.eye(2 * n_h)
    f[n_h:] = rho
    c = float((xf - xr) @ wm @ (xf - xr))
    iy = np.array([3 * (i - 1) + j for i in range(1, n_h + 1) for j in range(2)])
    gy = gx[iy]
    yf = xf[iy]
    xmax = np.tile([params.alpha_max, params.alpha_dot_max], n_h)
    ltri = np.tril(np.ones((n_h, n_h)))
    i2 = np.eye(2 * n_h)
    z = np.zeros((n_h, 2 * n_h))
    a = np.block([[np.eye(n_h), z], [ltri, z], [gy, i2], [gy, -i2],
                  [np.zeros((2 * n_h, n_h)), i2]])
    one = np.ones(n_h)
    inf = np.full(2 * n_h, np.inf)
    lo = np.concatenate([-params.du_max * one, (-plant.u_max - u_prev) * one, -xmax - yf, -inf,
                         np.zeros(2 * n_h)])
    hi = np.concatenate([params.du_max * one, (plant.u_max - u_prev) * one, inf, xmax - yf,
                         inf])
    return dict(h=h, f=f, c=c, a=a, lo=lo, hi=hi, xf=xf, gx=gx, xi0=xi0)


def plan_du(pred):
    """Delta-u sequence of a predicted augmented trajectory (N+1, 3)."""
    return np.diff(pred[:, 2])


def solve_clarabel(qp):
    """The condensed QP with cvxpy + CLARABEL; returns (z, objective including c)."""
    n = qp['h'].shape[0]
    zv = cp.Variable(n)
    a = qp['a']
    cons = []
    lo_ok = np.isfinite(qp['lo'])
    hi_ok = np.isfinite(qp['hi'])
    cons.append(a[lo_ok] @ zv >= qp['lo'][lo_ok])
    cons.append(a[hi_ok] @ zv <= qp['hi'][hi_ok])
    hs = 0.5 * (qp['h'] + qp['h'].T)
    obj = 0.5 * cp.quad_form(zv, cp.psd_wrap(hs)) + qp['f'] @ zv + qp['c']
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-13, tol_gap_rel=1e-13, tol_feas=1e-13,
               tol_ktratio=1e-10, max_iter=500)
    assert prob.status == cp.OPTIMAL, prob.status
    return zv.value, prob.value


@pytest.mark.parametrize('terminal', ['weights', 'riccati'])
def test_unconstrained_qp_matches_linear_solve(terminal):
    rng = np.random.default_rng(1)
    params = MpcParams(horizon=8, terminal=terminal, **TIGHT)
    checked = 0
    for _ in range(20):
        x = rng.uniform([-0.05, -0.1], [0.05, 0.1])  # small: no bound active
        u_prev = rng.uniform(-0.2, 0.2)
        qp = condensed(PAPER_PLANT, params, x, u_prev)
        n_h = params.horizon
        du = np.linalg.solve(qp['h'][:n_h, :n_h], -qp['f'][:n_h])  # KKT, nothing active, s = 0
        z = np.concatenate([du, np.zeros(2 * n_h)])
        az = qp['a'] @ z
        inner = slice(0, qp['a'].shape[0] - 2 * n_h)  # all rows but s >= 0
        if not (np.all(az[inner] > qp['lo'][inner]) and np.all(az[inner] < qp['hi'][inner])):
            continue  # some bound active: the plain solve is not the answer
        res = MpcController(PAPER_PLANT, params).compute(0.0, x, u_prev)
        assert res.status == 'solved'
        # 1e-5: OSQP eps 1e-8 with polish, >= 10x margin over the solver tolerance (style.md).
        err = np.max(np.abs(plan_du(res.predicted) - du))
        assert err < 1e-5, f'worst delta-u difference {err:.3g}'
        pred = (qp['xf'] + qp['gx'] @ du).reshape(n_h, 3)
        err = np.max(np.abs(res.predicted[1:] - pred))
        assert err < 1e-5, f'worst predicted-state difference {err:.3g}'
        cost = 0.5 * z @ qp['h'] @ z + qp['f'] @ z + qp['c']
        assert res.cost == pytest.approx(cost, rel=1e-6, abs=1e-6)  # same optimum, eps-level
        assert res.slack < 1e-7  # exact penalty: no slack when the bounds are kept
        checked += 1
    assert checked >= 10  # enough random states were unconstrained


@pytest.mark.parametrize('terminal,alpha_ref,load', [
    ('weights', 0.0, 0.0), ('riccati', 0.0, 0.0), ('weights', 0.3, 1.0), ('riccati', -0.2, -2.0)])
def test_constrained_qp_matches_clarabel(terminal, alpha_ref, load):
    rng = np.random.default_rng(7)
    params = MpcParams(horizon=6, terminal=terminal, du_max=2.0, **TIGHT)
    ref = Reference(alpha=alpha_ref, load_torque=load)
    active = 0
    for _ in range(8):
        # Wide states: torque, delta-u and (soft) velocity bounds become active.
        x = rng.uniform([-1.2, -6.5], [1.2, 6.5])
        u_prev = rng.uniform(-5.0, 5.0)
        qp = condensed(PAPER_PLANT, params, x, u_prev, alpha_ref, load)
        z, value = solve_clarabel(qp)
        ctrl = MpcController(PAPER_PLANT, params)
        res = ctrl.compute(0.0, x, u_prev, ref)
        assert res.status == 'solved'
        n_h = params.horizon
        # 1e-5 against CLARABEL at 1e-10: 10x over OSQP's eps 1e-8 scaled by the problem
        # (weights up to 1e4 on the slacks).
        err = np.max(np.abs(plan_du(res.predicted) - z[:n_h]))
        assert err < 1e-5, f'worst delta-u difference {err:.3g}'
        assert res.slack == pytest.approx(max(z[n_h:].max(), 0.0), abs=1e-5)
        assert res.cost == pytest.approx(value, rel=1e-6, abs=1e-5)
        az = qp['a'] @ z
        tight = (np.abs(az - qp['lo']) < 1e-6) | (np.abs(az - qp['hi']) < 1e-6)
        active += int(np.any(tight[:-2 * n_h]))
    assert active >= 4  # the comparison did exercise active constraints


def test_fast_path_equals_public_osqp_api():
    """compute() through OSQP's solver object equals the documented update()/solve() path."""
    params = MpcParams(horizon=10, solver='osqp', **TIGHT)
    fast = MpcController(PAPER_PLANT, params)
    slow = MpcController(PAPER_PLANT, params)
    assert fast.qp._ext is not None
    slow.qp._ext = None  # force the public OSQP API
    x = np.array([1.0, -2.0])
    u = 0.0
    for k in range(30):
        a = fast.compute(0.01 * k, x, u)
        b = slow.compute(0.01 * k, x, u)
        assert a.status == b.status == 'solved'
        # Same solver, same data; only the call route differs: equal to solver tolerance.
        assert a.u == pytest.approx(b.u, abs=1e-7)
        u = a.u
        x = x + 0.01 * np.array([x[1], -25.0 * x[0] - 2.0 * x[1] + u])
