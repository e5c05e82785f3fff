"""Model predictive control of the belt torsion on OSQP: sparse delta-u QP (model.md section 4).

Formulation (model.md 4.3). Augmented state xi = [alpha, alpha_dot, u_prev] (u_prev = the torque
applied during the previous sample), input du; u_k = u_prev + du_0. At every step the model is
linearised about the measured state (``linearization='current'``, the paper's method) or along
the previous plan shifted by one (``'trajectory'``, RTI style), the affine remainder kept, and
discretised by ``linearize.discretize`` (closed-form ZOH or Euler):

    xi_{i+1} = Abar_i xi_i + Bbar_i du_i + ebar_i,
    Abar = [[A_d, B_d], [0, 1]],  Bbar = [B_d; 1],  ebar = [e_d; 0].

Cost, with y = [alpha, alpha_dot], y_ref = [ref.alpha, 0] and s the state-bound slacks:

    J = sum_{i=1}^{N-1} |y_i - y_ref|_Q^2 + terminal_N + r_du sum_{i=0}^{N-1} du_i^2
        + rho (1's + s's)
    terminal_N = |y_N - y_ref|_F^2                          (terminal='weights', the paper)
               = |xi_N - xi_ref|_{P_inf}^2, xi_ref = [alpha_ref, 0, u_ref]   (terminal='riccati')

Hard: |du_i| <= du_max, |u_i| <= u_max (plant). Soft: |alpha_i| <= alpha_max + s_i0,
|alpha_dot_i| <= alpha_dot_max + s_i1, s >= 0, for i = 1..N. The 1's term makes the penalty exact
(no slack unless the bounds cannot be kept, for rho above the bound multipliers), so the QP is
always feasible.

Decision vector (n = 6N), built once; only q, l, u and the dynamics values of A change:

    z = [ xi_1 (3), xi_2 (3), ..., xi_N (3) | du_0, ..., du_{N-1} (N) | s_1 (2), ..., s_N (2) ]
         cols 0 .. 3N-1                       cols 3N .. 4N-1            cols 4N .. 6N-1

Constraint rows (m = 11N):

    0   .. 3N-1   dynamics  xi_i - Abar xi_{i-1} - Bbar du_{i-1} = ebar  (i=1: rhs += Abar xi_0)
    3N  .. 4N-1   -du_max <= du_i <= du_max
    4N  .. 5N-1   -u_max <= xi_i[2] (= u_{i-1}) <= u_max
    5N  .. 7N-1   xi_i[j] + s_ij >= -x_max_j        (j = alpha, alpha_dot)
    7N  .. 9N-1   xi_i[j] - s_ij <= x_max_j
    9N  .. 11N-1  s_ij >= 0

Fallback chain (status, source): QP solved -> (solved, qp); OSQP 'solved inaccurate' (residuals
within 10x eps, accepted deliberately: the newest information beats an old plan) ->
(solved_inaccurate, qp); any other status or a non-finite solution -> the previous plan's next
input (fallback_shifted, shifted_plan) while it lasts (N-1 steps) -> the safe law
(fallback_safe, safe_law): saturated LQR state feedback du = -K (xi - xi_ref) of the delta-u
system linearised at the reference, with the MPC's own stage weights. Every u is finite and
|u| <= u_max; an unusable state gives SAFE_TORQUE with status invalid_state.
"""

from dataclasses import dataclass
from dataclasses import fields
from dataclasses import replace
import math
import signal
import time

import numpy as np
import osqp
from scipy import sparse
from scipy.linalg import solve_discrete_are

from belt_core import controller as ctl
from belt_core.linearize import discretize
from belt_core.linearize import DISCRETIZATIONS
from belt_core.linearize import linearize
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.model import disturbance_accel
from belt_core.model import stiffness
from belt_core.params import check_choice
from belt_core.params import check_nonnegative
from belt_core.params import check_positive
from belt_core.params import check_range
from belt_core.params import ParameterError

TERMINALS = ('weights', 'riccati')
LINEARIZATIONS = ('current', 'trajectory')
SCHEDULES = ('fixed', 'adaptive')
SCHEDULE_ENTRIES = ('far', 'near')  # the adaptive schedule's table (see _Schedule)
MAX_HORIZON = 1000
MAX_SWITCH_FRACTION = 10.0  # upper limit of switch_enter / switch_exit
SLACK_TOL_FACTOR = 10.0  # a slack counts when it exceeds 10x the solver tolerance

_DEFAULT_REF = ctl.Reference()
_EXT_API = ('update_data_vec', 'update_data_mat', 'warm_start', 'solve', 'info', 'solution')
_STATE_LIMIT = 1e6  # rad, rad/s: plausibility limit of the measured state (state_problem's)


def _check_int(field, value, low, high):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ParameterError(field, value, f'an integer in [{low}, {high}]')
    if not low <= value <= high:
        raise ParameterError(field, value, f'an integer in [{low}, {high}]')
    return int(value)


def _check_bool(field, value):
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(field, value, 'True or False')
    return bool(value)


