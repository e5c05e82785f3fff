"""The MPC's sparse delta-u QP on OSQP (backend 'osqp'; interface: belt_core.mpc_qp).

Decision vector (n = 6N), built once; per step only l, u, the dynamics values of A (and q when
the reference changes, P's terminal block when the Riccati target changes):

    z = [ xi_1 (3), ..., xi_N (3) | du_0, ..., du_{N-1} (N) | s_1 (2), ..., s_N (2) ]
         cols 0 .. 3N-1             cols 3N .. 4N-1            cols 4N .. 6N-1

Constraint rows (m = 11N):

    0   .. 3N-1   dynamics  xi_i - Abar xi_{i-1} - Bbar du_{i-1} = ebar  (i=1: rhs += Abar xi_0)
    3N  .. 4N-1   -du_max <= du_i <= du_max
    4N  .. 5N-1   -u_max <= xi_i[2] (= u_{i-1}) <= u_max
    5N  .. 7N-1   xi_i[j] + s_ij >= -x_max_j        (j = alpha, alpha_dot)
    7N  .. 9N-1   xi_i[j] - s_ij <= x_max_j
    9N  .. 11N-1  s_ij >= 0

Each stored entry of A has a source, a constant (+1 / -1) or one value of a stage model
v_i = -[a00, a01, b0, a10, a11, b1]; per step the whole data array is gathered by one np.take
from a short source vector ([v (6), 1, -1] for 'current', [v_0, ..., v_{N-1}, 1, -1] for
'trajectory'). compute() calls OSQP's compiled solver object (update_data_vec,
update_data_mat, warm_start, solve: the calls of OSQP.update / OSQP.solve(raise_error=False)
minus their per-call Python work) where it exists (``use_ext``), else the public API.
Warm start: the previous primal solution shifted by one stage.

Accuracy: OSQP stops at eps_abs + eps_rel * max(|Px|, |A'y|, |q|) on the dual residual; the
slack cost rho = 1e4 in q makes that tolerance 0.1 at eps_rel = 1e-5, which is why the answer
at default settings can be far from the optimum (docs/mpc.md, "Solvers", has the numbers).
"""

import math
import signal

import numpy as np
import osqp
from scipy import sparse

from belt_core import controller as ctl
from belt_core.mpc_qp import QpSolution

SLACK_TOL_FACTOR = 10.0  # a slack counts when it exceeds 10x the solver tolerance
_EXT_API = ('update_data_vec', 'update_data_mat', 'warm_start', 'solve', 'info', 'solution')


