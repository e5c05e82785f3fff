"""The headless closed loop: rates, hold, what the controller sees, reproducibility."""

import math
import types

import numpy as np
import pytest

from belt_core.controller import ControlResult
from belt_core.controller import Reference
from belt_core.disturbance import Disturbance
from belt_core.disturbance import MeasurementNoise
from belt_core.params import ParameterError
from belt_core.plant import PlantSim
from belt_core.scenario import as_printed
from belt_core.scenario import mu_sweep
from belt_core.scenario import PAPER_SCENARIO
from belt_core.scenario import paper_scenario
from belt_core.simulate import simulate
from belt_core.smc import SmcController
from belt_core.smc import SmcParams


class Recorder:
    """A fake controller: records its calls, returns a scripted torque."""

    name = 'recorder'

    def __init__(self, law, ts=None):
        self.law = law
        self.calls = []
        self.resets = []
        if ts is not None:
            self.params = types.SimpleNamespace(ts=ts)

    def reset(self, u_applied=0.0):
        self.resets.append(u_applied)

    def compute(self, t, x, u_prev, ref=Reference()):
        self.calls.append((t, np.array(x, dtype=float), u_prev, ref))
        u = self.law(t, x)
        return ControlResult(u=u, du=u - u_prev, status='ok', source='law')


SHORT = PAPER_SCENARIO.replace(duration=1.0)


def test_open_loop_matches_direct_plant_stepping():
    res = simulate(SHORT)
    plant = PlantSim(SHORT.plant, SHORT.x0, SHORT.plant_dt, SHORT.substeps)
    xs = [plant.x.copy()] + [plant.step(0.0).copy() for _ in range(SHORT.n_ticks)]
    np.testing.assert_array_equal(res.x, np.array(xs))  # same class, same arithmetic
    assert np.all(res.u == 0.0) and res.t_ctrl.size == 0 and res.ctrl_ts is None
    assert res.t[-1] == pytest.approx(1.0) and res.t.size == 1001
    assert res.controller['kind'] == 'open_loop'


def test_command_held_between_ticks_and_controller_sees_what_was_applied():
    ctrl = Recorder(lambda t, x: 3.0 * math.sin(7.0 * t) + 4.0, ts=0.01)  # exceeds u_max = 5
    res = simulate(SHORT, ctrl)
    m = 10  # Ts / plant_dt
    assert ctrl.resets == [0.0]
    assert res.t_ctrl.size == 100
    np.testing.assert_allclose(res.t_ctrl, np.arange(100) * 0.01, atol=1e-12)
    blocks = res.u[:-1].reshape(100, m)
    assert np.all(blocks == blocks[:, :1]), 'u must be constant between control ticks'
    np.testing.assert_array_equal(blocks[:, 0], np.clip(res.u_cmd, -5.0, 5.0))  # actuator clips
    for j, (t, x, u_prev, _) in enumerate(ctrl.calls):
        assert t == pytest.approx(j * 0.01, abs=1e-12)
        np.testing.assert_array_equal(x, res.x[j * m])  # no noise: the true state at t_j
        assert u_prev == (0.0 if j == 0 else res.u[j * m - 1])  # the torque really applied
    assert res.u[-1] == res.u[-2]


def test_nan_command_is_sanitised_by_the_plant():
    res = simulate(SHORT, Recorder(lambda t, x: math.nan, ts=0.01))
    assert np.all(res.u == 0.0) and np.all(np.isfinite(res.x))


def test_ctrl_ts_must_be_a_multiple_of_plant_dt():
    with pytest.raises(ParameterError, match='ctrl_ts'):
        simulate(SHORT, Recorder(lambda t, x: 0.0, ts=0.0015))
    with pytest.raises(ValueError, match='ctrl_ts'):
        simulate(SHORT, Recorder(lambda t, x: 0.0, ts=0.01), ctrl_ts=0.02)  # conflicts
    with pytest.raises(ValueError, match='ctrl_ts'):
        simulate(SHORT, Recorder(lambda t, x: 0.0))  # no params.ts and no ctrl_ts
    res = simulate(SHORT, Recorder(lambda t, x: 1.0), ctrl_ts=0.005)
    assert res.t_ctrl.size == 200 and res.ctrl_ts == 0.005