@dataclass(frozen=True)
class MpcParams:
    """MPC settings (defaults: the paper's, model.md section 7). u_max comes from PlantParams."""

    ts: float = 0.01  # s, sample time (model and controller period)
    horizon: int = 5  # prediction horizon N, samples
    q_alpha: float = 100.0  # 1/rad^2, stage weight on alpha - alpha_ref
    q_alpha_dot: float = 100.0  # s^2/rad^2, stage weight on alpha_dot
    terminal: str = 'weights'  # 'weights' (f_alpha, f_alpha_dot) or 'riccati' (DARE at target)
    f_alpha: float = 0.1  # 1/rad^2, terminal weight on alpha (terminal='weights')
    f_alpha_dot: float = 0.1  # s^2/rad^2, terminal weight on alpha_dot (terminal='weights')
    r_du: float = 0.1  # 1/(N*m)^2, weight on each delta-u
    alpha_max: float = math.pi  # rad, soft bound |alpha| <= alpha_max
    alpha_dot_max: float = 5.0  # rad/s, soft bound |alpha_dot| <= alpha_dot_max
    du_max: float = 100.0  # N*m per sample, hard bound on |delta-u|
    soft_penalty: float = 1e4  # rho: cost rho*(1's + s's) on the slacks (1/rad, 1/rad^2 ...)
    discretization: str = 'zoh'  # 'zoh' (exact) or 'euler'
    linearization: str = 'current'  # 'current' (paper) or 'trajectory' (RTI-style)
    eps_abs: float = 1e-5  # OSQP absolute tolerance
    eps_rel: float = 1e-5  # OSQP relative tolerance
    max_iter: int = 4000  # OSQP iteration limit
    time_limit: float = 0.0  # s, OSQP time limit per solve; 0 = none
    polishing: bool = False  # OSQP solution polishing
    warm_start: bool = True  # OSQP warm start from the previous solution
    # Adaptive 'time-domain parameter switching' (docs/adaptive_mpc.md); ignored when 'fixed'.
    schedule: str = 'fixed'  # 'fixed' (one QP) or 'adaptive' (far/near entries, hysteresis)
    near_horizon: int = 5  # samples, N of the 'near' entry (<= horizon, the 'far' entry's N)
    near_r_du_scale: float = 1.0  # 'near' entry's r_du = near_r_du_scale * r_du
    switch_enter: float = 0.5  # enter 'near' when rho < switch_enter * rho_adm (see below)
    switch_exit: float = 0.8  # back to 'far' when rho > switch_exit * rho_adm (> switch_enter)

    def __post_init__(self):
        check_range('ts', self.ts, 0.0, 10.0, low_open=True)
        _check_int('horizon', self.horizon, 1, MAX_HORIZON)
        # alpha is the controlled variable; the safe law and the Riccati terminal need q_alpha > 0
        # (detectability of the augmented system through the weighted output).
        check_positive('q_alpha', self.q_alpha)
        check_nonnegative('q_alpha_dot', self.q_alpha_dot)
        check_choice('terminal', self.terminal, TERMINALS)
        check_nonnegative('f_alpha', self.f_alpha)
        check_nonnegative('f_alpha_dot', self.f_alpha_dot)
        check_positive('r_du', self.r_du)  # strictly convex QP: a unique delta-u
        check_positive('alpha_max', self.alpha_max)
        check_positive('alpha_dot_max', self.alpha_dot_max)
        check_positive('du_max', self.du_max)
        check_positive('soft_penalty', self.soft_penalty)
        check_choice('discretization', self.discretization, DISCRETIZATIONS)
        check_choice('linearization', self.linearization, LINEARIZATIONS)
        check_nonnegative('eps_abs', self.eps_abs)
        check_nonnegative('eps_rel', self.eps_rel)
        if self.eps_abs == 0.0 and self.eps_rel == 0.0:
            raise ParameterError('eps_rel', self.eps_rel, '> 0 when eps_abs is 0')
        _check_int('max_iter', self.max_iter, 1, 10 ** 9)
        check_nonnegative('time_limit', self.time_limit)
        if self.time_limit > self.ts:
            raise ParameterError('time_limit', self.time_limit,
                                 f'<= ts = {self.ts:g} s (0 = no limit)')
        _check_bool('polishing', self.polishing)
        _check_bool('warm_start', self.warm_start)
        check_choice('schedule', self.schedule, SCHEDULES)
        _check_int('near_horizon', self.near_horizon, 1, MAX_HORIZON)
        check_positive('near_r_du_scale', self.near_r_du_scale)
        check_range('switch_enter', self.switch_enter, 0.0, MAX_SWITCH_FRACTION,
                    low_open=True)
        check_range('switch_exit', self.switch_exit, 0.0, MAX_SWITCH_FRACTION, low_open=True)
        if self.schedule == 'adaptive':  # cross-checks only where they mean something
            if self.near_horizon > self.horizon:
                raise ParameterError('near_horizon', self.near_horizon,
                                     f'an integer in [1, horizon = {self.horizon}]')
            if not self.switch_exit > self.switch_enter:
                raise ParameterError('switch_exit', self.switch_exit,
                                     f'> switch_enter = {self.switch_enter:g} (hysteresis)')

    def replace(self, **changes):
        """Return a validated copy with ``changes`` applied."""
        return replace(self, **changes)

    def as_dict(self):
        """Field values as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def paper_preset(plant):
    """The paper's settings exactly (model.md section 7), whatever they do."""
    del plant  # the paper's MPC does not depend on the plant coefficients
    return MpcParams()


