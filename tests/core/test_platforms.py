"""The test platforms stay true: this run is on the platform it claims, with its lock installed
exactly, and the locks agree with requirements.in and with each other.

tools/platforms.sh names each platform's Python version, lock and constraints; tools/test
exports BELT_PLATFORM for the run. A lock that lacks a package of requirements.in (added to
one lock but not regenerated for the other) or a pin that differs between the locks outside
the later platform's constraints file fails here.
"""

import importlib.metadata
import os
import re
import sys

import numpy

import harness
from harness import platform, platform_names, requirements


def this_platform():
    """The platform of this run: BELT_PLATFORM, else the one of this interpreter's version."""
    names = platform_names()
    if os.environ.get('BELT_PLATFORM'):
        return os.environ['BELT_PLATFORM']
    here = '%d.%d' % sys.version_info[:2]
    return next(n for n in names if platform(n)[0] == here)


def test_this_run_is_on_its_platform_with_its_lock_installed_exactly():
    name = this_platform()
    py, lock, _ = platform(name)
    assert '%d.%d' % sys.version_info[:2] == py, (name, sys.version)
    installed = {harness.normalised(d.metadata['Name']): d.version
                 for d in importlib.metadata.distributions()}
    pins = dict(requirements(lock))
    wrong = {n: (v, installed.get(n)) for n, v in pins.items() if installed.get(n) != v}
    assert not wrong, f'{name}: installed differs from {os.path.basename(lock)}: {wrong}'
    assert numpy.__version__ == pins['numpy']


def test_platform_names_say_their_python_and_numpy_line():
    for name in platform_names():
        py, lock, _ = platform(name)
        m = re.fullmatch(r'py(\d)(\d+)-np(\d)', name)
        assert m and py == f'{m.group(1)}.{m.group(2)}', (name, py)
        numpy_pin = dict(requirements(lock))['numpy']
        assert numpy_pin.split('.')[0] == m.group(3), (name, numpy_pin)


def test_every_lock_pins_every_requirement():
    wanted = [n for n, _ in requirements(os.path.join(harness.REPO, 'requirements.in'))]
    for name in platform_names():
        lock = platform(name)[1]
        pins = dict(requirements(lock))
        assert all(v for v in pins.values()), f'{lock}: every line must be name==version'
        missing = [n for n in wanted if n not in pins]
        assert not missing, f'{os.path.basename(lock)} lacks {missing}: run tools/lock'


def test_later_locks_differ_from_the_first_only_where_their_constraints_say():
    first, *later = platform_names()
    base = dict(requirements(platform(first)[1]))
    for name in later:
        _, lock, cons = platform(name)
        pins = dict(requirements(lock))
        free = {n for n, _ in requirements(cons)} if cons else set()
        differ = {n: (base[n], v) for n, v in pins.items()
                  if n in base and base[n] != v and n not in free}
        assert not differ, f'{name} vs {first}: {differ} (run tools/lock)'
        # What each constraints line pins is what the lock has.
        for n, v in (requirements(cons) if cons else []):
            assert v is None or pins[n] == v, (name, n, v, pins[n])
