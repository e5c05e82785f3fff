"""The compiled MPC step (belt_native's MpcKernel, step_impl='compiled') against the numpy
reference (step_impl='reference'): equal to round-off.

Both build the same condensed QP and hand it to the same DAQP; only the order of the floating
point operations differs (numpy's doubling and BLAS products against C loops and an O(N^2)
recursion for H). The QP data then agree to a few ulps relative to their scale, and DAQP's
exact active-set answer to a few ulps times the conditioning of the QP. The bounds: 1e-10
relative on the QP data; 1e-9 N*m on du; 1e-10 relative + 1e-9 absolute on the plan, its
slack and its cost. Measured: |du| differences up to 6e-14 N*m on the closed loops of every
preset; the largest relative differences (2e-12 on a 615 rad/s slack, 1.1e-12 on a cost) on
random wrist_belt states far outside the soft bounds with the 'trajectory' linearisation about
an unrelated previous plan, where the slack cost rho (s + s^2) amplifies round-off. A wrong
term in H, f, A or the bounds moves du by 1e-3 N*m and more. Statuses and messages must be
identical; iteration counts may differ where the active-set path meets a tie that round-off
breaks either way (seen on random states: 51 against 45 iterations to the same du within
4e-14 N*m); the QP is strictly convex, so its answer may not. The exactness tests against
Clarabel (test_mpc_qp.py, test_mpc_exact.py) run on the default step_impl ('compiled' where
built), so they hold the compiled path to the tight reference as well.
"""

import math

import numpy as np
import pytest

from belt_core import native
from belt_core.controller import Reference
from belt_core.mpc import MPC_PRESETS
from belt_core.mpc import MpcController
from belt_core.params import PAPER_PLANT
from belt_core.params import PlantParams
from belt_core.params import WRIST_BELT
from belt_core.plant import PlantSim

pytestmark = pytest.mark.skipif(native.kernels() is None, reason=native.unavailable())

WRIST = WRIST_BELT.to_plant()
PLANTS = {'paper': PAPER_PLANT, 'recommended': PAPER_PLANT, 'adaptive': PAPER_PLANT,
          'wrist_belt': WRIST}
X0 = {'wrist_belt': (0.02, -2.0)}
DU_TOL = 1e-9  # N*m
ATOL = 1e-9  # rad, rad/s, N*m (plan, slack) and cost units
RTOL = 1e-10


def pair(plant, params):
    return {impl: MpcController(plant, params.replace(step_impl=impl))
            for impl in ('reference', 'compiled')}


def assert_same_result(ref, got, what):
    assert got.status == ref.status and got.source == ref.source, what
    assert got.message == ref.message, what
    assert abs(got.du - ref.du) <= DU_TOL, (what, got.du, ref.du)
    assert abs(got.u - ref.u) <= DU_TOL, what
    assert got.slack == pytest.approx(ref.slack, rel=RTOL, abs=ATOL), what
    if ref.predicted is None:
        assert got.predicted is None, what
    else:
        np.testing.assert_allclose(got.predicted, ref.predicted, rtol=RTOL, atol=ATOL,
                                   err_msg=str(what))
    if math.isfinite(ref.cost):
        assert got.cost == pytest.approx(ref.cost, rel=RTOL, abs=ATOL), what


def test_the_compiled_step_is_selected_by_default_where_built():
    ctrl = MpcController(PAPER_PLANT, MPC_PRESETS['paper'](PAPER_PLANT))
    assert ctrl.params.step_impl == 'compiled'
    assert ctrl.qp.step_impl == 'compiled'
    ref = MpcController(PAPER_PLANT, MPC_PRESETS['paper'](PAPER_PLANT).replace(
        step_impl='reference'))
    assert ref.qp.step_impl == 'reference'


