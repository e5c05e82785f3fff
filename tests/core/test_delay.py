"""Input delay in the simulator and its compensation, against the analytic delayed response.

The truth is independent of the code under test: for a linear plant (k2 = k3 = 0) the exact
zero-order-hold discretisation (matrix exponential) and a linear state feedback u = -K x give
the delayed closed loop as a plain recursion x_{k+1} = Ad x_k + Bd u_{k-d}; with an exact
predictor the compensated loop is x_{k+d} = (Ad - Bd K)^k x_d (the delay leaves the loop and
only shifts the response).
"""

import types

import numpy as np
import pytest
from scipy.linalg import expm

from belt_core.controller import ControlResult
from belt_core.controller import Reference
from belt_core.delay import compensated
from belt_core.delay import DelayCompensated
from belt_core.delay import delay_ticks
from belt_core.delay import predict_state
from belt_analysis.metrics import metrics_of
from belt_core.params import ParameterError
from belt_core.params import PlantParams
from belt_core.scenario import PAPER_SCENARIO
from belt_core.scenario import Scenario
from belt_core.simulate import simulate
from belt_core.smc import SmcController
from belt_core.smc import SMC_PRESETS

LINEAR = PlantParams(omega0_sq=25.0, mu=1.0, k2=0.0, k3=0.0, b=1.0, u_max=1e6)
K = np.array([2000.0, 60.0])  # N*m/rad, N*m*s/rad: closed loop ~45 rad/s, damping ~0.7
# RK4 with 10 sub-steps of 0.1 ms on a ~45 rad/s loop: local error ~ (h*45)^5 ~ 2e-12 of the
# state per sub-step, and the measured worst difference to the matrix exponential is 1e-14;
# 1e-10 leaves margin for other platforms and still catches a one-tick misalignment (~1e-3).
ATOL = 1e-10


class LinearFeedback:
    """u = -K x at ts = 1 ms (a controller of the common interface, unsaturated)."""

    name = 'linear'

    def __init__(self, ts=1e-3):
        self.params = types.SimpleNamespace(ts=ts)

    def reset(self, u_applied=0.0):
        pass

    def compute(self, t, x, u_prev, ref=Reference()):
        u = float(-K @ np.asarray(x))
        return ControlResult(u=u, du=u - u_prev, status='ok', source='law')


def zoh(plant, dt):
    a = np.array([[0.0, 1.0], [-plant.omega0_sq, -2.0 * plant.d * plant.mu]])
    m = np.zeros((3, 3))
    m[:2, :2] = a
    m[:2, 2] = [0.0, plant.b]
    e = expm(m * dt)
    return e[:2, :2], e[:2, 2]


def scenario(d, duration=0.6):
    return Scenario(plant=LINEAR, x0=(0.2, -1.0), duration=duration, input_delay_ticks=d,
                    name='linear')


def analytic_delayed(x0, d, n, dt=1e-3, compensate=False):
    ad, bd = zoh(LINEAR, dt)
    xs = [np.array(x0)]
    cmds = []
    for k in range(n):
        x = xs[-1]
        if compensate:  # the exact prediction of x_{k+d}: Ad^d x_k + the torques in flight
            xp = x.copy()
            for i in range(d):
                j = k - d + i
                xp = ad @ xp + bd * (cmds[j] if j >= 0 else 0.0)
            cmds.append(float(-K @ xp))
        else:
            cmds.append(float(-K @ x))
        u = cmds[k - d] if k - d >= 0 else 0.0
        xs.append(ad @ x + bd * u)
    return np.array(xs)


@pytest.mark.parametrize('d', [1, 3, 8])
def test_uncompensated_delay_matches_the_analytic_delayed_response(d):
    res = simulate(scenario(d), LinearFeedback())
    truth = analytic_delayed(scenario(d).x0, d, scenario(d).n_ticks)
    err = np.abs(res.x - truth).max()
    assert err < ATOL, f'worst |x - analytic| = {err:.3g}'
    # the applied torque is the command delayed by d ticks (zero before the first acts)
    np.testing.assert_array_equal(res.u[d:-1], res.u_cmd[:-d])
    assert np.all(res.u[:d] == 0.0)


@pytest.mark.parametrize('d', [1, 3, 8])
def test_compensated_delay_matches_the_analytic_compensated_response(d):
    sc = scenario(d)
    ctrl = compensated(LinearFeedback(), sc.plant, d, sc.plant_dt, sc.substeps)
    res = simulate(sc, ctrl)
    truth = analytic_delayed(sc.x0, d, sc.n_ticks, compensate=True)
    err = np.abs(res.x - truth).max()
    assert err < ATOL, f'worst |x - analytic| = {err:.3g}'
    # ... which is the undelayed closed loop, shifted by d ticks: (Ad - Bd K)^k x_d
    ad, bd = zoh(LINEAR, sc.plant_dt)
    acl = ad - np.outer(bd, K)
    x = res.x[d].copy()
    for k in range(0, sc.n_ticks - d, 50):
        np.testing.assert_allclose(res.x[d + k], np.linalg.matrix_power(acl, k) @ x,
                                   rtol=0, atol=ATOL)


