"""The sliding-mode controller: its law, its guarantees, and reaching the boundary layer."""

import math

import numpy as np
import pytest

from belt_core import model
from belt_core.controller import Reference
from belt_core.controller import SAFE_TORQUE
from belt_core.controller import STATUS_INVALID_STATE
from belt_core.controllers import make_controller
from belt_analysis.metrics import metrics_of
from belt_analysis.metrics import settling_time
from belt_core.params import PAPER_PLANT
from belt_core.scenario import mu_sweep
from belt_core.scenario import PAPER_SCENARIO
from belt_core.simulate import simulate
from belt_core.smc import reaching_time_bound
from belt_core.smc import SMC_PRESETS
from belt_core.smc import SmcController
from belt_core.smc import SmcParams

BIG = PAPER_PLANT.replace(u_max=1e6)  # never saturates: the law itself


def _s_dot(ctrl, x, u, ref):
    """ds/dt of the continuous model at (x, u), with the reference's load acting."""
    p = ctrl.plant
    w = model.disturbance_accel(p, load_torque=ref.load_torque)
    f = model.belt_dynamics(0.0, x, u, p, w)
    return f[model.ALPHA_DOT] + ctrl.params.lambda_ * f[model.ALPHA]


@pytest.mark.parametrize('damping', ['physical', 'as_printed'])
def test_equivalent_control_makes_s_stationary_and_switching_gives_reaching_law(damping):
    p = BIG.replace(damping=damping)
    ctrl = SmcController(p, SmcParams(lambda_=1.7, eta=3.0, phi=0.2))
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = rng.uniform(-2.0, 2.0, 2)
        ref = Reference(alpha=rng.uniform(-0.5, 0.5), load_torque=rng.uniform(-2.0, 2.0))
        u_eq = ctrl.equivalent_control(x, ref)
        assert _s_dot(ctrl, x, u_eq, ref) == pytest.approx(0.0, abs=1e-12 * (1 + abs(u_eq)))
        res = ctrl.compute(0.0, x, 0.0, ref)
        s = ctrl.surface(x, ref)
        expected = -3.0 * max(-1.0, min(1.0, s / 0.2))
        assert _s_dot(ctrl, x, res.u, ref) == pytest.approx(expected, abs=1e-10)
        assert res.status == 'ok' and res.source == 'law'


def test_output_always_finite_and_saturated():
    ctrl = SmcController(PAPER_PLANT, SMC_PRESETS['tuned'](PAPER_PLANT))
    rng = np.random.default_rng(9)
    for _ in range(200):
        x = rng.normal(0.0, 1.0, 2) * 10 ** rng.uniform(-3, 5.9)
        res = ctrl.compute(0.0, x, rng.uniform(-5, 5))
        assert math.isfinite(res.u) and abs(res.u) <= PAPER_PLANT.u_max


@pytest.mark.parametrize('x', [[math.nan, 0.0], [0.0, math.inf], [1.0], [1e9, 0.0], 'ab'])
def test_unusable_state_gives_safe_torque(x):
    ctrl = SmcController(PAPER_PLANT)
    res = ctrl.compute(0.0, x, 2.0)
    assert res.u == SAFE_TORQUE and res.status == STATUS_INVALID_STATE
    assert res.du == SAFE_TORQUE - 2.0 and res.message


def test_rate_limit_and_bumpless_du():
    ctrl = SmcController(PAPER_PLANT, SmcParams(du_max=0.25))
    ctrl.reset(1.0)
    res = ctrl.compute(0.0, [math.pi / 3, -2.0], 1.0)  # unlimited law wants +5
    assert res.u == pytest.approx(1.25) and res.du == pytest.approx(0.25)
    res = ctrl.compute(0.0, [0.0, 0.0], math.nan)  # unknown applied torque: limit from safe 0
    assert abs(res.u) <= 0.25 + 1e-15


def test_presets():
    assert SMC_PRESETS['paper'](PAPER_PLANT) == SmcParams(lambda_=0.5, eta=2.0, phi=0.1, ts=0.01)
    tuned = SMC_PRESETS['tuned'](PAPER_PLANT)
    assert tuned.ts == 0.01 and tuned.eta * tuned.ts / tuned.phi < 1.0  # no sign flips in layer
    ctrl = make_controller('smc', 'tuned', PAPER_PLANT)
    assert ctrl.name == 'smc' and ctrl.preset == 'tuned' and ctrl.params == tuned


def _surface(result, params):
    return result.x_meas[:, 1] + params.lambda_ * result.x_meas[:, 0]


