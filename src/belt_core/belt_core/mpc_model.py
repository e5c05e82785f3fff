"""The MPC's prediction model and its LQR pieces (model.md 4.3; docs/mpc.md, docs/adaptive_mpc.md).

The delta-u model about a point, the infinite-horizon LQR of it at the reference (the Riccati
terminal cost and the safe law), the steady input that holds a reference, and the adaptive
schedule's operating condition rho and admissible radius rho_adm.
"""

import math

import numpy as np

from belt_core import controller as ctl
from belt_core import memo
from belt_core.linearize import discretize
from belt_core.linearize import linearize
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.model import disturbance_accel
from belt_core.model import stiffness
from belt_core.smalllinalg import solve_dare


def augmented_model(plant, ts, x_bar, w=0.0, method='zoh'):
    """Delta-u model (Abar 3x3, Bbar 3, ebar 3) linearised about x_bar (model.md 4.3)."""
    s, c, e2 = linearize(x_bar, plant, w)
    a_d, b_d, e_d = discretize(s, c, e2, plant.b, ts, method)
    abar = np.eye(3)
    abar[:2, :2] = a_d
    abar[:2, 2] = b_d
    bbar = np.array([b_d[0], b_d[1], 1.0])
    ebar = np.array([e_d[0], e_d[1], 0.0])
    return abar, bbar, ebar


def lqr_delta_u(plant, params, alpha_ref=0.0):
    """Infinite-horizon LQR of the delta-u system linearised at the reference.

    Stage cost |y - y_ref|_Q^2 + r_du du^2 (Q = diag(q_alpha, q_alpha_dot) on y = C xi). Returns
    (P_inf 3x3, K 1x3) of the discrete algebraic Riccati equation; du = -K (xi - xi_ref).

    Memoised on everything it depends on (``belt_core.memo``, fresh copies returned): the DARE
    solve (scipy's then, ``belt_core.smalllinalg.solve_dare`` now) took 2-10 ms of every
    controller rebuild, and a node retuned live rebuilds often (a storm of parameter requests
    rebuilt the MPC 20 times a second, all in the executor thread). The solve holds the
    interpreter's lock throughout, which is why belt_control's loop process learns it from the
    ROS side's build (``memo``'s docstring).
    """
    p_inf, k = _RICCATI.get((plant, float(params.ts), params.discretization,
                             float(params.q_alpha), float(params.q_alpha_dot),
                             float(params.r_du), float(alpha_ref)), _solve_lqr)
    return p_inf.copy(), k.copy()


def _solve_lqr(plant, ts, discretization, q_alpha, q_alpha_dot, r_du, alpha_ref):
    abar, bbar, _ = augmented_model(plant, ts, np.array([alpha_ref, 0.0]),
                                    method=discretization)
    qbar = np.diag([q_alpha, q_alpha_dot, 0.0])
    r = np.array([[r_du]])
    b = bbar.reshape(3, 1)
    p_inf = solve_dare(abar, b, qbar, r)
    p_inf = 0.5 * (p_inf + p_inf.T)
    k = np.linalg.solve(r + b.T @ p_inf @ b, b.T @ p_inf @ abar)
    return p_inf, k


_RICCATI = memo.Table('mpc_model.riccati')


def reference_input(plant, alpha_ref, load_torque):
    """The steady torque u_ref holding alpha_ref against the known load, N*m (may exceed u_max)."""
    w = disturbance_accel(plant, load_torque=load_torque)
    return (stiffness(alpha_ref, plant) - w) / plant.b


def radius_scale(plant):
    """Weights (1, 1/omega0, b/omega0^2) of the normalised distance rho (all terms in rad)."""
    return np.array([1.0, 1.0 / plant.omega0, plant.b / plant.omega0_sq])


def operating_radius(plant, x, u_prev, alpha_ref=0.0, u_ref=0.0):
    """The schedule's operating condition rho, rad: normalised distance of xi from its target.

    rho^2 = (alpha - alpha_ref)^2 + (alpha_dot / omega0)^2 + (b (u_prev - u_ref) / omega0^2)^2:
    the twist, the amplitude the velocity carries (kinetic energy) and the static twist the
    torque offset would hold, so rho^2 is an energy of the linear oscillator plus its input.
    """
    sc = radius_scale(plant)
    e = float(x[ALPHA]) - alpha_ref
    v = float(x[ALPHA_DOT]) * sc[1]
    w = (ctl.saturate(float(u_prev), plant.u_max) - u_ref) * sc[2]
    return math.sqrt(e * e + v * v + w * w)


def admissible_radius(plant, params, alpha_ref=0.0, load_torque=0.0, max_steps=100000):
    """rho_adm, rad: from every xi with rho <= rho_adm the unconstrained LQR keeps every bound.

    LQR of the delta-u system linearised at the reference with ``params``' weights (the move
    any horizon's QP with the Riccati terminal returns while no bound is active). The bounds
    are |du| <= du_max, |u| <= u_max, |alpha| <= alpha_max, |alpha_dot| <= alpha_dot_max along
    the whole closed-loop trajectory; the sup over the rho-ball of each is rho times a row norm
    of C Acl^j T (T = diag(1 / radius_scale)). 0 when u_ref is not inside the torque limit.
    """
    _, k_gain = lqr_delta_u(plant, params, alpha_ref)
    abar, bbar, _ = augmented_model(plant, params.ts, np.array([alpha_ref, 0.0]),
                                    method=params.discretization)
    acl = abar - np.outer(bbar, k_gain[0])
    u_ref = reference_input(plant, alpha_ref, load_torque)
    limits = np.array([params.du_max, plant.u_max - abs(u_ref),
                       params.alpha_max - abs(alpha_ref), params.alpha_dot_max])
    if np.any(limits <= 0.0):
        return 0.0
    rows = np.vstack((k_gain[0], np.eye(3)[[2, 0, 1]]))  # du_j, then u, alpha, alpha_dot
    m = np.diag(1.0 / radius_scale(plant))  # M_j = Acl^j T
    worst = np.zeros(4)
    first = np.linalg.norm(m)
    for j in range(max_steps):
        worst[0] = max(worst[0], np.linalg.norm(rows[0] @ m))  # du_j = -K xi_j
        m = acl @ m
        worst[1:] = np.maximum(worst[1:], np.linalg.norm(rows[1:] @ m, axis=1))  # xi_{j+1}
        if np.linalg.norm(m) < 1e-9 * first:
            break
    return float(np.min(limits / np.maximum(worst, 1e-300)))
