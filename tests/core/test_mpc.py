"""MpcController: params, LQR equivalence, closed loop, soft constraints, fallback chain."""

import math

import numpy as np
import pytest

from belt_core.controller import Reference
from belt_core.controller import SAFE_TORQUE
from belt_core.disturbance import Disturbance
from belt_core.mpc import augmented_model
from belt_core.mpc import lqr_delta_u
from belt_core.mpc import MPC_PRESETS
from belt_core.mpc import MpcController
from belt_core.mpc import MpcParams
from belt_core.mpc import SOLVERS
from belt_core.params import PAPER_PLANT
from belt_core.params import ParameterError
from belt_core.params import PlantParams
from belt_core.plant import PlantSim

X0 = (math.pi / 3, -2.0)  # the paper scenario (model.md 7)
TIGHT = dict(eps_abs=1e-8, eps_rel=1e-8, max_iter=200000, polishing=True)


def closed_loop(ctrl, plant, x0, duration, ref=Reference()):
    """Run ctrl on PlantSim (input held over Ts, 10 RK4 substeps); return arrays and results."""
    ts = ctrl.params.ts
    sim = PlantSim(plant, x0, ts, substeps=10)
    xs, us, results = [], [], []
    for _ in range(int(round(duration / ts))):
        x = sim.measure()
        res = ctrl.compute(sim.t, x, sim.u, ref)
        xs.append(x)
        us.append(res.u)
        results.append(res)
        sim.step(res.u)
    return np.array(xs), np.array(us), results


@pytest.mark.parametrize('field,value', [
    ('ts', 0.0), ('horizon', 0), ('horizon', 2.5), ('q_alpha', 0.0), ('q_alpha_dot', -1.0),
    ('terminal', 'lqr'), ('r_du', 0.0), ('alpha_max', -1.0), ('du_max', math.nan),
    ('soft_penalty', 0.0), ('discretization', 'rk4'), ('linearization', 'mpc'),
    ('eps_abs', -1e-6), ('max_iter', 0), ('time_limit', 1.0), ('polishing', 1),
])
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ParameterError) as err:
        MpcParams(**{field: value})
    assert err.value.field == field
    assert field in str(err.value)


def test_presets():
    paper = MPC_PRESETS['paper'](PAPER_PLANT)
    # model.md section 7, exactly.
    assert (paper.horizon, paper.ts, paper.q_alpha, paper.q_alpha_dot) == (5, 0.01, 100.0, 100.0)
    assert (paper.terminal, paper.f_alpha, paper.f_alpha_dot, paper.r_du) == (
        'weights', 0.1, 0.1, 0.1)
    assert (paper.alpha_max, paper.alpha_dot_max, paper.du_max) == (math.pi, 5.0, 100.0)
    assert paper.linearization == 'current' and paper.discretization == 'zoh'
    rec = MPC_PRESETS['recommended'](PAPER_PLANT)
    assert rec.terminal == 'riccati'
    assert rec.q_alpha_dot == pytest.approx(rec.q_alpha / PAPER_PLANT.omega0_sq, rel=1e-12)


def test_invalid_state_gives_safe_torque():
    ctrl = MpcController(PAPER_PLANT, MpcParams())
    for x in ([math.nan, 0.0], [0.0, math.inf], [1e9, 0.0], [1.0, 2.0, 3.0], 'abc'):
        res = ctrl.compute(0.0, x, 1.0)
        assert res.status == 'invalid_state' and res.u == SAFE_TORQUE, x
        assert res.message
    res = ctrl.compute(0.0, [0.1, 0.0], math.nan)
    assert res.status == 'invalid_state' and res.u == SAFE_TORQUE


def test_unconstrained_long_horizon_equals_lqr():
    """Linear plant, bounds far away: the first move is the LQR of the delta-u system."""
    plant = PlantParams(k2=0.0, k3=0.0, u_max=1e6)
    base = dict(q_alpha=100.0, q_alpha_dot=4.0, r_du=0.1, alpha_max=1e6, alpha_dot_max=1e6,
                du_max=1e6, **TIGHT)
    n_h = 150
    params = MpcParams(horizon=n_h, terminal='weights', f_alpha=100.0, f_alpha_dot=4.0, **base)
    p_inf, k_inf = lqr_delta_u(plant, params)
    # Finite-horizon Riccati recursion from P_N = Qbar: the exact unconstrained MPC gain,
    # and its distance to the infinite-horizon gain (the truncation error).
    ab, bb, _ = augmented_model(plant, params.ts, np.zeros(2))
    b = bb.reshape(3, 1)
    qbar = np.diag([100.0, 4.0, 0.0])
    pk = qbar.copy()
    for _ in range(n_h):
        k_n = np.linalg.solve(params.r_du + b.T @ pk @ b, b.T @ pk @ ab)
        pk = qbar + ab.T @ pk @ (ab - b @ k_n)
    # The horizon is long enough for the finite-horizon gain to be the LQR gain (rel. 1e-5).
    assert np.max(np.abs(k_n - k_inf)) < 1e-5 * np.max(np.abs(k_inf))
    rng = np.random.default_rng(3)
    ctrl = MpcController(plant, params)
    short = MpcController(plant, MpcParams(horizon=3, terminal='riccati', **base))
    for _ in range(5):
        xi = rng.uniform([-0.5, -1.0, -1.0], [0.5, 1.0, 1.0])
        du_lqr = -float(k_inf[0] @ xi)
        # 1e-5 (abs, du is O(10)): OSQP eps 1e-8 + polish against the exact recursion gain.
        res = ctrl.compute(0.0, xi[:2], xi[2])
        assert res.du == pytest.approx(-float(k_n[0] @ xi), abs=1e-5)
        ctrl.reset()
        # With the Riccati terminal the horizon length is irrelevant: N = 3 is LQR too.
        res = short.compute(0.0, xi[:2], xi[2])
        assert res.du == pytest.approx(du_lqr, abs=1e-5)
        short.reset()


