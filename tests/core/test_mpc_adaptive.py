"""MpcParams(schedule='adaptive'): validation, hysteresis, switch point, bumpless, closed loop."""

import math

import numpy as np
import pytest

from belt_core.controller import Reference
from belt_core.controllers import make_controller
from belt_core.mpc import admissible_radius
from belt_core.mpc import augmented_model
from belt_core.mpc import lqr_delta_u
from belt_core.mpc import MPC_PRESETS
from belt_core.mpc import MpcController
from belt_core.mpc import MpcParams
from belt_core.mpc import operating_radius
from belt_core.mpc import radius_scale
from belt_core.mpc_qp_osqp import _stage_map
from belt_core.params import PAPER_PLANT
from belt_core.params import ParameterError
from belt_core.plant import PlantSim

X0 = (math.pi / 3, -2.0)  # the paper scenario (model.md 7)


def adaptive(plant=PAPER_PLANT, **changes):
    return MpcController(plant, MPC_PRESETS['adaptive'](plant).replace(**changes))


def closed_loop(ctrl, plant, x0, duration, ref=Reference()):
    """Run ctrl on PlantSim; arrays of states, u, results, entries and rho per step."""
    sim = PlantSim(plant, x0, ctrl.params.ts, substeps=10)
    xs, us, results, entries, rhos = [], [], [], [], []
    ctrl.reset(sim.u)
    for _ in range(int(round(duration / ctrl.params.ts))):
        x = sim.measure()
        rhos.append(operating_radius(plant, x, sim.u, ref.alpha))
        res = ctrl.compute(sim.t, x, sim.u, ref)
        xs.append(x)
        us.append(res.u)
        results.append(res)
        entries.append(ctrl.schedule_entry)
        sim.step(res.u)
    return np.array(xs), np.array(us), results, entries, np.array(rhos)


@pytest.mark.parametrize('field,value', [
    ('schedule', 'gain'), ('schedule', 1), ('near_horizon', 0), ('near_horizon', 2.5),
    ('near_horizon', True), ('near_r_du_scale', 0.0), ('near_r_du_scale', math.inf),
    ('switch_enter', 0.0), ('switch_enter', -0.1), ('switch_enter', 11.0),
    ('switch_exit', 0.0), ('switch_exit', math.nan),
])
def test_bad_schedule_params_name_the_field(field, value):
    with pytest.raises(ParameterError) as err:
        MpcParams(**{field: value})
    assert err.value.field == field
    assert field in str(err.value)


def test_schedule_cross_checks_only_when_adaptive():
    # A fixed-schedule MPC keeps accepting every horizon, whatever the (unused) near fields.
    assert MpcParams(horizon=3).near_horizon == 5
    MpcParams(switch_enter=0.9, switch_exit=0.5)
    with pytest.raises(ParameterError) as err:
        MpcParams(schedule='adaptive', horizon=3, near_horizon=5)
    assert err.value.field == 'near_horizon' and 'horizon = 3' in str(err.value)
    with pytest.raises(ParameterError) as err:
        MpcParams(schedule='adaptive', switch_enter=0.5, switch_exit=0.5)
    assert err.value.field == 'switch_exit' and 'hysteresis' in str(err.value)


def test_adaptive_preset_and_factory():
    p = MPC_PRESETS['adaptive'](PAPER_PLANT)
    rec = MPC_PRESETS['recommended'](PAPER_PLANT)
    assert p == rec.replace(schedule='adaptive', near_horizon=5)
    ctrl = make_controller('mpc', 'adaptive', PAPER_PLANT)
    entries = ctrl.schedule_entries
    assert set(entries) == {'far', 'near'}
    assert entries['far'].params == rec  # the far entry is exactly the recommended MPC
    assert entries['near'].params == rec.replace(horizon=5)
    assert ctrl.schedule_entry == 'far' and ctrl.switch_count == 0
    fixed = make_controller('mpc', 'recommended', PAPER_PLANT)
    assert fixed.schedule_entry is None and fixed.switch_radii() is None
    assert fixed.schedule_entries == {} and fixed.switch_count == 0


def test_stage_map_truncates_and_pads():
    z3 = np.arange(18.0)  # N = 3: xi 0..8, du 9..11, s 12..17
    assert _stage_map(3, 2).tolist() == [0, 1, 2, 3, 4, 5, 9, 10, 12, 13, 14, 15]
    z5 = z3[_stage_map(3, 5)]
    assert z5[:15].tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 8, 6, 7, 8, 6, 7, 8]
    assert z5[15:20].tolist() == [9, 10, 11, 11, 11]
    assert z5[20:].tolist() == [12, 13, 14, 15, 16, 17, 16, 17, 16, 17]


