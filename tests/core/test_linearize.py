"""Discretisation of the affine linearisation (model.md section 4) against independent truths."""

import math

import numpy as np
import pytest

from belt_core.integrators import integrate_hold
from belt_core.linearize import discretize
from belt_core.linearize import discretize_expm
from belt_core.linearize import linearize
from belt_core.linearize import linearize_discrete
from belt_core.params import PAPER_PLANT
from belt_core.params import PhysicalParams
from belt_core.params import PlantParams


def _random_points(rng, n=40):
    """(s, c, e2, b, ts): stiff and soft, negative slope, c < 0 (as printed), overdamped."""
    pts = []
    for _ in range(n):
        s = rng.choice([1.0, -1.0]) * 10 ** rng.uniform(-1, 5.5)
        c = rng.choice([1.0, -1.0]) * 10 ** rng.uniform(-2, 2.5)
        pts.append((s, c, rng.normal() * 10, 10 ** rng.uniform(-1, 2), 10 ** rng.uniform(-4, -1)))
    # hand-picked regimes: critically damped (disc == 0 exactly), overdamped, as printed,
    # negative stiffness slope, the cancel branch (|s| ts^2 < 1e-6), the paper and wrist sets
    pts += [(4.0, 4.0, 1.0, 1.0, 0.01), (25.0, 40.0, 2.0, 1.0, 0.01), (25.0, -2.0, 1.0, 1.0, 0.01),
            (-25.0, 2.0, 1.0, 1.0, 0.01), (1e-3, 2.0, 1.0, 1.0, 0.01), (25.0, 2.0, 0.5, 1.0, 1e-5),
            (1.907e5, 2.0, 3.0, 100.0, 1e-3)]
    return pts


def test_closed_form_zoh_matches_matrix_exponential():
    rng = np.random.default_rng(2024)
    worst = 0.0
    for s, c, e2, b, ts in _random_points(rng):
        a1, b1, e1 = discretize(s, c, e2, b, ts, 'zoh')
        a2, b2, e2_ = discretize_expm(s, c, e2, b, ts)
        for x, y in ((a1, a2), (b1, b2), (e1, e2_)):
            scale = max(np.max(np.abs(y)), 1e-300)
            err = np.max(np.abs(x - y)) / scale
            worst = max(worst, err)
            # expm is accurate to ~1e-15 relative; the closed form loses ~eps/(|s| ts^2) in
            # Gamma (>= 1e-6 by the cancel limit) -> <= 1e-9; e^{sigma ts} up to e^{16}
            # amplifies rounding in the largest entry relative to the others
            assert err < 1e-8, f'(s, c, e2, b, ts) = {(s, c, e2, b, ts)}: rel err {err:.2e}'
    assert worst < 1e-8


def test_zoh_is_exact_for_the_linear_plant():
    """x+ = A_d x + B_d u + e_d equals the plant integrated over Ts with u held (k2 = k3 = 0)."""
    for p in (PlantParams(k2=0.0, k3=0.0), PlantParams(k2=0.0, k3=0.0, damping='as_printed'),
              PlantParams(k2=0.0, k3=0.0, mu=7.0)):
        ts = 0.05
        x = np.array([0.8, -1.5])
        a_d, b_d, e_d = linearize_discrete(x, p, ts)
        x_lin = a_d @ x + b_d * 3.0 + e_d
        x_rk4 = integrate_hold(0.0, x, 3.0, ts, p, substeps=200)
        # RK4 with h = 2.5e-4: error ~ (omega h)^4 ts ~ 1e-13
        np.testing.assert_allclose(x_lin, x_rk4, rtol=1e-10, atol=1e-12)


def test_affine_one_step_error_is_third_order():
    """Linearised at the current state, the one-step prediction error is O(Ts^3)."""
    p = PAPER_PLANT
    x = np.array([math.pi / 3, -2.0])
    u = 1.0
    errs = []
    tss = (0.04, 0.02, 0.01, 0.005)
    for ts in tss:
        a_d, b_d, e_d = linearize_discrete(x, p, ts)
        exact = integrate_hold(0.0, x, u, ts, p, substeps=100)
        errs.append(np.max(np.abs(a_d @ x + b_d * u + e_d - exact)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # approaches 3 from above as Ts shrinks (the O(Ts^4) term fades): all within 0.3, the finest
    # pair within 0.1
    assert np.all(np.abs(orders - 3.0) < 0.3), f'orders {orders}, errors {errs}'
    assert abs(orders[-1] - 3.0) < 0.1, f'orders {orders}, errors {errs}'


def test_euler_form_and_its_instability_for_the_undamped_oscillator():
    s, c, e2, b, ts = 25.0, 0.0, 0.3, 1.0, 0.01
    a_d, b_d, e_d = discretize(s, c, e2, b, ts, 'euler')
    np.testing.assert_allclose(a_d, np.eye(2) + ts * np.array([[0, 1], [-s, -c]]), rtol=1e-12)
    np.testing.assert_allclose(b_d, [0.0, ts * b], rtol=1e-12)
    np.testing.assert_allclose(e_d, [0.0, ts * e2], rtol=1e-12)
    # model.md 4.2: |eig| = sqrt(1 + (omega0 ts)^2) > 1
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(a_d)), math.sqrt(1 + s * ts * ts),
                               rtol=1e-12)
    # exact ZOH of the undamped oscillator is a rotation: |eig| = 1
    a_z, _, _ = discretize(s, c, e2, b, ts, 'zoh')
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(a_z)), 1.0, rtol=1e-12)


def test_linearize_uses_damping_sign_and_slope():
    p = PAPER_PLANT
    x = np.array([0.5, 1.0])
    s, c, e2 = linearize(x, p)
    assert s == pytest.approx(25.0 + 2 * 2.5 * 0.5 + 3 * 2.5 * 0.25, rel=1e-12)
    assert c == 2.0
    assert linearize(x, p.replace(damping='as_printed'))[1] == -2.0
    assert e2 == pytest.approx(2.5 * 0.25 + 2 * 2.5 * 0.125, rel=1e-12)
    # wrist belt: physical coefficients, tiny twist
    wp = PhysicalParams().to_plant()
    assert linearize([1e-3, 0.0], wp)[0] > wp.omega0_sq


def test_unknown_discretization_rejected():
    with pytest.raises(ValueError, match='discretization'):
        discretize(25.0, 2.0, 0.0, 1.0, 0.01, 'tustin')
