"""belt_core.memo and the recipes that carry its entries: a lookup solves once, a recording holds
this thread's lookups only, learned entries solve nothing, and a recipe recorded here builds in a
fresh process without one Riccati solve, to the same controller bit for bit."""

import pickle
import subprocess
import sys
import textwrap
import threading

from belt_core import controllers
from belt_core import memo
from belt_core.params import WRIST_BELT
import numpy as np
import pytest

PLANT = WRIST_BELT.to_plant()


@pytest.fixture
def table(request):
    t = memo.Table(f'test.{request.node.name}', size=3)
    yield t
    t.clear()


def counting():
    calls = []

    def solve(*key):
        calls.append(key)
        return np.array([float(sum(key))])
    return solve, calls


def test_a_lookup_solves_once_per_key_and_keeps_the_newest_entries(table):
    solve, calls = counting()
    before = memo.solves()
    a = table.get((1, 2), solve)
    assert table.get((1, 2), solve) is a and calls == [(1, 2)]
    for key in ((3,), (4,), (5,)):  # size 3: (1, 2) is the oldest, dropped
        table.get(key, solve)
    assert len(table) == 3 and memo.solves() - before == 4
    table.get((1, 2), solve)
    assert calls[-1] == (1, 2) and memo.solves() - before == 5


def test_a_recording_holds_this_threads_lookups_and_nests(table):
    solve, _ = counting()
    other = threading.Thread(target=lambda: [table.get((k,), solve) for k in range(100, 150)])
    with memo.recording() as outer:
        table.get((1,), solve)
        other.start()
        with memo.recording() as inner:
            table.get((2,), solve)
        other.join()
    assert [key for _, key, _ in inner] == [(2,)]
    assert [key for _, key, _ in outer] == [(1,), (2,)]  # none of the other thread's 50
    assert all(name == table.name for name, _, _ in outer)


def test_learned_entries_solve_nothing_and_are_trimmed(table):
    solve, calls = counting()
    memo.learn([(table.name, (k,), np.array([10.0 * k])) for k in range(5)])
    assert len(table) == 3  # the table's size: the oldest two are gone
    assert table.get((4,), solve)[0] == 40.0 and calls == []
    assert table.get((0,), solve)[0] == 0.0 and calls == [(0,)]  # trimmed: solved


# A fresh interpreter (nothing memoised): build the recipe read from stdin, counting the DARE
# solves of scipy that mpc_model calls, and print them with one step's torque.
CHILD = textwrap.dedent("""
    import pickle, sys
    import numpy as np
    from belt_core import memo, mpc_model
    real, calls = mpc_model.solve_dare, []
    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)
    mpc_model.solve_dare = counted
    recipe = pickle.loads(sys.stdin.buffer.read())
    ctrl = recipe.build()
    r = ctrl.compute(0.0, np.array([0.002, -0.05]), 0.0)
    print(len(calls), memo.solves(), repr(r.u))
""")


def build_elsewhere(recipe):
    out = subprocess.run([sys.executable, '-c', CHILD], input=pickle.dumps(recipe),
                         capture_output=True, timeout=60, check=True)
    dare, solves, u = out.stdout.decode().split()
    return int(dare), int(solves), float(u)


@pytest.mark.parametrize('delay', [0.0, 0.002])
def test_a_recorded_recipe_builds_elsewhere_without_a_riccati_solve(delay):
    plain = controllers.Recipe('mpc', 'wrist_belt', PLANT,
                               {'r_du': 0.123 + delay}, delay, 0.001)
    recorded, ctrl = plain.build_recorded()
    assert recorded == plain and len(recorded.solved) >= 1
    here = ctrl.compute(0.0, np.array([0.002, -0.05]), 0.0).u
    assert build_elsewhere(recorded) == (0, 0, here)
    dare, solves, u = build_elsewhere(plain)  # the same recipe without its solutions
    assert dare >= 1 and solves >= 1 and u == here
