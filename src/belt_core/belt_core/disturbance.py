"""Disturbance inputs and measurement noise of a scenario.

``Disturbance`` gives the drive-side torque ripple and the driven-side load torque as functions
of time; ``model.disturbance_accel`` maps them onto alpha''. ``MeasurementNoise`` draws
additive Gaussian noise from a caller-owned ``numpy.random.Generator`` (never a global seed).
"""

from dataclasses import dataclass
import math

import numpy as np

from belt_core.params import check_finite
from belt_core.params import check_nonnegative


@dataclass(frozen=True)
class Disturbance:
    """Load-torque step on the driven pulley and a sinusoidal drive torque. Zero by default."""

    load_step_torque: float = 0.0  # N*m, load torque applied from load_step_time on
    load_step_time: float = 0.0  # s
    drive_sine_amplitude: float = 0.0  # N*m, torque ripple on the drive pulley
    drive_sine_frequency: float = 0.0  # Hz
    drive_sine_phase: float = 0.0  # rad

    def __post_init__(self):
        check_finite('load_step_torque', self.load_step_torque)
        check_nonnegative('load_step_time', self.load_step_time)
        check_finite('drive_sine_amplitude', self.drive_sine_amplitude)
        check_nonnegative('drive_sine_frequency', self.drive_sine_frequency)
        check_finite('drive_sine_phase', self.drive_sine_phase)

    @property
    def is_zero(self):
        """True when neither input ever acts."""
        return self.load_step_torque == 0.0 and self.drive_sine_amplitude == 0.0

    def load_torque(self, t):
        """Load torque at time t, N*m."""
        return self.load_step_torque if t >= self.load_step_time else 0.0

    def drive_torque(self, t):
        """Drive-side torque ripple at time t, N*m."""
        if self.drive_sine_amplitude == 0.0:
            return 0.0
        return self.drive_sine_amplitude * math.sin(
            2.0 * math.pi * self.drive_sine_frequency * t + self.drive_sine_phase)

    def accel(self, t, p):
        """Acceleration of alpha'' at time t for plant ``p``, rad/s^2."""
        if self.is_zero:
            return 0.0
        return p.b * self.drive_torque(t) + p.b_load * self.load_torque(t)


@dataclass(frozen=True)
class MeasurementNoise:
    """Additive white Gaussian noise on the measured state. Zero by default."""

    alpha_std: float = 0.0  # rad
    alpha_dot_std: float = 0.0  # rad/s

    def __post_init__(self):
        check_nonnegative('alpha_std', self.alpha_std)
        check_nonnegative('alpha_dot_std', self.alpha_dot_std)

    @property
    def is_zero(self):
        """True when no noise is added."""
        return self.alpha_std == 0.0 and self.alpha_dot_std == 0.0

    def sample(self, rng):
        """One noise vector [d_alpha, d_alpha_dot] from ``rng`` (a numpy Generator)."""
        if self.is_zero:
            return np.zeros(2)
        return rng.normal(0.0, 1.0, 2) * np.array([self.alpha_std, self.alpha_dot_std])

    def samples(self, rng, count):
        """``count`` noise vectors at once, (count, 2): the same values as ``count`` calls of
        ``sample`` in a row (a Generator fills an array draw by draw, in order)."""
        if self.is_zero:
            return np.zeros((count, 2))
        return rng.normal(0.0, 1.0, (count, 2)) * np.array([self.alpha_std, self.alpha_dot_std])
