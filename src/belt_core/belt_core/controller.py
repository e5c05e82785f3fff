"""The one controller interface every caller uses (nodes, simulator, benchmarks, bag replay).

A controller is built from frozen params, then driven as

    ctrl.reset(u_applied)                    # take over from whatever is applying u_applied now
    res = ctrl.compute(t, x, u_prev, ref)    # -> ControlResult, once per control period

``u_prev`` is the torque actually applied during the last period, supplied from outside (the
plant's ``effort``). So a controller that was not in charge can take over without a bump: its
delta-u (MPC) or its rate limit starts from what the actuator really does.

Guarantee of every implementation: ``res.u`` is finite and within [-u_max, u_max], whatever
the input. A non-finite or out-of-range state yields ``SAFE_TORQUE`` with status
``invalid_state``; it never reaches the solver or the actuator.
"""

from dataclasses import dataclass
from dataclasses import field
import math
from typing import Optional
from typing import Protocol

import numpy as np

from belt_core.params import check_finite

SAFE_TORQUE = 0.0  # N*m, what the actuator gets when no valid command exists

# ControlResult.status values
STATUS_OK = 'ok'  # explicit law (SMC, safe law) evaluated
STATUS_SOLVED = 'solved'  # QP solved to tolerance
STATUS_INACCURATE = 'solved_inaccurate'  # OSQP returned an inaccurate but usable solution
STATUS_FALLBACK_SHIFTED = 'fallback_shifted'  # QP failed/late: next move of the previous plan
STATUS_FALLBACK_SAFE = 'fallback_safe'  # QP failed and no plan left: the declared safe law
STATUS_INVALID_STATE = 'invalid_state'  # state non-finite or out of range: SAFE_TORQUE
STATUSES = (STATUS_OK, STATUS_SOLVED, STATUS_INACCURATE, STATUS_FALLBACK_SHIFTED,
            STATUS_FALLBACK_SAFE, STATUS_INVALID_STATE)
# Statuses of a node's step that had no state to compute from (the safe torque instead):
# none received yet, or the newest one older than the node's state_timeout.
STATUS_NO_STATE = 'no_state'
STATUS_STALE_STATE = 'stale_state'
# Steps without a usable state, and steps from a fallback of the primary law.
NO_STATE_STATUSES = (STATUS_NO_STATE, STATUS_STALE_STATE, STATUS_INVALID_STATE)
FALLBACK_STATUSES = (STATUS_FALLBACK_SHIFTED, STATUS_FALLBACK_SAFE)
# Steps whose torque came from the controller's primary law (counted as good everywhere).
OK_STATUSES = (STATUS_OK, STATUS_SOLVED, STATUS_INACCURATE)

# ControlResult.source values: where u came from
SOURCE_LAW = 'law'
SOURCE_QP = 'qp'
SOURCE_SHIFTED_PLAN = 'shifted_plan'
SOURCE_SAFE_LAW = 'safe_law'
SOURCE_SAFE_TORQUE = 'safe_torque'


@dataclass(frozen=True)
class Reference:
    """What the controller regulates to, and known inputs it may feed forward."""

    alpha: float = 0.0  # rad, torsion setpoint
    load_torque: float = 0.0  # N*m, known load torque on the driven pulley (feed-forward)

    def __post_init__(self):
        check_finite('alpha', self.alpha)
        check_finite('load_torque', self.load_torque)


@dataclass(frozen=True)
class ControlResult:
    """Everything one control step produced. ``u`` is always finite and saturated."""

    u: float  # N*m, torque to apply now
    du: float  # N*m, u - u_prev
    status: str  # one of STATUSES
    source: str  # SOURCE_* : where u came from
    solve_time: float = 0.0  # s, wall time of the whole compute()
    iterations: int = 0  # solver iterations (0 for explicit laws)
    cost: float = math.nan  # QP objective (nan for explicit laws)
    slack: float = 0.0  # largest soft-constraint violation of the plan (rad or rad/s)
    predicted: Optional[np.ndarray] = field(default=None, repr=False)  # (N+1, 3) plan
    message: str = ''  # human-readable detail for diagnostics (why a fallback happened)

    @property
    def ok(self):
        """True when u came from the controller's primary law (QP or explicit law)."""
        return self.source in (SOURCE_QP, SOURCE_LAW)


class Controller(Protocol):
    """Structural interface of MPC, SMC and any future controller."""

    name: str

    def reset(self, u_applied: float = 0.0) -> None:
        """Forget internal history; assume ``u_applied`` is what the actuator applies now."""

    def compute(self, t: float, x, u_prev: float,
                ref: Reference = Reference()) -> ControlResult:
        """One control step at time t (s) from state x = [alpha, alpha_dot]."""


def state_problem(x, limit=1e6):
    """Return why state x is unusable ('' when fine): wrong shape, non-finite or absurd."""
    try:
        xa = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return 'state is not numeric'
    if xa.shape != (2,):
        return f'state has shape {xa.shape}, expected (2,)'
    if not np.all(np.isfinite(xa)):
        return f'state is not finite: {xa.tolist()}'
    if np.any(np.abs(xa) > limit):
        return f'state {xa.tolist()} exceeds the plausibility limit {limit:g}'
    return ''


def invalid_state_result(u_prev, why):
    """The result for an unusable state: SAFE_TORQUE, never a non-finite value."""
    du = SAFE_TORQUE - u_prev if math.isfinite(u_prev) else 0.0
    return ControlResult(u=SAFE_TORQUE, du=du, status=STATUS_INVALID_STATE,
                         source=SOURCE_SAFE_TORQUE, message=why)


def saturate(u, u_max):
    """Clip u to [-u_max, u_max]; a NaN becomes SAFE_TORQUE (never passed on)."""
    if u != u:
        return SAFE_TORQUE
    return u_max if u > u_max else (-u_max if u < -u_max else u)