def recommended_preset(plant):
    """Standard MPC design (docs/mpc.md): Riccati terminal cost, energy-like stage weights.

    Goal: return the oscillator to rest with the least weighted energy, i.e. stage cost
    q_alpha (alpha^2 + alpha_dot^2 / omega0^2), proportional to the linear oscillator's energy
    (potential and kinetic parts weighted alike), with the paper's q_alpha and r_du. The
    terminal cost is the infinite-horizon cost-to-go (DARE at the target), and N = 20 is the
    shortest horizon in {5, 10, 20, 30, 50, 100} whose paper-scenario IAE and 0.01 rad settling
    time are within 1 % of N = 100's (0.2 s at Ts = 10 ms: the saturated part of the transient,
    after which the terminal LQR cost is exact).
    """
    q_alpha = 100.0
    return MpcParams(horizon=20, terminal='riccati', q_alpha=q_alpha,
                     q_alpha_dot=q_alpha / plant.omega0_sq, r_du=0.1)


def adaptive_preset(plant):
    """``recommended`` with the adaptive schedule (docs/adaptive_mpc.md): far N = 20, near N = 5.

    Our reading of the paper's 'adaptive time-domain parameter switching' (model.md 9.21): the
    horizon ('time domain') is chosen by the operating condition, the normalised distance rho
    from the target. Far from it (torque limit active) the recommended N = 20; inside the
    region where the unconstrained LQR keeps every bound, where any horizon with the Riccati
    terminal gives the same move, the paper's N = 5.
    """
    return recommended_preset(plant).replace(schedule='adaptive', near_horizon=5)


