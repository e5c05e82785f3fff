"""Simulation scenarios: plant, initial state, duration, rates, disturbance, noise, reference.

``PAPER_SCENARIO`` is model.md section 7: the ``paper`` coefficient set with physical damping,
x0 = [pi/3, -2], 10 s, the plant integrated at 1 ms (RK4, 10 sub-steps per tick). The helpers
give its ``as_printed`` damping variant and the mu sweep of Figs. 8-10 (the plant's mu changes;
a model-based controller built from ``scenario.plant`` then uses the same mu).
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import fields
from dataclasses import replace
import math

from belt_core.controller import Reference
from belt_core.disturbance import Disturbance
from belt_core.disturbance import MeasurementNoise
from belt_core.params import check_finite
from belt_core.params import check_positive
from belt_core.params import PAPER_PLANT
from belt_core.params import ParameterError
from belt_core.params import PlantParams

PAPER_X0 = (math.pi / 3.0, -2.0)  # rad, rad/s (model.md 7)
PAPER_MUS = (0.5, 2.5, 6.0)  # 1/s, the sweep of paper Figs. 8-10
_MULTIPLE_RTOL = 1e-9  # relative tolerance of 'integer multiple of plant_dt' checks


def ticks_per(interval, dt, field_name, dt_name='plant_dt'):
    """Number of dt in interval, raising ParameterError unless it is a positive integer."""
    ratio = interval / dt
    n = round(ratio)
    if n < 1 or abs(ratio - n) > _MULTIPLE_RTOL * max(1.0, ratio):
        raise ParameterError(field_name, interval,
                             f'a positive integer multiple of {dt_name} = {dt:g} s')
    return int(n)


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment (defaults: the paper scenario, model.md 7)."""

    plant: PlantParams = PAPER_PLANT  # reduced coefficients incl. the damping convention
    x0: tuple = PAPER_X0  # (rad, rad/s), initial [alpha, alpha_dot]; u_{-1} = 0
    duration: float = 10.0  # s, a multiple of plant_dt
    plant_dt: float = 1e-3  # s, plant tick (the command is constant over a tick)
    substeps: int = 10  # RK4 steps per plant tick
    disturbance: Disturbance = field(default_factory=Disturbance)  # load step, drive ripple
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)  # on the measured state
    seed: int = 0  # seed of the noise Generator (numpy.random.default_rng(seed))
    reference: Reference = field(default_factory=Reference)  # setpoint, known load
    feed_forward_load: bool = False  # True: the controller's ref.load_torque follows the
    #                                   scenario's load step (a known load), else ref as given
    input_delay_ticks: int = 0  # plant ticks from a control instant to its torque acting
    #                             (a transport delay in the actuator path; belt_core.delay)
    name: str = 'paper'  # label for reports and result files

    def __post_init__(self):
        if not isinstance(self.plant, PlantParams):
            raise ParameterError('plant', self.plant, 'a PlantParams')
        x0 = self.x0
        if isinstance(x0, (str, bytes)) or not hasattr(x0, '__len__') or len(x0) != 2:
            raise ParameterError('x0', x0, 'two finite numbers [alpha, alpha_dot]')
        check_finite('x0[0]', x0[0])
        check_finite('x0[1]', x0[1])
        object.__setattr__(self, 'x0', (float(x0[0]), float(x0[1])))
        check_positive('plant_dt', self.plant_dt)
        check_positive('duration', self.duration)
        ticks_per(self.duration, self.plant_dt, 'duration')
        if (isinstance(self.substeps, bool) or not isinstance(self.substeps, int)
                or self.substeps < 1):
            raise ParameterError('substeps', self.substeps, 'an integer >= 1')
        if not isinstance(self.disturbance, Disturbance):
            raise ParameterError('disturbance', self.disturbance, 'a Disturbance')
        if not isinstance(self.noise, MeasurementNoise):
            raise ParameterError('noise', self.noise, 'a MeasurementNoise')
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ParameterError('seed', self.seed, 'an integer >= 0')
        if not isinstance(self.reference, Reference):
            raise ParameterError('reference', self.reference, 'a Reference')
        if not isinstance(self.feed_forward_load, bool):
            raise ParameterError('feed_forward_load', self.feed_forward_load, 'a bool')
        d = self.input_delay_ticks
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ParameterError('input_delay_ticks', self.input_delay_ticks, 'an integer >= 0')
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError('name', self.name, 'a non-empty string')

    @property
    def input_delay(self):
        """The input delay, s."""
        return self.input_delay_ticks * self.plant_dt

    @property
    def n_ticks(self):
        """Number of plant ticks in the run."""
        return ticks_per(self.duration, self.plant_dt, 'duration')

    def replace(self, **changes):
        """Return a validated copy with ``changes`` applied."""
        return replace(self, **changes)

    def with_plant(self, **changes):
        """Copy with the plant's coefficients changed (e.g. ``mu=2.5``, ``damping=...``)."""
        return replace(self, plant=self.plant.replace(**changes))

    def as_dict(self):
        """Plain nested dict (for result files and reports)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if hasattr(v, 'as_dict'):
                v = v.as_dict()
            elif f.name in ('disturbance', 'noise', 'reference'):
                v = {g.name: getattr(v, g.name) for g in fields(v)}
            elif f.name == 'x0':
                v = list(v)
            out[f.name] = v
        return out


PAPER_SCENARIO = Scenario()
"""model.md section 7: paper set, physical damping, x0 = [pi/3, -2], 10 s, plant at 1 ms."""


def paper_scenario(damping='physical', mu=None, duration=None):
    """The paper scenario with the given damping convention, optional mu and duration."""
    sc = PAPER_SCENARIO.with_plant(damping=damping)
    name = 'paper' if damping == 'physical' else f'paper_{damping}'
    if mu is not None:
        sc = sc.with_plant(mu=mu)
        name += f'_mu{mu:g}'
    if duration is not None:
        sc = sc.replace(duration=duration)
    return sc.replace(name=name)


def as_printed(scenario=PAPER_SCENARIO):
    """The variant with damping as printed in the paper (d = -1, model.md 3)."""
    return scenario.with_plant(damping='as_printed').replace(name=scenario.name + '_as_printed')


def mu_sweep(scenario=PAPER_SCENARIO, mus=PAPER_MUS):
    """Scenarios of the paper's mu sweep (Figs. 8-10): {mu: Scenario}."""
    return {mu: scenario.with_plant(mu=mu).replace(name=f'{scenario.name}_mu{mu:g}')
            for mu in mus}
