"""RK4 against the closed-form solution of the linear (k2 = k3 = 0) oscillator: 4th order."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from belt_core import model
from belt_core.disturbance import Disturbance
from belt_core.integrators import integrate_hold
from belt_core.integrators import rk4_step
from belt_core.params import PlantParams


def closed_form_underdamped(t, x0, u, p):
    """alpha(t), alpha'(t) of alpha'' + 2 mu alpha' + w0^2 alpha = b u (u constant, mu < w0)."""
    a_inf = p.b * u / p.omega0_sq
    om = math.sqrt(p.omega0_sq - p.mu ** 2)
    c1 = x0[0] - a_inf
    c2 = (x0[1] + p.mu * c1) / om
    ex = math.exp(-p.mu * t)
    a = a_inf + ex * (c1 * math.cos(om * t) + c2 * math.sin(om * t))
    v = ex * ((-p.mu * c1 + om * c2) * math.cos(om * t)
              + (-p.mu * c2 - om * c1) * math.sin(om * t))
    return np.array([a, v])


def closed_form_expm(t, x0, u, p):
    """Same via the matrix exponential of [[A, B u], [0, 0]] (any damping sign or regime)."""
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -p.omega0_sq
    m[1, 1] = -2.0 * p.d * p.mu
    m[1, 2] = p.b * u
    return (expm(m * t) @ np.array([x0[0], x0[1], 1.0]))[:2]


LINEAR = {
    'underdamped': PlantParams(k2=0.0, k3=0.0),
    'overdamped': PlantParams(k2=0.0, k3=0.0, mu=8.0),
    'as_printed': PlantParams(k2=0.0, k3=0.0, damping='as_printed'),
}


def test_closed_forms_agree():
    p = LINEAR['underdamped']
    for t in (0.0, 0.3, 1.7):
        np.testing.assert_allclose(closed_form_underdamped(t, [1.0, -2.0], 3.0, p),
                                   closed_form_expm(t, [1.0, -2.0], 3.0, p), rtol=1e-12,
                                   atol=1e-12)


@pytest.mark.parametrize('name', sorted(LINEAR))
def test_integrate_hold_is_fourth_order(name):
    p = LINEAR[name]
    x0 = np.array([math.pi / 3, -2.0])
    u = 2.0
    t_end = 1.0
    exact = (closed_form_underdamped(t_end, x0, u, p) if name == 'underdamped'
             else closed_form_expm(t_end, x0, u, p))
    errs = []
    for n in (25, 50, 100, 200):
        xn = integrate_hold(0.0, x0, u, t_end, p, substeps=n)
        errs.append(np.max(np.abs(xn - exact)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # asymptotic order 4: at omega h <= 0.2 the pre-asymptotic terms move it by < 0.25, and by
    # < 0.1 for the finest pair
    assert np.all(np.abs(orders - 4.0) < 0.25), f'orders {orders}, errors {errs}'
    assert abs(orders[-1] - 4.0) < 0.1, f'orders {orders}, errors {errs}'


def test_generic_rk4_step_matches_fast_path():
    p = PlantParams()
    x = np.array([0.7, -1.3])
    h = 1e-3
    f = lambda t, y: model.belt_dynamics(t, y, 1.5, p)  # noqa: E731
    xg = x.copy()
    for k in range(10):
        xg = rk4_step(f, k * h, xg, h)
    xf = integrate_hold(0.0, x, 1.5, 10 * h, p, substeps=10)
    # same arithmetic in a different order: rounding only
    np.testing.assert_allclose(xf, xg, rtol=1e-12, atol=1e-14)


def test_generic_rk4_is_fourth_order_on_linear_case():
    p = LINEAR['underdamped']
    x0 = np.array([1.0, 0.5])
    exact = closed_form_underdamped(1.0, x0, 0.0, p)
    errs = []
    for n in (25, 50, 100):
        x = x0.copy()
        h = 1.0 / n
        for k in range(n):
            x = rk4_step(lambda t, y: model.belt_dynamics(t, y, 0.0, p), k * h, x, h)
        errs.append(np.max(np.abs(x - exact)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 4.0) < 0.15), f'orders {orders}'


def test_disturbance_inside_the_hold_is_fourth_order():
    """A drive-torque sine evaluated at each stage: RK4 stays 4th order (reference: DOP853)."""
    p = PlantParams()
    dist = Disturbance(drive_sine_amplitude=2.0, drive_sine_frequency=3.0, load_step_torque=0.5,
                       load_step_time=0.0)
    x0 = np.array([0.4, 0.0])

    def f(t, y):
        return model.belt_dynamics(t, y, 1.0, p, dist.accel(t, p))

    ref = solve_ivp(f, (0.0, 0.5), x0, rtol=1e-12, atol=1e-13, method='DOP853').y[:, -1]
    errs = [np.max(np.abs(integrate_hold(0.0, x0, 1.0, 0.5, p, n, dist) - ref))
            for n in (20, 40, 80)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(orders - 4.0) < 0.2), f'orders {orders}, errors {errs}'


def test_substeps_must_be_positive():
    with pytest.raises(ValueError, match='substeps'):
        integrate_hold(0.0, [0.0, 0.0], 0.0, 1e-3, PlantParams(), substeps=0)
