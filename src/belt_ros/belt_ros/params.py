"""ROS parameters <-> core frozen dataclasses (style.md section 3, 'Parameters').

A node lists its parameters as ``ParamSpec`` rows (default taken from a core dataclass, a
description with the unit, a range, read_only for structural values) and hands them to a
``ParameterBridge`` together with a ``build(values) -> config`` function that constructs the
core dataclasses (and so runs their validation). The bridge

1. registers ONE on-set callback *before* declaring; once every parameter is declared (rclpy
   checked each override's type and range, naming it), the whole configured set is built once,
   so a bad YAML or ``-p`` value fails start-up with the core's message naming the field (not
   the parameter that happened to be declared at the time). Live changes: the callback builds
   a candidate config from the current values plus the incoming ones and returns
   ``SetParametersResult(successful=False, reason=<ParameterError message>)`` when the core
   rejects it (the message names the field and the valid range). Unknown names are never
   rejected (QoS override parameters, use_sim_time, ... belong to others);
2. declares every parameter with a ``ParameterDescriptor`` (rclpy then rejects wrong types and
   out-of-range values itself, naming the parameter);
3. on a successful set, swaps in the new frozen config in a post-set callback and marks it
   pending; the node picks it up with ``take()`` at the start of its next tick, so a change is
   never applied mid-tick.

``node.set_parameters`` (and the /<node>/set_parameters service) sets a list one parameter at a
time, each validated against the current values; ``set_parameters_atomically`` validates the
whole set at once. A rejected set leaves every old value in place.
"""

from dataclasses import dataclass
from dataclasses import fields
import math
from typing import Any
from typing import Optional

from belt_core.params import DAMPING_CONVENTIONS
from belt_core.params import PAPER_PLANT
from belt_core.params import ParameterError
from belt_core.params import PhysicalParams
from belt_core.params import PlantParams
from belt_core.params import WRIST_BELT
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult

PLANT_SETS = ('paper', 'wrist_belt')
"""``paper``: the coefficient parameters are used as given (defaults = model.md 6.1);
``wrist_belt``: the ``physical.*`` parameters are mapped to coefficients (model.md 2, 6.2)."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter."""

    name: str
    default: Any  # bool, int, float, str or a list of them
    description: str  # with the unit
    low: Optional[float] = None  # inclusive range for int/float parameters
    high: Optional[float] = None
    read_only: bool = False
    choices: tuple = ()  # allowed strings (checked by the core or by ``check_choices``)
    none_value: Any = None  # ROS value that stands for ``None`` in the dataclass


def descriptor(spec):
    """The ParameterDescriptor of a spec (description, range, read_only)."""
    text = spec.description
    if spec.choices:
        text += ' One of: ' + ', '.join(spec.choices) + '.'
    if spec.read_only:
        text += ' Read-only at runtime.'
    desc = ParameterDescriptor(name=spec.name, description=text, read_only=spec.read_only)
    if spec.choices:
        desc.additional_constraints = 'one of ' + ', '.join(spec.choices)
    value = spec.default
    if spec.low is not None or spec.high is not None:
        if isinstance(value, bool):
            pass
        elif isinstance(value, int):
            desc.integer_range = [IntegerRange(
                from_value=int(spec.low if spec.low is not None else -2 ** 62),
                to_value=int(spec.high if spec.high is not None else 2 ** 62), step=0)]
        elif isinstance(value, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.low if spec.low is not None else -math.inf),
                to_value=float(spec.high if spec.high is not None else math.inf), step=0.0)]
    return desc


def spec_from_field(instance, name, description, low=None, high=None, read_only=False,
                    choices=(), none_value=None, prefix=''):
    """A spec whose default is ``instance.<name>`` (the core dataclass is the one default)."""
    value = getattr(instance, name)
    if value is None:
        value = none_value
    elif isinstance(value, tuple):
        value = list(value)
    elif isinstance(value, int) and not isinstance(value, bool) and isinstance(low, float):
        value = float(value)
    return ParamSpec(prefix + name, value, description, low, high, read_only, tuple(choices),
                     none_value)


def field_values(values, cls, specs, prefix=''):
    """Keyword arguments for dataclass ``cls`` from a values dict (None/tuple conversions)."""
    by_name = {s.name: s for s in specs}
    kwargs = {}
    for f in fields(cls):
        key = prefix + f.name
        if key not in values:
            continue
        v = values[key]
        spec = by_name.get(key)
        if spec is not None and spec.none_value is not None and v == spec.none_value:
            v = None
        elif isinstance(v, list):
            v = tuple(v)
        kwargs[f.name] = v
    return kwargs