def test_delay_destabilises_and_compensation_restores():
    # 20 ms of delay on this 1 ms loop: the uncompensated loop grows, the compensated decays.
    d = 20
    sc = scenario(d, duration=2.0)
    plain = simulate(sc, LinearFeedback())
    comp = simulate(sc, compensated(LinearFeedback(), sc.plant, d, sc.plant_dt))
    tail = slice(-200, None)
    assert np.abs(plain.x[tail]).max() > 10.0 * np.abs(plain.x[0]).max()
    assert np.abs(comp.x[tail]).max() < 1e-3 * np.abs(comp.x[0]).max()


def test_prediction_is_the_plant_bit_for_bit_on_the_nonlinear_model():
    sc = PAPER_SCENARIO.replace(duration=0.02)
    from belt_core.plant import PlantSim
    plant = PlantSim(sc.plant, np.array(sc.x0), sc.plant_dt, sc.substeps)
    torques = [0.5, -1.0, 2.0, 2.0]
    x0 = plant.x.copy()
    for u in torques:
        plant.step(u)
    np.testing.assert_array_equal(predict_state(sc.plant, 0.0, x0, torques, sc.plant_dt),
                                  plant.x)  # same integrator, same arithmetic


def test_compensated_smc_is_the_undelayed_run_shifted_on_the_nonlinear_plant():
    # The paper plant (nonlinear), tuned SMC at 10 ms, 3 ms delay: an exact model, so the
    # delayed compensated run from x0 equals the undelayed run started at x(D) bit for bit.
    d = 3
    sc = PAPER_SCENARIO.replace(duration=2.0, input_delay_ticks=d)
    params = SMC_PRESETS['tuned'](sc.plant)
    comp = simulate(sc, compensated(SmcController(sc.plant, params), sc.plant, d,
                                    sc.plant_dt, sc.substeps))
    shifted = simulate(sc.replace(x0=tuple(comp.x[d]), input_delay_ticks=0,
                                  duration=2.0 - d * sc.plant_dt),
                       SmcController(sc.plant, params))
    np.testing.assert_array_equal(comp.x[d:], shifted.x)
    np.testing.assert_array_equal(comp.u_cmd[:-1], shifted.u_cmd[:comp.u_cmd.size - 1])


def test_compensation_removes_the_chattering_of_a_delayed_smc():
    # 50 ms of delay (five SMC periods) on the paper scenario: uncompensated, the SMC chatters
    # (TV(u) 68 N*m against 15 undelayed) and settles later; compensated it is back near the
    # undelayed run (TV 20, IAE 0.293). Margins are wide; the table is in docs/results.md.
    d = 50
    sc = PAPER_SCENARIO.replace(input_delay_ticks=d)
    params = SMC_PRESETS['tuned'](sc.plant)
    plain = metrics_of(simulate(sc, SmcController(sc.plant, params)))
    comp = metrics_of(simulate(sc, compensated(SmcController(sc.plant, params), sc.plant, d,
                                               sc.plant_dt)))
    assert comp.tv_u < 0.5 * plain.tv_u
    assert comp.iae < plain.iae and comp.settle_alpha_rel < plain.settle_alpha_rel


def test_foreign_torque_replaces_the_own_plan():
    # A wrapper whose commands were not applied (another controller was active) predicts with
    # the applied torque, not with its own unsent plan.
    ctrl = DelayCompensated(LinearFeedback(), LINEAR, 2, 1e-3)
    x = np.array([0.1, 0.0])
    ctrl.compute(0.0, x, 0.0)
    ctrl.compute(0.001, x, 0.0)
    ctrl.compute(0.002, x, 0.0)  # its first command should act from 0.002 on
    ctrl.compute(0.003, x, 7.0)  # but 7 N*m acted over [0.002, 0.003): not in charge
    assert ctrl.foreign == 1
    np.testing.assert_array_equal(ctrl.last_prediction,
                                  predict_state(LINEAR, 0.003, x, [7.0, 7.0], 1e-3))


def test_zero_delay_is_the_controller_itself_and_bad_values_are_rejected():
    c = LinearFeedback()
    assert compensated(c, LINEAR, 0, 1e-3) is c
    assert delay_ticks(0.0, 1e-3) == 0
    assert delay_ticks(0.003, 1e-3) == 3  # a whole number of ticks (to rounding)
    assert delay_ticks(0.0021, 1e-3) == 3  # acts from the next tick after it
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match='delay_ticks'):
            DelayCompensated(c, LINEAR, bad, 1e-3)
    with pytest.raises(ValueError, match='input_delay'):
        delay_ticks(-0.001, 1e-3)
    with pytest.raises(ParameterError, match='input_delay_ticks'):
        Scenario(input_delay_ticks=-1)
