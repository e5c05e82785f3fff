"""Fixed-step RK4 for the torsion model, with the input held over each sample (ZOH).

``rk4_step`` is the generic classical Runge-Kutta step for any f(t, x). ``integrate_hold`` is
the plant's fast path: plain floats (no array allocation per stage), ``substeps`` RK4 steps over
one hold interval, the disturbance evaluated at each stage time. Both are 4th order; the
fast path inlines ``model.accel`` (tests check it against ``rk4_step`` on ``belt_dynamics``).
Its ``step_impl='compiled'`` (the default) runs the same arithmetic as C (``belt_native``),
operation for operation and without fused multiply-adds, so it returns the same bits
(tests/core/test_native_plant.py); 'reference' runs the Python loop below, which defines it.
"""

from belt_core import native
from belt_core.disturbance import Disturbance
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


def rk4_args(dt, p, substeps, disturbance):
    """The constant arguments of the compiled hold step (``belt_native`` rk4_hold after t, a,
    v, u), or None when ``disturbance`` is not a plain ``Disturbance`` (then only the
    reference can evaluate it)."""
    if disturbance is None:
        disturbance = _NO_DISTURBANCE
    elif type(disturbance) is not Disturbance:
        return None
    dist = disturbance
    return (float(dt), int(substeps), float(p.d), float(p.mu), float(p.omega0_sq), float(p.k2),
            float(p.k3), float(p.b), float(p.b_load), 0 if dist.is_zero else 1,
            float(dist.drive_sine_amplitude), float(dist.drive_sine_frequency),
            float(dist.drive_sine_phase), float(dist.load_step_torque),
            float(dist.load_step_time))


_NO_DISTURBANCE = Disturbance()


def integrate_hold(t, x, u, dt, p, substeps=10, disturbance=None, step_impl='compiled'):
    """Advance the plant from (t, x) by dt with torque u held; return the new state array.

    ``disturbance`` is a ``Disturbance`` (or None); its acceleration is evaluated at every RK4
    stage, so a sinusoidal drive torque is resolved within the hold interval. ``step_impl``:
    'compiled' (C, the same bits; the reference where belt_native is not built) or 'reference'.
    """
    if substeps < 1:
        raise ValueError(f'substeps={substeps!r} is invalid: must be >= 1')
    kern = native.resolve(step_impl)
    if kern is not None:
        args = rk4_args(dt, p, substeps, disturbance)
        if args is not None:
            return np.array(kern.rk4_hold(float(t), float(x[ALPHA]), float(x[ALPHA_DOT]),
                                          float(u), *args))
    a = float(x[ALPHA])
    v = float(x[ALPHA_DOT])
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    # The model's coefficients, hoisted out of the loop (this is the plant's hot path):
    # alpha'' = -c v - a (w2 + a (k2 + a k3)) + f, with f = b u + w(t).
    c = 2.0 * p.d * p.mu
    w2, k2, k3 = p.omega0_sq, p.k2, p.k3
    bu = p.b * u
    if disturbance is None or disturbance.is_zero:
        for _ in range(substeps):
            k1v = bu - c * v - a * (w2 + a * (k2 + a * k3))
            a2, v2 = a + hh * v, v + hh * k1v
            k2v = bu - c * v2 - a2 * (w2 + a2 * (k2 + a2 * k3))
            a3, v3 = a + hh * v2, v + hh * k2v
            k3v = bu - c * v3 - a3 * (w2 + a3 * (k2 + a3 * k3))
            a4, v4 = a + h * v3, v + h * k3v
            k4v = bu - c * v4 - a4 * (w2 + a4 * (k2 + a4 * k3))
            a += h6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    else:
        acc = disturbance.accel
        for i in range(substeps):
            ts = t + i * h
            f0 = bu + acc(ts, p)
            fm = bu + acc(ts + hh, p)
            f1 = bu + acc(ts + h, p)
            k1v = f0 - c * v - a * (w2 + a * (k2 + a * k3))
            a2, v2 = a + hh * v, v + hh * k1v
            k2v = fm - c * v2 - a2 * (w2 + a2 * (k2 + a2 * k3))
            a3, v3 = a + hh * v2, v + hh * k2v
            k3v = fm - c * v3 - a3 * (w2 + a3 * (k2 + a3 * k3))
            a4, v4 = a + h * v3, v + h * k3v
            k4v = f1 - c * v4 - a4 * (w2 + a4 * (k2 + a4 * k3))
            a += h6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return np.array([a, v])