@pytest.mark.parametrize('x0', [(0.05, 0.5), (-0.02, -0.4), (0.1, -0.9)])
def test_reaching_time_matches_the_reaching_law_when_unsaturated(x0):
    """|s| falls at the rate eta outside the layer: t_reach = (|s0| - phi)/eta (+- one sample)."""
    params = SMC_PRESETS['paper'](PAPER_PLANT)
    sc = PAPER_SCENARIO.replace(x0=x0, duration=2.0)
    res = simulate(sc, SmcController(sc.plant, params))
    assert np.max(np.abs(res.u)) < sc.plant.u_max  # the law is never clipped here
    s = _surface(res, params)
    bound = reaching_time_bound(s[0], params)
    assert bound > 0.05
    t_in = res.t_ctrl[np.argmax(np.abs(s) <= params.phi)]
    # sampled law: the command is held over Ts, so the crossing is seen at the next instant
    assert abs(t_in - bound) <= params.ts + 1e-12, f't_in {t_in}, bound {bound}'
    t_stay = settling_time(res.t_ctrl, s, params.phi)
    assert t_stay == pytest.approx(t_in)  # once inside, it stays (eta*ts/phi = 0.2 < 1)
    # inside, s decays like exp(-(eta/phi) t): a factor e^-3 after 3 phi/eta (+ one sample)
    k = np.searchsorted(res.t_ctrl, t_in + 3 * params.phi / params.eta + params.ts)
    assert abs(s[k]) <= params.phi * math.exp(-3.0) * 1.05


@pytest.mark.parametrize('preset', ['paper', 'tuned'])
@pytest.mark.parametrize('mu', [None, 0.5, 2.5, 6.0])
def test_smc_stabilises_paper_scenario_and_reaches_layer_in_bounded_time(preset, mu):
    """From the last saturated step on the reaching law holds, so with s_j the surface at the
    first unsaturated step t_j the layer is entered for good by t_j + (|s_j| - phi)/eta + Ts."""
    sc = PAPER_SCENARIO if mu is None else mu_sweep()[mu]
    params = SMC_PRESETS[preset](sc.plant)
    res = simulate(sc, SmcController(sc.plant, params))
    s = _surface(res, params)
    saturated = np.abs(res.u_cmd) >= sc.plant.u_max
    j = int(np.flatnonzero(saturated)[-1]) + 1 if saturated.any() else 0
    assert res.t_ctrl[j] < 3.0  # the torque limit is left behind early
    bound = res.t_ctrl[j] + reaching_time_bound(s[j], params) + params.ts
    t_stay = settling_time(res.t_ctrl, s, params.phi)
    assert t_stay is not None and t_stay <= bound + 1e-12, f't_stay {t_stay}, bound {bound}'
    m = metrics_of(res)
    assert m.settle_alpha_rel is not None and m.settle_alpha_rel < 8.0
    assert m.final_abs_alpha < 0.02 * abs(sc.x0[0])
    assert m.n_alpha_violations == 0 and m.n_alpha_dot_violations == 0


def test_sliding_phase_decays_at_lambda():
    """On the surface e' = -lambda e: late in the run log|alpha| falls with slope -lambda."""
    params = SMC_PRESETS['paper'](PAPER_PLANT)
    res = simulate(PAPER_SCENARIO, SmcController(PAPER_PLANT, params))
    sel = (res.t >= 4.0) & (res.t <= 9.0)
    slope = np.polyfit(res.t[sel], np.log(np.abs(res.x[sel, 0])), 1)[0]
    # inside the layer s ~ exp(-20 t) is negligible by t = 4 s: the residual is < 1 %
    assert -slope == pytest.approx(params.lambda_, rel=0.01)


def test_tracks_a_setpoint_and_feeds_a_known_load_forward():
    from belt_core.disturbance import Disturbance
    # holding 0.1 rad takes g(0.1)/b = 2.53 N*m (< u_max; 0.2 rad would need 5.12 > 5)
    sc = PAPER_SCENARIO.replace(x0=(0.0, 0.0), duration=5.0, reference=Reference(alpha=0.1))
    res = simulate(sc, make_controller('smc', 'tuned', sc.plant))
    assert res.x[-1, 0] == pytest.approx(0.1, abs=1e-6)
    assert res.u[-1] == pytest.approx(model.stiffness(0.1, sc.plant) / sc.plant.b, rel=1e-5)
    load = Disturbance(load_step_torque=2.0, load_step_time=1.0)
    for ff, tol in ((True, 1e-6), (False, None)):
        scl = PAPER_SCENARIO.replace(x0=(0.0, 0.0), duration=5.0, disturbance=load,
                                     feed_forward_load=ff)
        res = simulate(scl, make_controller('smc', 'tuned', scl.plant))
        if tol is not None:
            assert abs(res.x[-1, 0]) < tol  # the known load is cancelled exactly
        else:
            assert abs(res.x[-1, 0]) > 1e-3  # boundary layer: an unknown load leaves an offset
