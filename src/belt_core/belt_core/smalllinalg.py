"""The two dense linear-algebra solves the controllers need, on small matrices, in numpy alone.

``expm`` (the 4x4 exponential of ``linearize.discretize_expm``) and ``solve_dare`` (the 3x3
Riccati equation of ``mpc_model.lqr_delta_u``) are all the MPC used scipy for at run time, and
importing ``scipy.linalg`` cost every process that builds an MPC (belt_mpc, belt_composed,
belt_control) 0.35-0.45 s of CPU at start-up, more than the rest of its start. Tests check both
against scipy's own (``tests/core/test_smalllinalg.py``), which stays the reference.
"""

import numpy as np

# Taylor terms of exp(X) for ||X||_1 <= 1/2: the first term left out is below 0.5^19 / 19! ~ 2e-23
# relative to 1, far under the double's unit roundoff (1.1e-16).
_TAYLOR_TERMS = 18
_SCALED_NORM = 0.5


def expm(a):
    """exp(A) of a small square matrix: scaling and squaring of a Taylor series.

    A is divided by 2^k so that its 1-norm is at most 1/2, the series is summed to 18 terms,
    and the result is squared k times. For the well-scaled matrices of a sampled oscillator
    (||A T|| of order 1) this agrees with scipy's Pade approximant to about 1e-15 relative.
    """
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f'expm needs a square matrix, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError('expm needs a finite matrix')
    norm = float(np.max(np.sum(np.abs(a), axis=0))) if a.size else 0.0
    k = 0
    if norm > _SCALED_NORM:
        k = int(np.ceil(np.log2(norm / _SCALED_NORM)))
    x = a / (2.0 ** k)
    n = a.shape[0]
    term = np.eye(n)
    out = np.eye(n)
    for j in range(1, _TAYLOR_TERMS + 1):
        term = term @ x / j
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


def solve_dare(a, b, q, r, tol=1e-13, max_iter=200):
    """The stabilising solution P of the discrete algebraic Riccati equation

        P = A' P A - A' P B (R + B' P B)^-1 B' P A + Q

    by the structure-preserving doubling algorithm (Chu, Fan, Lin and Wang, Int. J. Control
    77(8), 2004): with G = B R^-1 B' and H = Q, each step squares the closed loop, so the error
    falls like rho^(2^k) for the closed loop's spectral radius rho; a lightly damped loop sampled
    fast (rho = 0.999) needs about 15 steps. Raises ``ValueError`` when it does not converge
    (no stabilising solution: (A, B) not stabilisable or (A, Q) not detectable).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float).reshape(a.shape[0], -1)
    q = np.asarray(q, dtype=float)
    r = np.asarray(r, dtype=float).reshape(b.shape[1], b.shape[1])
    n = a.shape[0]
    eye = np.eye(n)
    ak = a.copy()
    gk = b @ np.linalg.solve(r, b.T)
    gk = 0.5 * (gk + gk.T)
    hk = 0.5 * (q + q.T)
    with np.errstate(over='ignore', invalid='ignore'):  # a diverging run ends in the raise
        return _doubling(ak, gk, hk, eye, n, tol, max_iter)


def _doubling(ak, gk, hk, eye, n, tol, max_iter):
    for _ in range(max_iter):
        w = eye + gk @ hk
        # w^-1 A_k and w^-1 G_k in one solve
        sol = np.linalg.solve(w, np.hstack([ak, gk]))
        wa, wg = sol[:, :n], sol[:, n:]
        h_next = hk + ak.T @ hk @ wa
        g_next = gk + ak @ wg @ ak.T
        ak = ak @ wa
        h_next = 0.5 * (h_next + h_next.T)
        g_next = 0.5 * (g_next + g_next.T)
        if not np.all(np.isfinite(h_next)):
            break
        done = np.linalg.norm(h_next - hk, 1) <= tol * max(1.0, np.linalg.norm(h_next, 1))
        hk, gk = h_next, g_next
        if done:
            return hk
    raise ValueError('the Riccati equation has no stabilising solution here (the doubling '
                     'iteration did not converge)')
