"""Parameter objects: defaults, derived values (model.md 6), every invalid value rejected."""

import math

import pytest

from belt_core.controller import Reference
from belt_core.disturbance import Disturbance
from belt_core.disturbance import MeasurementNoise
from belt_core.params import PAPER_PLANT
from belt_core.params import ParameterError
from belt_core.params import PhysicalParams
from belt_core.params import PlantParams
from belt_core.scenario import Scenario
from belt_core.smc import SmcParams

NAN = math.nan
INF = math.inf

# (class, field, bad value): each must raise ParameterError naming the field
INVALID = [
    (PlantParams, 'omega0_sq', 0.0), (PlantParams, 'omega0_sq', -1.0),
    (PlantParams, 'omega0_sq', NAN), (PlantParams, 'omega0_sq', 'x'),
    (PlantParams, 'omega0_sq', True),
    (PlantParams, 'mu', -0.1), (PlantParams, 'mu', INF),
    (PlantParams, 'k2', NAN), (PlantParams, 'k2', 100.0),  # 100^2 >= 3*k3*w0^2: not monotone
    (PlantParams, 'k3', -1.0), (PlantParams, 'k3', None),
    (PlantParams, 'b', 0.0), (PlantParams, 'b_load', INF),
    (PlantParams, 'u_max', 0.0), (PlantParams, 'u_max', -5.0),
    (PlantParams, 'damping', 'negative'), (PlantParams, 'damping', -1),
    (PhysicalParams, 'r1', 0.0), (PhysicalParams, 'r2', -0.2), (PhysicalParams, 'J1', 0.0),
    (PhysicalParams, 'J2', NAN), (PhysicalParams, 'EA', -1.0),
    (PhysicalParams, 'a', 0.05),  # <= |r2 - r1| = 0.1
    (PhysicalParams, 'a', NAN),
    (PhysicalParams, 'k_quad', INF), (PhysicalParams, 'k_cubic', -1.0),
    (PhysicalParams, 'c', -0.1), (PhysicalParams, 'u_max', 0.0),
    (PhysicalParams, 'damping', 'PHYSICAL'),
    (Disturbance, 'load_step_torque', NAN), (Disturbance, 'load_step_time', -1.0),
    (Disturbance, 'drive_sine_amplitude', INF), (Disturbance, 'drive_sine_frequency', -2.0),
    (Disturbance, 'drive_sine_phase', NAN),
    (MeasurementNoise, 'alpha_std', -1e-3), (MeasurementNoise, 'alpha_dot_std', NAN),
    (SmcParams, 'lambda_', 0.0), (SmcParams, 'lambda_', NAN), (SmcParams, 'eta', -2.0),
    (SmcParams, 'phi', 0.0), (SmcParams, 'phi', 0.005),  # eta*ts/phi = 4 >= 2: unstable layer
    (SmcParams, 'ts', 0.0), (SmcParams, 'ts', INF), (SmcParams, 'du_max', 0.0),
    (SmcParams, 'du_max', NAN),
    (Scenario, 'plant', 'paper'), (Scenario, 'x0', (1.0,)), (Scenario, 'x0', 'ab'),
    (Scenario, 'x0[0]', (NAN, 0.0)), (Scenario, 'x0[1]', (0.0, INF)),
    (Scenario, 'duration', 0.0), (Scenario, 'duration', 1.0005),  # not a multiple of 1 ms
    (Scenario, 'plant_dt', 0.0), (Scenario, 'substeps', 0), (Scenario, 'substeps', 1.5),
    (Scenario, 'disturbance', None), (Scenario, 'noise', 0.1), (Scenario, 'seed', -1),
    (Scenario, 'seed', 1.0), (Scenario, 'reference', 0.0),
    (Scenario, 'feed_forward_load', 'yes'), (Scenario, 'name', ''),
    (Reference, 'alpha', NAN), (Reference, 'load_torque', INF),
]


@pytest.mark.parametrize('cls,field,value', INVALID,
                         ids=[f'{c.__name__}-{f}-{v!r}' for c, f, v in INVALID])
def test_invalid_value_rejected_naming_the_field(cls, field, value):
    attr = field.split('[')[0]
    with pytest.raises(ParameterError) as err:
        cls(**{attr: value})
    assert err.value.field == field
    assert str(err.value).startswith(f'{field}=')
    assert 'must be' in str(err.value)
    assert isinstance(err.value, ValueError)  # node callbacks catch ValueError


