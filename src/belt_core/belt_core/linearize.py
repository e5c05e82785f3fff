"""Affine linearisation of the torsion model and its discretisation (model.md section 4).

About a point (x_bar, u_bar) the model is  x' ~= A_c x + B_c u + e  with

    A_c = [[0, 1], [-g'(alpha_bar), -2 d mu]],  B_c = [0, b],  e = [0, k2 a^2 + 2 k3 a^3 + w].

``discretize`` returns (A_d, B_d, e_d) of  x+ = A_d x + B_d u + e_d  for a sample time Ts, either
exact zero-order hold (``zoh``, default) or forward Euler (``euler``, model.md 4.2).

The ZOH uses the closed form of the 2x2 exponential: with sigma = -c/2 and disc = c^2/4 - s
(c = 2 d mu, s = g'(alpha_bar)), Phi(T) = e^{sigma T} [C(T) I + S(T) (A - sigma I)] where C, S
are cos/sin, cosh/sinh or 1/T depending on the sign of disc. Because B_c and e only have a
second component, only the second column of Gamma = int_0^T Phi is needed; it is
Gamma[:, 1] = [(1 - Phi11 - c Phi01) / s, Phi01]. Where s T^2 is tiny this would cancel, so the
4x4 matrix exponential (``belt_core.smalllinalg.expm``) is used instead. Tests check the closed
form against scipy's exponential.
"""

import math

import numpy as np

from belt_core.model import affine_term
from belt_core.model import ALPHA
from belt_core.model import stiffness_slope
from belt_core.smalllinalg import expm

DISCRETIZATIONS = ('zoh', 'euler')
_CANCEL_LIMIT = 1e-6  # |s| T^2 below which the closed-form Gamma loses digits


def linearize(x_bar, p, w=0.0):
    """Continuous affine model about x_bar: (s, c, e2) with A_c = [[0,1],[-s,-c]], e = [0, e2]."""
    s = stiffness_slope(x_bar[ALPHA], p)
    c = 2.0 * p.d * p.mu
    return s, c, affine_term(x_bar, p, w)


def _zoh_columns(s, c, ts):
    """Phi (2x2 as a tuple) and the second column of Gamma, closed form."""
    sigma = -0.5 * c
    disc = 0.25 * c * c - s
    if disc < 0.0:
        om = math.sqrt(-disc)
        cc = math.cos(om * ts)
        ss = math.sin(om * ts) / om
    elif disc > 0.0:
        om = math.sqrt(disc)
        cc = math.cosh(om * ts)
        ss = math.sinh(om * ts) / om
    else:
        cc = 1.0
        ss = ts
    ex = math.exp(sigma * ts)
    # A - sigma I = [[-sigma, 1], [-s, -c - sigma]] = [[-sigma, 1], [-s, sigma]]
    p00 = ex * (cc - sigma * ss)
    p01 = ex * ss
    p10 = -ex * s * ss
    p11 = ex * (cc + sigma * ss)
    g0 = (1.0 - p11 - c * p01) / s
    g1 = p01
    return (p00, p01, p10, p11), (g0, g1)


def discretize(s, c, e2, b, ts, method='zoh'):
    """Discrete (A_d, B_d, e_d) of the affine model; arrays of shape (2,2), (2,), (2,)."""
    if method == 'euler':
        a_d = np.array([[1.0, ts], [-ts * s, 1.0 - ts * c]])
        return a_d, np.array([0.0, ts * b]), np.array([0.0, ts * e2])
    if method != 'zoh':
        raise ValueError(f'discretization={method!r} is invalid: must be one of {DISCRETIZATIONS}')
    if abs(s) * ts * ts < _CANCEL_LIMIT:
        return discretize_expm(s, c, e2, b, ts)
    (p00, p01, p10, p11), (g0, g1) = _zoh_columns(s, c, ts)
    a_d = np.array([[p00, p01], [p10, p11]])
    return a_d, np.array([g0 * b, g1 * b]), np.array([g0 * e2, g1 * e2])


def discretize_expm(s, c, e2, b, ts):
    """Reference ZOH through the 4x4 matrix exponential (model.md 4.2); slower, for checks."""
    m = np.zeros((4, 4))
    m[0, 1] = 1.0
    m[1, 0] = -s
    m[1, 1] = -c
    m[1, 2] = b
    m[1, 3] = e2
    em = expm(m * ts)
    return em[:2, :2].copy(), em[:2, 2].copy(), em[:2, 3].copy()


def linearize_discrete(x_bar, p, ts, method='zoh', w=0.0):
    """Linearise about x_bar and discretise: (A_d, B_d, e_d)."""
    s, c, e2 = linearize(x_bar, p, w)
    return discretize(s, c, e2, p.b, ts, method)