MPC_PRESETS = {'paper': paper_preset, 'recommended': recommended_preset,
               'adaptive': adaptive_preset}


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
    """
    abar, bbar, _ = augmented_model(plant, params.ts, np.array([alpha_ref, 0.0]),
                                    method=params.discretization)
    qbar = np.diag([params.q_alpha, params.q_alpha_dot, 0.0])
    r = np.array([[params.r_du]])
    b = bbar.reshape(3, 1)
    p_inf = solve_discrete_are(abar, b, qbar, r)
    p_inf = 0.5 * (p_inf + p_inf.T)
    k = np.linalg.solve(r + b.T @ p_inf @ b, b.T @ p_inf @ abar)
    return p_inf, k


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


class MpcController:
    """The paper's MPC on OSQP (see the module docstring for the QP and its layout)."""

    name = 'mpc'
    use_osqp_ext = True
    """Call OSQP's compiled solver object directly in compute() (same calls as OSQP.update and
    OSQP.solve(raise_error=False), minus the wrapper's per-call Python work); the public API
    is used when False or when the installed osqp lacks that object (osqp 1.x has it)."""

    def __init__(self, plant, params=None):
        self.plant = plant
        self.params = params if params is not None else MpcParams()
        self._sched = None
        if self.params.schedule == 'adaptive':
            self._sched = _Schedule(plant, self.params)
        else:
            self._build()
        self.reset()

    # ----------------------------------------------------------------------------- setup
    def _build(self):
        p = self.params
        n_h = p.horizon
        self._n_h = n_h
        i_xi = 0
        i_du = 3 * n_h
        i_s = 4 * n_h
        n = 6 * n_h
        m = 11 * n_h
        self._i_du = i_du
        self._i_s = i_s
        self._n = n
        self._m = m

        def col_xi(i, j):  # i = 1..N
            return i_xi + 3 * (i - 1) + j

        def col_s(i, j):
            return i_s + 2 * (i - 1) + j

        # --- A. Each stored entry has a source: a constant (+1 / -1) or one value of a stage
        # model v_i = -[a00, a01, b0, a10, a11, b1] (stage i maps xi_i -> xi_{i+1}). Per step
        # the whole data array is gathered by one np.take from a short source vector:
        #   'current':    src = [v (6), 1, -1]                    (one model for all stages)
        #   'trajectory': src = [v_0 (6), ..., v_{N-1} (6), 1, -1]
        traj = p.linearization == 'trajectory'
        n_src = 6 * n_h if traj else 6
        rows, cols, srcs = [], [], []

        def add(r, c, src):
            rows.append(r)
            cols.append(c)
            srcs.append(src)

        one = n_src
        minus = n_src + 1
        for i in range(n_h):  # stage i: rows of xi_{i+1}
            base = 3 * i
            off = 6 * i if traj else 0
            for j in range(3):
                add(base + j, col_xi(i + 1, j), one)
            for j in range(2):
                if i >= 1:
                    add(base + j, col_xi(i, 0), off + 3 * j)
                    add(base + j, col_xi(i, 1), off + 3 * j + 1)
                    add(base + j, col_xi(i, 2), off + 3 * j + 2)
                add(base + j, i_du + i, off + 3 * j + 2)
            if i >= 1:
                add(base + 2, col_xi(i, 2), minus)
            add(base + 2, i_du + i, minus)
        for i in range(n_h):
            add(3 * n_h + i, i_du + i, one)
        for i in range(1, n_h + 1):
            add(4 * n_h + i - 1, col_xi(i, 2), one)
        for i in range(1, n_h + 1):
            for j in range(2):
                k = 2 * (i - 1) + j
                add(5 * n_h + k, col_xi(i, j), one)
                add(5 * n_h + k, col_s(i, j), one)
                add(7 * n_h + k, col_xi(i, j), one)
                add(7 * n_h + k, col_s(i, j), minus)
                add(9 * n_h + k, col_s(i, j), one)
        self._src = np.zeros(n_src + 2)
        self._src[one] = 1.0
        self._src[minus] = -1.0
        self._src[:n_src] = -1.0  # placeholder model until the first compute()
        amap = np.empty(len(rows), dtype=np.intp)
        a_mat, pos = _csc_with_positions(rows, cols, self._src[srcs], (m, n))
        amap[pos] = srcs
        self._amap = amap
        self._ax = a_mat.data.copy()
        # Dynamics right-hand side (l = u on rows 0..3N-1), gathered the same way from
        #   'current':    srcr = [e0, e1, e0 + r0, e1 + r1, u_prev, 0]
        #   'trajectory': srcr = [e_00, e_01, ..., e_{N-1,1}, e_00 + r0, e_01 + r1, u_prev, 0]
        # with r = A_d x_0 + B_d u_prev (the known part of stage 0).
        n_e = 2 * n_h if traj else 2
        self._srcr = np.zeros(n_e + 4)
        rmap = np.empty(3 * n_h, dtype=np.intp)
        for i in range(n_h):
            if i == 0:
                rmap[0:3] = (n_e, n_e + 1, n_e + 2)
            else:
                off = 2 * i if traj else 0
                rmap[3 * i:3 * i + 3] = (off, off + 1, n_e + 3)
        self._rmap = rmap
        # Warm start from the previous primal solution shifted by one stage (the duals stay
        # OSQP's own): fewer iterations than the unshifted warm start, most at long horizons.
        self._shift_x = _shift_index([(0, 3), (i_du, 1), (i_s, 2)], n_h, n)
        self._last_x = None

        # --- P (upper triangle): stage Q on y, terminal, r on du, rho on s.
        prow, pcol, pval = [], [], []
        for i in range(1, n_h):
            for j, w in ((0, p.q_alpha), (1, p.q_alpha_dot)):
                prow.append(col_xi(i, j))
                pcol.append(col_xi(i, j))
                pval.append(2.0 * w)
        term_pos = len(prow)
        if p.terminal == 'weights':
            for j, w in ((0, p.f_alpha), (1, p.f_alpha_dot)):
                prow.append(col_xi(n_h, j))
                pcol.append(col_xi(n_h, j))
                pval.append(2.0 * w)
        else:
            for j in range(3):
                for k in range(j, 3):
                    prow.append(col_xi(n_h, j))
                    pcol.append(col_xi(n_h, k))
                    pval.append(1.0)  # placeholder; set by _set_terminal
        n_term = len(prow) - term_pos
        for i in range(n_h):
            prow.append(i_du + i)
            pcol.append(i_du + i)
            pval.append(2.0 * p.r_du)
        for k in range(2 * n_h):
            prow.append(i_s + k)
            pcol.append(i_s + k)
            pval.append(2.0 * p.soft_penalty)
        p_mat, ppos = _csc_with_positions(prow, pcol, pval, (n, n))
        self._p_mat = p_mat
        self._px = p_mat.data  # shared: the terminal values written below reach setup()
        self._px_term_idx = ppos[term_pos:term_pos + n_term]

        # --- bounds and linear cost.
        inf = np.inf
        self._l = np.empty(m)
        self._u = np.empty(m)
        self._l[:3 * n_h] = 0.0
        self._u[:3 * n_h] = 0.0
        self._l[3 * n_h:4 * n_h] = -p.du_max
        self._u[3 * n_h:4 * n_h] = p.du_max
        self._l[4 * n_h:5 * n_h] = -self.plant.u_max
        self._u[4 * n_h:5 * n_h] = self.plant.u_max
        xmax = np.tile([p.alpha_max, p.alpha_dot_max], n_h)
        self._l[5 * n_h:7 * n_h] = -xmax
        self._u[5 * n_h:7 * n_h] = inf
        self._l[7 * n_h:9 * n_h] = -inf
        self._u[7 * n_h:9 * n_h] = xmax
        self._l[9 * n_h:] = 0.0
        self._u[9 * n_h:] = inf
        self._rhs = self._l[:3 * n_h]  # views: l = u = rhs on the dynamics rows
        self._rhs_u = self._u[:3 * n_h]
        self._rhs3 = self._rhs.reshape(n_h, 3)
        self._q = np.zeros(n)
        self._q[i_s:] = p.soft_penalty
        # weights per stage on xi (N, 3), for q and the constant term
        wq = np.zeros((n_h, 3))
        wq[:, 0] = p.q_alpha
        wq[:, 1] = p.q_alpha_dot
        if p.terminal == 'weights':
            wq[-1] = [p.f_alpha, p.f_alpha_dot, 0.0]
        else:
            wq[-1] = 0.0  # terminal handled by P_inf
        self._wq = wq
        self._q_xi = self._q[:3 * n_h].reshape(n_h, 3)

        # Safe law and terminal (both at the reference), cached per alpha_ref.
        self._ref_key = None
        self._term_alpha = None
        self._lqr_cache = {}
        p_inf, k_gain = self._lqr(0.0)
        if p.terminal == 'riccati':
            self._set_terminal_values(p_inf)
        self._term_alpha = 0.0

        self._solver = None
        settings = dict(verbose=False, eps_abs=p.eps_abs, eps_rel=p.eps_rel,
                        max_iter=p.max_iter, polishing=p.polishing,
                        warm_starting=p.warm_start)
        if p.time_limit > 0.0:
            settings['time_limit'] = p.time_limit
        self._xi_ref = np.zeros(3)
        self._const = 0.0
        self._set_reference(_DEFAULT_REF)
        big = osqp.OSQP().constant('OSQP_INFTY')  # OSQP's infinity; the bounds never change
        np.clip(self._l, -big, big, out=self._l)
        np.clip(self._u, -big, big, out=self._u)
        self._solver = osqp.OSQP()
        self._solver.setup(p_mat, self._q, a_mat, self._l, self._u, **settings)
        ext = getattr(self._solver, '_solver', None)
        if not (self.use_osqp_ext and all(hasattr(ext, a) for a in _EXT_API)):
            ext = None
        self._ext = ext
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._inaccurate = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
        self._sigint = osqp.SolverStatus.OSQP_SIGINT
        # Slacks below this are round-off (OSQP's primal residual is within eps); above it a
        # state bound was really relaxed and the step is reported as soft.
        self._slack_tol = SLACK_TOL_FACTOR * max(p.eps_abs, p.eps_rel)
        self._xi0 = np.zeros(3)

    def _lqr(self, alpha_ref):
        hit = self._lqr_cache.get(alpha_ref)
        if hit is None:
            if len(self._lqr_cache) > 64:
                self._lqr_cache.clear()
            hit = lqr_delta_u(self.plant, self.params, alpha_ref)
            self._lqr_cache[alpha_ref] = hit
        return hit

    def _set_terminal_values(self, p_inf):
        iu = np.triu_indices(3)
        self._px[self._px_term_idx] = 2.0 * p_inf[iu]
        self._p_inf = p_inf

    def _set_reference(self, ref):
        """Recompute q (and the Riccati terminal) for a new reference; cheap when unchanged."""
        key = (ref.alpha, ref.load_torque)
        if key == self._ref_key:
            return False
        p = self.params
        changed_p = False
        if p.terminal == 'riccati' and ref.alpha != self._term_alpha:
            p_inf, _ = self._lqr(ref.alpha)
            self._set_terminal_values(p_inf)
            self._term_alpha = ref.alpha
            changed_p = True
        u_ref = reference_input(self.plant, ref.alpha, ref.load_torque)
        xi_ref = np.array([ref.alpha, 0.0, u_ref])
        self._xi_ref = xi_ref
        self._q_xi[:] = -2.0 * self._wq * xi_ref
        self._q_xi[:, 2] = 0.0
        const = float(np.sum(self._wq * xi_ref * xi_ref))  # wq[:, 2] = 0: u is not weighted
        if p.terminal == 'riccati':
            self._q_xi[-1] = -2.0 * (self._p_inf @ xi_ref)
            const += float(xi_ref @ self._p_inf @ xi_ref)
        self._const = const
        self._ref_key = key
        if changed_p and self._solver is not None:
            self._solver.update(Px=self._px)
        return True

    # --------------------------------------------------------------------------- interface
    def reset(self, u_applied=0.0):
        """Forget the plan and the solver's warm start; ``u_applied`` is applied now (N*m)."""
        if self._sched is not None:
            self._sched.reset(u_applied)
            return
        self._plan = None  # (N+1, 3) predicted augmented trajectory of the last good solve
        self._plan_age = 0
        self._solver.warm_start(x=np.zeros(self._n), y=np.zeros(self._m))
        self._last_x = None

    def compute(self, t, x, u_prev, ref=_DEFAULT_REF):
        """One MPC step at time t (s) from x = [alpha, alpha_dot] with u_prev applied (N*m)."""
        if self._sched is not None:
            return self._sched.compute(t, x, u_prev, ref)
        t_start = time.perf_counter()
        # Fast path for the usual float array; anything else goes through state_problem.
        try:
            a0 = float(x[ALPHA])
            v0 = float(x[ALPHA_DOT])
            plain = (len(x) == 2 and abs(a0) <= _STATE_LIMIT and abs(v0) <= _STATE_LIMIT)
        except (TypeError, ValueError, IndexError):
            plain = False
        if not plain:  # includes NaN (comparisons are False)
            why = ctl.state_problem(x, _STATE_LIMIT) or f'state {x!r} is unusable'
            self._plan = None
            return ctl.invalid_state_result(u_prev, why)
        if not math.isfinite(u_prev):
            self._plan = None
            return ctl.invalid_state_result(u_prev, f'u_prev is not finite: {u_prev!r}')
        p = self.params
        u_max = self.plant.u_max
        # The actuator cannot apply more than u_max: clipping keeps the QP feasible.
        u0 = ctl.saturate(float(u_prev), u_max)
        xi0 = self._xi0
        xi0[0] = a0
        xi0[1] = v0
        xi0[2] = u0
        ref_changed = self._set_reference(ref)
        w = disturbance_accel(self.plant, load_torque=ref.load_torque)
        if (p.linearization == 'trajectory' and self._plan is not None
                and self._plan_age == 0 and self._n_h > 1):
            self._stage_models_trajectory(xi0, w)
        else:
            self._stage_models_current(xi0, w)
        solver = self._solver
        # Each step: q (only when the reference changed), l, u and the whole Ax array (same
        # pattern; cheaper to pass in full than an index subset). P never changes here.
        if self._ext is not None:
            # The same calls as OSQP.update/solve without the wrapper's per-call Python work
            # (inf clipping, derivative cache, result namespace): about 35 us less per step.
            ext = self._ext
            rc = ext.update_data_vec(self._q if ref_changed else None, self._l, self._u)
            rc |= ext.update_data_mat(None, None, self._ax, None)
            if self._last_x is not None and p.warm_start:
                ext.warm_start(self._last_x[self._shift_x], None)
            rc |= ext.solve()
            info = ext.info
            status = info.status_val if rc == 0 else osqp.SolverStatus.OSQP_UNSOLVED
            sol = ext.solution.x
        else:
            if ref_changed:
                solver.update(q=self._q, l=self._l, u=self._u, Ax=self._ax)
            else:
                solver.update(l=self._l, u=self._u, Ax=self._ax)
            if self._last_x is not None and p.warm_start:
                solver.warm_start(x=self._last_x[self._shift_x])
            res = solver.solve(raise_error=False)
            info = res.info
            status = info.status_val
            sol = res.x
        if status == self._sigint:
            # OSQP's C code catches a SIGINT that arrives during a solve and only reports it;
            # hand it back to the process so its owner (rclpy, a script) stops as asked.
            signal.raise_signal(signal.SIGINT)
        if (status == self._solved or status == self._inaccurate) and math.isfinite(sol.sum()):
            self._last_x = sol
            return self._from_solution(t_start, sol, info, u0, u_prev, status)
        # A failed solve's iterate (NaN for infeasible/unsolved) must not seed the next warm
        # start, or every later solve would start from it and fail too.
        self._last_x = None
        return self._fallback(t_start, xi0, u0, u_prev, info)

    # ------------------------------------------------------------------------ internals
    def _stage_models_current(self, xi0, w):
        """One model (about x_k) over the whole horizon: the paper's successive linearisation."""
        p = self.params
        s, c, e2 = linearize(xi0, self.plant, w)
        a_d, b_d, e_d = discretize(s, c, e2, self.plant.b, p.ts, p.discretization)
        a00, a01, a10, a11 = a_d.ravel().tolist()
        b0, b1 = b_d.tolist()
        e0, e1 = e_d.tolist()
        v = (-a00, -a01, -b0, -a10, -a11, -b1)
        x0, v0, u0 = xi0
        r0 = e0 + a00 * x0 + a01 * v0 + b0 * u0
        r1 = e1 + a10 * x0 + a11 * v0 + b1 * u0
        if p.linearization == 'trajectory':  # no fresh plan yet: the same model at every stage
            n_h = self._n_h
            self._src[:6 * n_h].reshape(n_h, 6)[:] = v
            self._srcr[:2 * n_h].reshape(n_h, 2)[:] = (e0, e1)
            self._srcr[2 * n_h:2 * n_h + 3] = (r0, r1, u0)
        else:
            self._src[:6] = v
            self._srcr[:5] = (e0, e1, r0, r1, u0)
        self._src.take(self._amap, out=self._ax)
        self._srcr.take(self._rmap, out=self._rhs)
        self._rhs_u[:] = self._rhs

    def _stage_models_trajectory(self, xi0, w):
        """A model per stage along the previous plan shifted by one (RTI style)."""
        p = self.params
        plant = self.plant
        plan = self._plan
        n_h = self._n_h
        src = self._src
        srcr = self._srcr
        for i in range(n_h):
            # Stage i maps xi_i -> xi_{i+1}: linearise about the old plan's prediction of x_i,
            # which is its xi_{i+1}; stage 0 about the measurement.
            x_bar = xi0 if i == 0 else plan[i + 1]
            s, c, e2 = linearize(x_bar, plant, w)
            a_d, b_d, e_d = discretize(s, c, e2, plant.b, p.ts, p.discretization)
            a00, a01, a10, a11 = a_d.ravel().tolist()
            b0, b1 = b_d.tolist()
            e0, e1 = e_d.tolist()
            src[6 * i:6 * i + 6] = (-a00, -a01, -b0, -a10, -a11, -b1)
            srcr[2 * i:2 * i + 2] = (e0, e1)
            if i == 0:
                x0, v0, u0 = xi0
                srcr[2 * n_h:2 * n_h + 3] = (e0 + a00 * x0 + a01 * v0 + b0 * u0,
                                             e1 + a10 * x0 + a11 * v0 + b1 * u0, u0)
        src.take(self._amap, out=self._ax)
        srcr.take(self._rmap, out=self._rhs)
        self._rhs_u[:] = self._rhs

    def _from_solution(self, t_start, sol, info, u0, u_prev, status):
        p = self.params
        n_h = self._n_h
        i_du = self._i_du
        du = sol[i_du]
        if du > p.du_max:
            du = p.du_max
        elif du < -p.du_max:
            du = -p.du_max
        u = ctl.saturate(u0 + du, self.plant.u_max)
        pred = np.concatenate((self._xi0, sol[:i_du])).reshape(n_h + 1, 3)
        slack = float(sol[self._i_s:].max())
        if slack <= self._slack_tol:  # solver round-off, not a relaxed bound
            slack = 0.0
        self._plan = pred
        self._plan_age = 0
        if status == self._solved:
            st, msg = ctl.STATUS_SOLVED, ''
        else:
            st, msg = ctl.STATUS_INACCURATE, 'OSQP: solved inaccurate (residuals within 10x eps)'
        if slack > 0.0:
            msg = (msg + '; ' if msg else '') + f'soft: state bounds relaxed by up to {slack:.3g}'
        return ctl.ControlResult(
            u=u, du=u - u_prev, status=st, source=ctl.SOURCE_QP,
            solve_time=time.perf_counter() - t_start, iterations=int(info.iter),
            cost=float(info.obj_val) + self._const, slack=slack, predicted=pred, message=msg)

    def _fallback(self, t_start, xi0, u0, u_prev, info):
        p = self.params
        u_max = self.plant.u_max
        why = f'OSQP status {info.status!r} after {info.iter} iterations'
        plan = self._plan
        if plan is not None and self._plan_age + 1 < self._n_h:
            self._plan_age += 1
            k = self._plan_age
            u_plan = float(plan[k + 1, 2])  # the input the old plan applies k samples later
            du = min(max(u_plan - u0, -p.du_max), p.du_max)
            u = ctl.saturate(u0 + du, u_max)
            pred = np.vstack((plan[k:], np.repeat(plan[-1:], k, axis=0)))
            pred[0] = xi0
            return ctl.ControlResult(
                u=u, du=u - u_prev, status=ctl.STATUS_FALLBACK_SHIFTED,
                source=ctl.SOURCE_SHIFTED_PLAN, solve_time=time.perf_counter() - t_start,
                iterations=int(info.iter), predicted=pred,
                message=f'{why}: move {k} of the previous plan')
        self._plan = None
        _, k_gain = self._lqr(self._ref_key[0])
        du = -float(k_gain[0] @ (xi0 - self._xi_ref))
        if not math.isfinite(du):
            du = ctl.SAFE_TORQUE - u0
        du = min(max(du, -p.du_max), p.du_max)
        u = ctl.saturate(u0 + du, u_max)
        return ctl.ControlResult(
            u=u, du=u - u_prev, status=ctl.STATUS_FALLBACK_SAFE, source=ctl.SOURCE_SAFE_LAW,
            solve_time=time.perf_counter() - t_start, iterations=int(info.iter),
            message=f'{why}: no plan left, saturated LQR safe law')

    @property
    def safe_gain(self):
        """The safe law's gain K (1x3) at the current reference: du = -K (xi - xi_ref)."""
        if self._sched is not None:
            return self._sched.active_controller.safe_gain
        return self._lqr(self._ref_key[0])[1]

    # ------------------------------------------------------------- adaptive schedule
    @property
    def schedule_entry(self):
        """Active schedule entry ('far' or 'near'); None for schedule='fixed'."""
        return None if self._sched is None else self._sched.active

    @property
    def schedule_entries(self):
        """{entry name: its fixed-schedule MpcController}; {} for schedule='fixed'."""
        return {} if self._sched is None else dict(self._sched.entries)

    @property
    def switch_count(self):
        """Schedule switches since the last reset (0 for schedule='fixed')."""
        return 0 if self._sched is None else self._sched.switches

    def switch_radii(self, ref=_DEFAULT_REF):
        """(rho_enter, rho_exit, rho_adm) in rad at ``ref``; None for schedule='fixed'."""
        return None if self._sched is None else self._sched.radii(ref)[:3]


