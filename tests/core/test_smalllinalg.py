"""belt_core.smalllinalg against scipy's expm and solve_discrete_are (the independent truths).

Tolerances: the exponential's Taylor remainder is below 1e-20 after scaling, so what is left
is rounding, in the k squarings and in scipy's own Pade approximant, scaled by the
exponential's relative condition number, which grows like ||A|| (Higham, Functions of
Matrices, 2008, ch. 10): 1e-13 ||A||_1 relative against scipy (measured: at most 5e-14 ||A||
over 100 random 4x4 matrices), and 1e-13 against closed forms of normal matrices. The Riccati
solutions are compared at 1e-9 relative (both solvers stop at about 1e-13; the comparison
allows for the equation's conditioning on lightly damped loops), and each one's own residual
at 1e-10 of ||P||.
"""

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm
from scipy.linalg import solve_discrete_are

from belt_core import mpc_model
from belt_core.linearize import discretize_expm
from belt_core.mpc import MPC_PRESETS
from belt_core.params import PAPER_PLANT
from belt_core.params import WRIST_BELT
from belt_core.smalllinalg import expm
from belt_core.smalllinalg import solve_dare


PLANTS = {'paper': PAPER_PLANT, 'wrist_belt': WRIST_BELT.to_plant()}


def rel(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


@pytest.mark.parametrize('scale', [0.0, 1e-6, 0.3, 1.0, 7.0, 60.0, 250.0])
def test_expm_matches_scipy_over_norms(scale):
    rng = np.random.default_rng(11)
    for _ in range(20):
        a = rng.normal(size=(4, 4)) * scale / 4.0
        norm = np.max(np.sum(np.abs(a), axis=0))
        assert rel(expm(a), scipy_expm(a)) < 1e-13 * max(1.0, norm)


@pytest.mark.parametrize('scale', [0.1, 3.0, 40.0])
def test_expm_of_a_symmetric_matrix_is_its_eigen_form(scale):
    rng = np.random.default_rng(5)
    for _ in range(10):
        v, _r = np.linalg.qr(rng.normal(size=(4, 4)))
        lam = rng.uniform(-1.0, 1.0, size=4) * scale
        a = v @ np.diag(lam) @ v.T
        assert rel(expm(a), v @ np.diag(np.exp(lam)) @ v.T) < 1e-13 * max(1.0, scale)


def test_expm_identities():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    assert np.array_equal(expm(np.zeros((3, 3))), np.eye(3))
    assert rel(expm(a) @ expm(-a), np.eye(3)) < 1e-13
    d = np.diag([-2.0, 0.5, 3.0])
    assert rel(expm(d), np.diag(np.exp([-2.0, 0.5, 3.0]))) < 1e-14
    # a rotation: exp([[0, w], [-w, 0]] t) = [[cos, sin], [-sin, cos]]
    w = 40.0
    r = expm(np.array([[0.0, w], [-w, 0.0]]) * 0.1)
    c, s = np.cos(w * 0.1), np.sin(w * 0.1)
    assert rel(r, np.array([[c, s], [-s, c]])) < 1e-13


def test_expm_refuses_what_is_not_a_finite_square_matrix():
    with pytest.raises(ValueError, match='square'):
        expm(np.ones((2, 3)))
    with pytest.raises(ValueError, match='finite'):
        expm(np.array([[0.0, np.nan], [0.0, 0.0]]))


@pytest.mark.parametrize('s', [-3e4, -1.0, 0.0, 1e-9, 2.5e3, 4e5])
def test_discretize_expm_is_scipys_zoh(s):
    c, e2, b, ts = 2.0 * 0.05 * 30.0, 0.7, 120.0, 1e-3
    m = np.zeros((4, 4))
    m[0, 1], m[1, 0], m[1, 1], m[1, 2], m[1, 3] = 1.0, -s, -c, b, e2
    ref = scipy_expm(m * ts)
    a_d, b_d, e_d = discretize_expm(s, c, e2, b, ts)
    assert rel(a_d, ref[:2, :2]) < 1e-12
    assert rel(b_d, ref[:2, 2]) < 1e-12
    assert rel(e_d, ref[:2, 3]) < 1e-12


def residual(a, b, q, r, p):
    bt_p = b.T @ p
    return p - (a.T @ p @ a - a.T @ p @ b @ np.linalg.solve(r + bt_p @ b, bt_p @ a) + q)


@pytest.mark.parametrize('plant_name', sorted(PLANTS))
@pytest.mark.parametrize('preset', sorted(MPC_PRESETS))
def test_dare_of_every_plant_and_preset_is_scipys(plant_name, preset):
    plant = PLANTS[plant_name]
    params = MPC_PRESETS[preset](plant)
    abar, bbar, _ = mpc_model.augmented_model(plant, params.ts, np.zeros(2),
                                              method=params.discretization)
    q = np.diag([params.q_alpha, params.q_alpha_dot, 0.0])
    r = np.array([[params.r_du]])
    b = bbar.reshape(3, 1)
    p = solve_dare(abar, b, q, r)
    ref = solve_discrete_are(abar, b, q, r)
    assert rel(p, ref) < 1e-9
    assert np.linalg.norm(residual(abar, b, q, r, p)) < 1e-10 * np.linalg.norm(p)
    assert np.allclose(p, p.T, rtol=0, atol=1e-12 * np.linalg.norm(p))


def test_dare_of_random_stabilisable_systems_is_scipys():
    rng = np.random.default_rng(7)
    for _ in range(40):
        n, m = rng.integers(2, 5), rng.integers(1, 3)
        a = rng.normal(size=(n, n)) * rng.uniform(0.3, 1.5)
        b = rng.normal(size=(n, m))
        c = rng.normal(size=(n, n))
        q = c @ c.T + 1e-3 * np.eye(n)
        r = np.diag(rng.uniform(0.1, 10.0, size=m))
        p = solve_dare(a, b, q, r)
        assert rel(p, solve_discrete_are(a, b, q, r)) < 1e-9
        assert np.linalg.norm(residual(a, b, q, r, p)) < 1e-10 * np.linalg.norm(p)


def test_dare_without_a_stabilising_solution_raises():
    # an unstable mode the input cannot reach: no stabilising P exists
    a = np.diag([1.5, 0.5])
    b = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match='stabilising'):
        solve_dare(a, b, np.eye(2), np.eye(1))
