"""belt_identify: fit the model's coefficients to a recorded run (docs/identify.md).

    belt_identify BAG [--damping physical|as_printed] [--substeps 10] [--window-periods 8]
                  [--u-max 5.0] [--b-load 1.0] [--out DIR] [--yaml PATH] [--no-plot]

Model (model.md 3) with a constant load torque, written at the drive as ``tau_load`` (N*m):

    alpha'' = -2 d mu alpha' - (omega0_sq alpha + k2 alpha^2 + k3 alpha^3) + b (u + tau_load)

Data: ``belt/joint_state`` samples k with position alpha_k, velocity alpha_dot_k (both measured,
noise allowed) and effort e_k = the torque applied over [t_{k-1}, t_k) (what the plant really
applied, so the excitation need not be exact). The recording is cut into segments where the
sampling is regular (a reset or a gap starts a new one).

Two fits, both standard:

1. equation error: linear least squares on the integrated ODE,
   alpha_dot_{k+1} - alpha_dot_k = dt * [theta . trapezoid(regressors)] (no differentiation of
   noisy data). Biased by O((omega0 dt)^2) and by noise on the regressors; used as the start.
2. output error (the answer): ``scipy.optimize.least_squares`` on the re-simulated response,
   with the plant's integrator (RK4 as ``integrators.integrate_hold``, ``substeps`` per tick,
   the recorded effort held over each tick), over windows of ``window_periods`` periods of the
   start's omega0 (at most ``max_window`` samples), each with its own free initial state
   (multiple shooting without continuity constraints: a lightly damped mode cannot be fitted
   over hundreds of periods at once, the cost has a local minimum every period of phase
   error). Residuals are weighted by the
   per-channel noise level estimated from a first pass; 95 % intervals come from the Gauss-
   Newton covariance s^2 (J^T J)^-1 at the optimum.

A bag that cannot identify the model is refused with :class:`IdentificationError` (one line,
why): too short, no input excitation, a torque saturated most of the time, non-finite data, a
fit that does not converge or leaves omega0_sq, mu or b undetermined (95 % interval wider than
+-50 %).
"""

import argparse
from dataclasses import dataclass
from dataclasses import field
import math
import os
import sys
from typing import Optional

import numpy as np

from belt_core.params import DAMPING_CONVENTIONS

NAMES = ('omega0_sq', 'mu', 'k2', 'k3', 'b', 'tau_load')
UNITS = {'omega0_sq': '1/s^2', 'mu': '1/s', 'k2': '1/(rad*s^2)', 'k3': '1/(rad^2*s^2)',
         'b': '1/(kg*m^2)', 'tau_load': 'N*m'}
N_THETA = len(NAMES)
MIN_SAMPLES = 200  # fewer samples than this cannot hold 6 coefficients and their intervals
MIN_PERIODS = 2.0  # the data must span at least this many periods of the fitted mode
SATURATED_FRACTION = 0.5  # more samples than this with |u| at its extreme: refused
DETERMINED = ('omega0_sq', 'mu', 'b')  # must be determined to +-50 % (95 %) or refused
MAX_REL_CI = 0.5
Z95 = 1.959963984540054  # two-sided 95 % normal quantile
# Longest output-error window, samples: the windows are simulated side by side (numpy over
# windows), so shorter windows run faster; docs/identify.md has the accuracy cost (small).
MAX_WINDOW = 1000
DIVERGED = 1e50  # residual given to a re-simulation that diverged (its square still sums)
GAP_RTOL = 0.01  # a stamp step off the median dt by more than this starts a new segment
# A reset: alpha moves by more than this many median one-tick trapezoid errors, and by more
# than this fraction of its whole span, beyond what its velocity explains (normal motion: the
# trapezoid error (omega0 dt)^3/12 of the amplitude, 3e-4 of it for wrist_belt at 1 ms).
JUMP_MEDIANS = 50.0
JUMP_SPAN = 0.02


class IdentificationError(ValueError):
    """The data cannot identify the model; the message says why (one line)."""


@dataclass
class JointData:
    """Samples of one recording: time, measured state and applied effort, in segments."""

    t: np.ndarray  # s, (K,)
    alpha: np.ndarray  # rad, (K,)
    alpha_dot: np.ndarray  # rad/s, (K,)
    effort: np.ndarray  # N*m, (K,), effort[k] = torque applied over [t_{k-1}, t_k)
    dt: float  # s, sample period
    segments: list  # [(i0, i1)]: samples i0..i1-1 are consecutive ticks
    source: str = ''

    @property
    def duration(self):
        """Total time covered by the segments, s."""
        return sum((i1 - i0 - 1) * self.dt for i0, i1 in self.segments)


