"""Designed excitation for identifying the model (docs/identify.md): a torque schedule u(t).

The schedule has three phases on the time axis of the run (t = 0 at its first sample):

    [0, decay_time)                          u = 0: free decay from the plant's initial state
    [decay_time, decay_time + excite_time)   multisine or linear chirp, |u| <= amplitude
    afterwards                               u = 0: free decay from wherever the input left it

``ExcitationController`` wraps the schedule in the project's one controller interface
(``reset`` / ``compute(t, x, u_prev, ref) -> ControlResult``), so the headless simulator, the
excitation node and belt_control's loop drive it like any controller (it is the registry's kind
``excite``, belt_core.kinds, built like the others by ``belt_core.controllers``). The torque
depends on time only: a hostile or non-finite state cannot change it, and
``|u| <= min(amplitude, u_max)`` always holds.
"""

from dataclasses import dataclass
from dataclasses import fields
from dataclasses import replace
import math
import time

import numpy as np

from belt_core.controller import ControlResult
from belt_core.controller import Reference
from belt_core.controller import saturate
from belt_core.controller import SOURCE_LAW
from belt_core.controller import STATUS_OK
from belt_core.params import check_choice
from belt_core.params import check_nonnegative
from belt_core.params import check_positive
from belt_core.params import ParameterError

SIGNALS = ('multisine', 'chirp')
MAX_TONES = 1000


@dataclass(frozen=True)
class ExcitationParams:
    """The excitation schedule (defaults suit the ``paper`` set: mode at 0.8 Hz)."""

    signal: str = 'multisine'  # 'multisine' (Schroeder phases) or 'chirp' (linear sweep)
    amplitude: float = 4.0  # N*m, peak |u| of the excitation phase (<= the plant's u_max)
    f_min: float = 0.1  # Hz, lowest tone / chirp start
    f_max: float = 3.0  # Hz, highest tone / chirp end
    tones: int = 20  # multisine: tones spread evenly over [f_min, f_max]
    decay_time: float = 2.0  # s, zero input at the start (free decay from the initial state)
    excite_time: float = 6.0  # s, length of the excitation phase
    ts: float = 0.01  # s, the command is held over each ts (the controller period)

    def __post_init__(self):
        check_choice('signal', self.signal, SIGNALS)
        check_positive('amplitude', self.amplitude)
        check_positive('f_min', self.f_min)
        check_positive('f_max', self.f_max)
        if not self.f_max > self.f_min:
            raise ParameterError('f_max', self.f_max, f'> f_min = {self.f_min:g} Hz')
        if (isinstance(self.tones, bool) or not isinstance(self.tones, int)
                or not 1 <= self.tones <= MAX_TONES):
            raise ParameterError('tones', self.tones, f'an integer in [1, {MAX_TONES}]')
        check_nonnegative('decay_time', self.decay_time)
        check_nonnegative('excite_time', self.excite_time)
        check_positive('ts', self.ts)
        if self.f_max > 0.5 / self.ts:
            raise ParameterError('f_max', self.f_max,
                                 f'<= the Nyquist frequency 1/(2 ts) = {0.5 / self.ts:g} Hz')

    def replace(self, **changes):
        """Return a validated copy with ``changes`` applied."""
        return replace(self, **changes)

    def as_dict(self):
        """Field values as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


# The registry's presets table (belt_core.kinds): the schedule's defaults. belt_excitation's
# parameters give every field, so a node's schedule is the preset with its values replaced.
EXCITATION_PRESETS = {'default': lambda plant: ExcitationParams()}


class Schedule:
    """u(t) of an ``ExcitationParams``; ``torque(t)`` is finite and within +-amplitude."""

    def __init__(self, params):
        self.params = params
        q = params
        if q.signal == 'multisine':
            n = q.tones
            self.freqs = (np.linspace(q.f_min, q.f_max, n) if n > 1
                          else np.array([q.f_min]))
            k = np.arange(1, n + 1)
            self.phases = -math.pi * k * (k - 1) / n  # Schroeder: low crest factor
            # Normalise the peak over the excitation phase, sampled at the hold instants.
            grid = np.arange(0.0, max(q.excite_time, q.ts), q.ts)
            peak = float(np.max(np.abs(self._raw(grid)))) if grid.size else 1.0
            self.gain = q.amplitude / peak if peak > 0.0 else 0.0
        else:
            self.freqs = np.array([q.f_min, q.f_max])
            self.phases = np.zeros(2)
            self.gain = q.amplitude

    def _raw(self, tau):
        tau = np.asarray(tau, dtype=float)
        return np.sum(np.cos(2.0 * math.pi * self.freqs[:, None] * tau[None, :]
                             + self.phases[:, None]), axis=0)

    def torque(self, t):
        """The scheduled torque at time t (s since the start of the run), N*m."""
        q = self.params
        if not math.isfinite(t):
            return 0.0
        tau = t - q.decay_time
        if tau < 0.0 or tau >= q.excite_time:
            return 0.0
        if q.signal == 'multisine':
            u = self.gain * float(self._raw([tau])[0])
        else:
            rate = (q.f_max - q.f_min) / q.excite_time if q.excite_time > 0.0 else 0.0
            u = q.amplitude * math.sin(2.0 * math.pi * (q.f_min * tau + 0.5 * rate * tau * tau))
        return saturate(u, q.amplitude)

    @property
    def duration(self):
        """End of the excitation phase, s."""
        return self.params.decay_time + self.params.excite_time


class ExcitationController:
    """The schedule behind the common controller interface (a time-only 'controller')."""

    name = 'excite'

    def __init__(self, plant, params=None):
        self.plant = plant
        self.params = params if params is not None else ExcitationParams()
        self.schedule = Schedule(self.params)

    def reset(self, u_applied=0.0):
        """Nothing to forget: the torque depends on time only."""

    def compute(self, t, x, u_prev, ref=Reference()):
        """The scheduled torque at time t, saturated to the plant's u_max; x is ignored."""
        start = time.perf_counter()
        u = saturate(self.schedule.torque(float(t)), self.plant.u_max)
        base = float(u_prev) if math.isfinite(u_prev) else 0.0
        return ControlResult(u=u, du=u - base, status=STATUS_OK, source=SOURCE_LAW,
                             solve_time=time.perf_counter() - start)
