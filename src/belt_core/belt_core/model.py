"""The belt torsion model: right-hand side, Jacobian, affine linearisation, energy.

State layout, used by every module of the project (never index with bare numbers elsewhere):

    x[ALPHA]     = alpha       torsion angle, rad
    x[ALPHA_DOT] = alpha_dot   torsion rate, rad/s

Input ``u`` is the drive torque, N*m. ``w`` is the known disturbance *acceleration* acting on
alpha'' (see ``disturbance_accel``): b*M_drive + b_load*M_load, rad/s^2.

Signature order follows python-control: (t, x, u, params).
"""

import numpy as np

ALPHA = 0
ALPHA_DOT = 1
STATE_DIM = 2
STATE_NAMES = ('alpha', 'alpha_dot')
STATE_UNITS = ('rad', 'rad/s')


def stiffness(alpha, p):
    """Spring term g(alpha) = omega0^2 alpha + k2 alpha^2 + k3 alpha^3, rad/s^2."""
    return alpha * (p.omega0_sq + alpha * (p.k2 + alpha * p.k3))


def stiffness_slope(alpha, p):
    """g'(alpha) = omega0^2 + 2 k2 alpha + 3 k3 alpha^2, 1/s^2."""
    return p.omega0_sq + alpha * (2.0 * p.k2 + 3.0 * p.k3 * alpha)


def potential(alpha, p):
    """V(alpha) = integral of g from 0 to alpha (per unit inertia), rad^2/s^2."""
    return alpha * alpha * (0.5 * p.omega0_sq + alpha * (p.k2 / 3.0 + alpha * p.k3 / 4.0))


def energy(x, p):
    """Oscillator energy 1/2 alpha_dot^2 + V(alpha).

    Its rate is alpha_dot * (b u + w - 2 d mu alpha_dot).
    """
    return 0.5 * x[ALPHA_DOT] ** 2 + potential(x[ALPHA], p)


def disturbance_accel(p, drive_torque=0.0, load_torque=0.0):
    """Acceleration of alpha'' from a drive-side torque (N*m) and a driven-side load (N*m)."""
    return p.b * drive_torque + p.b_load * load_torque


def accel(alpha, alpha_dot, u, p, w=0.0):
    """alpha'' as a plain float: the scalar fast path used by the integrators."""
    return -2.0 * p.d * p.mu * alpha_dot - stiffness(alpha, p) + p.b * u + w


def belt_dynamics(t, x, u, p, w=0.0):
    """Right-hand side dx/dt = f(t, x, u) of the torsion model, as an array."""
    return np.array([x[ALPHA_DOT], accel(x[ALPHA], x[ALPHA_DOT], u, p, w)])


def jacobian(t, x, u, p):
    """Analytic Jacobians (A_c, B_c) = (df/dx, df/du) at (x, u); B_c has shape (2,)."""
    a_c = np.array([[0.0, 1.0],
                    [-stiffness_slope(x[ALPHA], p), -2.0 * p.d * p.mu]])
    b_c = np.array([0.0, p.b])
    return a_c, b_c


def affine_term(x_bar, p, w=0.0):
    """Taylor remainder e = f(x_bar, u_bar) - A_c x_bar - B_c u_bar (independent of u_bar).

    Only its second component is non-zero: k2 alpha^2 + 2 k3 alpha^3 + w.
    """
    a = x_bar[ALPHA]
    return a * a * (p.k2 + 2.0 * p.k3 * a) + w