@pytest.mark.parametrize('preset', sorted(PLANTS))
@pytest.mark.parametrize('linearization', ['current', 'trajectory'])
def test_closed_loop_equals_the_reference(preset, linearization):
    """Every preset, both linearisations: the reference run's states replayed on both."""
    plant = PLANTS[preset]
    params = MPC_PRESETS[preset](plant).replace(linearization=linearization)
    ctrls = pair(plant, params)
    sim = PlantSim(plant, X0.get(preset, (math.pi / 3, -2.0)), params.ts)
    for k in range(150):  # the transient: bounds active, then the approach to the target
        x, u = sim.measure(), sim.u
        ref = ctrls['reference'].compute(sim.t, x, u)
        got = ctrls['compiled'].compute(sim.t, x, u)
        assert_same_result(ref, got, (preset, linearization, k))
        sim.step(ref.u)
    if preset == 'adaptive':
        assert ctrls['compiled'].switch_count == ctrls['reference'].switch_count > 0


# Not euler on wrist_belt: forward Euler of its 69.5 Hz mode at Ts = 1 ms is unstable (omega0 Ts
# = 0.44), so that QP predicts growth by 1e4 over the horizon (slack 2.5e4 rad/s, cost 1e13),
# and its conditioning, not the implementation, sets the agreement (1.5e-7 N*m seen).
@pytest.mark.parametrize('preset, discretization', [
    ('paper', 'zoh'), ('paper', 'euler'), ('recommended', 'zoh'), ('recommended', 'euler'),
    ('wrist_belt', 'zoh')])
@pytest.mark.parametrize('linearization', ['current', 'trajectory'])
def test_random_states_and_references(preset, linearization, discretization):
    """Random states, inputs and targets (with loads): a cold step there, then a warm one from
    the state its plan predicts (for 'trajectory': about that plan)."""
    plant = PLANTS[preset]
    params = MPC_PRESETS[preset](plant).replace(linearization=linearization,
                                                discretization=discretization, horizon=12)
    ctrls = pair(plant, params)
    rng = np.random.default_rng(2022)
    scale = (np.array([0.06, 30.0]) if preset == 'wrist_belt' else np.array([2.0, 8.0]))
    for k in range(60):
        x = rng.normal(0.0, 1.0, 2) * scale
        u = rng.uniform(-1.2, 1.2) * plant.u_max  # outside the limit too: clipped
        ref_in = Reference(alpha=rng.normal(0.0, 0.3 * scale[0]),
                           load_torque=rng.normal(0.0, 0.2 * plant.u_max))
        for c in ctrls.values():
            c.reset(u)
        ref = ctrls['reference'].compute(0.0, x, u, ref_in)
        got = ctrls['compiled'].compute(0.0, x, u, ref_in)
        assert_same_result(ref, got, (preset, k, x, u, ref_in))
        x1 = ref.predicted[1, :2] + rng.normal(0.0, 0.01, 2) * scale
        u1 = ref.u
        ref = ctrls['reference'].compute(params.ts, x1, u1, ref_in)
        got = ctrls['compiled'].compute(params.ts, x1, u1, ref_in)
        assert_same_result(ref, got, (preset, k, 'second step'))


@pytest.mark.parametrize('linearization', ['current', 'trajectory'])
def test_the_qp_data_equal_the_reference(linearization):
    """H, f, A and the bounds written by the kernel against numpy's, state by state."""
    plant = WRIST
    params = MPC_PRESETS['wrist_belt'](plant).replace(linearization=linearization)
    ctrls = pair(plant, params)
    sim = PlantSim(plant, (0.02, -2.0), params.ts)
    for _ in range(60):
        x, u = sim.measure(), sim.u
        res = [c.compute(sim.t, x, u) for c in ctrls.values()]
        qr, qc = ctrls['reference'].qp, ctrls['compiled'].qp
        for name in ('_h', '_f', '_a', '_bl', '_bu', '_xf', '_gm'):
            r, c = getattr(qr, name), getattr(qc, name)
            scale = max(float(np.max(np.abs(r))), 1e-300)
            assert float(np.max(np.abs(c - r))) <= 1e-10 * scale, name
        sim.step(res[0].u)


