"""The one percentile helper of the project (ROS-free): loop figures, reports, soak, benches.

numpy's default (linear interpolation between closest ranks); nan for no samples, so a window
without ticks prints 'nan' instead of failing.
"""

import math

import numpy as np


def percentile(values, q, finite_only=False):
    """The ``q``-th percentile of ``values`` (nan for none); ``finite_only`` drops nan, inf."""
    a = np.asarray(values, dtype=float)
    if finite_only:
        a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else math.nan


def summary(values, qs=(50.0, 99.0)):
    """(percentile for each of ``qs``..., max) of ``values``; all nan for none."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return tuple(math.nan for _ in qs) + (math.nan,)
    return tuple(float(np.percentile(a, q)) for q in qs) + (float(a.max()),)