@pytest.mark.parametrize('preset', ['paper', 'recommended'])
def test_paper_scenario_closed_loop(preset):
    params = MPC_PRESETS[preset](PAPER_PLANT)
    ctrl = MpcController(PAPER_PLANT, params)
    xs, us, results = closed_loop(ctrl, PAPER_PLANT, X0, 10.0)
    assert all(r.status == 'solved' for r in results)  # zero failed solves
    # Hard bounds: exact (clipped) for u; delta-u within the solver tolerance 10*eps_abs.
    assert np.all(np.abs(us) <= PAPER_PLANT.u_max)
    du = np.abs(np.diff(np.concatenate([[0.0], us])))
    assert np.all(du <= params.du_max + 10 * params.eps_abs)
    # The paper's state bounds can be kept from this start: no slack used, states inside.
    assert max(r.slack for r in results) < 10 * params.eps_abs
    assert np.all(np.abs(xs[:, 0]) <= params.alpha_max)
    assert np.all(np.abs(xs[:, 1]) <= params.alpha_dot_max)
    energy0 = 0.5 * X0[1] ** 2 + 0.5 * PAPER_PLANT.omega0_sq * X0[0] ** 2
    energy = 0.5 * xs[:, 1] ** 2 + 0.5 * PAPER_PLANT.omega0_sq * xs[:, 0] ** 2
    assert np.all(np.isfinite(xs)) and np.all(np.isfinite(us))
    if preset == 'recommended':
        # Settles: inside the absolute 0.01 rad / 0.01 rad/s band from 2 s on (measured 1.3 s
        # and 1.6 s; margin for platform differences).
        assert np.all(np.abs(xs[200:, 0]) < 0.01) and np.all(np.abs(xs[200:, 1]) < 0.01)
    else:
        # The paper's N = 5 with F = 0.1 I does not settle in 10 s: it creeps (about -0.1 rad
        # left at 10 s). It still removes most of the energy and stays bounded; that is the
        # honest finding (model.md 10), asserted as such.
        assert energy[-1] < 0.01 * energy0
        assert np.all(np.abs(xs[100:, 0]) < 0.5)
        assert abs(xs[-1, 0]) > 0.01  # not settled: if this changes, the docs must change


def test_soft_constraints_engage_only_when_needed():
    params = MPC_PRESETS['paper'](PAPER_PLANT)
    ctrl = MpcController(PAPER_PLANT, params)
    # Easy case: small state, no bound near.
    res = ctrl.compute(0.0, [0.1, 0.2], 0.0)
    # Round-off slacks (~1e-16) are not a relaxed bound: reported as exactly 0, no 'soft'.
    assert res.status == 'solved' and res.slack == 0.0 and 'soft' not in res.message
    # alpha_dot = 7 > 5: with |u| <= 5 the deceleration is at most 2*mu*7 + g(0) + 5 = 19 rad/s^2,
    # so alpha_dot_1 >= 7 - 0.19 and the bound must be relaxed by >= 1.8 rad/s.
    ctrl.reset()
    res = ctrl.compute(0.0, [0.0, 7.0], 0.0)
    assert res.status == 'solved' and res.slack > 1.8
    assert 'soft' in res.message
    xs, us, results = closed_loop(MpcController(PAPER_PLANT, params), PAPER_PLANT, (0.0, 7.0), 3.0)
    assert all(r.status == 'solved' for r in results)
    assert np.all(np.abs(us) <= PAPER_PLANT.u_max)
    # Once the velocity is back within the bound the slack returns to zero.
    assert results[-1].slack < 10 * params.eps_abs
    assert np.all(np.abs(xs[-50:, 1]) <= params.alpha_dot_max)