@dataclass
class Fit:
    """One fit: coefficients, standard errors, residual statistics."""

    method: str  # 'equation_error' or 'output_error'
    theta: np.ndarray  # (6,) in NAMES order
    std: np.ndarray  # (6,) standard errors
    damping: str
    n_samples: int
    rms: tuple  # (alpha rad, alpha_dot rad/s) residual RMS
    iterations: int = 0
    windows: list = field(default_factory=list)  # [(i0, i1)]
    x0: Optional[np.ndarray] = None  # (W, 2) fitted initial state of each window
    message: str = ''

    def value(self, name):
        return float(self.theta[NAMES.index(name)])

    def ci95(self, name):
        """Half-width of the 95 % interval of ``name``."""
        return Z95 * float(self.std[NAMES.index(name)])

    def as_dict(self):
        return {n: {'value': float(self.theta[i]), 'std': float(self.std[i]),
                    'ci95': Z95 * float(self.std[i]), 'unit': UNITS[n]}
                for i, n in enumerate(NAMES)}


# --------------------------------------------------------------------------- data

def split_segments(t, alpha, alpha_dot, dt):
    """[(i0, i1)] of runs of regular sampling without state jumps the dynamics cannot make."""
    n = t.size
    if n < 2:
        return [(0, n)]
    dts = np.diff(t)
    bad = np.abs(dts - dt) > GAP_RTOL * dt
    # A reset: alpha moves much further than its mean velocity allows in one tick.
    step = np.abs(np.diff(alpha) - 0.5 * (alpha_dot[1:] + alpha_dot[:-1]) * dt)
    scale = max(float(np.median(step)) * JUMP_MEDIANS, JUMP_SPAN * float(np.ptp(alpha)))
    bad |= step > scale
    cuts = [0] + [int(i) + 1 for i in np.flatnonzero(bad)] + [n]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b - a >= 2]


def sample_period(dts):
    """The sampling period from stamp differences: the mean over the regular steps (stamps
    read as float seconds of a wall clock carry ~2e-7 s of rounding), snapped to a whole
    nanosecond (the plant's period is one, ROS stamps are integer ns)."""
    dt0 = float(np.median(dts))
    regular = np.abs(dts - dt0) <= GAP_RTOL * dt0
    dt = float(np.sum(dts[regular])) / max(1, int(np.sum(regular)))
    if dt > 1e-6:
        dt = round(dt * 1e9) * 1e-9
    return dt


def joint_data(t, alpha, alpha_dot, effort, source=''):
    """A JointData from arrays; duplicate stamps keep their last sample (a reset's state)."""
    t = np.asarray(t, dtype=float)
    cols = [np.asarray(c, dtype=float) for c in (alpha, alpha_dot, effort)]
    if not (t.shape == cols[0].shape == cols[1].shape == cols[2].shape) or t.ndim != 1:
        raise IdentificationError('position, velocity and effort have different lengths')
    if t.size < MIN_SAMPLES:
        raise IdentificationError(f'too short: {t.size} joint-state samples, need at least '
                                  f'{MIN_SAMPLES} (6 coefficients and their intervals)')
    finite = np.isfinite(t) & np.isfinite(cols[0]) & np.isfinite(cols[1]) & np.isfinite(cols[2])
    if not np.all(finite):
        raise IdentificationError(f'{int(np.sum(~finite))} joint-state samples have non-finite '
                                  'values; a fit would be meaningless')
    order = np.argsort(t, kind='stable')
    t = t[order]
    cols = [c[order] for c in cols]
    keep = np.ones(t.size, dtype=bool)
    keep[:-1] = t[1:] != t[:-1]
    t = t[keep]
    cols = [c[keep] for c in cols]
    dts = np.diff(t)
    if dts.size == 0 or not np.median(dts) > 0.0:
        raise IdentificationError('the samples do not advance in time')
    dt = sample_period(dts)
    segs = split_segments(t, cols[0], cols[1], dt)
    return JointData(t=t, alpha=cols[0], alpha_dot=cols[1], effort=cols[2], dt=dt,
                     segments=segs, source=source)


