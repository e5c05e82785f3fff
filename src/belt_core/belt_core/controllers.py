"""The one controller factory: ``make_controller(kind, preset, plant)``.

Kinds are ``mpc`` (belt_core.mpc) and ``smc`` (belt_core.smc); each has named presets, which
are functions fn(plant: PlantParams) -> params. ``belt_core.mpc`` is imported lazily, so the SMC
and everything else keep working where the MPC (or OSQP) is unavailable.
"""

import importlib

CONTROLLER_KINDS = ('mpc', 'smc')

_MODULES = {
    'mpc': ('belt_core.mpc', 'MPC_PRESETS', 'MpcController'),
    'smc': ('belt_core.smc', 'SMC_PRESETS', 'SmcController'),
}


def _load(kind):
    """(presets dict, controller class) of ``kind``; ValueError for an unknown kind."""
    if kind not in _MODULES:
        raise ValueError(f'kind={kind!r} is invalid: must be one of {CONTROLLER_KINDS}')
    mod_name, presets_name, cls_name = _MODULES[kind]
    mod = importlib.import_module(mod_name)
    return getattr(mod, presets_name), getattr(mod, cls_name)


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
        params = params.replace(**overrides) if hasattr(params, 'replace') else \
            _dc_replace(params, overrides)
    ctrl = cls(plant, params)
    ctrl.kind = kind
    ctrl.preset = preset
    return ctrl


def _dc_replace(params, overrides):
    """dataclasses.replace for params classes without a ``replace`` method."""
    import dataclasses
    return dataclasses.replace(params, **overrides)