def check_choices(values, specs):
    """Raise ParameterError for a string parameter outside its declared choices."""
    for s in specs:
        if s.choices and values.get(s.name) not in s.choices:
            raise ParameterError(s.name, values.get(s.name),
                                 'one of ' + ', '.join(repr(c) for c in s.choices))


# ---------------------------------------------------------------------------------------------
# The model parameters, shared by the plant and the controllers (one table, one builder).

_PHYS = 'physical.'


def model_specs():
    """Model/physical parameters: all read-only (they define the plant and its QP)."""
    p = PAPER_PLANT
    w = WRIST_BELT
    ro = True
    return [
        ParamSpec('plant_set', 'paper', 'Coefficient set: paper uses the coefficient '
                  'parameters (model.md 6.1), wrist_belt maps the physical.* parameters '
                  '(model.md 2, 6.2).', read_only=ro, choices=PLANT_SETS),
        spec_from_field(p, 'damping', 'Damping-sign convention: physical (d = +1, '
                        'dissipative, default) or as_printed (d = -1, paper eq. 11).',
                        read_only=ro, choices=DAMPING_CONVENTIONS),
        spec_from_field(p, 'u_max', 'Torque limit |u| <= u_max, N*m.', 0.0, None, ro),
        spec_from_field(p, 'omega0_sq', 'Linear stiffness omega0^2, 1/s^2 (paper set).',
                        0.0, None, ro),
        spec_from_field(p, 'mu', 'Damping coefficient mu, 1/s (paper set).', 0.0, None, ro),
        spec_from_field(p, 'k2', 'Quadratic stiffness k2, 1/(rad*s^2) (paper set).',
                        None, None, ro),
        spec_from_field(p, 'k3', 'Cubic stiffness k3, 1/(rad^2*s^2) (paper set).',
                        0.0, None, ro),
        spec_from_field(p, 'b', 'Input gain b = 1/J1, 1/(kg*m^2) (paper set).', 0.0, None, ro),
        spec_from_field(p, 'b_load', 'Load-torque gain r2/(r1*J2), 1/(kg*m^2) (paper set).',
                        None, None, ro),
        spec_from_field(w, 'r1', 'Drive pulley radius, m (wrist_belt set).', 0.0, None, ro,
                        prefix=_PHYS),
        spec_from_field(w, 'r2', 'Driven pulley radius, m (wrist_belt set).', 0.0, None, ro,
                        prefix=_PHYS),
        spec_from_field(w, 'J1', 'Drive pulley inertia, kg*m^2 (wrist_belt set).', 0.0, None,
                        ro, prefix=_PHYS),
        spec_from_field(w, 'J2', 'Driven pulley inertia, kg*m^2 (wrist_belt set).', 0.0,
                        None, ro, prefix=_PHYS),
        spec_from_field(w, 'EA', 'Belt axial stiffness, N (wrist_belt set).', 0.0, None, ro,
                        prefix=_PHYS),
        spec_from_field(w, 'a', 'Centre distance, m (wrist_belt set).', 0.0, None, ro,
                        prefix=_PHYS),
        spec_from_field(w, 'k_quad', "Quadratic stiffness ratio k', 1/m (wrist_belt set).",
                        None, None, ro, prefix=_PHYS),
        spec_from_field(w, 'k_cubic', 'Cubic stiffness ratio k, 1/m^2 (wrist_belt set).',
                        0.0, None, ro, prefix=_PHYS),
        spec_from_field(w, 'c', 'Viscous damping of the stretch rate, N*s/m (wrist_belt set).',
                        0.0, None, ro, prefix=_PHYS),
    ]


def build_plant_params(values):
    """PlantParams from the model parameters (raises ParameterError naming the field)."""
    check_choices(values, [s for s in model_specs() if s.choices])
    common = {'u_max': values['u_max'], 'damping': values['damping']}
    if values['plant_set'] == 'paper':
        kwargs = {k: values[k] for k in ('omega0_sq', 'mu', 'k2', 'k3', 'b', 'b_load')}
        return PlantParams(**kwargs, **common)
    kwargs = {f.name: values[_PHYS + f.name] for f in fields(PhysicalParams)
              if _PHYS + f.name in values}
    kwargs.update(common)
    return PhysicalParams(**kwargs).to_plant()


