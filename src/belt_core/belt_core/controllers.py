"""The one controller factory: ``make_controller(kind, preset, plant)``.

The kinds, their core modules, controller classes and presets tables are those of the registry
(``belt_core.kinds``): ``mpc`` (belt_core.mpc), ``smc`` (belt_core.smc) and the excitation
source ``excite`` (belt_core.excitation); a preset is a function fn(plant: PlantParams) ->
params. A kind's module is imported on first use, so the SMC and everything else keep working
where the MPC (or OSQP) is unavailable. ``CONTROLLER_KINDS`` are the feedback controllers (the
headless comparison's and the sweeps' kinds).
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace

from belt_core import kinds
from belt_core import memo
from belt_core.delay import compensated_for

CONTROLLER_KINDS = kinds.FEEDBACK


def _load(kind):
    """(presets dict, controller class) of ``kind``; ValueError for an unknown kind."""
    if kind not in kinds.KINDS:
        raise ValueError(f'kind={kind!r} is invalid: must be one of {kinds.ALL}')
    return kinds.KINDS[kind].load()


def presets(kind):
    """Preset names of controller ``kind``, in definition order."""
    return tuple(_load(kind)[0])


def make_params(kind, preset, plant):
    """The params object of ``kind``/``preset`` for ``plant`` (MpcParams or SmcParams)."""
    table, _ = _load(kind)
    if preset not in table:
        raise ValueError(f'preset={preset!r} is invalid for {kind}: must be one of '
                         f'{tuple(table)}')
    return table[preset](plant)


def make_controller(kind, preset, plant, **overrides):
    """Build a ready controller of ``kind`` with preset ``preset`` for ``plant``.

    ``overrides`` replace fields of the preset's params (validated), e.g. ``ts=0.001``. The
    controller gets attributes ``kind`` and ``preset`` for reports.
    """
    table, cls = _load(kind)
    params = make_params(kind, preset, plant)
    if overrides:
        params = params.replace(**overrides)
    ctrl = cls(plant, params)
    ctrl.kind = kind
    ctrl.preset = preset
    return ctrl


@dataclass(frozen=True)
class Recipe:
    """Everything a controller node's controller is built from (picklable: belt_control sends it
    to its loop process, which builds its own copy): ``make_controller(kind, preset, plant,
    **params)``, compensating an input delay of ``delay`` s (``belt_core.delay``) at control
    period ``ts`` when ``delay`` > 0.

    ``solved`` are the memo entries a build of it looked up (``belt_core.memo``), carried so
    that a build elsewhere solves nothing: see ``build_recorded``."""

    kind: str
    preset: str
    plant: object  # PlantParams
    params: dict  # field values of the preset's params
    delay: float = 0.0  # s
    ts: float = 0.0  # s
    solved: tuple = field(default=(), compare=False, repr=False)

    def build(self):
        memo.learn(self.solved)
        ctrl = make_controller(self.kind, self.preset, self.plant, **self.params)
        return compensated_for(ctrl, self.plant, self.delay, self.ts) if self.delay > 0.0 \
            else ctrl

    def build_recorded(self):
        """(this recipe carrying the memo entries its build looked up, the controller built)."""
        with memo.recording() as seen:
            ctrl = self.build()
        return replace(self, solved=tuple(seen)), ctrl


def parse_controller_list(text, allow_open=False):
    """'mpc:paper,smc:tuned' -> [('mpc', 'paper'), ('smc', 'tuned')]; checked.

    With ``allow_open``, 'open' (or 'open_loop', 'none') gives ('open', ''). A bad item raises
    ``ValueError`` naming it and what is valid.
    """
    out = []
    or_open = ', or open' if allow_open else ''
    for item in (s.strip() for s in text.split(',') if s.strip()):
        if allow_open and item in ('open', 'open_loop', 'none'):
            out.append(('open', ''))
            continue
        kind, sep, preset = item.partition(':')
        if not sep or not preset:
            raise ValueError(f'controller {item!r}: use kind:preset, e.g. smc:paper{or_open}')
        if kind not in CONTROLLER_KINDS:
            raise ValueError(f'controller {item!r}: kind must be one of '
                             f'{", ".join(CONTROLLER_KINDS)}{or_open}')
        if preset not in presets(kind):
            raise ValueError(f'controller {item!r}: preset must be one of '
                             f'{", ".join(presets(kind))}')
        out.append((kind, preset))
    if not out:
        raise ValueError('no controller given')
    return out