def test_a_stage_that_needs_the_matrix_exponential_runs_the_reference():
    """|s| Ts^2 below the closed form's cancellation limit: the reference step (expm)."""
    plant = PlantParams(omega0_sq=1e-4, k2=0.0, k3=0.0)
    params = MPC_PRESETS['paper'](plant)
    ctrls = pair(plant, params)
    for k, x in enumerate(([1.0, 0.0], [0.5, -1.0], [-0.3, 2.0])):
        res = [c.compute(0.0, np.array(x), 0.0) for c in ctrls.values()]
        assert_same_result(res[0], res[1], k)
    assert ctrls['compiled'].qp._kern.linearise(0.5, 0.0, None) == -1


def test_failed_solves_fall_back_alike():
    """An iteration limit of 1: DAQP fails on both paths; the fallback chain is the same."""
    params = MPC_PRESETS['recommended'](PAPER_PLANT)
    ctrls = pair(PAPER_PLANT, params)
    sim = PlantSim(PAPER_PLANT, (math.pi / 3, -2.0), params.ts)
    statuses = set()
    for k in range(40):
        if k == 5:
            for c in ctrls.values():
                c.qp.limit_iterations(1)
        x, u = sim.measure(), sim.u
        ref = ctrls['reference'].compute(sim.t, x, u)
        got = ctrls['compiled'].compute(sim.t, x, u)
        assert_same_result(ref, got, k)
        statuses.add(ref.status)
        sim.step(ref.u)
    assert {'solved', 'fallback_shifted'} <= statuses


def test_a_missing_build_runs_the_reference(monkeypatch):
    """No kernels: 'compiled' runs the reference step (and says why)."""
    monkeypatch.setitem(native._state, 'kernels', None)
    monkeypatch.setitem(native._state, 'why', 'not built in this test')
    monkeypatch.setitem(native._state, 'told', False)
    ctrl = MpcController(PAPER_PLANT, MPC_PRESETS['paper'](PAPER_PLANT))
    assert ctrl.params.step_impl == 'compiled' and ctrl.qp.step_impl == 'reference'
    assert native._state['told']
    assert ctrl.compute(0.0, np.array([1.0, 0.0]), 0.0).status == 'solved'
    sim = PlantSim(PAPER_PLANT, (0.1, 0.0), 0.01)
    assert sim.step_impl == 'reference'


@pytest.mark.parametrize('horizon', [1, 2, 3])
@pytest.mark.parametrize('terminal', ['weights', 'riccati'])
@pytest.mark.parametrize('linearization', ['current', 'trajectory'])
def test_short_horizons(horizon, terminal, linearization):
    """The edges of the condensing loops: N = 1 (the terminal stage only), 2 and 3."""
    params = MPC_PRESETS['paper'](PAPER_PLANT).replace(horizon=horizon, terminal=terminal,
                                                       linearization=linearization)
    ctrls = pair(PAPER_PLANT, params)
    sim = PlantSim(PAPER_PLANT, (math.pi / 3, -2.0), params.ts)
    for k in range(100):
        x, u = sim.measure(), sim.u
        ref = ctrls['reference'].compute(sim.t, x, u)
        got = ctrls['compiled'].compute(sim.t, x, u)
        assert_same_result(ref, got, (horizon, k))
        sim.step(ref.u)


# ------------------------------------------------------------ DAQP's C functions (attach)

def _daqp_is_the_known_version():
    from importlib.metadata import version
    from belt_core.mpc_qp_daqp import _daqp_version_problem
    from belt_core.mpc_qp_daqp import DAQP_C_VERSION
    return version('daqp') == DAQP_C_VERSION and _daqp_version_problem() == ''


needs_c_daqp = pytest.mark.skipif(not _daqp_is_the_known_version(),
                                  reason='daqp is not the version whose C layout is known')


