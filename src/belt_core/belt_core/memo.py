"""Memoised solutions that a controller's build looks up, and how a build hands them on.

A build's expensive pure computations are memoised here, by key, in named tables (the MPC's
discrete Riccati solve, ``mpc_model.lqr_delta_u``: 2-3 ms of the wrist_belt MPC's build, all
of it holding the interpreter's lock inside LAPACK). belt_control builds each controller
twice: on the ROS side, to validate an accepted parameter set, then again in its loop process,
in a thread that shares the loop's lock. A solve there stalls the 1 kHz loop for its whole
length (the parameter storm of docs/benchmarks_nodes.md), so the ROS side builds under
``recording()``, the recipe carries what that build looked up (``controllers.Recipe.solved``),
and the loop process ``learn``s it before its own build, which then only looks them up.

Entries are (table name, key, value); keys must be hashable and picklable, values are never
mutated by their users (callers copy). Thread-safe; each table keeps its ``size`` most recently
used entries.
"""

from collections import OrderedDict
from contextlib import contextmanager
import threading

_lock = threading.Lock()
_stores = {}  # table name -> OrderedDict(key -> value), oldest first
_sizes = {}  # table name -> how many entries it keeps
DEFAULT_SIZE = 256
_local = threading.local()  # .seen: the entries the current recording() collects
_solved = [0]  # how many lookups of this process solved (found nothing stored)


class Table:
    """One named memo: ``get(key, solve)`` returns the stored value or ``solve(*key)``'s."""

    def __init__(self, name, size=DEFAULT_SIZE):
        self.name = name
        with _lock:
            self._store = _stores.setdefault(name, OrderedDict())
            _sizes[name] = size
            _trim(name)

    def get(self, key, solve):
        with _lock:
            value = self._store.get(key)
            if value is not None:
                self._store.move_to_end(key)
        if value is None:
            value = solve(*key)  # outside the lock: another thread may solve the same key
            with _lock:
                _solved[0] += 1
                self._store[key] = value
                _trim(self.name)
        seen = getattr(_local, 'seen', None)
        if seen is not None:
            seen.append((self.name, key, value))
        return value

    def __len__(self):
        return len(self._store)

    def clear(self):
        with _lock:
            self._store.clear()


def solves():
    """How many lookups in this process have solved (found nothing stored), all tables."""
    return _solved[0]


@contextmanager
def recording():
    """Collect, in this thread, every entry looked up inside the block (a list of entries)."""
    outer = getattr(_local, 'seen', None)
    seen = []
    _local.seen = seen
    try:
        yield seen
    finally:
        _local.seen = outer
        if outer is not None:
            outer.extend(seen)


def _trim(name):
    store, size = _stores[name], _sizes.get(name, DEFAULT_SIZE)
    while len(store) > size:
        store.popitem(last=False)


def learn(entries):
    """Store entries (from a ``recording()`` elsewhere) so that their lookups solve nothing."""
    with _lock:
        for name, key, value in entries:
            store = _stores.setdefault(name, OrderedDict())
            store[key] = value
            store.move_to_end(key)
            _trim(name)