def test_paper_defaults_match_model_md_6_1():
    p = PAPER_PLANT
    assert (p.omega0_sq, p.mu, p.k2, p.k3, p.b, p.u_max) == (25.0, 1.0, 2.5, 2.5, 1.0, 5.0)
    assert p.damping == 'physical' and p.d == 1.0
    assert p.replace(damping='as_printed').d == -1.0
    assert p.omega0 == 5.0 and p.zeta == pytest.approx(0.2)
    assert p.k2 ** 2 < 3 * p.k3 * p.omega0_sq  # monotone stiffness


def test_replace_validates():
    with pytest.raises(ParameterError, match='mu'):
        PAPER_PLANT.replace(mu=-1.0)


# The wrist_belt set's derived values as the model specification the project implements
# prints them (its table "Derived values" of the wrist_belt set; docs/model.md section 6
# repeats omega0 = 436.7 rad/s = 69.5 Hz), each to the digits printed: (quantity, printed value,
# relative tolerance of those digits). test_wrist_belt_formulas_independently derives them
# from the formulas instead.
WRIST_DERIVED = [
    ('belt_length', 1.2587, 1e-4), ('K1', 7.945e4, 1e-3), ('S', 1.2, 1e-12),
    ('omega0_sq', 1.907e5, 1e-3), ('omega0', 436.7, 1e-3), ('omega0_hz', 69.5, 1e-3),
    ('zeta', 0.0023, 2e-2), ('k2', 1.907e5, 1e-3), ('k3', 3.813e6, 1e-3), ('b', 100.0, 1e-12),
    ('mu', 1.0, 1e-3),
]


@pytest.mark.parametrize('name,value,rtol', WRIST_DERIVED)
def test_wrist_belt_derived_values(name, value, rtol):
    ph = PhysicalParams()
    p = ph.to_plant()
    got = {
        'belt_length': ph.belt_length, 'K1': ph.K1, 'S': ph.S, 'omega0_sq': p.omega0_sq,
        'omega0': p.omega0, 'omega0_hz': p.omega0 / (2 * math.pi), 'zeta': p.zeta, 'k2': p.k2,
        'k3': p.k3, 'b': p.b, 'mu': p.mu,
    }[name]
    assert got == pytest.approx(value, rel=rtol)


def test_wrist_belt_formulas_independently():
    ph = PhysicalParams()
    r1, r2, j1, j2 = ph.r1, ph.r2, ph.J1, ph.J2
    l_sum = math.sqrt(ph.a ** 2 + (r2 - r1) ** 2) + math.pi * (r1 + r2)  # paper eq. 1 as kept
    k1 = ph.EA / l_sum
    s = (r1 ** 2 * j2 + r2 ** 2 * j1) / (j1 * j2)
    p = ph.to_plant()
    assert p.omega0_sq == pytest.approx(2 * k1 * s, rel=1e-12)
    assert p.k2 == pytest.approx(2 * k1 * ph.k_quad * r1 * s, rel=1e-12)  # model.md 9.8
    assert p.k3 == pytest.approx(2 * k1 * ph.k_cubic * r1 ** 2 * s, rel=1e-12)
    assert p.mu == pytest.approx(ph.c * s, rel=1e-12)
    assert p.b_load == pytest.approx(r2 / (r1 * j2), rel=1e-12)
    # static holding capacity of model.md 6.2: b u_max / omega0^2 ~ 2.6 mrad
    assert p.b * p.u_max / p.omega0_sq == pytest.approx(2.6e-3, rel=2e-2)


def test_smc_params_defaults_are_model_md_5():
    q = SmcParams()
    assert (q.lambda_, q.eta, q.phi, q.ts, q.du_max) == (0.5, 2.0, 0.1, 0.01, None)
    assert q.layer_rate == pytest.approx(20.0)
    assert q.layer_rate * q.ts < 2.0


def test_scenario_defaults_are_the_paper_scenario():
    sc = Scenario()
    assert sc.x0 == (math.pi / 3, -2.0)
    assert sc.duration == 10.0 and sc.plant_dt == 1e-3 and sc.n_ticks == 10000
    assert sc.plant == PAPER_PLANT
    assert sc.disturbance.is_zero and sc.noise.is_zero
