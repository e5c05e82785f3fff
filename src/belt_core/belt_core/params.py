"""Parameters of the belt-drive torsion model, in SI units.

The model (docs/model.md, section 3) is written in reduced coefficients:

    alpha'' = -2*d*mu*alpha' - g(alpha) + b*(u + M_drive) + b_load*M_load
    g(alpha) = omega0_sq*alpha + k2*alpha**2 + k3*alpha**3

``PlantParams`` holds those coefficients directly. ``PhysicalParams`` holds pulley and belt data
(radii, inertias, belt stiffness, damping) and maps them to ``PlantParams`` with the formulas of
model.md section 2.

Every constructor validates: a bad value raises ``ParameterError`` (a ``ValueError``) that names
the field, the value and the valid range. The node shells reuse the same checks for their
parameter callbacks, so a value rejected here is rejected there with the same message.
"""

from dataclasses import dataclass
from dataclasses import fields
from dataclasses import replace
import math

DAMPING_CONVENTIONS = ('physical', 'as_printed')
"""``physical``: d = +1 (dissipative, the default); ``as_printed``: d = -1 (paper eq. 11)."""


class ParameterError(ValueError):
    """A parameter is outside its valid range; ``field`` names it."""

    def __init__(self, field, value, valid):
        self.field = field
        self.value = value
        self.valid = valid
        super().__init__(f'{field}={value!r} is invalid: must be {valid}')


def check_finite(field, value):
    """Raise unless ``value`` is a finite real number; return it as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(field, value, 'a real number')
    if not math.isfinite(value):
        raise ParameterError(field, value, 'finite')
    return float(value)


def check_positive(field, value):
    """Raise unless ``value`` is finite and > 0."""
    if check_finite(field, value) <= 0.0:
        raise ParameterError(field, value, '> 0')
    return float(value)


def check_nonnegative(field, value):
    """Raise unless ``value`` is finite and >= 0."""
    if check_finite(field, value) < 0.0:
        raise ParameterError(field, value, '>= 0')
    return float(value)


def check_range(field, value, low, high, low_open=False, high_open=False):
    """Raise unless low <= value <= high (open ends where asked)."""
    v = check_finite(field, value)
    bad_low = v <= low if low_open else v < low
    bad_high = v >= high if high_open else v > high
    if bad_low or bad_high:
        lb = '(' if low_open else '['
        hb = ')' if high_open else ']'
        raise ParameterError(field, value, f'in {lb}{low:g}, {high:g}{hb}')
    return v


def check_choice(field, value, choices):
    """Raise unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ParameterError(field, value, 'one of ' + ', '.join(repr(c) for c in choices))
    return value