class _Schedule:
    """schedule='adaptive': a 'far' and a 'near' fixed-schedule MPC, switched on rho.

    Both QPs are built once here (each its own OSQP workspace and sparsity, nothing is rebuilt
    at a switch). Before each solve the operating condition rho (``operating_radius``) of the
    measurement is compared with rho_enter = switch_enter * rho_adm and rho_exit =
    switch_exit * rho_adm (``admissible_radius`` of the near entry at the reference, cached
    per reference): far -> near when rho < rho_enter, near -> far when rho > rho_exit. The
    switch is bumpless by construction (u_prev, the applied torque, is the QP's initial input
    state, so |du| <= du_max holds at the switch too); the incoming entry inherits the
    outgoing plan (for its fallback and the 'trajectory' linearisation) and a warm start
    mapped from the outgoing solution.
    """

    def __init__(self, plant, params):
        self.plant = plant
        base = params.replace(schedule='fixed')
        near = base.replace(horizon=params.near_horizon,
                            r_du=params.r_du * params.near_r_du_scale)
        self.params = params
        self.entries = {'far': MpcController(plant, base), 'near': MpcController(plant, near)}
        self._scale = radius_scale(plant)
        self._radii_cache = {}
        self._tags = {name: f'schedule: {name} (N={c.params.horizon})'
                      for name, c in self.entries.items()}
        self.active = 'far'
        self.switches = 0

    @property
    def active_controller(self):
        return self.entries[self.active]

    def radii(self, ref):
        """(rho_enter, rho_exit, rho_adm, u_ref) at ``ref`` (cached)."""
        key = (ref.alpha, ref.load_torque)
        hit = self._radii_cache.get(key)
        if hit is None:
            if len(self._radii_cache) > 64:
                self._radii_cache.clear()
            p = self.params
            adm = admissible_radius(self.plant, self.entries['near'].params, ref.alpha,
                                    ref.load_torque)
            u_ref = reference_input(self.plant, ref.alpha, ref.load_torque)
            hit = (p.switch_enter * adm, p.switch_exit * adm, adm, u_ref)
            self._radii_cache[key] = hit
        return hit

    def reset(self, u_applied):
        for c in self.entries.values():
            c.reset(u_applied)
        self.active = 'far'
        self.switches = 0

    def compute(self, t, x, u_prev, ref):
        t_start = time.perf_counter()
        switched = ''
        try:
            a0 = float(x[ALPHA])
            v0 = float(x[ALPHA_DOT])
            u0 = float(u_prev)
            usable = (len(x) == 2 and abs(a0) <= _STATE_LIMIT and abs(v0) <= _STATE_LIMIT
                      and math.isfinite(u0))
        except (TypeError, ValueError, IndexError):
            usable = False
        if usable:  # else the entry reports invalid_state; the schedule stays as it is
            r_in, r_out, _, u_ref = self.radii(ref)
            sc = self._scale
            e = a0 - ref.alpha
            v = v0 * sc[1]
            w = (ctl.saturate(u0, self.plant.u_max) - u_ref) * sc[2]
            rho = math.sqrt(e * e + v * v + w * w)
            if self.active == 'far' and rho < r_in:
                switched = self._switch('near', rho)
            elif self.active == 'near' and rho > r_out:
                switched = self._switch('far', rho)
        res = self.entries[self.active].compute(t, x, u_prev, ref)
        tag = switched or self._tags[self.active]
        msg = f'{res.message}; {tag}' if res.message else tag
        return replace(res, message=msg, solve_time=time.perf_counter() - t_start)

    def _switch(self, to, rho):
        src = self.entries[self.active]
        dst = self.entries[to]
        dst._plan = _resize_plan(src._plan, dst._n_h)
        dst._plan_age = src._plan_age
        if src._last_x is None:
            dst._last_x = None
        else:
            dst._last_x = src._last_x[_stage_map(src._n_h, dst._n_h)]
        tag = (f'schedule: {self.active} -> {to} (N={dst._n_h}) at rho = {rho:.4g} rad')
        self.active = to
        self.switches += 1
        return tag


