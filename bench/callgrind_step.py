"""Instructions per closed-loop step, for valgrind's callgrind (load-independent; no timing).

    valgrind --tool=callgrind --trace-children=yes --collect-atstart=no \\
        --toggle-collect=functools_reduce .venv/bin/python bench/callgrind_step.py IMPL K WHAT

IMPL: reference | compiled (step_impl of the MPC and the plant); WHAT: mpc (MpcController
compute + plant step) | plant (plant step only). Preset wrist_belt (N = 20, Ts = 1 ms) from
x0 = [0.02, -2]: 300 warm-up steps, then K steps inside functools.reduce, so that
``--toggle-collect=functools_reduce`` counts exactly those (--trace-children: the venv's
start-up re-executes the interpreter once). Divide callgrind's "Collected" by K; a
``callgrind_annotate --inclusive=yes`` of the output file splits it by function.
"""

import functools
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'src',
                                'belt_core'))

from belt_core.mpc import MPC_PRESETS  # noqa: E402
from belt_core.mpc import MpcController  # noqa: E402
from belt_core.params import WRIST_BELT  # noqa: E402
from belt_core.plant import PlantSim  # noqa: E402


def main(argv):
    if argv[:1] in (['-h'], ['--help']):
        print(__doc__)
        return 0
    if (len(argv) != 3 or argv[0] not in ('reference', 'compiled')
            or argv[2] not in ('mpc', 'plant') or not argv[1].isdigit()):
        print(__doc__, file=sys.stderr)
        return 2
    impl, k_steps, what = argv[0], int(argv[1]), argv[2]
    plant = WRIST_BELT.to_plant()
    params = MPC_PRESETS['wrist_belt'](plant).replace(step_impl=impl)
    ctrl = MpcController(plant, params)
    sim = PlantSim(plant, (0.02, -2.0), params.ts, step_impl=impl)
    for _ in range(300):
        sim.step(ctrl.compute(sim.t, sim.measure(), sim.u).u)

    def mpc_step(acc, i):
        return sim.step(ctrl.compute(sim.t, sim.measure(), sim.u).u)

    def plant_step(acc, i):
        return sim.step(0.1)

    functools.reduce(mpc_step if what == 'mpc' else plant_step, range(k_steps), None)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
