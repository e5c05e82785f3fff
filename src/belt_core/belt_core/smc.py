"""Sliding-mode controller (SMC) of the belt torsion, the paper's baseline (docs/smc.md).

The paper gives no SMC design; this one is model.md section 5, with the damping sign d and a
known load torque fed forward:

    e     = alpha - alpha_ref
    s     = alpha_dot + lambda * e                                   (sliding surface, rad/s)
    w     = b_load * M_load                                          (known load, rad/s^2)
    u_eq  = [2 d mu alpha_dot + g(alpha) - lambda alpha_dot - w] / b  (makes s' = 0)
    u     = sat_{+-u_max}( u_eq - (eta / b) * sat(s / phi) ),  sat(z) = clip(z, -1, 1)

With the model exact and u unsaturated, s' = -eta*sat(s/phi): outside the boundary layer |s|
falls at the constant rate eta (it reaches |s| = phi within (|s0| - phi)/eta), inside it decays
like exp(-(eta/phi) t), and on s = 0 the error obeys e' = -lambda e. An optional rate limit
``du_max`` (N*m per control step) is applied before the torque saturation.

The controller is memoryless: ``u_prev`` (the torque really applied, from outside) is only used
for the rate limit and for ``du``, so it can take over from any other controller bumplessly.
"""

from dataclasses import dataclass
from dataclasses import fields
from dataclasses import replace
import math
import time
from typing import Optional

from belt_core.controller import ControlResult
from belt_core.controller import invalid_state_result
from belt_core.controller import Reference
from belt_core.controller import SAFE_TORQUE
from belt_core.controller import saturate
from belt_core.controller import SOURCE_LAW
from belt_core.controller import state_problem
from belt_core.controller import STATUS_OK
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.model import disturbance_accel
from belt_core.model import stiffness
from belt_core.params import check_positive
from belt_core.params import ParameterError


@dataclass(frozen=True)
class SmcParams:
    """Gains of the sliding-mode controller (defaults: the ``paper`` preset, model.md 5)."""

    lambda_: float = 0.5  # 1/s, surface slope: on s = 0 the error decays like exp(-lambda t)
    eta: float = 2.0  # rad/s^2, reaching rate of |s| outside the boundary layer
    phi: float = 0.1  # rad/s, boundary-layer half width (sat(s/phi) instead of sign(s))
    ts: float = 0.01  # s, sample time (input held over each sample)
    du_max: Optional[float] = None  # N*m per sample, optional rate limit (None: no limit)

    def __post_init__(self):
        check_positive('lambda_', self.lambda_)
        check_positive('eta', self.eta)
        check_positive('phi', self.phi)
        check_positive('ts', self.ts)
        if self.du_max is not None:
            check_positive('du_max', self.du_max)
        # Inside the layer the sampled law gives s_{k+1} ~= (1 - eta*ts/phi) s_k: it converges
        # without sign flips only for eta*ts/phi < 1 and at all only for < 2 (model.md 5).
        if not self.eta * self.ts / self.phi < 2.0:
            raise ParameterError(
                'phi', self.phi,
                f'> eta*ts/2 = {0.5 * self.eta * self.ts:g} rad/s (sampled boundary layer '
                'is unstable when eta*ts/phi >= 2)')

    def replace(self, **changes):
        """Return a validated copy with ``changes`` applied."""
        return replace(self, **changes)

    def as_dict(self):
        """Field values as a plain dict (for YAML, result files and reports)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def layer_rate(self):
        """Decay rate of s inside the boundary layer, eta/phi, 1/s."""
        return self.eta / self.phi


def sat(z):
    """Unit saturation clip(z, -1, 1)."""
    return 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)


def reaching_time_bound(s0, params):
    """Time for |s| to fall from |s0| to phi under s' = -eta*sat(s/phi) (unsaturated law), s."""
    return max(0.0, abs(s0) - params.phi) / params.eta


def _paper_preset(plant):
    """model.md section 5: lambda 0.5 1/s, eta 2 rad/s^2, phi 0.1 rad/s, Ts 10 ms."""
    return SmcParams(lambda_=0.5, eta=2.0, phi=0.1, ts=0.01)