@pytest.mark.parametrize('solver', SOLVERS)
def test_solver_failure_falls_back_shifted_then_safe(solver):
    params = MpcParams(solver=solver)
    ctrl = MpcController(PAPER_PLANT, params)
    x = np.array([1.0, -2.0])
    u = 0.0
    for _ in range(3):
        res = ctrl.compute(0.0, x, u)
        assert res.status == 'solved'
        u = res.u
    plan = res.predicted
    ctrl.qp.limit_iterations(1)  # fault injection: every solve now fails
    statuses = []
    for k in range(8):
        res = ctrl.compute(0.0, x + [0.1 * k, 0.3], u)
        statuses.append(res.status)
        assert math.isfinite(res.u) and abs(res.u) <= PAPER_PLANT.u_max
        if k == 0:
            assert res.u == pytest.approx(plan[2, 2])  # the old plan's next input
        u = res.u
    n_h = params.horizon
    assert statuses[:n_h - 1] == ['fallback_shifted'] * (n_h - 1)
    assert statuses[n_h - 1:] == ['fallback_safe'] * (8 - n_h + 1)
    # Tiny time limit: the first solve is late, there is no plan, so straight to the safe law.
    late = MpcController(PAPER_PLANT, MpcParams(time_limit=1e-9, solver=solver))
    res = late.compute(0.0, [1.0, -2.0], 0.0)
    assert res.status == 'fallback_safe' and math.isfinite(res.u)


@pytest.mark.parametrize('solver', SOLVERS)
def test_failed_solve_does_not_poison_the_warm_start(solver):
    """After a failed solve the next one starts cold and succeeds (no NaN iterate kept)."""
    params = MpcParams(solver=solver)
    ctrl = MpcController(PAPER_PLANT, params)
    x, u = np.array([1.0, -2.0]), 0.0
    res = ctrl.compute(0.0, x, u)
    assert res.status == 'solved'
    ctrl.qp.limit_iterations(1)  # fault injection: this solve fails
    res = ctrl.compute(0.0, x, res.u)
    assert res.status.startswith('fallback')
    ctrl.qp.limit_iterations(params.max_iter)
    res = ctrl.compute(0.0, x, res.u)
    assert res.status == 'solved' and res.iterations < params.max_iter


def test_safe_law_stabilises_alone():
    """The declared safe law (saturated delta-u LQR) brings the paper scenario to rest."""
    # Every solve fails (OSQP: one ADMM iteration never meets eps): only the safe law acts.
    params = MpcParams(max_iter=1, solver='osqp')
    ctrl = MpcController(PAPER_PLANT, params)
    xs, us, results = closed_loop(ctrl, PAPER_PLANT, X0, 10.0)
    assert {r.status for r in results} == {'fallback_safe'}
    assert np.all(np.abs(us) <= PAPER_PLANT.u_max)
    assert np.max(np.abs(xs[-100:])) < 0.01  # at rest within 0.01 over the last second


def test_reference_and_load_feed_forward():
    """A setpoint with a known load torque is reached without steady-state error."""
    params = MPC_PRESETS['recommended'](PAPER_PLANT)
    ref = Reference(alpha=0.1, load_torque=2.0)
    ctrl = MpcController(PAPER_PLANT, params)
    sim = PlantSim(PAPER_PLANT, (0.0, 0.0), params.ts, substeps=10,
                   disturbance=Disturbance(load_step_torque=2.0))
    for _ in range(500):
        res = ctrl.compute(sim.t, sim.measure(), sim.u, ref)
        sim.step(res.u)
    # 1e-4 rad: the linearisation is exact at the equilibrium; the residual is solver eps.
    assert sim.x[0] == pytest.approx(0.1, abs=1e-4)


def test_trajectory_linearisation_runs_and_stabilises():
    params = MPC_PRESETS['recommended'](PAPER_PLANT).replace(linearization='trajectory')
    xs, us, results = closed_loop(MpcController(PAPER_PLANT, params), PAPER_PLANT, X0, 4.0)
    assert all(r.status == 'solved' for r in results)
    assert np.all(np.abs(xs[250:]) < 0.01)


def test_reset_forgets_plan_and_bumpless_takeover():
    ctrl = MpcController(PAPER_PLANT, MpcParams())
    ctrl.compute(0.0, [1.0, 0.0], 0.0)
    ctrl.reset(3.0)
    res = ctrl.compute(0.0, [0.0, 0.0], 3.0)
    # Reset forgets the plan and the warm start: the first command is the one a new
    # controller reset to the same torque computes (same QP; the default solver is DAQP's
    # exact active set, so up to round-off).
    fresh = MpcController(PAPER_PLANT, MpcParams())
    fresh.reset(3.0)
    ref = fresh.compute(0.0, [0.0, 0.0], 3.0)
    assert res.u == pytest.approx(ref.u, abs=1e-9) and res.du == pytest.approx(ref.du, abs=1e-9)
    # Taking over while 3 N*m is applied at rest at the target: the move starts from 3 and goes
    # towards the equilibrium torque 0 (3 N*m twists the belt away), by at most du_max.
    assert -MpcParams().du_max <= res.du < 0.0 and res.u < 3.0
    assert res.predicted.shape == (6, 3) and res.predicted[0, 2] == 3.0
