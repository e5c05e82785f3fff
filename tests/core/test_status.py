"""belt_core.status: status documents at their own rate carry every step of their window."""

import json
import math

from belt_core import status

import pytest


def _step(k):
    return (k * 1_000_000, 'solved' if k % 3 else 'fallback_shifted', 'qp', 0.1 * k,
            -0.01 * k, 1e-5 * k, k, None if k == 4 else 2.0 * k, 0.0, 1e-4, f'm{k}' if k % 3 == 0
            else '')


def test_steps_per_status_rounds_and_clamps():
    assert status.steps_per_status(1000.0, 50.0) == 20
    assert status.steps_per_status(100.0, 50.0) == 2
    assert status.steps_per_status(250.0, 100.0) == 2  # round(2.5) = 2 (banker's rounding)
    assert status.steps_per_status(100.0, 1000.0) == 1  # at or above the rate: every step
    assert status.steps_per_status(10000.0, 0.1) == status.MAX_STEPS
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            status.steps_per_status(100.0, bad)
        with pytest.raises(ValueError):
            status.steps_per_status(bad, 50.0)


def test_window_is_due_every_n_steps_and_round_trips_through_json():
    w = status.StatusWindow(steps=5)
    due = [w.add(*_step(k)) for k in range(12)]
    # Due at the 5th step; the caller takes the document then (here: not until the end).
    assert due[:4] == [False] * 4 and all(due[4:])
    w = status.StatusWindow(steps=5)
    docs = []
    for k in range(12):
        if w.add(*_step(k)):
            docs.append(json.loads(json.dumps(w.doc())))
    docs.append(json.loads(json.dumps(w.doc())))  # the 2 steps left (a flush)
    assert w.doc() is None and w.documents == 3
    assert [d['steps'] for d in docs] == [5, 5, 2]
    rows = [r for d in docs for r in status.expand(d)]
    assert rows == [dict(zip(status.FIELDS, _step(k))) for k in range(12)]
    # The top level is the window's last step, as a one-step document of earlier versions.
    last = {k: v for k, v in docs[1].items() if k not in ('steps', 'window')}
    assert last == dict(zip(status.FIELDS, _step(9)))


def test_one_step_documents_of_earlier_versions_expand_to_themselves():
    old = dict(zip(status.FIELDS, _step(7)))
    assert status.expand(old) == [old]


@pytest.mark.parametrize('doc', [
    None, 3, 'text', [1, 2],
    {'status': 'ok', 'window': 'x'},
    {'status': 'ok', 'window': {'stamp_ns': [1, 2]}},  # columns missing
    {'status': 'ok', 'window': {f: [1] for f in status.FIELDS} | {'u': [1, 2]}},  # lengths
    {'status': 'ok', 'window': {f: [] for f in status.FIELDS}},
])
def test_hostile_documents_never_raise(doc):
    rows = status.expand(doc)
    if isinstance(doc, dict):
        assert rows == [{'status': 'ok'}]
    else:
        assert rows == []


def test_a_shorter_first_window_staggers_the_documents():
    a, b = status.StatusWindow(steps=4), status.StatusWindow(steps=4, first=2)
    due_a, due_b = [], []
    for k in range(12):
        if a.add(*_step(k)):
            due_a.append(k)
            a.doc()
        if b.add(*_step(k)):
            due_b.append(k)
            b.doc()
    assert due_a == [3, 7, 11] and due_b == [1, 5, 9]
    assert status.StatusWindow(steps=4, first=0)._due == 1  # at least one step
