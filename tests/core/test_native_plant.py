"""The compiled plant step (belt_native rk4_hold) against the reference: the same bits.

The C kernel does the arithmetic of ``integrators.integrate_hold`` operation for operation,
built without fused multiply-adds, and calls the same libm functions (sin) as ``math``, so
every result must be identical, not merely close: the tests compare bit patterns (NaN of a
diverging step included), on random states, inputs, hold intervals and disturbances, and on
whole closed loops of ``simulate``.
"""

import math

import numpy as np
import pytest

from belt_core import native
from belt_core.controllers import make_controller
from belt_core.disturbance import Disturbance
from belt_core.integrators import integrate_hold
from belt_core.params import PAPER_PLANT
from belt_core.params import WRIST_BELT
from belt_core.plant import PlantSim
from belt_core.scenario import paper_scenario
from belt_core.simulate import simulate

needs_kernels = pytest.mark.skipif(native.kernels() is None, reason=native.unavailable())
PLANTS = {'paper': PAPER_PLANT, 'wrist_belt': WRIST_BELT.to_plant()}


def same_bits(a, b):
    """True when two float arrays hold identical values (NaN equal to NaN)."""
    a = np.ascontiguousarray(a, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def random_disturbance(rng, kind):
    if kind == 'none':
        return None
    return Disturbance(load_step_torque=rng.normal(), load_step_time=rng.uniform(0.0, 2.0),
                       drive_sine_amplitude=0.0 if kind == 'load' else rng.normal(),
                       drive_sine_frequency=rng.uniform(0.0, 80.0),
                       drive_sine_phase=rng.uniform(-3.0, 3.0))


@needs_kernels
@pytest.mark.parametrize('plant', sorted(PLANTS))
@pytest.mark.parametrize('kind', ['none', 'load', 'load_and_sine'])
def test_rk4_hold_is_bit_identical_to_the_reference(plant, kind):
    p = PLANTS[plant]
    rng = np.random.default_rng(22)
    scale = np.array([0.05, 5.0]) if plant == 'wrist_belt' else np.array([1.0, 5.0])
    for _ in range(3000):
        x = rng.normal(0.0, 1.0, 2) * scale
        u = rng.normal(0.0, 3.0)
        t = rng.uniform(0.0, 2.0)
        dt = 10.0 ** rng.uniform(-4.0, -2.0)
        substeps = int(rng.integers(1, 20))
        dist = random_disturbance(rng, kind)
        ref = integrate_hold(t, x, u, dt, p, substeps, dist, step_impl='reference')
        got = integrate_hold(t, x, u, dt, p, substeps, dist, step_impl='compiled')
        assert same_bits(got, ref), (x, u, t, dt, substeps, dist, got, ref)


@needs_kernels
def test_a_diverging_step_is_nan_on_both_paths():
    p = PLANTS['wrist_belt']  # the cubic spring term overflows: inf - inf in the stages
    x = np.array([1e80, -1e80])
    ref = integrate_hold(0.0, x, 1.0, 0.02, p, 1, step_impl='reference')
    got = integrate_hold(0.0, x, 1.0, 0.02, p, 1, step_impl='compiled')
    assert not np.isfinite(ref).all()
    assert same_bits(got, ref)


@needs_kernels
def test_plant_sim_follows_a_swapped_disturbance():
    """Assigning sim.disturbance (as the plant node does) reaches the compiled step."""
    p = PLANTS['paper']
    sims = {impl: PlantSim(p, [0.3, -1.0], 0.001, step_impl=impl)
            for impl in ('reference', 'compiled')}
    assert sims['compiled'].step_impl == 'compiled'
    for k in range(300):
        if k == 100:
            for s in sims.values():
                s.disturbance = Disturbance(load_step_torque=0.7, load_step_time=0.15,
                                            drive_sine_amplitude=0.2, drive_sine_frequency=9.0)
        if k == 200:
            for s in sims.values():
                s.disturbance = Disturbance()
        xs = [s.step(math.sin(0.01 * k)) for s in sims.values()]
        assert same_bits(xs[0], xs[1]), k
    moved = PlantSim(p, [0.3, -1.0], 0.001, step_impl='compiled')
    for k in range(300):
        moved.step(math.sin(0.01 * k))
    assert not same_bits(moved.x, sims['compiled'].x)  # the swap did change the trajectory


class _Custom(Disturbance):
    """A Disturbance subclass: only the reference can evaluate its accel()."""

    def accel(self, t, p):
        return 3.0 * math.cos(7.0 * t)


def test_an_unknown_disturbance_runs_the_reference():
    p = PLANTS['paper']
    dist = _Custom(load_step_torque=1.0)
    ref = integrate_hold(0.1, [0.2, 0.0], 0.5, 0.01, p, 10, dist, step_impl='reference')
    got = integrate_hold(0.1, [0.2, 0.0], 0.5, 0.01, p, 10, dist, step_impl='compiled')
    assert same_bits(got, ref)
    plain = integrate_hold(0.1, [0.2, 0.0], 0.5, 0.01, p, 10, Disturbance(load_step_torque=1.0),
                           step_impl='reference')
    assert not same_bits(got, plain)


def test_an_unknown_step_impl_is_refused():
    with pytest.raises(ValueError, match='step_impl'):
        integrate_hold(0.0, [0.0, 0.0], 0.0, 0.01, PAPER_PLANT, step_impl='fast')


@needs_kernels
@pytest.mark.parametrize('controller', ['open_loop', 'smc', 'mpc'])
def test_headless_closed_loop_is_bit_identical(controller):
    """simulate() with the compiled plant step reproduces the reference run exactly."""
    sc = paper_scenario(duration=0.5)
    sc = sc.replace(disturbance=Disturbance(load_step_torque=0.5, load_step_time=0.2,
                                            drive_sine_amplitude=0.1,
                                            drive_sine_frequency=5.0))
    runs = {}
    for impl in ('reference', 'compiled'):
        ctrl = None if controller == 'open_loop' else make_controller(controller, 'paper',
                                                                      sc.plant)
        runs[impl] = simulate(sc, ctrl, plant_step_impl=impl)
    assert same_bits(runs['compiled'].x, runs['reference'].x)
    assert same_bits(runs['compiled'].u, runs['reference'].u)


# ------------------------------------------------------------ simulate()'s loop in C

def _loop_cases():
    from belt_core.delay import compensated
    from belt_core.disturbance import MeasurementNoise
    from belt_core.params import PlantParams
    from belt_core.scenario import Scenario
    base = paper_scenario(duration=1.0)
    rough = base.replace(noise=MeasurementNoise(0.002, 0.02), seed=4, input_delay_ticks=3,
                         disturbance=Disturbance(load_step_torque=0.5, load_step_time=0.4,
                                                 drive_sine_amplitude=0.1,
                                                 drive_sine_frequency=5.0))
    wrist = WRIST_BELT.to_plant()
    linear = Scenario(plant=PlantParams(omega0_sq=1e-4, k2=0.0, k3=0.0), duration=0.3)

    def mpc(preset, plant, **kw):
        return lambda: make_controller('mpc', preset, plant, **kw)

    return {
        'open loop': (rough, lambda: None),
        'smc': (rough, lambda: make_controller('smc', 'paper', rough.plant)),
        'mpc paper': (base, mpc('paper', base.plant)),
        'mpc recommended 1 ms': (base, mpc('recommended', base.plant, ts=0.001)),
        'mpc noise, delay, load, sine': (rough, mpc('recommended', rough.plant, ts=0.002)),
        'mpc trajectory': (rough, mpc('recommended', rough.plant, ts=0.002,
                                      linearization='trajectory')),
        'mpc wrist_belt': (base.replace(plant=wrist, x0=(0.02, -2.0), duration=0.3),
                           mpc('wrist_belt', wrist)),
        'mpc adaptive': (rough, mpc('adaptive', rough.plant)),
        'mpc delay-compensated': (rough, lambda: compensated(
            make_controller('mpc', 'recommended', rough.plant, ts=0.002), rough.plant, 3,
            rough.plant_dt)),
        'mpc reference step': (rough, mpc('recommended', rough.plant, ts=0.002,
                                          step_impl='reference')),
        'mpc feed-forward load': (rough.replace(feed_forward_load=True),
                                  mpc('recommended', rough.plant, ts=0.002)),
        'mpc failing solves (max_iter 2)': (base, mpc('recommended', base.plant, ts=0.001,
                                                      max_iter=2)),
        'mpc unusable state': (base.replace(x0=(2e6, 0.0), duration=0.02),
                               mpc('recommended', base.plant, ts=0.001)),
        'mpc matrix exponential': (linear, mpc('paper', linear.plant)),
    }


LOOP_CASES = _loop_cases()
FIELDS = ('t', 'x', 'u', 't_ctrl', 'x_meas', 'u_cmd', 'du', 'status', 'source', 'iterations',
          'slack')


def assert_same_run(got, ref, what):
    for name in FIELDS:
        a, b = getattr(got, name), getattr(ref, name)
        assert a.dtype == b.dtype and a.shape == b.shape, (what, name, a.dtype, b.dtype)
        if a.dtype.kind == 'f':
            assert same_bits(a, b), (what, name)
        else:
            assert np.array_equal(a, b), (what, name)


@needs_kernels
@pytest.mark.parametrize('case', sorted(LOOP_CASES))
def test_the_loop_in_c_is_bit_identical_to_the_python_loop(case):
    """simulate(loop_impl='compiled') against loop_impl='reference' (the same compiled plant
    and controller steps, the loop in Python): every array the same bits, the controller left
    in the same state, also when it runs a second scenario warm."""
    sc, make = LOOP_CASES[case]
    ctrls = {impl: make() for impl in ('reference', 'compiled')}
    runs = {impl: simulate(sc, ctrls[impl], loop_impl=impl) for impl in ctrls}
    assert_same_run(runs['compiled'], runs['reference'], case)
    if ctrls['reference'] is None:
        return
    again = {impl: simulate(sc.replace(x0=(0.3, 1.0)), ctrls[impl], loop_impl=impl)
             for impl in ctrls}
    assert_same_run(again['compiled'], again['reference'], (case, 'second run'))
    pairs = [(ctrls['reference'], ctrls['compiled'])]
    if case == 'mpc adaptive':
        pairs = [(ctrls['reference'].schedule_entries[e], ctrls['compiled'].schedule_entries[e])
                 for e in ('far', 'near')]
    if case == 'mpc delay-compensated':
        pairs = [(ctrls['reference'].inner, ctrls['compiled'].inner)]
    for ref, got in pairs:
        if hasattr(ref, 'native_state'):
            (rp, ra, rw), (gp, ga, gw) = ref.native_state(), got.native_state()
            assert (rp is None) == (gp is None), case
            if rp is not None:
                assert same_bits(gp, rp) and ga == ra
            assert gw == rw
            assert got.last_solution.du0 == ref.last_solution.du0, case
            assert got.last_solution.iterations == ref.last_solution.iterations, case


def test_noise_samples_at_once_are_the_draws_one_by_one():
    from belt_core.disturbance import MeasurementNoise
    noise = MeasurementNoise(0.003, 0.04)
    one = np.random.default_rng(7)
    many = np.random.default_rng(7)
    singles = np.array([noise.sample(one) for _ in range(500)])
    assert same_bits(noise.samples(many, 500), singles)
    assert same_bits(one.normal(), many.normal())  # the generator left in the same state
    assert same_bits(MeasurementNoise().samples(many, 3), np.zeros((3, 2)))


def test_an_unknown_loop_impl_is_refused():
    with pytest.raises(ValueError, match='loop_impl'):
        simulate(paper_scenario(duration=0.01), None, loop_impl='fast')
