"""The physical belt at Ts = 1 ms, headless: the wrist_belt presets, with and without an input
delay and its compensation (the table of docs/results.md, "The physical belt at 1 kHz"), and
the paper scenario at 100 Hz with one plant tick of delay, the least a separate controller
node's command waits (the default of the nodes' ``delay_compensation``, docs/nodes.md).

    python bench/wrist_belt_results.py

Scenario: the wrist_belt set (69.5 Hz torsion mode), a 3 mrad torsion at rest, a 1 N*m
load-torque step at 0.1 s, 0.3 s. Deterministic (no noise).
"""

from belt_analysis.metrics import metrics_of
from belt_core.controllers import CONTROLLER_KINDS
from belt_core.controllers import make_controller
from belt_core.delay import compensated
from belt_core.delay import compensated_for
from belt_core.disturbance import Disturbance
from belt_core.params import WRIST_BELT
from belt_core.scenario import PAPER_SCENARIO
from belt_core.scenario import Scenario
from belt_core.simulate import simulate
import numpy as np

PLANT = WRIST_BELT.to_plant()
SCENARIO = Scenario(plant=PLANT, x0=(0.003, 0.0), duration=0.3,
                    disturbance=Disturbance(load_step_torque=1.0, load_step_time=0.1),
                    name='wrist_belt_1khz')


def row(label, res):
    m = metrics_of(res)
    st = res.solve_time
    p50 = f'{np.median(st) * 1e3:.3f}' if st.size else '-'
    print(f'| {label} | {m.iae * 1e3:.4f} | '
          f'{abs(res.x[res.t <= 0.1, 0][-1]) * 1e3:.4f} | {m.final_abs_alpha * 1e3:.4f} | '
          f'{m.tv_u:.2f} | {p50} |')


def main():
    print('| controller (delay) | IAE [mrad*s] | abs(alpha) at 0.1 s [mrad] | '
          'abs(alpha(T)) [mrad] | TV(u) [N*m] | step p50 [ms] |')
    print('|---|---|---|---|---|---|')
    row('open loop', simulate(SCENARIO))
    for kind in CONTROLLER_KINDS:
        for d in (0, 1, 2):
            sc = SCENARIO.replace(input_delay_ticks=d)
            row(f'{kind} wrist_belt ({d} ms)',
                simulate(sc, make_controller(kind, 'wrist_belt', PLANT)))
            if d:
                ctrl = compensated(make_controller(kind, 'wrist_belt', PLANT), PLANT, d,
                                   sc.plant_dt, sc.substeps)
                row(f'{kind} wrist_belt ({d} ms, compensated)', simulate(sc, ctrl))
    # The nodes' parameter (delay in s, prediction on the controller's grid) on the paper set.
    print('\n| controller (delay) | IAE [rad*s] | abs(alpha(T)) [rad] | TV(u) [N*m] |')
    print('|---|---|---|---|')
    paper = PAPER_SCENARIO.plant
    for kind in CONTROLLER_KINDS:
        for d in (0, 1, 2):
            sc = PAPER_SCENARIO.replace(input_delay_ticks=d)
            runs = [('', make_controller(kind, 'paper', paper))]
            if d:
                runs.append((', compensated', compensated_for(
                    make_controller(kind, 'paper', paper), paper, d * sc.plant_dt,
                    runs[0][1].params.ts)))
            for tag, ctrl in runs:
                m = metrics_of(simulate(sc, ctrl))
                print(f'| {kind} paper at 100 Hz ({d} ms{tag}) | {m.iae:.4f} | '
                      f'{m.final_abs_alpha:.2e} | {m.tv_u:.2f} |')


if __name__ == '__main__':
    main()