@needs_c_daqp
@pytest.mark.parametrize('preset', sorted(PLANTS))
@pytest.mark.parametrize('linearization', ['current', 'trajectory'])
def test_daqp_called_in_c_equals_the_model_path(preset, linearization):
    """The compiled step calling DAQP's C functions (attached, the default) against the same
    compiled step calling the Model's Python methods (detached): the same DAQP on the same
    arrays, so the same answers, iteration for iteration, on the closed loop of every preset
    (the attached step also takes DAQP's early exit where the unconstrained optimum is
    feasible: one iteration there on both)."""
    plant = PLANTS[preset]
    params = MPC_PRESETS[preset](plant).replace(linearization=linearization,
                                                step_impl='compiled')
    ctrls = {'c': MpcController(plant, params), 'model': MpcController(plant, params)}
    sim = PlantSim(plant, X0.get(preset, (math.pi / 3, -2.0)), params.ts)

    def entries(c):
        return list(c.schedule_entries.values()) if preset == 'adaptive' else [c]

    for k in range(200):
        x, u = sim.measure(), sim.u
        got = ctrls['c'].compute(sim.t, x, u)
        for e in entries(ctrls['c']):  # set up by its first solve, then attached
            assert e.qp._kern.attached == (e.qp._model is not None), (preset, k)
        for e in entries(ctrls['model']):
            e.qp._kern.detach()
        ref = ctrls['model'].compute(sim.t, x, u)
        assert_same_result(ref, got, (preset, linearization, k))
        assert got.iterations == ref.iterations, (preset, linearization, k)
        sim.step(got.u)
    if preset == 'adaptive':
        assert ctrls['c'].switch_count == ctrls['model'].switch_count > 0


@needs_c_daqp
def test_attach_refuses_what_it_cannot_check():
    """attach() says why, and changes nothing, for an object that is not a set-up daqp.Model
    reading the kernel's arrays; the step then keeps calling the Model's methods."""
    import daqp
    ctrl = MpcController(WRIST, MPC_PRESETS['wrist_belt'](WRIST))
    ctrl.compute(0.0, np.array([0.02, -2.0]), 0.0)
    kern = ctrl.qp._kern
    assert kern.attached
    kern.detach()
    assert not kern.attached
    assert 'daqp.Model' in kern.attach(object(), daqp.__file__)
    assert 'workspace' in kern.attach(daqp.Model(), daqp.__file__)  # never set up
    other = MpcController(WRIST, MPC_PRESETS['wrist_belt'](WRIST))
    other.compute(0.0, np.array([0.02, -2.0]), 0.0)  # set up on its own arrays
    assert 'arrays' in kern.attach(other.qp._model, daqp.__file__)
    assert 'dlopen' in kern.attach(ctrl.qp._model, '/nonexistent/daqp.so')
    assert not kern.attached
    res = ctrl.compute(0.001, np.array([0.01, -1.0]), 0.5)
    assert res.status == 'solved'
    assert kern.attach(ctrl.qp._model, daqp.__file__) == ''
    assert kern.attached


def test_another_daqp_version_keeps_the_model_path(monkeypatch, caplog):
    """A daqp whose C layout is not the known one: not attached (logged once), the compiled
    step on the Model's methods, still equal to the reference."""
    from belt_core import mpc_qp_daqp
    monkeypatch.setattr(mpc_qp_daqp, 'DAQP_C_VERSION', '0.0.0-not-this-one')
    monkeypatch.setattr(mpc_qp_daqp, '_daqp_c', {})
    params = MPC_PRESETS['wrist_belt'](WRIST)
    ctrls = pair(WRIST, params)
    sim = PlantSim(WRIST, (0.02, -2.0), params.ts)
    with caplog.at_level('WARNING', logger='belt_core.mpc_qp_daqp'):
        for k in range(40):
            x, u = sim.measure(), sim.u
            ref = ctrls['reference'].compute(sim.t, x, u)
            got = ctrls['compiled'].compute(sim.t, x, u)
            assert_same_result(ref, got, k)
            sim.step(ref.u)
    assert not ctrls['compiled'].qp._kern.attached
    assert sum('release 0.0.0-not-this-one' in r.getMessage() for r in caplog.records) == 1
