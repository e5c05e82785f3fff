"""belt_identify: the model recovered from simulated recordings, and bags that are refused.

Truth: the headless simulator (the same PlantSim the plant node steps) driven by the designed
excitation, published the way the plant node publishes (effort[k] = torque over the tick that
ended at t_k). Bags are serialized with rosbags (an independent writer) into bagio.BagWriter.
"""

import math

from belt_analysis import identify as idf
from belt_core.excitation import ExcitationController
from belt_core.excitation import ExcitationParams
from belt_core.excitation import Schedule
from belt_core.integrators import integrate_hold
from belt_core.params import PAPER_PLANT
from belt_core.params import PlantParams
from belt_core.params import WRIST_BELT
from belt_core.scenario import Scenario
from belt_core.simulate import simulate
from belt_mcap import bagio
import numpy as np
import pytest
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

TS = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
WRIST = WRIST_BELT.to_plant()
WRIST_EXCITE = ExcitationParams(amplitude=4.0, f_min=5.0, f_max=150.0, tones=30,
                                decay_time=0.2, excite_time=0.6, ts=0.001)


def truth_of(p, tau_load=0.0):
    return {'omega0_sq': p.omega0_sq, 'mu': p.mu, 'k2': p.k2, 'k3': p.k3, 'b': p.b,
            'tau_load': tau_load}


# RK4 steps per tick of the paper-set recordings and their fits. The truth is "the fit's
# integrator is the plant's": that holds for any number of steps, and 2 instead of the plant's
# 10 makes each of these fits five times cheaper (the re-simulation is one Python loop over
# samples x steps). The wrist_belt tests and the ROS end-to-end test keep the default 10.
FAST = 2


def run(plant, x0, duration, excite, load=0.0, substeps=10):
    """A simulated recording; ``load`` N*m on the driven pulley from t = 0."""
    from belt_core.disturbance import Disturbance
    sc = Scenario(plant=plant, x0=x0, duration=duration, name='id', substeps=substeps,
                  disturbance=Disturbance(load_step_torque=load))
    return simulate(sc, ExcitationController(plant, excite))


def paper_excite(duration):
    return ExcitationParams(decay_time=0.2 * duration, excite_time=0.6 * duration)


def write_bag(path, t, alpha, alpha_dot, effort, t_base=1_700_000_000.0):
    T = TS.types
    with bagio.BagWriter(path) as w:
        w.add_topic('/belt/joint_state', JS, [bagio.qos_profile('keep_last', 10)])
        for tk, a, v, e in zip(t, alpha, alpha_dot, effort):
            ns = int(round((t_base + tk) * 1e9))
            stamp = T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
            msg = T[JS](header=T['std_msgs/msg/Header'](stamp=stamp, frame_id=''),
                        name=['belt_torsion'], position=np.array([a]),
                        velocity=np.array([v]), effort=np.array([e]))
            w.write('/belt/joint_state', bytes(TS.serialize_cdr(msg, JS)), ns)
    return path


def test_batch_integrator_equals_plant_integrator():
    """The vectorised re-simulation is the plant's RK4 (integrate_hold), to rounding."""
    rng = np.random.default_rng(3)
    e = rng.uniform(-5, 5, 300)
    x = np.array([0.4, -1.0])
    ref = [x]
    for k in range(1, e.size):
        x = integrate_hold(0.0, x, e[k] + 0.1, 1e-3, PAPER_PLANT, 10)
        ref.append(x)
    theta = np.array([[25.0, 1.0, 2.5, 2.5, 1.0, 0.1]])
    y = idf.simulate_batch(theta, np.array([[[0.4, -1.0]]]), e[None, :], 1e-3, 'physical', 10)
    # 300 ticks of 10 RK4 steps in two evaluation orders: rounding only (1e-12 of O(1) values)
    np.testing.assert_allclose(y[0, 0], np.array(ref), rtol=0, atol=1e-12)


@pytest.mark.parametrize('which', ['paper', 'wrist_belt'])
def test_noise_free_recovers_coefficients_to_1e6(which):
    if which == 'paper':
        plant, x0, dur, exc, load, n = PAPER_PLANT, (1.0, 0.0), 3.0, paper_excite(3.0), 0.3, FAST
    else:
        plant, x0, dur, exc, load, n = WRIST, (0.05, 0.0), 1.0, WRIST_EXCITE, 0.05, 10
    data = idf.joint_data_from_sim(run(plant, x0, dur, exc, load, substeps=n))
    fit, _ = idf.identify(data, substeps=n)
    truth = truth_of(plant, tau_load=plant.b_load * load / plant.b)
    err = idf.relative_errors(fit, truth)
    # Noise-free data and the plant's own integrator: the residual vanishes at the truth, so
    # the optimum is the truth up to the solver's xtol/ftol 1e-12 (seen: ~1e-13).
    worst = max(err, key=err.get)
    assert err[worst] < 1e-6, f'{which}: worst {worst} relative error {err[worst]:.3g}'


@pytest.mark.parametrize('which', ['paper', 'wrist_belt'])
def test_noisy_estimates_within_their_intervals(which):
    if which == 'paper':
        plant, x0, dur, exc, noise, n = (PAPER_PLANT, (1.0, 0.0), 4.0, paper_excite(4.0),
                                         (1e-3, 1e-2), FAST)
    else:
        plant, x0, dur, exc, noise, n = WRIST, (0.05, 0.0), 1.0, WRIST_EXCITE, (1e-5, 1e-2), 10
    data = idf.joint_data_from_sim(run(plant, x0, dur, exc, substeps=n), noise,
                                   np.random.default_rng(7))
    fit, _ = idf.identify(data, substeps=n)
    truth = truth_of(plant)
    for name, v in truth.items():
        # 1.5 x the 95 % half-width is 2.9 sigma: six coefficients all inside with
        # probability ~0.98 for an honest interval (seed fixed, so deterministic here)
        assert abs(fit.value(name) - v) <= 1.5 * fit.ci95(name), (
            f'{which} {name}: {fit.value(name):.6g} vs truth {v:.6g}, 95 % +- '
            f'{fit.ci95(name):.3g}')
    # the estimated noise levels are the injected ones (10 % : 1000s of samples, chi-square)
    assert fit.rms[0] == pytest.approx(noise[0], rel=0.1)
    assert fit.rms[1] == pytest.approx(noise[1], rel=0.1)


