"""The torsion model against independent truths (issue 2 item 4).

- analytic Jacobian vs central differences;
- the affine Taylor remainder reproduces f at the linearisation point;
- the reduced 1-DOF model vs the 2-DOF pulley equations of model.md section 2;
- free response: frequency sqrt(omega0^2 - mu^2) and decay rate mu measured from simulation;
- energy bookkeeping: conserved without damping and input; with a held input the change equals
  the work sum b*u_k*(alpha_{k+1} - alpha_k) (exact for a piecewise-constant input).
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.integrate import trapezoid

from belt_core import model
from belt_core.params import PAPER_PLANT
from belt_core.params import PhysicalParams
from belt_core.params import PlantParams
from belt_core.plant import PlantSim

PLANTS = {
    'paper': PAPER_PLANT,
    'as_printed': PAPER_PLANT.replace(damping='as_printed'),
    'softening_k2': PlantParams(omega0_sq=25.0, mu=0.3, k2=-6.0, k3=2.0),
    'wrist_belt': PhysicalParams().to_plant(),
}


@pytest.mark.parametrize('name', sorted(PLANTS))
def test_jacobian_matches_central_differences(name):
    p = PLANTS[name]
    rng = np.random.default_rng(7)
    scale = 0.005 if name == 'wrist_belt' else 1.5  # wrist belt: mrad twists (model.md 6.2)
    worst = 0.0
    for _ in range(20):
        x = rng.uniform(-scale, scale, 2) * np.array([1.0, 10.0])
        u = rng.uniform(-p.u_max, p.u_max)
        a_c, b_c = model.jacobian(0.0, x, u, p)
        h = 1e-6 * max(1.0, np.max(np.abs(x)))
        num = np.empty((2, 2))
        for j in range(2):
            dx = np.zeros(2)
            dx[j] = h
            num[:, j] = (model.belt_dynamics(0.0, x + dx, u, p)
                         - model.belt_dynamics(0.0, x - dx, u, p)) / (2 * h)
        hu = 1e-6 * max(1.0, abs(u))
        num_b = (model.belt_dynamics(0.0, x, u + hu, p)
                 - model.belt_dynamics(0.0, x, u - hu, p)) / (2 * hu)
        # central differences: truncation O(h^2 f''') and rounding O(eps |f| / h) ~ 1e-10 rel
        scale_a = np.max(np.abs(a_c))
        worst = max(worst, np.max(np.abs(num - a_c)) / scale_a)
        np.testing.assert_allclose(num, a_c, rtol=1e-6, atol=1e-8 * scale_a)
        np.testing.assert_allclose(num_b, b_c, rtol=1e-6, atol=1e-8)
    assert worst < 1e-6, f'worst relative Jacobian error {worst:.2e}'


@pytest.mark.parametrize('name', sorted(PLANTS))
def test_affine_term_reproduces_f_at_the_point(name):
    p = PLANTS[name]
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = rng.uniform(-1.0, 1.0, 2)
        u = rng.uniform(-p.u_max, p.u_max)
        w = rng.normal()
        a_c, b_c = model.jacobian(0.0, x, u, p)
        e = np.array([0.0, model.affine_term(x, p, w)])
        f = model.belt_dynamics(0.0, x, u, p, w)
        # closed-form algebra, same platform; the terms are of size omega0^2 |x|
        np.testing.assert_allclose(a_c @ x + b_c * u + e, f, rtol=1e-12,
                                   atol=1e-12 * p.omega0_sq)


def test_stiffness_slope_and_potential_are_consistent():
    p = PAPER_PLANT
    a = np.linspace(-2.0, 2.0, 41)
    h = 1e-6
    np.testing.assert_allclose((model.stiffness(a + h, p) - model.stiffness(a - h, p)) / (2 * h),
                               model.stiffness_slope(a, p), rtol=1e-8)
    np.testing.assert_allclose((model.potential(a + h, p) - model.potential(a - h, p)) / (2 * h),
                               model.stiffness(a, p), rtol=1e-7, atol=1e-9)


def test_reduced_model_matches_two_pulley_equations():
    """model.md section 2: the alpha equation is an exact reduction of the 2-DOF system."""
    ph = PhysicalParams()
    p = ph.to_plant()
    m0 = 0.8  # N*m drive torque
    m_load = 0.3  # N*m load torque opposing the driven pulley (b_load = r2/(r1*J2))

    def two_dof(t, y):
        th1, th2, w1, w2 = y
        xi = ph.r1 * th1 - ph.r2 * th2
        xid = ph.r1 * w1 - ph.r2 * w2
        pxi = xi + ph.k_quad * xi ** 2 + ph.k_cubic * xi ** 3
        k1 = ph.K1
        dw1 = (m0 - 2 * k1 * ph.r1 * pxi - 2 * ph.c * ph.r1 * xid) / ph.J1
        dw2 = (2 * k1 * ph.r2 * pxi + 2 * ph.c * ph.r2 * xid - m_load) / ph.J2
        return [w1, w2, dw1, dw2]

    alpha0 = 2e-3  # rad (mrad twists for this stiff belt)
    th2_0 = 0.1
    y0 = [alpha0 + ph.r2 / ph.r1 * th2_0, th2_0, 0.5, 0.2]
    t_end = 0.05  # s, about 3.5 periods of the 69.5 Hz mode
    t_eval = np.linspace(0.0, t_end, 201)
    sol2 = solve_ivp(two_dof, (0.0, t_end), y0, t_eval=t_eval, rtol=1e-11, atol=1e-13,
                     method='DOP853')
    alpha_2dof = sol2.y[0] - ph.r2 / ph.r1 * sol2.y[1]
    w = model.disturbance_accel(p, drive_torque=0.0, load_torque=m_load)
    x0 = [alpha0, y0[2] - ph.r2 / ph.r1 * y0[3]]
    sol1 = solve_ivp(lambda t, x: model.belt_dynamics(t, x, m0, p, w), (0.0, t_end), x0,
                     t_eval=t_eval, rtol=1e-11, atol=1e-13, method='DOP853')
    err = np.max(np.abs(sol1.y[0] - alpha_2dof))
    # both solved to rtol 1e-11; alpha is a difference of O(0.2 rad) angles: ~1e-11 absolute
    # noise; 1e-8 rad (5e-6 of the 2 mrad twist) still catches any wrong coefficient
    assert err < 1e-8, f'worst |alpha_1dof - alpha_2dof| = {err:.2e} rad'


def _crossings(t, a, v):
    """Times of the zero crossings of a and the interpolated v there (linear interpolation)."""
    idx = np.flatnonzero(np.sign(a[:-1]) != np.sign(a[1:]))
    frac = a[idx] / (a[idx] - a[idx + 1])
    tc = t[idx] + frac * (t[idx + 1] - t[idx])
    vc = v[idx] + frac * (v[idx + 1] - v[idx])
    return tc, vc


@pytest.mark.parametrize('mu,omega0_sq,dt', [(1.0, 25.0, 1e-3), (0.5, 25.0, 1e-3),
                                             (2.5, 25.0, 1e-3), (1.0, 1.907e5, 1e-5)])
def test_free_response_frequency_and_decay(mu, omega0_sq, dt):
    """alpha(t) = A e^{-mu t} sin(omega t): crossings every pi/omega, |alpha'| there ~ e^{-mu t}.

    Tolerance 1e-4 (relative): the amplitude-dependent frequency shift at A = 1e-4 rad is
    ~ (3/8) k3 A^2/omega0^2 + (k2 A/omega0^2)^2 < 1e-9, the RK4 error (omega dt)^4/120 < 1e-9,
    and the linear interpolation of each crossing errs by ~(omega dt)^2/8 < 4e-6 of a step.
    """
    p = PlantParams(omega0_sq=omega0_sq, mu=mu, k2=0.1 * omega0_sq, k3=0.1 * omega0_sq)
    omega = math.sqrt(omega0_sq - mu ** 2)
    n = int(round(8 * 2 * math.pi / omega / dt))  # eight periods
    plant = PlantSim(p, [0.0, 1e-4 * omega], dt, substeps=1)
    t = np.arange(n + 1) * dt
    x = np.empty((n + 1, 2))
    x[0] = plant.x
    for k in range(n):
        x[k + 1] = plant.step(0.0)
    tc, vc = _crossings(t, x[:, 0], x[:, 1])
    assert tc.size >= 10
    omega_meas = math.pi / np.mean(np.diff(tc))
    slope = np.polyfit(tc, np.log(np.abs(vc)), 1)[0]
    assert omega_meas == pytest.approx(omega, rel=1e-4)
    assert -slope == pytest.approx(mu, rel=1e-3, abs=1e-4)


def test_as_printed_free_response_grows_at_rate_mu():
    p = PlantParams(k2=0.0, k3=0.0, damping='as_printed')
    omega = math.sqrt(p.omega0_sq - p.mu ** 2)
    dt = 1e-3
    plant = PlantSim(p, [0.0, 1e-6], dt, substeps=1)
    n = 5000
    t = np.arange(n + 1) * dt
    x = np.array([plant.x] + [plant.step(0.0).copy() for _ in range(n)])
    tc, vc = _crossings(t, x[:, 0], x[:, 1])
    assert math.pi / np.mean(np.diff(tc)) == pytest.approx(omega, rel=1e-4)
    assert np.polyfit(tc, np.log(np.abs(vc)), 1)[0] == pytest.approx(p.mu, rel=1e-3)


def test_energy_conserved_without_damping_and_input():
    p = PAPER_PLANT.replace(mu=0.0)
    plant = PlantSim(p, [math.pi / 3, -2.0], 1e-3, substeps=10)
    e0 = model.energy(plant.x, p)
    drift = 0.0
    for _ in range(5000):
        plant.step(0.0)
        drift = max(drift, abs(model.energy(plant.x, p) - e0))
    # RK4 energy error per unit time ~ h^4 * omega^5 ~ (1e-4)^4 * 10^5: tiny, 1e-9 is generous
    assert drift < 1e-9 * e0, f'worst energy drift {drift:.2e} of {e0:.3g}'


@pytest.mark.parametrize('damping', ['physical', 'as_printed'])
def test_energy_change_equals_input_work(damping):
    """E(T) - E(0) = int alpha' (b u - 2 d mu alpha') dt; with u held per tick the input part is
    sum_k b u_k (alpha_{k+1} - alpha_k) exactly."""
    dt = 1e-3
    rng = np.random.default_rng(11)
    for mu in (0.0, 1.0):
        p = PAPER_PLANT.replace(mu=mu, damping=damping)
        plant = PlantSim(p, [0.5, 1.0], dt, substeps=10)
        n = 3000
        u = 4.0 * np.sin(np.arange(n) * dt * 3.0) + rng.uniform(-1.0, 1.0, n)
        x = np.empty((n + 1, 2))
        x[0] = plant.x
        for k in range(n):
            x[k + 1] = plant.step(u[k])
        work = float(np.sum(p.b * u * np.diff(x[:, 0])))
        dissip = -2.0 * p.d * p.mu * trapezoid(x[:, 1] ** 2, dx=dt)
        change = model.energy(x[-1], p) - model.energy(x[0], p)
        if mu == 0.0:
            # only the RK4 error (h = 1e-4): relative 1e-9 of the energy scale
            assert change == pytest.approx(work, abs=1e-9 * model.energy(x[0], p) + 1e-12)
        else:
            # the dissipation integral by the trapezoid rule: error ~ dt^2/12 * max|d2/dt2|
            assert change == pytest.approx(work + dissip, rel=1e-5, abs=1e-5)
