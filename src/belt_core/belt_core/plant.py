"""The simulated joint: one plant object used by the headless simulator and the plant node.

``PlantSim`` integrates the torsion model with RK4 (``substeps`` per tick of length ``dt``),
holding the applied torque over each tick, evaluates the scenario's disturbance inside the
tick, and adds measurement noise from a caller-owned Generator when asked for a measurement.
The actuator saturates: the applied torque is clipped to [-u_max, u_max]; a non-finite command
is replaced by the safe torque (the plant never integrates NaN).
"""

import math

import numpy as np

from belt_core.controller import SAFE_TORQUE
from belt_core.controller import saturate
from belt_core.disturbance import Disturbance
from belt_core.disturbance import MeasurementNoise
from belt_core.integrators import integrate_hold
from belt_core.params import check_positive


class PlantSim:
    """The belt joint in simulation: state, time, applied torque."""

    def __init__(self, params, x0, dt, substeps=10, disturbance=None, noise=None, rng=None,
                 t0=0.0):
        check_positive('dt', dt)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f'substeps={substeps!r} is invalid: must be an integer >= 1')
        self.params = params
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.disturbance = disturbance if disturbance is not None else Disturbance()
        self.noise = noise if noise is not None else MeasurementNoise()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.reset(x0, t0)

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

    def actuate(self, u):
        """The torque the actuator really applies for command u (saturated, finite)."""
        if not math.isfinite(u):
            return SAFE_TORQUE
        return saturate(float(u), self.params.u_max)

    def step(self, u):
        """Apply command u for one tick of length dt; return the new true state."""
        self.u = self.actuate(u)
        self.x = integrate_hold(self.t, self.x, self.u, self.dt, self.params, self.substeps,
                                self.disturbance)
        self.ticks += 1
        # Time from the tick count: no drift from summing dt.
        self.t = self._t0 + self.ticks * self.dt
        return self.x

    def measure(self):
        """The measured state: true state plus measurement noise."""
        if self.noise.is_zero:
            return self.x.copy()
        return self.x + self.noise.sample(self.rng)
