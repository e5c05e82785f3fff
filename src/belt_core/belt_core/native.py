"""Which implementation runs the numeric step: the reference code or the compiled kernels.

``step_impl`` (``MpcParams``, ``PlantSim``, ``integrate_hold``) is one of ``STEP_IMPLS``:

- ``'reference'``: belt_core's own numpy / plain-float code, the definition of the step;
- ``'compiled'``: the C kernels of the workspace package ``belt_native`` (built by pip or colcon
  with the machine's C compiler and Python headers), tested equal to the reference: the plant's
  RK4 bit for bit, the MPC step to round-off (tests/core/test_native*.py).

Where ``'compiled'`` is asked for and the kernels are not usable (not built, or stale), the
reference runs instead and ``resolve`` logs why, once per process (logger ``belt_core.native``).
belt_native is imported on first use only, so a process that never steps pays nothing for it.
"""

import logging

STEP_IMPLS = ('reference', 'compiled')
_LOG = logging.getLogger(__name__)
_state = {}


def kernels():
    """The ``belt_native._kernels`` module, or None when it is not usable here."""
    if 'kernels' not in _state:
        try:
            import belt_native
        except ImportError as exc:
            _state['kernels'] = None
            _state['why'] = (f'the workspace package belt_native is not installed ({exc}); '
                             'install it (tools/bootstrap, or colcon build)')
        else:
            _state['kernels'] = belt_native.KERNELS
            _state['why'] = belt_native.UNAVAILABLE
    return _state['kernels']


def unavailable():
    """Why the compiled kernels are not usable ('' when they are)."""
    kernels()
    return _state['why']


def resolve(step_impl):
    """The kernels module for ``step_impl`` ('compiled' and usable), else None (reference)."""
    if step_impl == 'reference':
        return None
    if step_impl != 'compiled':
        raise ValueError(f'step_impl={step_impl!r} is invalid: must be one of {STEP_IMPLS}')
    k = kernels()
    if k is None and not _state.get('told'):
        _state['told'] = True
        _LOG.warning('step_impl=compiled: running the reference step instead: %s',
                     _state['why'])
    return k
