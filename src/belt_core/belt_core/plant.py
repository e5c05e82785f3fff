"""The simulated joint: one plant object used by the headless simulator and the plant node.

``PlantSim`` integrates the torsion model with RK4 (``substeps`` per tick of length ``dt``),
holding the applied torque over each tick, evaluates the scenario's disturbance inside the
tick, and adds measurement noise from a caller-owned Generator when asked for a measurement.
The actuator saturates: the applied torque is clipped to [-u_max, u_max]; a non-finite command
is replaced by the safe torque (the plant never integrates NaN).

``step_impl`` (``belt_core.native``): 'compiled' (default) integrates in C with the same bits
as the reference, 'reference' in Python (``integrators.integrate_hold``).
"""

import math

import numpy as np

from belt_core.controller import SAFE_TORQUE
from belt_core.controller import saturate
from belt_core.disturbance import Disturbance
from belt_core.disturbance import MeasurementNoise
from belt_core import native
from belt_core.integrators import integrate_hold
from belt_core.integrators import rk4_args
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.params import check_positive


class PlantSim:
    """The belt joint in simulation: state, time, applied torque."""

    def __init__(self, params, x0, dt, substeps=10, disturbance=None, noise=None, rng=None,
                 t0=0.0, step_impl='compiled'):
        check_positive('dt', dt)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f'substeps={substeps!r} is invalid: must be an integer >= 1')
        self._kern = native.resolve(step_impl)
        self.step_impl = step_impl if self._kern is not None else 'reference'
        self._params = params
        self._dt = float(dt)
        self._substeps = int(substeps)
        self._args = None
        self.disturbance = disturbance if disturbance is not None else Disturbance()
        self.noise = noise if noise is not None else MeasurementNoise()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.reset(x0, t0)

    # The integration settings: assigning one (a node swaps the disturbance) renews the
    # compiled step's arguments.
    @property
    def params(self):
        return self._params

    @params.setter
    def params(self, value):
        self._params = value
        self._args = None

    @property
    def dt(self):
        return self._dt

    @dt.setter
    def dt(self, value):
        self._dt = float(value)
        self._args = None

    @property
    def substeps(self):
        return self._substeps

    @substeps.setter
    def substeps(self, value):
        self._substeps = int(value)
        self._args = None

    @property
    def disturbance(self):
        return self._disturbance

    @disturbance.setter
    def disturbance(self, value):
        self._disturbance = value
        self._args = None

    def reset(self, x0, t0=0.0):
        """Back to state x0 at time t0 with zero applied torque."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (2,) or not np.all(np.isfinite(x0)):
            raise ValueError(f'x0={x0.tolist()!r} is invalid: must be two finite numbers')
        self.x = x0.copy()
        self.t = float(t0)
        self.u = SAFE_TORQUE
        self.ticks = 0
        self._t0 = float(t0)

    @property
    def t0(self):
        """s, the time of tick 0 (since the last reset): t = t0 + ticks * dt."""
        return self._t0

    def actuate(self, u):
        """The torque the actuator really applies for command u (saturated, finite)."""
        if not math.isfinite(u):
            return SAFE_TORQUE
        return saturate(float(u), self.params.u_max)

    def step(self, u):
        """Apply command u for one tick of length dt; return the new true state."""
        self.u = self.actuate(u)
        args = self._args
        if args is None and self._kern is not None:
            args = self._args = rk4_args(self._dt, self._params, self._substeps,
                                         self._disturbance) or ()
        if args:
            x = self.x
            self.x = np.array(self._kern.rk4_hold(self.t, float(x[ALPHA]), float(x[ALPHA_DOT]),
                                                  self.u, *args))
        else:
            self.x = integrate_hold(self.t, self.x, self.u, self._dt, self._params,
                                    self._substeps, self._disturbance, 'reference')
        self.ticks += 1
        # Time from the tick count: no drift from summing dt.
        self.t = self._t0 + self.ticks * self.dt
        return self.x

    def measure(self):
        """The measured state: true state plus measurement noise."""
        if self.noise.is_zero:
            return self.x.copy()
        return self.x + self.noise.sample(self.rng)
