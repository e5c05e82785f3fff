"""Model predictive control of the belt torsion: references, warm start, fallback chain, schedule.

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
always feasible. The QP itself (construction, per-step update, solve) lives in its backend
(``belt_core.mpc_qp``: 'daqp' condensed, 'osqp' sparse; ``MpcParams.solver``).

Fallback chain (status, source): QP solved -> (solved, qp); OSQP 'solved inaccurate' (residuals
within 10x eps, accepted deliberately: the newest information beats an old plan) ->
(solved_inaccurate, qp); a failed solve or a non-finite solution -> the previous plan's next
input (fallback_shifted, shifted_plan) while it lasts (N-1 steps) -> the safe law
(fallback_safe, safe_law): saturated LQR state feedback du = -K (xi - xi_ref) of the delta-u
system linearised at the reference, with the MPC's own stage weights. Every u is finite and
|u| <= u_max; an unusable state gives SAFE_TORQUE with status invalid_state.
"""

from dataclasses import replace
import math
import time

import numpy as np

from belt_core import controller as ctl
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.model import disturbance_accel
from belt_core.mpc_model import admissible_radius
from belt_core.mpc_model import augmented_model  # noqa: F401 (public here since before)
from belt_core.mpc_model import lqr_delta_u
from belt_core.mpc_model import operating_radius  # noqa: F401
from belt_core.mpc_model import radius_scale
from belt_core.mpc_model import reference_input
from belt_core.mpc_params import LINEARIZATIONS  # noqa: F401
from belt_core.mpc_params import MPC_PRESETS  # noqa: F401
from belt_core.mpc_params import MpcParams
from belt_core.mpc_params import SCHEDULE_ENTRIES  # noqa: F401
from belt_core.mpc_params import SCHEDULES  # noqa: F401
from belt_core.mpc_params import SOLVERS  # noqa: F401
from belt_core.mpc_params import TERMINALS  # noqa: F401
from belt_core.mpc_qp import make_qp
from belt_core.mpc_qp import stage_models

_DEFAULT_REF = ctl.Reference()
_STATE_LIMIT = 1e6  # rad, rad/s: plausibility limit of the measured state (state_problem's)