@dataclass(frozen=True)
class PlantParams:
    """Reduced coefficients of the torsion oscillator (defaults: ``paper`` set, model.md 6.1)."""

    omega0_sq: float = 25.0  # 1/s^2, linear stiffness (omega0 = 5 rad/s); assumption
    mu: float = 1.0  # 1/s, damping coefficient; paper Table 1
    k2: float = 2.5  # 1/(rad*s^2), quadratic stiffness; assumption
    k3: float = 2.5  # 1/(rad^2*s^2), cubic stiffness; assumption
    b: float = 1.0  # 1/(kg*m^2), input gain of the drive torque u (1/J1); paper eq. 19
    # 1/(kg*m^2), gain of the load torque M_load on the driven pulley, r2/(r1*J2); M_load > 0
    # resists the driven pulley's positive rotation (so it twists the belt like a positive u).
    b_load: float = 1.0
    u_max: float = 5.0  # N*m, torque limit |u| <= u_max; paper Table 1
    damping: str = 'physical'  # 'physical' (d = +1) or 'as_printed' (d = -1), model.md sec. 3

    def __post_init__(self):
        check_positive('omega0_sq', self.omega0_sq)
        check_nonnegative('mu', self.mu)
        check_finite('k2', self.k2)
        check_nonnegative('k3', self.k3)
        check_positive('b', self.b)
        check_finite('b_load', self.b_load)
        check_positive('u_max', self.u_max)
        check_choice('damping', self.damping, DAMPING_CONVENTIONS)
        # Monotone stiffness g'(alpha) > 0 for every alpha (a single equilibrium at 0).
        if self.k2 != 0.0 and not self.k2 ** 2 < 3.0 * self.k3 * self.omega0_sq:
            raise ParameterError(
                'k2', self.k2,
                f'|k2| < sqrt(3*k3*omega0_sq) = {math.sqrt(3.0 * self.k3 * self.omega0_sq):g} '
                '(monotone stiffness)')

    @property
    def d(self):
        """Damping sign: +1 for ``physical``, -1 for ``as_printed``."""
        return 1.0 if self.damping == 'physical' else -1.0

    @property
    def omega0(self):
        """Natural frequency of the linear part, rad/s."""
        return math.sqrt(self.omega0_sq)

    @property
    def zeta(self):
        """Damping ratio of the linear part, mu / omega0."""
        return self.mu / self.omega0

    def replace(self, **changes):
        """Return a validated copy with ``changes`` applied."""
        return replace(self, **changes)

    def as_dict(self):
        """Field values as a plain dict (for YAML, result files and reports)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class PhysicalParams:
    """Pulley and belt data (defaults: the ``wrist_belt`` set, model.md 6.2)."""

    r1: float = 0.10  # m, drive pulley radius; paper Table 1
    r2: float = 0.20  # m, driven pulley radius; paper Table 1
    J1: float = 0.010  # kg*m^2, drive pulley (+ motor) inertia; assumption
    J2: float = 0.200  # kg*m^2, driven pulley (+ flange, tool) inertia; assumption
    EA: float = 1.0e5  # N, belt axial stiffness (modulus x cross-section); assumption
    a: float = 0.30  # m, centre distance; assumption
    k_quad: float = 10.0  # 1/m, quadratic stiffness ratio k'; assumption
    k_cubic: float = 2000.0  # 1/m^2, cubic stiffness ratio k; assumption
    c: float = 1.0 / 1.2  # N*s/m, viscous damping of the stretch rate (mu = c*S = 1)
    u_max: float = 5.0  # N*m, drive torque limit; paper Table 1
    damping: str = 'physical'  # see PlantParams.damping

    def __post_init__(self):
        for name in ('r1', 'r2', 'J1', 'J2', 'EA'):
            check_positive(name, getattr(self, name))
        check_finite('a', self.a)
        if not self.a > abs(self.r2 - self.r1):
            raise ParameterError('a', self.a, f'> |r2 - r1| = {abs(self.r2 - self.r1):g} m')
        check_finite('k_quad', self.k_quad)
        check_nonnegative('k_cubic', self.k_cubic)
        # Monotone stiffness of the reduced model (PlantParams' k2 rule) depends on these two
        # only: k2^2 < 3 k3 omega0^2  <=>  k_quad^2 < 3 k_cubic.
        if self.k_quad != 0.0 and not self.k_quad ** 2 < 3.0 * self.k_cubic:
            raise ParameterError('k_quad', self.k_quad,
                                 f'|k_quad| < sqrt(3*k_cubic) = {math.sqrt(3.0 * self.k_cubic):g}'
                                 ' 1/m (monotone stiffness)')
        check_nonnegative('c', self.c)
        check_positive('u_max', self.u_max)
        check_choice('damping', self.damping, DAMPING_CONVENTIONS)

    @property
    def belt_length(self):
        """L_sum of paper eq. 1 (kept as printed, model.md 9.1), m."""
        return math.hypot(self.a, self.r2 - self.r1) + math.pi * (self.r1 + self.r2)

    @property
    def K1(self):
        """Linear stretch stiffness EA / L_sum (paper eq. 6), N/m."""
        return self.EA / self.belt_length

    @property
    def S(self):
        """Inertia factor r1^2/J1 + r2^2/J2, 1/kg."""
        return self.r1 ** 2 / self.J1 + self.r2 ** 2 / self.J2

    def to_plant(self):
        """Reduced coefficients (model.md section 2)."""
        w2 = 2.0 * self.K1 * self.S
        return PlantParams(
            omega0_sq=w2,
            mu=self.c * self.S,
            k2=w2 * self.k_quad * self.r1,
            k3=w2 * self.k_cubic * self.r1 ** 2,
            b=1.0 / self.J1,
            b_load=self.r2 / (self.r1 * self.J2),
            u_max=self.u_max,
            damping=self.damping,
        )

    def as_dict(self):
        """Field values as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


PAPER_PLANT = PlantParams()
"""The ``paper`` coefficient set (model.md 6.1)."""

WRIST_BELT = PhysicalParams()
"""The ``wrist_belt`` physical set (model.md 6.2); ``WRIST_BELT.to_plant()`` gives coefficients."""
