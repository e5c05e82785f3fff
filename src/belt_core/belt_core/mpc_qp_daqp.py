"""The MPC's condensed delta-u QP on DAQP (backend 'daqp'; interface: belt_core.mpc_qp).

Condensing (model.md 4.4): the predictions are xi = xf + G dU (xi = [xi_1; ...; xi_N], 3N
values; xf the free response with the affine terms and u_prev; G lower block-triangular, block
(i, j) = Abar^(i-1-j) Bbar for one model, the product of the stage models for 'trajectory').
With W = blkdiag(W_1, ..., W_N) (mpc_qp) and dx = xf - xi_ref stacked:

    min 1/2 dU' H dU + f' dU + rho (1's + s's)     H = 2 (G' W G + r_du I),  f = 2 G' W dx
    -du_max <= dU <= du_max                        (simple bounds, first N rows of DAQP's bounds)
    -u_max - u_prev <= L dU <= u_max - u_prev      (L: lower-triangular ones; N rows, hard)
    -y_max - yf <= Gy dU <= y_max - yf             (Gy: the alpha, alpha_dot rows of G; soft)

DAQP's soft constraints stand for the slacks: a violated soft row costs w s + s^2 / (2 rho_s)
per row, so w = rho and rho_s = 1 / (2 rho) give the slack cost rho (s + s^2) of the sparse QP
exactly (per-row weights set through Model.soft_weights: the global settings alone were
measured wrong on the wrist_belt QP). A dual active-set method ends on the exact optimum of its
active set, so the answer is exact up to round-off (tests/core/test_mpc_qp.py: 1e-8 against
Clarabel at 1e-13). Warm start: DAQP keeps its working set from the previous solve.

Per step, for one model, the powers Abar^k come from log2(N) batched products (doubling), G is
gathered by one np.take from the N vectors Abar^k Bbar, and H, f, A are written into arrays
allocated once; DAQP's update() refactorises H and the constraint matrix in C.

``step_impl='compiled'`` (MpcParams; belt_native's MpcKernel on these same arrays): the
linearisation, condensing (G by its recursion, H in O(N^2) for one model) and extraction in C,
and ``step()``, which does the whole step, DAQP's update and solve included, in one call
from Python. After the first solve (which sets DAQP's Model up, settings and soft weights
included) the kernel calls DAQP's own C functions ``daqp_update_ldp`` and ``daqp_solve`` on
that Model's workspace (``MpcKernel.attach``; only for the daqp version ``DAQP_C_VERSION``
whose layout it knows, and after a self-test against ``Model.solve``): what ``Model.update``
and ``Model.solve`` do without their Python argument handling, plus DAQP's early exit when
the unconstrained optimum is feasible (the update flag its own set-up uses), which skips
inverting R and forming the constraint rows M = A R^-1 on most steps of a closed loop. Elsewhere it
calls the Model's methods (logged once). The numpy code here stays the reference; both agree
to round-off (tests/core/test_native_mpc.py). Where a stage needs the matrix exponential
(|s| Ts^2 tiny) the step runs on the reference path.
"""

import logging
import os
import time

import daqp
import numpy as np

from belt_core import controller as ctl
from belt_core import native
from belt_core.mpc_qp import QpSolution

SOFT = 8  # DAQP sense flag of a soft constraint
SLACK_TOL = 1e-5  # rad, rad/s: 10x DAQP's primal tolerance (1e-6); below it, round-off
_EXIT = {-1: 'primal infeasible', -2: 'cycling', -3: 'unbounded',
         -4: 'maximum iterations reached', -5: 'nonconvex',
         -6: 'overdetermined initial active set'}


_LOG = logging.getLogger(__name__)
DAQP_C_VERSION = '0.11.0'  # the daqp whose C layouts belt_native's attach() assumes
_daqp_c = {}


def _attach(kern, model, x, flag, its):
    """Let the kernel call DAQP's C functions on ``model`` (just set up and solved cold, with
    result x, flag, its): where the daqp wheel is the known version, attach() accepts the
    Model's layout and the same cold solve through the C functions gives the same answer;
    else the kernel keeps calling the Model's Python methods (logged once per process)."""
    why = _daqp_c.get('why')
    if why is None:
        why = _daqp_c['why'] = _daqp_version_problem()
    if not why:
        why = kern.attach(model, daqp.__file__)
    if not why:
        f2, its2, x2 = kern.direct(False, False)
        if f2 != flag or its2 != its or not np.allclose(x2, x, rtol=1e-9, atol=1e-12):
            kern.detach()
            why = (f'the self-test of the C call disagrees with Model.solve (flag {f2} / '
                   f'{flag}, iterations {its2} / {its})')
    if why and not _daqp_c.get('told'):
        _daqp_c['told'] = True
        _LOG.warning('DAQP through its Python Model (not its C functions): %s', why)