def test_plant_rate_is_independent_of_controller_rate():
    """Halving plant_dt (same controller Ts) changes the closed loop only by the RK4 error."""
    sc = PAPER_SCENARIO.replace(duration=2.0, substeps=1)
    ctrl = SmcController(sc.plant, SmcParams())
    a = simulate(sc, ctrl)
    b = simulate(sc.replace(plant_dt=5e-4), SmcController(sc.plant, SmcParams()))
    np.testing.assert_allclose(b.x[::2], a.x, atol=1e-9)
    np.testing.assert_allclose(b.u_cmd, a.u_cmd, atol=1e-8)


def test_noise_reproducible_from_seed_and_statistically_right():
    noise = MeasurementNoise(alpha_std=0.01, alpha_dot_std=0.05)
    sc = PAPER_SCENARIO.replace(duration=10.0, noise=noise, seed=42)
    r1 = simulate(sc, SmcController(sc.plant, SmcParams()))
    r2 = simulate(sc, SmcController(sc.plant, SmcParams()))
    r3 = simulate(sc.replace(seed=43), SmcController(sc.plant, SmcParams()))
    np.testing.assert_array_equal(r1.x, r2.x)
    np.testing.assert_array_equal(r1.x_meas, r2.x_meas)
    assert not np.array_equal(r1.x_meas, r3.x_meas)
    err = r1.x_meas - r1.x[::10][:r1.x_meas.shape[0]]
    # 1000 draws: the sample std is within ~2.2 % (1 sigma) of the true std; 10 % is ~4.5 sigma
    np.testing.assert_allclose(err.std(axis=0), [0.01, 0.05], rtol=0.1)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.array([0.01, 0.05]) / math.sqrt(1000))


def test_feed_forward_load_reaches_the_controller():
    dist = Disturbance(load_step_torque=1.5, load_step_time=0.5)
    ctrl = Recorder(lambda t, x: 0.0, ts=0.1)
    simulate(SHORT.replace(disturbance=dist, feed_forward_load=True), ctrl)
    loads = [c[3].load_torque for c in ctrl.calls]
    assert loads == [0.0] * 5 + [1.5] * 5
    ctrl = Recorder(lambda t, x: 0.0, ts=0.1)
    simulate(SHORT.replace(disturbance=dist), ctrl)
    assert all(c[3].load_torque == 0.0 for c in ctrl.calls)


def test_result_records_the_steps_and_the_controller():
    res = simulate(SHORT, SmcController(SHORT.plant, SmcParams()))
    assert res.status.shape == (100,) and set(res.status) == {'ok'}
    assert set(res.source) == {'law'} and np.all(res.iterations == 0)
    assert res.controller['kind'] == 'smc' and res.controller['params']['lambda_'] == 0.5
    assert res.controller['ts'] == 0.01 and res.scenario is SHORT
    np.testing.assert_allclose(res.du[1:], np.diff(res.u_cmd), atol=1e-12)


def test_scenario_helpers():
    assert as_printed().plant.damping == 'as_printed'
    sweep = mu_sweep()
    assert sorted(sweep) == [0.5, 2.5, 6.0]
    assert all(sc.plant.mu == mu and sc.x0 == PAPER_SCENARIO.x0 for mu, sc in sweep.items())
    sc = paper_scenario('as_printed', mu=2.5, duration=3.0)
    assert (sc.plant.damping, sc.plant.mu, sc.duration) == ('as_printed', 2.5, 3.0)
    assert sc.name == 'paper_as_printed_mu2.5'
