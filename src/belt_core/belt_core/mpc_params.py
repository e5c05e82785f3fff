"""MPC settings and presets (model.md sections 4, 7 and 10; docs/mpc.md).

``MpcParams`` is the one frozen, validated set of MPC settings; ``MPC_PRESETS`` maps a preset
name to a function plant -> MpcParams. ``solver`` picks the QP backend (``belt_core.mpc_qp``):
'daqp' (condensed delta-u QP, dual active set: exact up to round-off) or 'osqp' (the sparse QP
on OSQP's ADMM, accurate to eps_abs / eps_rel). eps_abs, eps_rel and polishing are OSQP's
settings; max_iter, time_limit and warm_start apply to both. Each preset's default solver was
chosen by measurement (docs/mpc.md, "Solvers"). ``step_impl`` (belt_core.native) picks who runs
the DAQP backend's linearisation, condensing and extraction: 'compiled' (C, belt_native; equal
to the reference to round-off, tests/core/test_native_mpc.py) or 'reference' (numpy).
"""

from dataclasses import dataclass
from dataclasses import fields
from dataclasses import replace
import math

import numpy as np

from belt_core.linearize import DISCRETIZATIONS
from belt_core.native import STEP_IMPLS
from belt_core.params import check_choice
from belt_core.params import check_nonnegative
from belt_core.params import check_positive
from belt_core.params import check_range
from belt_core.params import ParameterError

TERMINALS = ('weights', 'riccati')
LINEARIZATIONS = ('current', 'trajectory')
SCHEDULES = ('fixed', 'adaptive')
SCHEDULE_ENTRIES = ('far', 'near')  # the adaptive schedule's table (belt_core.mpc._Schedule)
SOLVERS = ('daqp', 'osqp')  # QP backends (belt_core.mpc_qp_daqp, belt_core.mpc_qp_osqp)
MAX_HORIZON = 1000
MAX_SWITCH_FRACTION = 10.0  # upper limit of switch_enter / switch_exit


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
    solver: str = 'daqp'  # QP backend: 'daqp' (condensed, exact) or 'osqp' (sparse, ADMM)
    eps_abs: float = 1e-5  # OSQP absolute tolerance
    eps_rel: float = 1e-5  # OSQP relative tolerance
    max_iter: int = 4000  # iteration limit of the solver
    time_limit: float = 0.0  # s, solver time limit per solve; 0 = none
    polishing: bool = False  # OSQP solution polishing
    warm_start: bool = True  # warm start from the previous solution (OSQP) / active set (DAQP)
    step_impl: str = 'compiled'  # DAQP backend's step: 'compiled' (C) or 'reference' (numpy)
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
        check_choice('solver', self.solver, SOLVERS)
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
        check_choice('step_impl', self.step_impl, STEP_IMPLS)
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


def wrist_belt_preset(plant):
    """The physical belt (model.md 6.2: a 69.5 Hz torsion mode) at Ts = 1 ms (docs/results.md).

    Horizon in time: 20 ms, about 1.4 periods of the mode, with the Riccati terminal cost-to-go
    beyond it. Weights and bounds in the belt's units: the energy-like stage cost of
    ``recommended`` normalised to 1 mrad (q_alpha = 1/(1e-3 rad)^2), r_du = 1/(0.5 N*m)^2 per
    1 ms step, soft bounds 50 mrad and omega0 * 50 mrad/s, a delta-u bound of the full torque.
    """
    q_alpha = 1e6
    return MpcParams(ts=0.001, horizon=20, terminal='riccati', q_alpha=q_alpha,
                     q_alpha_dot=q_alpha / plant.omega0_sq, r_du=4.0, alpha_max=0.05,
                     alpha_dot_max=0.05 * math.sqrt(plant.omega0_sq), du_max=plant.u_max)


MPC_PRESETS = {'paper': paper_preset, 'recommended': recommended_preset,
               'adaptive': adaptive_preset, 'wrist_belt': wrist_belt_preset}