def test_wrong_damping_convention_is_refused():
    data = idf.joint_data_from_sim(run(PAPER_PLANT, (1.0, 0.0), 3.0, paper_excite(3.0),
                                       substeps=FAST))
    with pytest.raises(idf.IdentificationError, match='other sign.*--damping physical'):
        idf.identify(data, damping='as_printed', substeps=FAST)


def test_as_printed_plant_identified_with_its_convention():
    plant = PAPER_PLANT.replace(damping='as_printed', mu=0.2)
    exc = ExcitationParams(amplitude=1.0, decay_time=0.5, excite_time=2.0)
    data = idf.joint_data_from_sim(run(plant, (0.2, 0.0), 3.0, exc, substeps=FAST))
    fit, _ = idf.identify(data, damping='as_printed', substeps=FAST)
    err = idf.relative_errors(fit, truth_of(plant))
    assert max(err.values()) < 1e-6, err  # noise-free: the truth (see the test above)


def test_excitation_schedule_bounded_and_phased():
    q = ExcitationParams(amplitude=2.0, decay_time=1.0, excite_time=3.0)
    s = Schedule(q)
    t = np.arange(0.0, 5.0, 1e-3)
    u = np.array([s.torque(x) for x in t])
    assert np.all(np.abs(u) <= 2.0)
    assert np.all(u[t < 1.0] == 0.0) and np.all(u[t >= 4.0] == 0.0)
    # the multisine is normalised to its peak on the hold grid: it reaches the amplitude
    assert np.max(np.abs(u)) == pytest.approx(2.0, rel=1e-9)
    ctrl = ExcitationController(PlantParams(u_max=1.5), q)
    for x in ([math.nan, math.inf], 'junk', None):
        res = ctrl.compute(2.0, x, math.nan)
        assert math.isfinite(res.u) and abs(res.u) <= 1.5  # the state never matters
    assert ctrl.compute(math.nan, [0, 0], 0.0).u == 0.0
    with pytest.raises(ValueError, match='f_max'):
        ExcitationParams(f_max=60.0, ts=0.01)  # above Nyquist of the hold


def _bag_of(tmp_path, name, t, a, v, e):
    return str(write_bag(str(tmp_path / f'{name}.mcap'), t, a, v, e))


@pytest.mark.parametrize('case, match', [
    ('rest', 'no excitation: the applied torque is constant .* never moves'),
    ('decay_only', 'no excitation: .*b cannot be told apart'),
    ('saturated', 'saturated: the torque sits at its extreme'),
    ('short', 'too short: 50 joint-state samples'),
])
def test_unidentifiable_bags_refused_in_one_line(tmp_path, capsys, case, match):
    n = 2001
    t = np.arange(n) * 1e-3
    if case == 'rest':
        a, v, e = np.zeros(n), np.zeros(n), np.zeros(n)
    elif case == 'decay_only':
        exc = ExcitationParams(decay_time=2.0, excite_time=0.0)
        res = run(PAPER_PLANT, (1.0, 0.0), 2.0, exc)
        a, v, e = res.x[:, 0], res.x[:, 1], np.zeros(n)
    elif case == 'saturated':
        e = np.where(np.arange(n) % 1000 < 800, 5.0, -5.0 * (np.arange(n) % 7) / 7)
        a, v = np.sin(t), np.cos(t)
    else:
        t, a, v, e = t[:50], np.sin(t[:50]), np.cos(t[:50]), np.sin(t[:50])
    path = _bag_of(tmp_path, case, t, a, v, e)
    assert idf.main([path, '--out', str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    import re
    assert re.search(match, err), err


def test_cli_on_a_bag_writes_yaml_plot_and_table(tmp_path, capsys):
    """The CLI path from a bag: the YAML loads as a PlantParams equal to the fit."""
    import yaml
    res = run(PAPER_PLANT, (1.0, 0.0), 3.0, paper_excite(3.0), load=0.3, substeps=FAST)
    data = idf.joint_data_from_sim(res)
    path = _bag_of(tmp_path, 'run', data.t, data.alpha, data.alpha_dot, data.effort)
    out = tmp_path / 'out'
    assert idf.main([path, '--out', str(out), '--substeps', str(FAST)]) == 0
    text = capsys.readouterr().out
    assert '| omega0_sq | 25 |' in text
    doc = yaml.safe_load((out / 'identified.yaml').read_text())
    par = doc['/**']['ros__parameters']
    assert par['plant_set'] == 'paper' and par['damping'] == 'physical'
    # stamps went through nanoseconds: still exact to the fit tolerance (see above)
    for k in ('omega0_sq', 'mu', 'k2', 'k3', 'b'):
        assert par[k] == pytest.approx(getattr(PAPER_PLANT, k), rel=1e-6), k
    load = doc['belt_plant']['ros__parameters']['load_step_torque']
    assert load == pytest.approx(0.3, rel=1e-6)
    from belt_analysis.plots import png_size
    assert png_size(str(out / 'fit.png'))[0] > 500
