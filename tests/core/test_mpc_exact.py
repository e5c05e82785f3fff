"""Every MPC preset at its default settings against a tight reference; backends against each other.

Reference: the condensed QP of model.md 4.4 built independently in test_mpc_qp.condensed and
solved by Clarabel (interior point) at 1e-13. "Exact" is the requirement of issue 12: the
first move within 1e-3 N*m of the reference (0.02 % of u_max = 5 N*m, far below any effect on
the closed loop: the paper scenario's metrics move in the 4th digit for 1e-3 N*m). The states
are random (each solve cold, after a reset) and the closed loop's own (warm), on the paper
plant at Ts = 10 ms and on the physical wrist_belt set at Ts = 1 ms.
"""

import math

from belt_core.controllers import make_controller
from belt_core.mpc import MPC_PRESETS
from belt_core.mpc import MpcController
from belt_core.mpc import MpcParams
from belt_core.params import PAPER_PLANT
from belt_core.params import WRIST_BELT
from belt_core.plant import PlantSim
from belt_core.scenario import paper_scenario
from belt_core.simulate import simulate
import numpy as np
import pytest
from test_mpc_qp import condensed
from test_mpc_qp import solve_clarabel

WB = WRIST_BELT.to_plant()
EXACT = 1e-3  # N*m, issue 12's bound on the first move (see the module docstring)
# (plant, Ts, random-state box |alpha|, |alpha_dot|): the wrist belt twists ~100x less
CASES = {'paper': (PAPER_PLANT, 0.01, 1.2, 6.5), 'wrist_belt': (WB, 0.001, 0.05, 6.5)}


def reference_du0(plant, params, x, u_prev):
    qp = condensed(plant, params, x, u_prev)
    z, _ = solve_clarabel(qp)
    return float(z[0])


def active_params(ctrl):
    """The params of the QP that produced the last move (the active entry when adaptive)."""
    return ctrl.schedule_entries[ctrl.schedule_entry].params if ctrl.schedule_entry else \
        ctrl.params


@pytest.mark.parametrize('case', sorted(CASES))
@pytest.mark.parametrize('preset', sorted(MPC_PRESETS))
def test_preset_default_is_exact_on_random_and_closed_loop_states(preset, case):
    plant, ts, a_box, v_box = CASES[case]
    params = MPC_PRESETS[preset](plant).replace(ts=ts)
    rng = np.random.default_rng(12)
    worst, statuses = 0.0, set()
    ctrl = MpcController(plant, params)
    for _ in range(12):  # random states, cold
        x = rng.uniform([-a_box, -v_box], [a_box, v_box])
        u_prev = rng.uniform(-plant.u_max, plant.u_max)
        ctrl.reset(u_prev)
        res = ctrl.compute(0.0, x, u_prev)
        statuses.add(res.status)
        ref = reference_du0(plant, active_params(ctrl), x, u_prev)
        worst = max(worst, abs(res.du - ref))
    # The closed loop's own states, warm (the paper's initial twist; scaled for the stiff belt).
    x0 = (math.pi / 3, -2.0) if case == 'paper' else (0.02, -2.0)
    sim = PlantSim(plant, x0, ts, substeps=10)
    ctrl = MpcController(plant, params)
    for k in range(150):
        x, u_prev = sim.measure(), sim.u
        res = ctrl.compute(sim.t, x, u_prev)
        statuses.add(res.status)
        if k % 10 == 0:
            ref = reference_du0(plant, active_params(ctrl), x, u_prev)
            worst = max(worst, abs(res.du - ref))
        sim.step(res.u)
    assert statuses == {'solved'}, statuses  # no feasible QP left to a fallback
    assert worst < EXACT, f'worst first-move difference {worst:.3g} N*m'