def model_summary(plant, plant_set):
    """One line naming the set, the damping convention and every coefficient (for logs)."""
    return (f'plant_set={plant_set} damping={plant.damping} (d={plant.d:+.0f}) '
            f'omega0_sq={plant.omega0_sq:g} 1/s^2 mu={plant.mu:g} 1/s k2={plant.k2:g} '
            f'k3={plant.k3:g} b={plant.b:g} b_load={plant.b_load:g} u_max={plant.u_max:g} N*m')


# ---------------------------------------------------------------------------------------------


class ParameterBridge:
    """Declares ``specs`` on ``node``, validates every change as a whole, applies between ticks.

    ``build(values)`` turns a {name: value} dict into the node's frozen config, raising
    ``ValueError`` (``ParameterError``) for a bad set. ``strict_declare=False`` (lifecycle
    nodes) accepts bad YAML at declaration but records the reason in ``problem`` so that
    configure can return FAILURE with it; live changes are always strict. ``expand(params,
    values)`` may return extra (name, value) pairs to set together with a change (used for
    presets: changing ``preset`` rewrites the tuning parameters it defines).
    """

    def __init__(self, node, specs, build, strict_declare=True, expand=None):
        self._node = node
        self._specs = list(specs)
        self._names = {s.name for s in self._specs}
        self._build = build
        self._expand = expand
        self._strict_declare = strict_declare
        self._declaring = True
        self.problem = ''
        self.values = {s.name: s.default for s in self._specs}
        # Seed with the overrides (YAML / command line) so a candidate built while declaring
        # one parameter already sees the others' configured values, not their defaults.
        overrides = getattr(node, '_parameter_overrides', {}) or {}
        for name in self._names:
            if name in overrides:
                self.values[name] = overrides[name].value
        self.config = None
        self._pending = False
        self.version = 0
        # The config _on_set built to validate a change, for _post_set to apply without
        # building it again (one build per request: a storm of requests holds the executor,
        # and the GIL with it, half as long). Keyed by the change and the values it applied to.
        self._validated = None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)
        if expand is not None:
            node.add_pre_set_parameters_callback(self._pre_set)
        node.declare_parameters('', [(s.name, s.default, descriptor(s)) for s in self._specs])
        self._declaring = False
        self.values = {s.name: node.get_parameter(s.name).value for s in self._specs}
        try:
            self.config = build(dict(self.values))
            self.problem = ''
        except ValueError as exc:
            if strict_declare:
                raise
            self.problem = str(exc)

    def candidate(self, params):
        """Config built from the current values with ``params`` applied (raises ValueError)."""
        values = dict(self.values)
        for p in params:
            if p.name in self._names:
                values[p.name] = p.value
        return self._build(values)

    def _pre_set(self, params):
        extra = self._expand(params, dict(self.values))
        if not extra:
            return params
        given = {p.name for p in params}
        from rclpy.parameter import Parameter
        return list(params) + [Parameter(n, value=v) for n, v in extra if n not in given]

    def _on_set(self, params):
        if self._declaring:
            # Declaring one parameter at a time: a cross-parameter rule broken by an override
            # of ANOTHER parameter must not be reported as this one's fault (rclpy names the
            # parameter being declared). rclpy has checked type and range already; the whole
            # set is built once all are declared, and that error names the field itself.
            return SetParametersResult(successful=True)
        if not any(p.name in self._names for p in params):
            return SetParametersResult(successful=True)
        try:
            cfg = self.candidate(params)
        except ValueError as exc:
            self._validated = None
            return SetParametersResult(successful=False, reason=str(exc))
        self._validated = (self._change_key(params), cfg)
        return SetParametersResult(successful=True)

    def _change_key(self, params):
        """What identifies a change: this bridge's values before it and its own parameters
        (repr: values may be lists)."""
        return (self.version, tuple((p.name, repr(p.value)) for p in params
                                    if p.name in self._names))

    def _post_set(self, params):
        mine = [p for p in params if p.name in self._names]
        if not mine or self._declaring:
            return
        validated, self._validated = self._validated, None
        key = self._change_key(params)
        for p in mine:
            self.values[p.name] = p.value
        if validated is not None and validated[0] == key:
            self.config = validated[1]  # what _on_set built from the same values
            self.problem = ''
        else:
            try:
                self.config = self._build(dict(self.values))
                self.problem = ''
            except ValueError as exc:  # cannot happen after _on_set accepted it; keep the old
                self.problem = str(exc)
                return
        self.version += 1
        self._pending = True

    def take(self):
        """The new config if one was accepted since the last call, else None."""
        if not self._pending:
            return None
        self._pending = False
        return self.config
