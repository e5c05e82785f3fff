"""Compiled kernels of beltdrive's control loop: an optional C extension (``_kernels``).

``belt_core`` uses them for ``step_impl='compiled'`` (``MpcParams``, ``PlantSim``,
``integrate_hold``) and keeps its numpy / pure-Python code as the reference path
(``belt_core.native`` makes the choice). The extension is built by pip (or colcon) from
``_kernels.c`` with the machine's C compiler and Python headers; it has no other dependency.
Where it is not usable, ``KERNELS`` is None and ``UNAVAILABLE`` says why: not built, or built
from another version of ``_kernels.c`` than the one beside it (an editable install does not
rebuild by itself: ``pip install --no-build-isolation -e src/belt_native`` again).

- ``rk4_hold``: the plant's RK4 hold step, the arithmetic of ``integrators.integrate_hold``
  operation for operation (no fused multiply-adds), so both round identically.
- ``MpcKernel``: the condensed delta-u QP of ``mpc_qp_daqp`` (linearise, condense, extract) on
  the arrays of the Python backend; DAQP reads the same arrays, called through its Python
  ``Model`` or (``attach``) through the C functions of the loaded daqp module on that Model's
  workspace (``dlopen`` of the module already loaded, so the extension links against nothing).
"""

import hashlib
import os


def _load():
    try:
        from belt_native import _kernels
    except ImportError:  # not built here (no compiler or headers at install time)
        return None, ('belt_native._kernels is not built here; rebuild the workspace package '
                      'belt_native with a C compiler and the Python headers (python3-dev)')
    source = os.path.join(os.path.dirname(os.path.abspath(__file__)), '_kernels.c')
    if os.path.exists(source):  # a source tree (editable install): the build must match it
        with open(source, 'rb') as fh:
            sha = hashlib.sha256(fh.read()).hexdigest()
        if sha != getattr(_kernels, 'SOURCE_SHA256', ''):
            return None, ('belt_native._kernels was built from another version of '
                          '_kernels.c; rebuild it: pip install --no-build-isolation -e '
                          'src/belt_native')
    return _kernels, ''


KERNELS, UNAVAILABLE = _load()
