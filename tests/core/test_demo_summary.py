"""belt_demo's summary of the physical run: one line per reset transient, the controller in
charge named from the swaps, the torsion read at the right samples, the loop's counters."""

from types import SimpleNamespace

from belt_bringup.demo import physical_summary
import numpy as np


def test_physical_summary_names_each_transient_and_reads_the_loop():
    t = np.arange(0.0, 2.0, 0.001)  # s, stamp of each state
    alpha = np.zeros_like(t)
    alpha_dot = np.zeros_like(t)
    for start in (0.1, 1.1):  # two resets to 3 mrad, each decaying with a 10 ms time constant
        on = t >= start - 1e-9
        alpha[on] = 0.003 * np.exp(-(t[on] - start) / 0.01)
        alpha_dot[on] = -alpha[on] / 0.01
    effort = np.where(t >= 1.1 - 1e-9, -2.0, 1.0)  # N*m
    data = SimpleNamespace(state={'stamp': t, 'log': t + 0.004, 'alpha': alpha,
                                  'alpha_dot': alpha_dot, 'effort': effort})
    # The probe notes each reset once its service call returned: 2-3 ms after the reset's
    # first sample. Cut at those times, a segment would end on the next reset's 3 mrad.
    events = [(0.103, 'reset'), (1.05, 'swap->smc'), (1.102, 'reset')]
    loop = {'cycles_total': 2000, 'overruns_total': 3, 'skipped_ticks_total': 4,
            'late_p99_ms': 0.2, 'late_worst_ms': 1.5, 'scheduling': 'SCHED_OTHER'}
    floors = [{'probe': 'bare loop', 'policy': 'SCHED_FIFO 50', 'share': 0.0015,
               'deadlines': 2000},
              {'probe': 'cyclictest', 'when': 'beside the run', 'policy': 'SCHED_FIFO 50',
               'share': 0.0005, 'deadlines': 2150}]
    lines = physical_summary(data, events, loop, floors)
    assert len(lines) == 4
    assert lines[0].startswith('mpc: peak torsion 3.00 mrad after the reset')
    assert lines[1].startswith('smc: peak torsion 3.00 mrad after the reset')
    # 20 ms after the peak: 3 mrad * exp(-2) = 0.406 mrad (printed to 1 urad).
    assert f'{0.003 * np.exp(-2.0) * 1e3:.3f} mrad 20 ms later' in lines[0]
    # The end of the first segment is its own last sample (1.099 s: 3 mrad * exp(-99.9)).
    assert '0.000 mrad at the end (1.00 s)' in lines[0], lines[0]
    assert '1000 states recorded' in lines[0] and '900 states recorded' in lines[1]
    assert 'peak torque 1.00 N*m' in lines[0] and 'peak torque 2.00 N*m' in lines[1]
    assert '2000 cycles, 3 overruns, 4 skipped ticks (0.35 % missed)' in lines[2]
    assert lines[3] == ("the machine's floor (1 kHz, same policy): bare loop just before, "
                        'SCHED_FIFO 50: 0.15 % of 2000 deadlines missed; cyclictest beside the '
                        'run, SCHED_FIFO 50: 0.05 % of 2150 deadlines missed')