class MpcController:
    """The MPC (see the module docstring); its QP is ``self.qp`` (a belt_core.mpc_qp backend)."""

    name = 'mpc'

    def __init__(self, plant, params=None):
        self.plant = plant
        self.params = params if params is not None else MpcParams()
        self._sched = None
        if self.params.schedule == 'adaptive':
            self._sched = _Schedule(plant, self.params)
        else:
            p = self.params
            self._n_h = n_h = p.horizon
            self._models = (np.zeros((n_h, 2, 2)), np.zeros((n_h, 2)), np.zeros((n_h, 2)))
            self._lqr_cache = {}
            self._ref_key = None
            self._xi0 = np.zeros(3)
            self.qp = make_qp(plant, p)
            # The DAQP backend's compiled step (step_impl='compiled', built): one call per step.
            self._fused = getattr(self.qp, 'step_impl', 'reference') == 'compiled'
            self._traj = p.linearization == 'trajectory'
            self._set_reference(_DEFAULT_REF)
        self.reset()

    def _lqr(self, alpha_ref):
        hit = self._lqr_cache.get(alpha_ref)
        if hit is None:
            if len(self._lqr_cache) > 64:
                self._lqr_cache.clear()
            hit = lqr_delta_u(self.plant, self.params, alpha_ref)
            self._lqr_cache[alpha_ref] = hit
        return hit

    def _set_reference(self, ref):
        """Hand a new target (and its terminal weight) to the QP; nothing when unchanged."""
        key = (ref.alpha, ref.load_torque)
        if key == self._ref_key:
            return
        p = self.params
        if p.terminal == 'riccati':
            w_term = self._lqr(ref.alpha)[0]
        else:
            w_term = np.diag([p.f_alpha, p.f_alpha_dot, 0.0])
        u_ref = reference_input(self.plant, ref.alpha, ref.load_torque)
        self._xi_ref = np.array([ref.alpha, 0.0, u_ref])
        self.qp.set_reference(self._xi_ref, w_term)
        self._ref_key = key

    def reset(self, u_applied=0.0):
        """Forget the plan and the solver's warm start; ``u_applied`` is applied now (N*m)."""
        if self._sched is not None:
            self._sched.reset(u_applied)
            return
        self._plan = None  # (N+1, 3) predicted augmented trajectory of the last good solve
        self._plan_age = 0
        self.qp.reset()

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
        # The actuator cannot apply more than u_max: clipping keeps the QP feasible.
        u0 = ctl.saturate(float(u_prev), self.plant.u_max)
        xi0 = self._xi0
        xi0[0] = a0
        xi0[1] = v0
        xi0[2] = u0
        self._set_reference(ref)
        w = disturbance_accel(self.plant, load_torque=ref.load_torque)
        fresh = self._plan if (self._plan_age == 0 and self._n_h > 1) else None
        sol = None
        if self._fused:
            sol = self.qp.step(xi0, w, fresh if self._traj else None)
        if sol is None:
            k = stage_models(self.plant, self.params, xi0, w, fresh, self._models)
            a, b, e = self._models
            self.qp.update(xi0, a[:k], b[:k], e[:k])
            sol = self.qp.solve()
        return self._finish(t_start, xi0, u0, u_prev, sol)

    def _finish(self, t_start, xi0, u0, u_prev, sol):
        """The result of a step whose QP gave ``sol`` (also belt_core.simulate's native loop,
        for a step whose QP the kernel solved and DAQP did not)."""
        self.last_solution = sol  # QpSolution (solver_time: benchmarks)
        if sol.status and math.isfinite(sol.du0):
            return self._from_solution(t_start, sol, u0, u_prev)
        return self._fallback(t_start, xi0, u0, u_prev, sol)

    # -- what belt_core.simulate's native loop uses: it runs this controller's steps in C and
    # hands the controller's state over before and after (bit-identical to compute()).

    def native_steps(self, ref):
        """(kernel, w) when the native loop may run this controller's steps at the target
        ``ref`` (set here), else None: a fixed schedule on the compiled DAQP step, no time
        limit (that needs the solver's time checked in Python). The kernel is None until the
        first solve has set DAQP up (Python runs that step)."""
        if (self._sched is not None or not self._fused or self.params.time_limit > 0.0):
            return None
        self._set_reference(ref)
        return self.qp.native_kernel(), disturbance_accel(self.plant, load_torque=ref.load_torque)

    @property
    def horizon(self):
        """N, the prediction horizon (a fixed schedule)."""
        return self._n_h

    def native_state(self):
        """(plan, plan_age, warm): the last good plan ((N+1, 3), None without one), its age in
        steps, and whether the solver warm-starts the next step."""
        return self._plan, self._plan_age, self.qp.warm

    def set_native_state(self, plan, plan_age, warm, solution=None):
        """Continue from the state the native loop left (``native_state``'s three) and, when
        its last step solved, that step's ``QpSolution``."""
        self._plan, self._plan_age = plan, int(plan_age)
        self.qp.warm = warm
        if solution is not None:
            self.last_solution = solution

    def finish_native_fallback(self, t_start, xi, u_prev, sol):
        """A step whose QP the native loop could not solve (``sol``), finished as
        ``compute`` finishes it (the shifted plan or the safe law): ``xi`` the augmented state
        (alpha, alpha_dot, u0), ``u_prev`` the torque applied, ``t_start`` the step's start
        (perf_counter s). Returns the ``ControlResult``."""
        xi0 = self._xi0
        xi0[:] = xi
        return self._finish(t_start, xi0, float(xi0[2]), u_prev, sol)

    def take_plan_from(self, other):
        """Continue from ``other``'s plan (resized to this horizon), its age and its warm
        start (the adaptive schedule's switch between its entries)."""
        self._plan = _resize_plan(other._plan, self._n_h)
        self._plan_age = other._plan_age
        self.qp.take_warm_start(other.qp)

    def _from_solution(self, t_start, sol, u0, u_prev):
        du_max = self.params.du_max
        du = min(max(sol.du0, -du_max), du_max)
        u = ctl.saturate(u0 + du, self.plant.u_max)
        self._plan = sol.predicted
        self._plan_age = 0
        msg = sol.message
        if sol.slack > 0.0:
            msg = ((msg + '; ') if msg else '') + (
                f'soft: state bounds relaxed by up to {sol.slack:.3g}')
        return ctl.ControlResult(
            u=u, du=u - u_prev, status=sol.status, source=ctl.SOURCE_QP,
            solve_time=time.perf_counter() - t_start, iterations=sol.iterations,
            cost=sol.cost, slack=sol.slack, predicted=sol.predicted, message=msg)

    def _fallback(self, t_start, xi0, u0, u_prev, sol):
        p = self.params
        u_max = self.plant.u_max
        why = sol.message or 'non-finite solution'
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
                iterations=sol.iterations, predicted=pred,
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
            solve_time=time.perf_counter() - t_start, iterations=sol.iterations,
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

    Both QPs are built once here (each its own solver workspace and sparsity, nothing is rebuilt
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
        dst.take_plan_from(src)
        tag = (f'schedule: {self.active} -> {to} (N={dst.horizon}) at rho = {rho:.4g} rad')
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