# Result of the tuning search of docs/smc.md section 4 on the paper scenario (paper plant,
# physical damping, Ts = 10 ms): fastest 2 %-settling of both alpha and alpha_dot within
# |u| <= 5, averaged with the mu sweep {0.5, 2.5, 6}, without chattering; picked on the flat part
# of the optimum (settling ~1 s, set by the torque limit) with the lowest noise gain eta/phi.
TUNED_LAMBDA = 8.0  # 1/s
TUNED_ETA = 16.0  # rad/s^2
TUNED_PHI = 1.0  # rad/s


def _tuned_preset(plant):
    """The tuned SMC of docs/smc.md section 4 (gains for the ``paper`` plant, Ts = 10 ms)."""
    return SmcParams(lambda_=TUNED_LAMBDA, eta=TUNED_ETA, phi=TUNED_PHI, ts=0.01)


def _wrist_belt_preset(plant):
    """The physical belt at Ts = 1 ms (docs/results.md): surface slope 200 1/s (about half the
    mode's 437 rad/s), reaching rate 200 rad/s^2 (2 N*m of switching torque at b = 100), layer
    0.5 rad/s (eta*ts/phi = 0.4 < 1: no sign flips inside the layer)."""
    return SmcParams(lambda_=200.0, eta=200.0, phi=0.5, ts=0.001)


SMC_PRESETS = {
    'paper': _paper_preset,
    'tuned': _tuned_preset,
    'wrist_belt': _wrist_belt_preset,
}
"""Preset name -> fn(plant: PlantParams) -> SmcParams (same shape as mpc.MPC_PRESETS)."""


class SmcController:
    """Sliding-mode controller with model-based equivalent control and a boundary layer."""

    name = 'smc'

    def __init__(self, plant, params=None):
        self.plant = plant
        self.params = params if params is not None else SmcParams()
        self.last_s = math.nan  # rad/s, surface value of the last compute()
        self.last_u_eq = math.nan  # N*m, equivalent control of the last compute()

    def reset(self, u_applied=0.0):
        """Forget history. The law is static (u_prev enters only through du_max), so nothing
        depends on ``u_applied`` (N*m); it is accepted for the common interface."""
        self.last_s = math.nan
        self.last_u_eq = math.nan

    def surface(self, x, ref=Reference()):
        """Sliding variable s = alpha_dot + lambda (alpha - alpha_ref), rad/s."""
        return float(x[ALPHA_DOT]) + self.params.lambda_ * (float(x[ALPHA]) - ref.alpha)

    def equivalent_control(self, x, ref=Reference()):
        """u_eq that makes s' = 0 for the model with the known load fed forward, N*m."""
        p = self.plant
        a = float(x[ALPHA])
        v = float(x[ALPHA_DOT])
        w = disturbance_accel(p, load_torque=ref.load_torque)
        return (2.0 * p.d * p.mu * v + stiffness(a, p) - self.params.lambda_ * v - w) / p.b

    def compute(self, t, x, u_prev, ref=Reference()):
        """One control step at time t (s) from state x; ``u_prev`` is the applied torque."""
        start = time.perf_counter()
        why = state_problem(x)
        if why:
            return invalid_state_result(u_prev, why)
        q = self.params
        p = self.plant
        s = self.surface(x, ref)
        u_eq = self.equivalent_control(x, ref)
        u = u_eq - (q.eta / p.b) * sat(s / q.phi)
        base = float(u_prev) if math.isfinite(u_prev) else SAFE_TORQUE
        if q.du_max is not None:
            u = min(max(u, base - q.du_max), base + q.du_max)
        if not math.isfinite(u):  # only for absurd (but finite) states: never send NaN
            u = SAFE_TORQUE
        u = saturate(u, p.u_max)
        self.last_s = s
        self.last_u_eq = u_eq
        return ControlResult(u=u, du=u - base, status=STATUS_OK, source=SOURCE_LAW,
                             solve_time=time.perf_counter() - start)
