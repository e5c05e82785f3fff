"""The MPC's QP apart from the controller: one small interface, one module per backend.

A backend is built once for (plant, params) and then driven every step, "set up once, update
vectors" (the shape of OSQP's MPC example):

    qp = make_qp(plant, params)        # structure, constant data, solver workspace
    qp.set_reference(xi_ref, w_term)   # cost of a target (call only when the target changes)
    qp.update(xi0, a_d, b_d, e_d)      # this step's model(s), arrays (k, 2, 2), (k, 2), (k, 2)
    sol = qp.solve()                   # -> QpSolution
    qp.reset()                         # forget the warm start
    qp.take_warm_start(other)          # warm start from another backend's last solution
    qp.limit_iterations(n)             # fault injection: a new iteration limit in place

k = 1 (one model over the horizon: linearization='current') or k = N (stage i's model maps
xi_i -> xi_{i+1}: 'trajectory'). Every backend solves the same problem (model.md 4.3, 4.4):

    min  sum_{i=1}^{N} |xi_i - xi_ref|^2_{W_i} + r_du sum_{i=0}^{N-1} du_i^2 + rho (1's + s's)
    s.t. xi_{i+1} = Abar_i xi_i + Bbar_i du_i + ebar_i,   |du_i| <= du_max,  |u_i| <= u_max,
         |alpha_i| <= alpha_max + s_i0,  |alpha_dot_i| <= alpha_dot_max + s_i1,  s >= 0,

W_i = diag(q_alpha, q_alpha_dot, 0) for i < N and W_N = w_term (diag(f_alpha, f_alpha_dot, 0),
or the Riccati P_inf). Backends (``MpcParams.solver``):

- ``daqp`` (belt_core.mpc_qp_daqp): the condensed QP in du (N variables), the state bounds as
  DAQP's soft constraints; dual active set, exact up to round-off.
- ``osqp`` (belt_core.mpc_qp_osqp): the sparse QP in (xi, du, s) (6N variables) on OSQP's ADMM,
  accurate to eps_abs / eps_rel.
"""

from dataclasses import dataclass
import importlib

import numpy as np

from belt_core.linearize import discretize
from belt_core.linearize import linearize

_BACKENDS = {'daqp': ('belt_core.mpc_qp_daqp', 'DaqpCondensedQp'),
             'osqp': ('belt_core.mpc_qp_osqp', 'OsqpSparseQp')}


@dataclass
class QpSolution:
    """One solve. ``status`` is 'solved', 'solved_inaccurate' or '' (failed: see message)."""

    status: str
    du0: float = float('nan')  # N*m, first move
    predicted: np.ndarray = None  # (N+1, 3) predicted [alpha, alpha_dot, u_prev], row 0 = xi0
    slack: float = 0.0  # largest state-bound slack of the plan
    cost: float = float('nan')  # optimal value of J including its constant part
    iterations: int = 0
    solver_time: float = 0.0  # s, the solver's own update + solve time
    message: str = ''


def make_qp(plant, params):
    """The backend named by ``params.solver``, set up for ``plant`` and ``params``."""
    mod_name, cls_name = _BACKENDS[params.solver]
    return getattr(importlib.import_module(mod_name), cls_name)(plant, params)


def stage_models(plant, params, xi0, w, plan, out):
    """This step's model(s) into ``out`` = (a (N,2,2), b (N,2), e (N,2)); returns k (1 or N).

    One model about the measurement (the paper's successive linearisation), or, for
    linearization='trajectory' with a fresh plan, stage i about the plan's prediction of x_i
    (its row i + 1; stage 0 about the measurement), RTI style.
    """
    a, b, e = out
    n_h = len(a)
    k = n_h if (plan is not None and params.linearization == 'trajectory') else 1
    for i in range(k):
        x_bar = xi0 if i == 0 else plan[i + 1]
        s, c, e2 = linearize(x_bar, plant, w)
        a[i], b[i], e[i] = discretize(s, c, e2, plant.b, params.ts, params.discretization)
    return k


def slack_of(y, y_max):
    """Largest state-bound violation max(|y| - y_max, 0) of predicted outputs y (.., 2)."""
    return max(float(np.max(np.abs(y) - y_max)), 0.0)