@pytest.mark.parametrize('linearization', ['current', 'trajectory'])
@pytest.mark.parametrize('terminal', ['weights', 'riccati'])
def test_backends_agree(terminal, linearization):
    """DAQP at its defaults and OSQP at 1e-10 with polish give the same plan to 1e-6 N*m.

    1e-6: OSQP's polished answer is exact on its active set (round-off ~1e-9 here), DAQP's to
    its primal tolerance 1e-6 scaled by the solution. Closed loop, so 'trajectory' uses real
    shifted plans (the condensing of N different stage models).
    """
    base = MpcParams(horizon=12, terminal=terminal, linearization=linearization)
    daqp_c = MpcController(PAPER_PLANT, base)
    osqp_c = MpcController(PAPER_PLANT, base.replace(solver='osqp', eps_abs=1e-10,
                                                     eps_rel=1e-10, polishing=True,
                                                     max_iter=200000))
    sim = PlantSim(PAPER_PLANT, (math.pi / 3, -2.0), base.ts, substeps=10)
    worst_u = worst_plan = worst_cost = 0.0
    for _ in range(120):
        x, u_prev = sim.measure(), sim.u
        a = daqp_c.compute(sim.t, x, u_prev)
        b = osqp_c.compute(sim.t, x, u_prev)
        assert a.status == b.status == 'solved'
        worst_u = max(worst_u, abs(a.u - b.u))
        worst_plan = max(worst_plan, np.max(np.abs(a.predicted - b.predicted)))
        worst_cost = max(worst_cost, abs(a.cost - b.cost) / max(1.0, abs(b.cost)))
        sim.step(a.u)
    assert worst_u < 1e-6, f'worst u difference {worst_u:.3g}'
    assert worst_plan < 1e-6, f'worst predicted-state difference {worst_plan:.3g}'
    assert worst_cost < 1e-6, f'worst relative cost difference {worst_cost:.3g}'


def test_paper_preset_reproduces_the_paper_with_osqp():
    """The paper scenario with the paper preset on OSQP (its defaults) as on DAQP.

    5e-3 rad: OSQP's default eps 1e-5 leaves first-move errors up to ~6e-3 N*m on this
    preset (docs/mpc.md, "Solvers"), which the closed loop turns into a few 1e-4 rad.
    """
    sc = paper_scenario(duration=4.0)
    runs = {}
    for solver in ('daqp', 'osqp'):
        ctrl = make_controller('mpc', 'paper', sc.plant, solver=solver)
        runs[solver] = simulate(sc, ctrl)
    a, b = runs['daqp'], runs['osqp']
    assert np.max(np.abs(a.x[:, 0] - b.x[:, 0])) < 5e-3


@pytest.mark.parametrize('solver', ['daqp', 'osqp'])
def test_degenerate_qp_status_tells_the_truth(solver):
    """Tight bounds and huge weights: 'solved' only when the move is the optimum's.

    du_max = 1e-4 N*m per sample, alpha_max = 1e-3 rad and weights 1e6: the soft bounds are
    violated by orders of magnitude and the Hessian spans ~1e13. A 'solved' move must match
    Clarabel to 1e-3 N*m; any other outcome must say so (a fallback status, never 'solved').
    """
    params = MpcParams(horizon=10, q_alpha=1e6, q_alpha_dot=1e6, r_du=1e-6, du_max=1e-4,
                       alpha_max=1e-3, alpha_dot_max=1e-3, soft_penalty=1e6, solver=solver)
    rng = np.random.default_rng(5)
    ctrl = MpcController(PAPER_PLANT, params)
    solved = 0
    for _ in range(10):
        x = rng.uniform([-1.0, -5.0], [1.0, 5.0])
        u_prev = rng.uniform(-5.0, 5.0)
        ctrl.reset(u_prev)
        res = ctrl.compute(0.0, x, u_prev)
        assert abs(res.u - u_prev) <= params.du_max + 1e-12  # the hard bound holds always
        if res.status == 'solved':
            solved += 1
            ref = reference_du0(PAPER_PLANT, params, x, u_prev)
            assert abs(res.du - ref) < EXACT, (res.du, ref, res.message)
        else:
            assert res.status in ('solved_inaccurate', 'fallback_shifted', 'fallback_safe')
            assert res.message
    if solver == 'daqp':
        assert solved == 10  # the active-set method solves every one of them