def _resize_plan(plan, n_h):
    """A plan (N_src+1, 3) cut or padded (last row repeated) to (n_h+1, 3); None stays."""
    if plan is None:
        return None
    if len(plan) >= n_h + 1:
        return plan[:n_h + 1].copy()
    return np.vstack((plan, np.repeat(plan[-1:], n_h + 1 - len(plan), axis=0)))


def _stage_map(n_src, n_dst):
    """Index into a horizon-n_src solution giving a horizon-n_dst one (stage i <- min(i, end)).

    Layout of both: [xi (3 per stage) | du (1) | s (2)] (see the module docstring).
    """
    idx = []
    for start, width in ((0, 3), (3 * n_src, 1), (4 * n_src, 2)):  # blocks in the same order
        for i in range(n_dst):
            k = start + width * min(i, n_src - 1)
            idx.extend(range(k, k + width))
    return np.array(idx, dtype=np.intp)


def _shift_index(blocks, n_h, size):
    """Index array that shifts each block (start, width per stage) one stage earlier."""
    idx = np.arange(size)
    for start, width in blocks:
        for i in range(n_h):
            src = start + width * min(i + 1, n_h - 1)
            idx[start + width * i:start + width * (i + 1)] = np.arange(src, src + width)
    return idx


def _csc_with_positions(rows, cols, vals, shape):
    """CSC matrix of the entries plus, for each entry, its index in the CSC data array.

    Entries are tagged 1..nnz before conversion so explicit zeros keep their slot and each
    entry's position is known; the real values are written afterwards.
    """
    nnz = len(rows)
    tags = np.arange(1, nnz + 1, dtype=float)
    mat = sparse.csc_matrix((tags, (np.asarray(rows), np.asarray(cols))), shape=shape)
    mat.sort_indices()
    if mat.nnz != nnz:
        raise AssertionError('duplicate entries in the QP pattern')
    pos = np.empty(nnz, dtype=np.int64)
    pos[mat.data.astype(np.int64) - 1] = np.arange(nnz)
    mat.data = np.asarray(vals, dtype=float)[mat.data.astype(np.int64) - 1]
    return mat, pos
