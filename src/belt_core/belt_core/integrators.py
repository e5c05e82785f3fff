"""Fixed-step RK4 for the torsion model, with the input held over each sample (ZOH).

``rk4_step`` is the generic classical Runge-Kutta step for any f(t, x). ``integrate_hold`` is
the plant's fast path: plain floats (no array allocation per stage), ``substeps`` RK4 steps over
one hold interval, the disturbance evaluated at each stage time. Both are 4th order.
"""

from belt_core.model import accel
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT

import numpy as np


def rk4_step(f, t, x, h):
    """One classical RK4 step of dx/dt = f(t, x) from (t, x) with step h."""
    k1 = f(t, x)
    k2 = f(t + 0.5 * h, x + 0.5 * h * k1)
    k3 = f(t + 0.5 * h, x + 0.5 * h * k2)
    k4 = f(t + h, x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate_hold(t, x, u, dt, p, substeps=10, disturbance=None):
    """Advance the plant from (t, x) by dt with torque u held; return the new state array.

    ``disturbance`` is a ``Disturbance`` (or None); its acceleration is evaluated at every RK4
    stage, so a sinusoidal drive torque is resolved within the hold interval.
    """
    if substeps < 1:
        raise ValueError(f'substeps={substeps!r} is invalid: must be >= 1')
    a = float(x[ALPHA])
    v = float(x[ALPHA_DOT])
    h = dt / substeps
    hh = 0.5 * h
    if disturbance is None or disturbance.is_zero:
        for _ in range(substeps):
            k1a, k1v = v, accel(a, v, u, p)
            k2a, k2v = v + hh * k1v, accel(a + hh * k1a, v + hh * k1v, u, p)
            k3a, k3v = v + hh * k2v, accel(a + hh * k2a, v + hh * k2v, u, p)
            k4a, k4v = v + h * k3v, accel(a + h * k3a, v + h * k3v, u, p)
            a += (h / 6.0) * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
            v += (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    else:
        acc = disturbance.accel
        for i in range(substeps):
            ts = t + i * h
            w0 = acc(ts, p)
            wm = acc(ts + hh, p)
            w1 = acc(ts + h, p)
            k1a, k1v = v, accel(a, v, u, p, w0)
            k2a, k2v = v + hh * k1v, accel(a + hh * k1a, v + hh * k1v, u, p, wm)
            k3a, k3v = v + hh * k2v, accel(a + hh * k2a, v + hh * k2v, u, p, wm)
            k4a, k4v = v + h * k3v, accel(a + h * k3a, v + h * k3v, u, p, w1)
            a += (h / 6.0) * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
            v += (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return np.array([a, v])