def test_admissible_radius_is_exact_for_the_linear_lqr():
    """From the rho_adm sphere the unconstrained LQR (linearised) reaches u_max but no further."""
    p = MPC_PRESETS['adaptive'](PAPER_PLANT).replace(schedule='fixed', horizon=5)
    adm = admissible_radius(PAPER_PLANT, p)
    assert 0.01 < adm < 0.2
    _, k = lqr_delta_u(PAPER_PLANT, p)
    abar, bbar, _ = augmented_model(PAPER_PLANT, p.ts, np.zeros(2))
    acl = abar - np.outer(bbar, k[0])
    rng = np.random.default_rng(1)
    z = rng.normal(size=(4000, 3))
    xi = (z / np.linalg.norm(z, axis=1, keepdims=True)) * adm / radius_scale(PAPER_PLANT)
    peak = 0.0
    for _ in range(600):
        xi = xi @ acl.T
        peak = max(peak, float(np.max(np.abs(xi[:, 2]))))
    assert peak <= PAPER_PLANT.u_max * (1.0 + 1e-9)
    assert peak > 0.9 * PAPER_PLANT.u_max  # the bound is tight (the torque limit binds)
    # Holding a reference needs torque: less margin, a smaller radius; none when unholdable.
    assert admissible_radius(PAPER_PLANT, p, alpha_ref=0.1) < adm
    assert admissible_radius(PAPER_PLANT, p, alpha_ref=0.5) == 0.0


def test_hysteresis_no_chatter_when_hovering_at_the_boundary():
    ctrl = adaptive()
    r_in, r_out, _ = ctrl.switch_radii()
    assert 0.0 < r_in < r_out
    ctrl.reset(0.0)
    entries = []
    # Hover around the enter threshold (+-1 %), then inside the hysteresis band, u_prev = 0.
    for k in range(200):
        a = r_in * (1.01 if k % 2 == 0 else 0.99)
        ctrl.compute(0.01 * k, np.array([a, 0.0]), 0.0)
        entries.append(ctrl.schedule_entry)
    assert ctrl.switch_count == 1
    assert entries[0] == 'far' and entries[1:] == ['near'] * 199
    for k in range(200):
        a = r_in + (r_out - r_in) * (0.05 if k % 2 == 0 else 0.95)
        ctrl.compute(2.0 + 0.01 * k, np.array([a, 0.0]), 0.0)
    assert ctrl.switch_count == 1 and ctrl.schedule_entry == 'near'
    # Hover around the exit threshold: one switch back, then the same again.
    for k in range(200):
        a = r_out * (1.01 if k % 2 == 0 else 0.99)
        ctrl.compute(4.0 + 0.01 * k, np.array([a, 0.0]), 0.0)
    assert ctrl.switch_count == 2 and ctrl.schedule_entry == 'far'
    ctrl.reset(0.0)
    assert ctrl.switch_count == 0 and ctrl.schedule_entry == 'far'


def test_switch_happens_where_designed_and_is_bumpless():
    """Paper scenario: one switch, at the first sample with rho < rho_enter, no bump in u."""
    ctrl = adaptive()
    r_in, _, _ = ctrl.switch_radii()
    _, us, results, entries, rhos = closed_loop(ctrl, PAPER_PLANT, X0, 4.0)
    assert ctrl.switch_count == 1
    k = entries.index('near')
    assert entries[k:] == ['near'] * (len(entries) - k)
    assert rhos[k] < r_in <= rhos[:k].min()
    assert 'far -> near (N=5)' in results[k].message
    # (the message may start with OSQP's notes, e.g. a slack at round-off level)
    assert results[k + 1].message.endswith('schedule: near (N=5)')
    assert results[k - 1].message.endswith('schedule: far (N=20)')
    assert results[k].predicted.shape == (6, 3) and results[k - 1].predicted.shape == (21, 3)
    du = np.array([r.du for r in results])
    du_max = ctrl.params.du_max
    assert abs(du[k]) <= du_max
    neighbours = np.abs(np.r_[du[k - 5:k], du[k + 1:k + 6]])
    assert abs(du[k]) <= 2.0 * neighbours.max() + 1e-6
    # Near the target the Riccati terminal makes the horizon irrelevant: the same u as the far
    # (recommended) MPC alone, before and after the switch.
    ref_ctrl = MpcController(PAPER_PLANT, MPC_PRESETS['recommended'](PAPER_PLANT))
    _, us_ref, _, _, _ = closed_loop(ref_ctrl, PAPER_PLANT, X0, 4.0)
    assert np.array_equal(us[:k], us_ref[:k])
    assert np.max(np.abs(us[k:] - us_ref[k:])) < 1e-3