class OsqpSparseQp:
    """The sparse QP on one OSQP workspace (see the module docstring for the layout)."""

    name = 'osqp'
    use_ext = True

    def __init__(self, plant, params):
        p = params
        self.params = p
        n_h = p.horizon
        self._n_h = n_h
        i_du, i_s, n, m = 3 * n_h, 4 * n_h, 6 * n_h, 11 * n_h
        self._i_du, self._i_s, self._n, self._m = i_du, i_s, n, m

        def col_xi(i, j):  # i = 1..N
            return 3 * (i - 1) + j

        def col_s(i, j):
            return i_s + 2 * (i - 1) + j

        self._traj = traj = p.linearization == 'trajectory'
        n_src = 6 * n_h if traj else 6
        rows, cols, srcs = [], [], []

        def add(r, c, src):
            rows.append(r)
            cols.append(c)
            srcs.append(src)

        one, minus = n_src, n_src + 1
        for i in range(n_h):  # stage i: rows of xi_{i+1}
            base, off = 3 * i, (6 * i if traj else 0)
            for j in range(3):
                add(base + j, col_xi(i + 1, j), one)
            for j in range(2):
                if i >= 1:
                    for c in range(3):
                        add(base + j, col_xi(i, c), off + 3 * j + c)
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
        self._src = np.full(n_src + 2, -1.0)  # placeholder model until the first update()
        self._src[one] = 1.0
        a_mat, pos = _csc_with_positions(rows, cols, self._src[srcs], (m, n))
        self._amap = np.empty(len(rows), dtype=np.intp)
        self._amap[pos] = srcs
        self._ax = a_mat.data.copy()
        # Dynamics right-hand side (l = u on rows 0..3N-1), gathered the same way from
        # srcr = [e_0 (2), ..., e_{N-1} (2) ('trajectory'; one e for 'current'), r0, r1, u_prev, 0]
        # with r = A_d x_0 + B_d u_prev + e_0 (the known part of stage 0).
        n_e = 2 * n_h if traj else 2
        self._n_e = n_e
        self._srcr = np.zeros(n_e + 4)
        rmap = np.empty(3 * n_h, dtype=np.intp)
        for i in range(n_h):
            off = 2 * i if traj else 0
            rmap[3 * i:3 * i + 3] = (n_e, n_e + 1, n_e + 2) if i == 0 else (off, off + 1, n_e + 3)
        self._rmap = rmap
        self._shift_x = _shift_index([(0, 3), (i_du, 1), (i_s, 2)], n_h, n)
        self._last_x = None

        # P (upper triangle): stage Q on y, terminal (3x3 block, set by set_reference), r, rho.
        prow, pcol, pval = [], [], []
        for i in range(1, n_h):
            for j, w in ((0, p.q_alpha), (1, p.q_alpha_dot)):
                prow.append(col_xi(i, j))
                pcol.append(col_xi(i, j))
                pval.append(2.0 * w)
        term_pos = len(prow)
        iu = np.triu_indices(3)
        for j, k in zip(*iu):
            prow.append(col_xi(n_h, j))
            pcol.append(col_xi(n_h, k))
            pval.append(1.0)
        for i in range(n_h):
            prow.append(i_du + i)
            pcol.append(i_du + i)
            pval.append(2.0 * p.r_du)
        for k in range(2 * n_h):
            prow.append(i_s + k)
            pcol.append(i_s + k)
            pval.append(2.0 * p.soft_penalty)
        p_mat, ppos = _csc_with_positions(prow, pcol, pval, (n, n))
        self._px = p_mat.data
        self._px_term_idx = ppos[term_pos:term_pos + 6]
        self._w_term = None

        inf = osqp.OSQP().constant('OSQP_INFTY')  # OSQP's infinity; these bounds never change
        self._l = np.zeros(m)
        self._u = np.zeros(m)
        xmax = np.tile([p.alpha_max, p.alpha_dot_max], n_h)
        for lo, hi, rng in ((-p.du_max, p.du_max, slice(3 * n_h, 4 * n_h)),
                            (-plant.u_max, plant.u_max, slice(4 * n_h, 5 * n_h)),
                            (-xmax, inf, slice(5 * n_h, 7 * n_h)),
                            (-inf, xmax, slice(7 * n_h, 9 * n_h)), (0.0, inf, slice(9 * n_h, m))):
            self._l[rng] = lo
            self._u[rng] = hi
        self._q = np.zeros(n)
        self._q[i_s:] = p.soft_penalty
        self._q_xi = self._q[:3 * n_h].reshape(n_h, 3)
        self._wq = np.tile([p.q_alpha, p.q_alpha_dot, 0.0], (n_h, 1))
        self._wq[-1] = 0.0  # the terminal stage is weighted by w_term
        self._const = 0.0
        self._q_changed = True
        self._xi0 = np.zeros(3)

        self._settings = dict(verbose=False, eps_abs=p.eps_abs, eps_rel=p.eps_rel,
                              max_iter=p.max_iter, polishing=p.polishing,
                              warm_starting=p.warm_start)
        if p.time_limit > 0.0:
            self._settings['time_limit'] = p.time_limit
        self._mats = (p_mat, a_mat)
        self._solver = None  # set up by the first set_reference (P's terminal block known)
        self._ext = None
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._inaccurate = osqp.SolverStatus.OSQP_SOLVED_INACCURATE
        self._sigint = osqp.SolverStatus.OSQP_SIGINT
        # Slacks below this are round-off (OSQP's primal residual is within eps).
        self._slack_tol = SLACK_TOL_FACTOR * max(p.eps_abs, p.eps_rel)

    def _setup(self):
        p_mat, a_mat = self._mats
        self._solver = osqp.OSQP()
        self._solver.setup(p_mat, self._q, a_mat, self._l, self._u, **self._settings)
        ext = getattr(self._solver, '_solver', None)
        self._ext = ext if self.use_ext and all(hasattr(ext, a) for a in _EXT_API) else None

    def set_reference(self, xi_ref, w_term):
        """q and the constant for target xi_ref; P's terminal block when w_term changed."""
        if self._w_term is None or not np.array_equal(w_term, self._w_term):
            self._px[self._px_term_idx] = 2.0 * w_term[np.triu_indices(3)]
            self._w_term = w_term.copy()
            if self._solver is not None:
                self._solver.update(Px=self._px)
        self._q_xi[:] = -2.0 * self._wq * xi_ref
        self._q_xi[-1] = -2.0 * (w_term @ xi_ref)
        self._const = float(np.sum(self._wq * xi_ref * xi_ref) + xi_ref @ w_term @ xi_ref)
        self._q_changed = True
        if self._solver is None:
            self._setup()

    def update(self, xi0, a, b, e):
        """Write this step's model(s) into A's data and the dynamics rows of l = u."""
        self._xi0[:] = xi0
        k = len(a) if a.ndim == 3 else 1
        n_h = self._n_h
        n_v = 6 * n_h if self._traj else 6
        v = self._src[:n_v].reshape(-1, 6)
        v[:, 0:2] = -a[:k, 0]
        v[:, 2] = -b[:k, 0]
        v[:, 3:5] = -a[:k, 1]
        v[:, 5] = -b[:k, 1]
        self._srcr[:self._n_e].reshape(-1, 2)[:] = e[:k]
        r = a[0] @ xi0[:2] + b[0] * xi0[2] + e[0]
        self._srcr[self._n_e:self._n_e + 3] = (r[0], r[1], xi0[2])
        self._src.take(self._amap, out=self._ax)
        rhs = self._l[:3 * n_h]
        self._srcr.take(self._rmap, out=rhs)
        self._u[:3 * n_h] = rhs

    def solve(self):
        """Solve with the current data; the status is OSQP's, mapped (QpSolution)."""
        q = self._q if self._q_changed else None
        self._q_changed = False
        warm = self._last_x is not None and self.params.warm_start
        if self._ext is not None:
            ext = self._ext
            rc = ext.update_data_vec(q, self._l, self._u)
            rc |= ext.update_data_mat(None, None, self._ax, None)
            if warm:
                ext.warm_start(self._last_x[self._shift_x], None)
            rc |= ext.solve()
            info = ext.info
            status = info.status_val if rc == 0 else osqp.SolverStatus.OSQP_UNSOLVED
            sol = ext.solution.x
        else:
            solver = self._solver
            if q is not None:
                solver.update(q=q, l=self._l, u=self._u, Ax=self._ax)
            else:
                solver.update(l=self._l, u=self._u, Ax=self._ax)
            if warm:
                solver.warm_start(x=self._last_x[self._shift_x])
            res = solver.solve(raise_error=False)
            info = res.info
            status = info.status_val
            sol = res.x
        if status == self._sigint:
            # OSQP's C code catches a SIGINT that arrives during a solve and only reports it;
            # hand it back to the process so its owner (rclpy, a script) stops as asked.
            signal.raise_signal(signal.SIGINT)
        own = info.update_time + info.solve_time + info.polish_time
        if (status != self._solved and status != self._inaccurate) or not math.isfinite(sol.sum()):
            # A failed iterate (NaN for infeasible/unsolved) must not seed the next warm start.
            self._last_x = None
            return QpSolution('', iterations=int(info.iter), solver_time=own,
                              message=f'OSQP status {info.status!r} after {info.iter} iterations')
        self._last_x = sol
        pred = np.concatenate((self._xi0, sol[:self._i_du])).reshape(self._n_h + 1, 3)
        slack = float(sol[self._i_s:].max())
        if slack <= self._slack_tol:  # solver round-off, not a relaxed bound
            slack = 0.0
        if status == self._solved:
            st, msg = ctl.STATUS_SOLVED, ''
        else:
            st, msg = ctl.STATUS_INACCURATE, 'OSQP: solved inaccurate (residuals within 10x eps)'
        return QpSolution(st, float(sol[self._i_du]), pred, slack,
                          float(info.obj_val) + self._const, int(info.iter), own, msg)

    def limit_iterations(self, max_iter):
        """Change the iteration limit in place (fault injection; a rebuild restores it)."""
        self._solver.update_settings(max_iter=int(max_iter))

    def reset(self):
        """Forget the warm start (primal and dual)."""
        self._solver.warm_start(x=np.zeros(self._n), y=np.zeros(self._m))
        self._last_x = None

    def take_warm_start(self, other):
        """Warm start from another OSQP backend's last solution (stage-mapped); else cold."""
        x = getattr(other, '_last_x', None)
        self._last_x = None if x is None else x[_stage_map(other._n_h, self._n_h)]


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
