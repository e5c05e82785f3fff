"""Python's cyclic garbage collector in a looping node: start-up heap frozen, pauses timed.

A collection of generation 2 (a "full" one) walks every container object the collector tracks.
After start-up a node's heap holds ~54,000 of them (rclpy, numpy, scipy, the message classes),
and one full collection of it took 35 ms on the 2-core machine (2026-12-17): three and a half
periods of 100 Hz control, a third of the 50 ms watchdog timeout, in whichever callback
happened to allocate the object that crossed the threshold. None of those start-up objects
ever becomes garbage, so ``freeze()`` (``gc.freeze``, Python >= 3.7) moves them into a
permanent generation that no collection scans; later collections see only what the node
allocated since, and cycles made while running are still collected as before.

``GcPauses`` times every collection through ``gc.callbacks`` (per generation: count, total and
longest pause) so that /diagnostics shows what the collector costs a running node.
``runtime.spin_executor`` does both before the first spin. ``BELT_GC_FREEZE=0`` in the
environment leaves the heap unfrozen (for an A/B measurement; docs/reliability.md).
"""

import gc
import os
import time

FREEZE_ENV = 'BELT_GC_FREEZE'
# The /diagnostics values of GcPauses.report(), in its order (belt_soak reads them from bags).
KEYS = ('gc_frozen_objects', 'gc_full_collections_total', 'gc_full_pause_max_ms',
        'gc_collections_total', 'gc_pause_ms_total', 'gc_pause_max_ms')


def freeze_wanted(environ=os.environ):
    """False when ``BELT_GC_FREEZE`` is 0/false/no/off (any other value, or none: True)."""
    return environ.get(FREEZE_ENV, '1').strip().lower() not in ('0', 'false', 'no', 'off')


_frozen = [0]  # objects frozen by freeze() (gc.get_freeze_count walks them all: see report)


def freeze():
    """Collect once, then freeze everything alive into the permanent generation.

    Returns the number of objects frozen. The collection first keeps start-up garbage out of
    the permanent generation (where it would never be freed)."""
    gc.collect()
    gc.freeze()
    _frozen[0] = gc.get_freeze_count()
    return _frozen[0]


class GcPauses:
    """Count and time every collection, per generation (``install`` adds the callback)."""

    GENERATIONS = 3

    def __init__(self, clock=time.perf_counter):
        self._clock = clock
        self._t0 = None
        self.count = [0] * self.GENERATIONS
        self.total_s = [0.0] * self.GENERATIONS
        self.max_s = [0.0] * self.GENERATIONS  # over the whole run

    def install(self):
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)
        return self

    def uninstall(self):
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def _callback(self, phase, info):
        if phase == 'start':
            self._t0 = self._clock()
            return
        if self._t0 is None:  # installed between a start and its stop
            return
        dt = self._clock() - self._t0
        self._t0 = None
        g = min(int(info.get('generation', 0)), self.GENERATIONS - 1)
        self.count[g] += 1
        self.total_s[g] += dt
        self.max_s[g] = max(self.max_s[g], dt)

    def report(self):
        """Diagnostics values: totals and longest pauses since start (several nodes of one
        process may read them; a reader wanting a window differences two reports).

        The frozen count is the one ``freeze`` saw: ``gc.get_freeze_count()`` walks the whole
        permanent generation in C with the GIL held, 7 ms for belt_control's heap on the
        2-core machine (2026-12-20), which stalled the loop thread once per diagnostics
        period."""
        values = (_frozen[0], self.count[2], self.max_s[2] * 1e3, sum(self.count),
                  sum(self.total_s) * 1e3, max(self.max_s) * 1e3)
        return dict(zip(KEYS, values))


PAUSES = GcPauses()  # the process's one monitor (run_nodes installs it; nodes report it)
