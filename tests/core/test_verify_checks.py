"""The fault suite's own judges (belt_verify), on hand-made records: each can say no.

A check of the harness that cannot fail proves nothing; these feed it what a wrong behaviour
would leave in the probe's records and expect it to object.
"""

from types import SimpleNamespace

from belt_verify.common import plant_kept_publishing
from belt_verify.parameters import chain_violations

N = 5  # horizon


def steps(*spec):
    """Status rows (stamp, status, u, message, wall) from (status, move k or None)."""
    rows = []
    for i, (status, k) in enumerate(spec):
        msg = {'fallback_shifted': f'OSQP status x after 60 iterations: move {k} of the '
                                   'previous plan',
               'fallback_safe': 'OSQP status x after 60 iterations: no plan left, saturated '
                                'LQR safe law'}.get(status, '')
        rows.append((i, status, 0.0, msg, float(i)))
    return rows


def test_the_fallback_chain_in_order_passes():
    ok = steps(('fallback_safe', None), ('solved', None), ('fallback_shifted', 1),
               ('fallback_shifted', 2), ('solved_inaccurate', None), ('fallback_shifted', 1),
               ('fallback_shifted', 2), ('fallback_shifted', 3), ('fallback_shifted', 4),
               ('fallback_safe', None), ('fallback_safe', None), ('solved', None))
    assert chain_violations(ok, N) == []


def test_steps_outside_the_chain_are_not_judged():
    assert chain_violations(steps(('solved', None), ('stale_state', None),
                                  ('fallback_safe', None)), N) == []


def test_the_safe_law_while_a_plan_is_left_is_a_violation():
    assert chain_violations(steps(('solved', None), ('fallback_safe', None)), N)
    assert chain_violations(steps(('solved', None), ('fallback_shifted', 1),
                                  ('fallback_safe', None)), N)


def test_a_skipped_or_repeated_move_is_a_violation():
    assert chain_violations(steps(('solved', None), ('fallback_shifted', 2)), N)
    assert chain_violations(steps(('solved', None), ('fallback_shifted', 1),
                                  ('fallback_shifted', 1)), N)


def test_a_move_beyond_the_horizon_or_after_the_safe_law_is_a_violation():
    moves = [('solved', None)] + [('fallback_shifted', k) for k in range(1, N + 1)]
    assert chain_violations(steps(*moves), N)
    assert chain_violations(steps(('fallback_safe', None), ('fallback_shifted', 1)), N)


def probe_with(states):
    return SimpleNamespace(states=states)


def test_plant_kept_publishing_needs_each_third_increasing_stamps_and_a_tenth_of_the_rate():
    # 1 s window, 1 kHz nominal: 1000 states, or 200 (a thin stream), pass
    full = [(k * 10**6, 0.0, 0.0, 0.0, k * 1e-3) for k in range(1000)]
    assert plant_kept_publishing(probe_with(full), 0.0, 1.0)
    thin = full[::5]
    assert plant_kept_publishing(probe_with(thin), 0.0, 1.0)
    # 10x too few (50 states/s), a last third empty (died), stamps restarting: fail
    assert not plant_kept_publishing(probe_with(full[::20]), 0.0, 1.0)
    assert not plant_kept_publishing(probe_with(full[:600]), 0.0, 1.0)
    restarted = full[:500] + [(k * 10**6, 0.0, 0.0, 0.0, 0.5 + k * 1e-3) for k in range(500)]
    assert not plant_kept_publishing(probe_with(restarted), 0.0, 1.0)