def _daqp_version_problem():
    """'' when the loaded daqp module is DAQP_C_VERSION's, else why not. From the name of the
    dist-info folder beside the module (one directory listing, about 0.1 ms; the version
    lookup of importlib.metadata scans every installed package, about 8 ms, which would land
    in a control loop's first cycle)."""
    where = os.path.dirname(os.path.abspath(daqp.__file__))
    try:
        infos = sorted(n for n in os.listdir(where)
                       if n.startswith('daqp-') and n.endswith('.dist-info'))
    except OSError as exc:
        infos = [f'none readable ({exc})']
    if infos == [f'daqp-{DAQP_C_VERSION}.dist-info']:
        return ''
    return (f'the daqp module is not the installed release {DAQP_C_VERSION}, whose C layout is '
            f'known (dist-info beside it: {", ".join(infos) or "none"})')


class DaqpCondensedQp:
    """The condensed QP on one DAQP workspace (see the module docstring)."""

    name = 'daqp'

    def __init__(self, plant, params):
        p = params
        self.params = p
        n_h = p.horizon
        self._n_h = n_h
        self._u_max = plant.u_max
        self._r2 = 2.0 * p.r_du
        self._rho = p.soft_penalty
        # G[3i + r, j] = g_{i-j}[r] (j <= i), else 0: an index into gext = [g_0 .. g_{N-1}, 0].
        i, r, j = np.meshgrid(np.arange(n_h), np.arange(3), np.arange(n_h), indexing='ij')
        idx = np.where(i >= j, 3 * (i - j) + r, 3 * n_h).reshape(3 * n_h, n_h)
        self._rows_y = np.array([3 * i + r for i in range(n_h) for r in range(2)])
        self._idx = idx
        self._gext = np.zeros(3 * n_h + 1)
        self._g = self._gext[:3 * n_h].reshape(n_h, 3)
        self._pw = np.zeros((n_h + 1, 3, 3))
        self._pw[0] = np.eye(3)
        self._ab = np.eye(3)
        self._bb = np.ones(3)
        self._eb = np.zeros(3)
        self._he = np.zeros((n_h, 3))
        self._xf = np.zeros((n_h, 3))
        self._gm = np.zeros((3 * n_h, n_h))
        self._wg = np.zeros((3 * n_h, n_h))
        self._h = np.zeros((n_h, n_h))
        self._f = np.zeros(n_h)
        self._dx = np.zeros(3 * n_h)
        self._wdx = np.zeros(3 * n_h)
        self._a = np.zeros((3 * n_h, n_h))
        self._a[:n_h] = np.tril(np.ones((n_h, n_h)))
        self._bl = np.zeros(4 * n_h)
        self._bu = np.zeros(4 * n_h)
        self._bl[:n_h] = -p.du_max
        self._bu[:n_h] = p.du_max
        self._y_max = np.tile([p.alpha_max, p.alpha_dot_max], n_h)
        self._sense0 = np.zeros(4 * n_h, dtype=np.int32)
        self._sense0[2 * n_h:] = SOFT
        self._wdiag = np.tile([p.q_alpha, p.q_alpha_dot, 0.0], n_h)
        self._wdiag[-3:] = 0.0  # the terminal stage is weighted by w_term
        self._w_term = np.zeros((3, 3))
        self._xr = np.zeros(3 * n_h)
        self._xi0 = np.zeros(3)
        self._model = None  # set up by the first update (it needs H and A)
        self._warm = False
        self._kern = None
        kern = native.resolve(p.step_impl)
        if kern is not None:
            self._ma = np.zeros((n_h, 2, 2))
            self._mb = np.zeros((n_h, 2))
            self._me = np.zeros((n_h, 2))
            self._kern = kern.MpcKernel(
                n_h, int(p.discretization == 'euler'), p.ts, plant.omega0_sq, plant.k2,
                plant.k3, 2.0 * plant.d * plant.mu, plant.b, p.q_alpha, p.q_alpha_dot,
                self._r2, plant.u_max, p.alpha_max, p.alpha_dot_max, self._rho, self._w_term,
                self._xr, self._ma, self._mb, self._me, self._gm, self._xf, self._h, self._f,
                self._a, self._bl, self._bu)
        self.step_impl = 'compiled' if self._kern is not None else 'reference'

    @property
    def warm(self):
        """Whether the next solve warm-starts from the last one's active set."""
        return self._warm

    @warm.setter
    def warm(self, value):
        self._warm = bool(value)

    def native_kernel(self):
        """The compiled step's kernel once DAQP is set up (by the first solve), else None."""
        return self._kern if self._model is not None else None

    def set_reference(self, xi_ref, w_term):
        """Target xi_ref (tiled over the horizon) and the terminal weight w_term (3x3)."""
        self._xr[:] = np.tile(xi_ref, self._n_h)
        self._w_term[:] = w_term

    def update(self, xi0, a, b, e):
        """Condense this step's model(s) into H, f, A and the bounds (module docstring)."""
        n_h = self._n_h
        self._xi0[:] = xi0
        if self._kern is not None:
            k = len(a) if a.ndim == 3 else 1
            self._ma[:k] = a
            self._mb[:k] = b
            self._me[:k] = e
            self._c0 = self._kern.condense(k, float(xi0[0]), float(xi0[1]), float(xi0[2]))
            return
        gm, xf = self._gm, self._xf
        if a.ndim == 3 and len(a) > 1:
            self._condense_stages(xi0, a, b, e)
        else:
            self._condense_one(xi0, a[0], b[0], e[0])
        wg = self._wg
        np.multiply(self._wdiag[:, None], gm, out=wg)
        np.matmul(self._w_term, gm[-3:], out=wg[-3:])
        np.matmul(gm.T, wg, out=self._h)
        self._h *= 2.0
        self._h.flat[::n_h + 1] += self._r2
        dx = self._dx
        np.subtract(xf.reshape(-1), self._xr, out=dx)
        np.matmul(wg.T, dx, out=self._f)
        self._f *= 2.0
        np.multiply(self._wdiag, dx, out=self._wdx)
        np.matmul(self._w_term, dx[-3:], out=self._wdx[-3:])
        self._c0 = float(dx @ self._wdx)
        gm.take(self._rows_y, axis=0, out=self._a[n_h:])
        yf = xf[:, :2].reshape(-1)
        u0 = xi0[2]
        self._bl[n_h:2 * n_h] = -self._u_max - u0
        self._bu[n_h:2 * n_h] = self._u_max - u0
        np.subtract(-self._y_max, yf, out=self._bl[2 * n_h:])
        np.subtract(self._y_max, yf, out=self._bu[2 * n_h:])

    def _condense_one(self, xi0, a, b, e):
        n_h = self._n_h
        ab, bb, eb, pw = self._ab, self._bb, self._eb, self._pw
        ab[:2, :2] = a
        ab[:2, 2] = b
        bb[:2] = b
        eb[:2] = e
        pw[1] = ab
        s = 1
        while s < n_h:  # pw[s + j] = pw[j] pw[s], j = 1..m: doubling
            m = min(s, n_h - s)
            np.matmul(pw[1:1 + m], pw[s], out=pw[s + 1:s + 1 + m])
            s += m
        np.matmul(pw[:n_h], bb, out=self._g)
        np.matmul(pw[:n_h], eb, out=self._he)
        np.cumsum(self._he, axis=0, out=self._he)
        np.matmul(pw[1:], xi0, out=self._xf)
        self._xf += self._he
        self._gext.take(self._idx, out=self._gm)

    def _condense_stages(self, xi0, a, b, e):
        n_h = self._n_h
        blk = np.zeros((3, n_h))
        fr = xi0.copy()
        ab = np.eye(3)
        for i in range(n_h):
            ab[:2, :2] = a[i]
            ab[:2, 2] = b[i]
            blk = ab @ blk
            blk[:2, i] += b[i]
            blk[2, i] += 1.0
            fr = ab @ fr
            fr[:2] += e[i]
            self._gm[3 * i:3 * i + 3] = blk
            self._xf[i] = fr

    def solve(self):
        """Solve with the current data (exit flag > 0: optimal, soft rows possibly relaxed)."""
        p = self.params
        n_h = self._n_h
        first = False
        t0 = time.perf_counter()
        if self._model is None:
            self._model = daqp.Model()
            self._model.settings = {'iter_limit': p.max_iter}
            self._model.setup(self._h, self._f, self._a, self._bu, self._bl, self._sense0)
            ones = np.ones(4 * n_h)
            self._model.soft_weights(ones / (2.0 * self._rho), ones / (2.0 * self._rho),
                                     ones * self._rho, ones * self._rho)
            if self._kern is not None:
                warm = dict(H=self._h, f=self._f, A=self._a, bupper=self._bu, blower=self._bl)
                self._kern.bind(self._model, warm, dict(warm, sense=self._sense0))
            first = True
        elif self._warm and p.warm_start:
            self._model.update(H=self._h, f=self._f, A=self._a, bupper=self._bu,
                               blower=self._bl)
        else:
            self._model.update(H=self._h, f=self._f, A=self._a, bupper=self._bu,
                               blower=self._bl, sense=self._sense0)
        x, _, flag, info = self._model.solve()
        own = time.perf_counter() - t0
        its = int(info['iterations'])
        if first and self._kern is not None:
            _attach(self._kern, self._model, x, flag, its)
        if flag <= 0 or not np.isfinite(x).all():
            self._warm = False
            why = _EXIT.get(flag, 'not solved')
            return QpSolution('', iterations=its, solver_time=own,
                              message=f'DAQP exit flag {flag} ({why}) after {its} iterations')
        if 0.0 < p.time_limit < own:  # DAQP's own time limit is not built into the wheel
            return QpSolution('', iterations=its, solver_time=own,
                              message=f'DAQP: time limit {p.time_limit:g} s exceeded '
                                      f'({own:.3g} s)')
        self._warm = True
        pred = np.empty((n_h + 1, 3))
        if self._kern is not None:
            xi0 = self._xi0
            cost, slack = self._kern.extract(x, pred, float(xi0[0]), float(xi0[1]),
                                             float(xi0[2]))
            if slack <= SLACK_TOL:
                slack = 0.0
            return QpSolution(ctl.STATUS_SOLVED, float(x[0]), pred, slack, cost, its, own, '')
        pred[0] = self._xi0
        np.matmul(self._gm, x, out=pred[1:].reshape(-1))
        pred[1:] += self._xf
        y = pred[1:, :2].reshape(-1)
        s = np.maximum(np.abs(y) - self._y_max, 0.0)
        # The sparse QP's objective: J of the plan, its slacks at their optimal values.
        d = pred[1:].reshape(-1) - self._xr
        wd = self._wdiag * d
        wd[-3:] = self._w_term @ d[-3:]
        cost = float(d @ wd + 0.5 * self._r2 * (x @ x) + self._rho * (s.sum() + s @ s))
        slack = float(s.max())
        if slack <= SLACK_TOL:  # round-off of a kept bound, not a relaxed one
            slack = 0.0
        return QpSolution(ctl.STATUS_SOLVED, float(x[0]), pred, slack, cost, its, own, '')

    def step(self, xi0, w, plan):
        """The whole step in C (step_impl='compiled'): linearise about xi0 (or, given ``plan``,
        stage i > 0 about its row i + 1), condense, DAQP's update and solve, extract. Returns
        the QpSolution, or None where the reference path must run (the first solve, which
        sets DAQP up; a stage that needs the matrix exponential)."""
        if self._model is None:
            return None
        pred = np.empty((self._n_h + 1, 3))
        out = self._kern.step(xi0[0], xi0[1], xi0[2], w, plan,
                              self._warm and self.params.warm_start, pred)
        if out is None:
            return None
        return self.solution_of(out, pred)

    def solution_of(self, out, pred):
        """The QpSolution of the kernel's step outcome ``out`` = (flag, iterations, own, du0,
        cost, slack) with the plan in ``pred`` (also for belt_core.simulate's native loop)."""
        p = self.params
        flag, its, own, du0, cost, slack = out
        if flag <= 0 or du0 != du0:  # not solved, or a non-finite x (du0 is nan then)
            self._warm = False
            why = _EXIT.get(flag, 'not solved')
            return QpSolution('', iterations=its, solver_time=own,
                              message=f'DAQP exit flag {flag} ({why}) after {its} iterations')
        if 0.0 < p.time_limit < own:
            return QpSolution('', iterations=its, solver_time=own,
                              message=f'DAQP: time limit {p.time_limit:g} s exceeded '
                                      f'({own:.3g} s)')
        self._warm = True
        if slack <= SLACK_TOL:
            slack = 0.0
        return QpSolution(ctl.STATUS_SOLVED, du0, pred, slack, cost, its, own, '')

    def limit_iterations(self, max_iter):
        """Change the iteration limit in place (fault injection; a rebuild restores it)."""
        self._model.settings = {'iter_limit': int(max_iter)}

    def reset(self):
        """Forget the working set: the next solve starts cold."""
        self._warm = False

    def take_warm_start(self, other):
        """DAQP's working set does not map between horizons: the next solve starts cold."""
        del other
        self._warm = False