def test_forced_early_switch_stays_within_du_max_and_keeps_warm_start():
    """A switch in the saturated transient (switch_enter large) is still bumpless.

    On OSQP, whose primal warm start is mapped between the horizons (DAQP's working set is
    not: its first solve after a switch starts cold, a handful of iterations).
    """
    ctrl = adaptive(switch_enter=8.0, switch_exit=9.0, solver='osqp')
    _, us, results, entries, _ = closed_loop(ctrl, PAPER_PLANT, X0, 3.0)
    k = entries.index('near')
    assert k > 0 and abs(results[k - 1].u) > 0.99 * PAPER_PLANT.u_max  # at the limit
    du = np.array([r.du for r in results])
    assert np.all(np.abs(du) <= ctrl.params.du_max + 1e-12)
    assert abs(du[k]) <= 2.0 * np.abs(np.r_[du[k - 5:k], du[k + 1:k + 6]]).max() + 1e-6
    assert all(r.source == 'qp' for r in results)
    # The warm start was carried over: the first near solve is no harder than its neighbours.
    its = np.array([r.iterations for r in results])
    assert its[k] <= max(its[k - 5:k].max(), its[k + 1:k + 6].max())


@pytest.mark.parametrize('damping,mu', [('physical', 0.5), ('physical', 1.0),
                                        ('physical', 6.0), ('as_printed', 0.5)])
def test_closed_loop_stabilises_paper_scenario(damping, mu):
    plant = PAPER_PLANT.replace(damping=damping, mu=mu)
    ctrl = adaptive(plant)
    xs, us, results, entries, _ = closed_loop(ctrl, plant, X0, 8.0)
    assert np.all(np.abs(us) <= plant.u_max)
    assert all(r.source == 'qp' for r in results)
    assert abs(xs[-1, 0]) < 1e-3 and abs(xs[-1, 1]) < 1e-3
    assert entries[-1] == 'near' and ctrl.switch_count == 1


def test_as_printed_needs_the_far_entry():
    """Unstable plant (d = -1, mu = 0.5): the near entry alone (N = 5) does not recover."""
    plant = PAPER_PLANT.replace(damping='as_printed', mu=0.5)
    near = MpcController(plant, MPC_PRESETS['recommended'](plant).replace(horizon=5))
    xs, _, _, _, _ = closed_loop(near, plant, X0, 8.0)
    assert abs(xs[-1, 0]) > 0.05


def test_fixed_schedule_fields_change_nothing():
    """schedule='fixed' ignores the schedule fields: bit-identical runs."""
    base = MPC_PRESETS['recommended'](PAPER_PLANT)
    other = base.replace(near_horizon=2, near_r_du_scale=7.0, switch_enter=0.1,
                         switch_exit=0.2)
    runs = [closed_loop(MpcController(PAPER_PLANT, p), PAPER_PLANT, X0, 2.0)
            for p in (base, other, base.replace(schedule='fixed'))]
    for xs, us, results, _, _ in runs[1:]:
        assert np.array_equal(xs, runs[0][0]) and np.array_equal(us, runs[0][1])
        assert [r.iterations for r in results] == [r.iterations for r in runs[0][2]]
        assert not any('schedule' in r.message for r in results)


def test_adaptive_that_never_switches_is_the_far_mpc_bit_for_bit():
    for preset in ('paper', 'recommended'):
        base = MPC_PRESETS[preset](PAPER_PLANT)
        never = base.replace(schedule='adaptive', near_horizon=3, switch_enter=1e-9,
                             switch_exit=2e-9)
        xs_a, us_a, res_a, ent_a, _ = closed_loop(MpcController(PAPER_PLANT, never),
                                                  PAPER_PLANT, X0, 2.0)
        xs_f, us_f, res_f, _, _ = closed_loop(MpcController(PAPER_PLANT, base),
                                              PAPER_PLANT, X0, 2.0)
        assert set(ent_a) == {'far'}
        assert np.array_equal(xs_a, xs_f) and np.array_equal(us_a, us_f)
        assert [r.cost for r in res_a] == [r.cost for r in res_f]


def test_invalid_state_does_not_switch():
    ctrl = adaptive()
    ctrl.reset(0.0)
    res = ctrl.compute(0.0, np.array([math.nan, 0.0]), 0.0)
    assert res.status == 'invalid_state' and res.u == 0.0
    assert ctrl.schedule_entry == 'far' and ctrl.switch_count == 0
    res = ctrl.compute(0.01, np.array([1e-4, 0.0]), math.inf)
    assert res.status == 'invalid_state' and ctrl.switch_count == 0
    res = ctrl.compute(0.02, np.array([1e-4, 0.0]), 0.0)
    assert res.status == 'solved' and ctrl.schedule_entry == 'near'
    assert ctrl.safe_gain.shape == (1, 3)


def test_reference_change_rescales_the_radii():
    ctrl = adaptive()
    r0 = ctrl.switch_radii()
    r1 = ctrl.switch_radii(Reference(alpha=0.05))
    assert r1[2] < r0[2]
    ctrl.reset(0.0)
    u_ref = PAPER_PLANT.omega0_sq * 0.05  # approx. torque holding the twist (b = 1)
    res = ctrl.compute(0.0, np.array([0.05, 0.0]), u_ref, Reference(alpha=0.05))
    assert ctrl.schedule_entry == 'near' and res.source == 'qp'