def joint_data_from_bag(path):
    """JointData of ``belt/joint_state`` in a bag (raises IdentificationError with why)."""
    from belt_mcap import baglog
    try:
        data = baglog.load_bag(path)
    except baglog.BagLogError as exc:
        raise IdentificationError(str(exc)) from None
    s = data.state
    return joint_data(s['stamp'] - s['stamp'][0], s['alpha'], s['alpha_dot'], s['effort'],
                      source=data.path)


def joint_data_from_sim(result, noise=(0.0, 0.0), rng=None):
    """JointData of a ``simulate`` result as the plant node would publish it.

    effort[k] = u[k-1] (the torque over the tick that ended at t_k); ``noise`` = (alpha_std,
    alpha_dot_std) adds white Gaussian measurement noise from ``rng``.
    """
    x = np.array(result.x, dtype=float)
    eff = np.concatenate([[0.0], result.u[:-1]])
    if noise[0] > 0.0 or noise[1] > 0.0:
        rng = rng if rng is not None else np.random.default_rng(0)
        x = x + rng.normal(0.0, 1.0, x.shape) * np.array(noise, dtype=float)
    return joint_data(result.t, x[:, 0], x[:, 1], eff, source='simulate')


# --------------------------------------------------------------------------- checks

def check_excitation(data):
    """Raise IdentificationError unless the data can excite every coefficient."""
    e = data.effort
    a = data.alpha
    span = float(np.ptp(e))
    peak = float(np.max(np.abs(e)))
    moving = float(np.ptp(a)) > 0.0 or float(np.ptp(data.alpha_dot)) > 0.0
    if span <= 1e-9 * max(1.0, peak):
        what = ('and the joint never moves' if not moving else
                'so b cannot be told apart from a load torque (a free decay alone fixes '
                'omega0_sq, mu, k2, k3 only)')
        raise IdentificationError(f'no excitation: the applied torque is constant '
                                  f'({e[0]:g} N*m) {what}; record with a designed input '
                                  '(belt_excite)')
    at_limit = np.abs(e) >= peak * (1.0 - 1e-6)
    frac = float(np.mean(at_limit))
    if frac > SATURATED_FRACTION:
        raise IdentificationError(f'saturated: the torque sits at its extreme +-{peak:g} N*m '
                                  f'in {100 * frac:.0f} % of the samples, so the response to '
                                  'the input cannot be resolved; excite below u_max')
    if not any(i1 - i0 >= MIN_SAMPLES // 4 for i0, i1 in data.segments):
        raise IdentificationError(f'too short: no stretch of regular sampling longer than '
                                  f'{MIN_SAMPLES // 4} samples (gaps or resets everywhere)')


# --------------------------------------------------------------------------- fits

def _sign(damping):
    if damping not in DAMPING_CONVENTIONS:
        raise IdentificationError(f'damping={damping!r}: use one of {DAMPING_CONVENTIONS}')
    return 1.0 if damping == 'physical' else -1.0


def equation_error(data, damping='physical'):
    """Linear least squares on the integrated ODE (trapezoid), with OLS standard errors."""
    d = _sign(damping)
    rows, rhs = [], []
    for i0, i1 in data.segments:
        a = data.alpha[i0:i1]
        v = data.alpha_dot[i0:i1]
        e = data.effort[i0 + 1:i1]
        avg = (lambda z: 0.5 * (z[1:] + z[:-1]))
        reg = np.column_stack([-2.0 * d * avg(v), -avg(a), -avg(a * a), -avg(a ** 3), e,
                               np.ones(e.size)]) * data.dt
        rows.append(reg)
        rhs.append(np.diff(v))
    X = np.vstack(rows)
    y = np.concatenate(rhs)
    scale = np.sqrt(np.sum(X * X, axis=0))
    scale[scale == 0.0] = 1.0
    Xs = X / scale
    coef, _, rank, _ = np.linalg.lstsq(Xs, y, rcond=None)
    if rank < N_THETA:
        raise IdentificationError('the data do not excite every coefficient (the regression '
                                  f'has rank {rank} of {N_THETA}); add excitation')
    resid = y - Xs @ coef
    dof = max(1, y.size - N_THETA)
    cov = np.linalg.inv(Xs.T @ Xs) * float(resid @ resid) / dof
    beta = coef / scale
    beta_std = np.sqrt(np.diag(cov)) / scale
    # beta = [mu, omega0_sq, k2, k3, b, w]; tau_load = w / b
    b = beta[4]
    tau = beta[5] / b if b != 0.0 else 0.0
    theta = np.array([beta[1], beta[0], beta[2], beta[3], b, tau])
    # delta method, covariance of w and b neglected (this fit only starts the output error)
    tau_std = math.hypot(beta_std[5], tau * beta_std[4]) / abs(b) if b else math.inf
    std = np.array([beta_std[1], beta_std[0], beta_std[2], beta_std[3], beta_std[4], tau_std])
    rms_v = float(np.sqrt(np.mean(resid ** 2))) / data.dt
    return Fit(method='equation_error', theta=theta, std=std, damping=damping,
               n_samples=int(y.size), rms=(math.nan, rms_v))


def make_windows(data, length):
    """Windows of at most ``length`` samples covering every segment (short tails merged)."""
    out = []
    for i0, i1 in data.segments:
        n = i1 - i0
        k = max(1, int(round(n / max(length, 2))))
        edges = np.linspace(i0, i1, k + 1).round().astype(int)
        out += [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b - a >= 2]
    return out


def window_inputs(data, windows):
    """(W, L) effort of each window (row w, column k = sample i0 + k; zero-padded) and the
    window lengths."""
    lengths = np.array([i1 - i0 for i0, i1 in windows])
    E = np.zeros((len(windows), int(lengths.max())))
    for w, (i0, i1) in enumerate(windows):
        E[w, :i1 - i0] = data.effort[i0:i1]
    return E, lengths


def simulate_batch(theta, x0, E, dt, damping, substeps):
    """Re-simulate M coefficient vectors over W windows at once: (M, W, L, 2) states.

    ``theta`` (M, 6), ``x0`` (M, W, 2), ``E`` (W, L): sample k of window w follows from sample
    k-1 with the effort E[w, k] (+ tau_load) held over the tick. The arithmetic is that of
    ``belt_core.integrators.integrate_hold`` (RK4, ``substeps`` steps per tick; a test checks
    they agree to rounding), vectorised over M x W so a Jacobian costs one pass over the
    longest window instead of 8 passes over the data. Diverging runs give inf/nan, never raise.
    """
    theta = np.asarray(theta, dtype=float)
    m = theta.shape[0]
    w_n, n_l = E.shape
    d = _sign(damping)
    c = (2.0 * d * theta[:, 1])[:, None]
    w2 = theta[:, 0][:, None]
    k2 = theta[:, 2][:, None]
    k3 = theta[:, 3][:, None]
    b = theta[:, 4][:, None]
    tau = theta[:, 5][:, None]
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    out = np.empty((m, w_n, n_l, 2))
    a = np.array(x0[:, :, 0], dtype=float)
    v = np.array(x0[:, :, 1], dtype=float)
    out[:, :, 0, 0] = a
    out[:, :, 0, 1] = v
    with np.errstate(all='ignore'):
        for k in range(1, n_l):
            bu = b * (E[None, :, k] + tau)
            for _ in range(substeps):
                k1v = bu - c * v - a * (w2 + a * (k2 + a * k3))
                a2 = a + hh * v
                v2 = v + hh * k1v
                k2v = bu - c * v2 - a2 * (w2 + a2 * (k2 + a2 * k3))
                a3 = a + hh * v2
                v3 = v + hh * k2v
                k3v = bu - c * v3 - a3 * (w2 + a3 * (k2 + a3 * k3))
                a4 = a + h * v3
                v4 = v + h * k3v
                k4v = bu - c * v4 - a4 * (w2 + a4 * (k2 + a4 * k3))
                a = a + h6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
                v = v + h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            out[:, :, k, 0] = a
            out[:, :, k, 1] = v
    return out


def simulate_windows(theta, x0, data, windows, damping, substeps):
    """Re-simulated [alpha, alpha_dot] at every sample of ``windows`` (concatenated)."""
    E, lengths = window_inputs(data, windows)
    y = simulate_batch(np.asarray(theta, dtype=float)[None, :],
                       np.asarray(x0, dtype=float)[None], E, data.dt, damping, substeps)[0]
    return np.concatenate([y[w, :n] for w, n in enumerate(lengths)])


class _Problem:
    """Output-error residuals and their finite-difference Jacobian in scaled variables."""

    def __init__(self, data, windows, damping, substeps, theta_scale, x_scale):
        self.data = data
        self.windows = windows
        self.damping = damping
        self.substeps = substeps
        self.ts = np.asarray(theta_scale, dtype=float)
        self.xs = np.asarray(x_scale, dtype=float)
        self.E, self.lengths = window_inputs(data, windows)
        n_l = self.E.shape[1]
        self.mask = np.arange(n_l)[None, :] < self.lengths[:, None]  # (W, L) real samples
        meas = np.zeros((len(windows), n_l, 2))
        for w, (i0, i1) in enumerate(windows):
            meas[w, :i1 - i0, 0] = data.alpha[i0:i1]
            meas[w, :i1 - i0, 1] = data.alpha_dot[i0:i1]
        self.meas = meas[self.mask]  # (n, 2), window after window
        self.weights = 1.0 / self.xs
        self.nw = len(windows)
        self.evaluations = 0

    def unpack(self, z):
        theta = z[:N_THETA] * self.ts
        x0 = z[N_THETA:].reshape(self.nw, 2) * self.xs
        return theta, x0

    def pack(self, theta, x0):
        return np.concatenate([np.asarray(theta) / self.ts, (np.asarray(x0) / self.xs).ravel()])

    def _run(self, thetas, x0s):
        self.evaluations += thetas.shape[0]
        y = simulate_batch(thetas, x0s, self.E, self.data.dt, self.damping, self.substeps)
        r = (y[:, self.mask] - self.meas[None]) * self.weights  # (M, n, 2)
        return np.where(np.isfinite(r) & (np.abs(r) < DIVERGED), r, DIVERGED)

    def sim(self, z):
        theta, x0 = self.unpack(z)
        return self._run(theta[None], x0[None])[0] / self.weights + self.meas

    def fun(self, z):
        theta, x0 = self.unpack(z)
        return self._run(theta[None], x0[None])[0].ravel()

    def jac(self, z):
        """Forward differences, all columns in one batch: the 6 coefficients one by one and
        the initial states of all windows together (each moves only its own window's rows)."""
        theta, x0 = self.unpack(z)
        m = 1 + N_THETA + 2
        thetas = np.repeat(theta[None], m, axis=0)
        x0s = np.repeat(x0[None], m, axis=0)
        hz = np.empty(z.size)
        for i in range(N_THETA):
            hz[i] = 1e-7 * max(1.0, abs(z[i]))
            thetas[1 + i, i] += hz[i] * self.ts[i]
        zx = z[N_THETA:].reshape(self.nw, 2)
        hx = 1e-7 * np.maximum(1.0, np.abs(zx))
        hz[N_THETA:] = hx.ravel()
        for c in range(2):
            x0s[1 + N_THETA + c, :, c] += hx[:, c] * self.xs[c]
        r = self._run(thetas, x0s)  # (m, n, 2)
        r0 = r[0]
        n = r0.shape[0]
        J = np.zeros((2 * n, z.size))
        for i in range(N_THETA):
            J[:, i] = ((r[1 + i] - r0) / hz[i]).ravel()
        win = np.repeat(np.arange(self.nw), self.lengths)  # window of each residual sample
        for c in range(2):
            dr = r[1 + N_THETA + c] - r0  # (n, 2)
            cols = N_THETA + 2 * win + c
            for ch in range(2):
                J[2 * np.arange(n) + ch, cols] = dr[:, ch] / hx[win, c]
        return J


def output_error(data, damping='physical', substeps=10, start=None, window_periods=8.0,
                 max_window=MAX_WINDOW, max_nfev=60):
    """Output-error fit (see the module docstring); ``start`` is a Fit (default: equation
    error). Returns a Fit with 95 % intervals from the Gauss-Newton covariance."""
    from scipy.optimize import least_squares
    start = start if start is not None else equation_error(data, damping)
    theta0 = start.theta.copy()
    w2 = theta0[0]
    if not (math.isfinite(w2) and w2 > 0.0):
        raise IdentificationError(f'no oscillatory mode in the data (the regression gives '
                                  f'omega0_sq = {w2:.3g} 1/s^2): excite the joint')
    period = 2.0 * math.pi / math.sqrt(w2)
    if data.duration < MIN_PERIODS * period:
        raise IdentificationError(f'too short: {data.duration:.3g} s of data, less than '
                                  f'{MIN_PERIODS:g} periods of the mode ({period:.3g} s)')
    length = max(20, min(int(max_window), int(round(window_periods * period / data.dt))))
    windows = make_windows(data, length)
    a_scale = max(float(np.std(data.alpha)), 1e-12)
    v_scale = max(float(np.std(data.alpha_dot)), 1e-12)
    u_scale = max(float(np.max(np.abs(data.effort))), 1e-12)
    theta_scale = np.array([w2, max(abs(theta0[1]), 0.01 * math.sqrt(w2)), w2 / a_scale,
                            w2 / a_scale ** 2, max(abs(theta0[4]), 1e-12), u_scale])
    x0 = np.array([[data.alpha[i0], data.alpha_dot[i0]] for i0, _ in windows])
    total_nfev = 0
    sol = None
    weights = (a_scale, v_scale)
    for _ in range(2):  # pass 1: channels scaled by their spread; pass 2: by their noise
        prob = _Problem(data, windows, damping, substeps, theta_scale, weights)
        z0 = prob.pack(theta0, x0)
        sol = least_squares(prob.fun, z0, jac=prob.jac, method='trf', x_scale=1.0,
                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=max_nfev)
        total_nfev += prob.evaluations
        theta0, x0 = prob.unpack(sol.x)
        res = prob.sim(sol.x) - prob.meas
        rms = np.sqrt(np.mean(res ** 2, axis=0))
        floor = 1e-13 * np.array([max(1.0, a_scale), max(1.0, v_scale)])
        weights = tuple(np.maximum(rms, floor))
    if sol is None or not np.all(np.isfinite(sol.x)) or sol.status <= 0:
        raise IdentificationError('the output-error fit did not converge '
                                  f'({getattr(sol, "message", "no result")})')
    theta, x0 = prob.unpack(sol.x)
    r = sol.fun
    dof = max(1, r.size - sol.x.size)
    s2 = float(r @ r) / dof
    J = sol.jac
    try:
        jtj_inv = np.linalg.pinv(J.T @ J)
    except np.linalg.LinAlgError:
        raise IdentificationError('the fit is degenerate: the data do not determine every '
                                  'coefficient') from None
    std = np.sqrt(np.maximum(np.diag(jtj_inv)[:N_THETA] * s2, 0.0)) * prob.ts
    return Fit(method='output_error', theta=theta, std=std, damping=damping,
               n_samples=int(r.size // 2), rms=(float(rms[0]), float(rms[1])),
               iterations=int(total_nfev), windows=windows, x0=x0, message=str(sol.message))


def identify(data, damping='physical', substeps=10, window_periods=8.0, max_window=MAX_WINDOW):
    """(output-error Fit, equation-error Fit) of ``data``; refuses what cannot be identified."""
    check_excitation(data)
    start = equation_error(data, damping)
    fit = output_error(data, damping, substeps, start, window_periods, max_window)
    check_determined(fit)
    return fit, start


def check_determined(fit):
    """Raise IdentificationError when omega0_sq, mu or b is undetermined or of the wrong sign."""
    for name in DETERMINED:
        v = fit.value(name)
        half = fit.ci95(name)
        if not (math.isfinite(v) and math.isfinite(half)):
            raise IdentificationError(f'{name} is not determined by the data (non-finite)')
        if name == 'mu' and v < 0.0:
            other = 'as_printed' if fit.damping == 'physical' else 'physical'
            raise IdentificationError(
                f'the data show damping of the other sign (mu = {v:.4g} 1/s under damping='
                f'{fit.damping}); fit with --damping {other}')
        if half > MAX_REL_CI * abs(v):
            raise IdentificationError(
                f'{name} is not determined by the data: {v:.4g} +- {half:.3g} (95 %), wider '
                f'than +-{100 * MAX_REL_CI:.0f} %; excite longer or harder')
    for name in ('omega0_sq', 'b'):
        if fit.value(name) <= 0.0:
            raise IdentificationError(f'{name} = {fit.value(name):.4g} is not positive: the '
                                      'data do not fit the model')


def relative_errors(fit, truth):
    """{name: |fit - truth| / |truth|} for the coefficients of ``truth`` (a dict)."""
    return {n: abs(fit.value(n) - v) / abs(v) for n, v in truth.items() if v != 0.0}


# --------------------------------------------------------------------------- outputs

def plant_params_of(fit, u_max, b_load):
    """The identified PlantParams (validated) and the load torque on the driven pulley, N*m.

    The load's gain b_load cannot be identified with a constant load (only b*tau_load acts),
    so it is taken as given: M_load = b*tau_load / b_load.
    """
    from belt_core.params import ParameterError
    from belt_core.params import PlantParams
    try:
        plant = PlantParams(omega0_sq=fit.value('omega0_sq'), mu=fit.value('mu'),
                            k2=fit.value('k2'), k3=max(0.0, fit.value('k3')),
                            b=fit.value('b'), b_load=b_load, u_max=u_max, damping=fit.damping)
    except ParameterError as exc:
        raise IdentificationError(f'the identified coefficients are not a valid plant: '
                                  f'{exc}') from None
    load = fit.value('b') * fit.value('tau_load') / b_load if b_load != 0.0 else 0.0
    return plant, load


def yaml_text(fit, u_max, b_load, source=''):
    """Parameter YAML in config/*.yaml form: load after paper.yaml (or wrist_belt.yaml)."""
    plant, load = plant_params_of(fit, u_max, b_load)

    def ci(name):
        return f'+- {fit.ci95(name):.3g} (95 %)'
    lines = [
        f'# Identified by belt_identify from {os.path.basename(source) or "a recording"} '
        f'(output error, {fit.n_samples} samples).',
        '# Load after paper.yaml (or wrist_belt.yaml): plant_set paper means "use the',
        '# coefficients below". Intervals are 95 % (Gauss-Newton covariance); docs/identify.md.',
        f'# Damping convention: {plant.damping} (d = {plant.d:+.0f}).',
        '/**:',
        '  ros__parameters:',
        '    plant_set: paper',
        f'    damping: {plant.damping}',
        f'    u_max: {float(plant.u_max)!r}                # N*m (given, not identified)',
        f'    omega0_sq: {plant.omega0_sq!r}    # 1/s^2 {ci("omega0_sq")}',
        f'    mu: {plant.mu!r}    # 1/s {ci("mu")}',
        f'    k2: {plant.k2!r}    # 1/(rad*s^2) {ci("k2")}',
        f'    k3: {plant.k3!r}    # 1/(rad^2*s^2) {ci("k3")}',
        f'    b: {plant.b!r}    # 1/(kg*m^2) {ci("b")}',
        f'    b_load: {float(b_load)!r}    # 1/(kg*m^2) (given: not identifiable from a '
        'constant load)',
        'belt_plant:',
        '  ros__parameters:',
        f'    load_step_torque: {float(load)!r}    # N*m on the driven pulley (b*tau_load/b_load,'
        f' tau_load = {fit.value("tau_load"):.4g} {ci("tau_load")} N*m at the drive)',
        '    load_step_time: 0.0',
    ]
    return '\n'.join(lines) + '\n'


def format_fit(fit, truth=None):
    """Markdown table of a fit (with the truth and the relative error when given)."""
    head = '| coefficient | value | 95 % interval | unit |'
    if truth:
        head += ' truth | error |'
    lines = [head, '|' + '---|' * (5 if not truth else 7)]
    for n in NAMES:
        row = f'| {n} | {fit.value(n):.6g} | +- {fit.ci95(n):.3g} | {UNITS[n]} |'
        if truth:
            t = truth.get(n)
            err = ('' if t is None else f'{100 * abs(fit.value(n) - t) / abs(t):.3g} %'
                   if t else f'{fit.value(n) - t:.3g}')
            row += f' {t if t is not None else ""} | {err} |'
        lines.append(row)
    return '\n'.join(lines)


def plot_fit(path, data, fit, substeps=10):
    """Measured vs re-simulated alpha and alpha_dot, and the residuals (PNG)."""
    from belt_analysis import plots
    y = simulate_windows(fit.theta, fit.x0, data, fit.windows, fit.damping, substeps)
    idx = np.concatenate([np.arange(i0, i1) for i0, i1 in fit.windows])
    t = data.t[idx]
    meas = np.column_stack([data.alpha[idx], data.alpha_dot[idx]])
    fig, ax = plots.figure(rows=4, width=10.0, height=2.2)
    for c, (name, unit) in enumerate((('alpha', 'rad'), ('alpha_dot', 'rad/s'))):
        ax[2 * c].plot(t, meas[:, c], '.', ms=1.5, color='0.5', label='measured')
        ax[2 * c].plot(t, y[:, c], '-', lw=0.8, color='C0', label='re-simulated (fit)')
        ax[2 * c].set_ylabel(f'{name} [{unit}]')
        ax[2 * c].legend(loc='upper right', fontsize=8)
        ax[2 * c + 1].plot(t, meas[:, c] - y[:, c], '.', ms=1.5, color='C3')
        ax[2 * c + 1].set_ylabel(f'residual [{unit}]')
        ax[2 * c + 1].axhline(0.0, color='k', lw=0.5)
    for i0, _ in fit.windows[1:]:
        for a in ax:
            a.axvline(data.t[i0], color='0.85', lw=0.5)
    ax[-1].set_xlabel('t [s]')
    ax[0].set_title(f'belt_identify: output-error fit, {len(fit.windows)} window(s), rms '
                    f'{fit.rms[0]:.3g} rad / {fit.rms[1]:.3g} rad/s')
    return plots.save(fig, path)


def build_parser():
    ap = argparse.ArgumentParser(prog='belt_identify', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='a .mcap file or a rosbag2 directory with belt/joint_state')
    ap.add_argument('--damping', choices=DAMPING_CONVENTIONS, default='physical',
                    help='damping convention of the model fitted (model.md 3)')
    ap.add_argument('--substeps', type=int, default=10,
                    help='RK4 steps per sample in the re-simulation (the plant default: 10)')
    ap.add_argument('--window-periods', type=float, default=8.0,
                    help='output-error window length in periods of the mode (default 8)')
    ap.add_argument('--u-max', type=float, default=5.0, help='torque limit for the YAML, N*m')
    ap.add_argument('--b-load', type=float, default=1.0,
                    help='load-torque gain r2/(r1*J2) for the YAML (not identifiable), '
                         '1/(kg*m^2); paper 1, wrist_belt 10')
    ap.add_argument('--out', default=None, help='directory for identified.yaml, fit.png, '
                    'fit.md (default: next to the bag)')
    ap.add_argument('--yaml', default=None, help='path of the parameter YAML to write')
    ap.add_argument('--no-plot', action='store_true', help='skip fit.png')
    return ap


def main(argv=None):
    """Entry point of belt_identify: exit 0 and the table, or 1 and one line saying why."""
    args = build_parser().parse_args(argv)
    try:
        if args.substeps < 1:
            raise IdentificationError(f'--substeps {args.substeps}: must be >= 1')
        if not (args.window_periods > 0.0 and math.isfinite(args.window_periods)):
            raise IdentificationError(f'--window-periods {args.window_periods}: must be > 0')
        data = joint_data_from_bag(args.bag)
        fit, start = identify(data, args.damping, args.substeps, args.window_periods)
        out = args.out or os.path.dirname(os.path.abspath(args.bag))
        os.makedirs(out, exist_ok=True)
        ypath = args.yaml or os.path.join(out, 'identified.yaml')
        text = yaml_text(fit, args.u_max, args.b_load, source=data.source)
        with open(ypath, 'w', encoding='utf-8') as f:
            f.write(text)
        table = format_fit(fit)
        with open(os.path.join(out, 'fit.md'), 'w', encoding='utf-8') as f:
            f.write(f'# belt_identify: {data.source}\n\n{data.t.size} samples, dt = '
                    f'{data.dt * 1e3:g} ms, {len(data.segments)} segment(s), '
                    f'{len(fit.windows)} window(s), damping {fit.damping}\n\n'
                    f'## output error\n\n{table}\n\n## equation error (start)\n\n'
                    f'{format_fit(start)}\n')
        png = None if args.no_plot else plot_fit(os.path.join(out, 'fit.png'), data, fit,
                                                 args.substeps)
    except IdentificationError as exc:
        print(f'belt_identify: cannot identify the model: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:
        print(f'belt_identify: error: {exc}', file=sys.stderr)
        return 1
    print(f'belt_identify: {data.source}: {data.t.size} samples, dt = {data.dt * 1e3:g} ms, '
          f'{data.duration:.3g} s in {len(data.segments)} segment(s), damping {fit.damping}')
    print(table)
    print(f'residual rms: {fit.rms[0]:.3g} rad, {fit.rms[1]:.3g} rad/s')
    print(f'wrote {ypath}' + (f' and {png}' if png else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
