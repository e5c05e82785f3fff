"""How belt_identify's error grows with noise and shrinks with duration (docs/identify.md).

    python bench/identify_accuracy.py [--set paper|wrist_belt|both] [--seed 1]

For each case: the headless simulator driven by belt_excite's schedule for that set (20 % free
decay from the set's initial twist, 60 % multisine, 20 % free decay), published as the plant
node does, measurement noise k x the base level of the set, then the output-error fit. Prints
a Markdown table: the worst relative error over omega0_sq, mu, k2, k3, b (and which one), the
largest |error| / (95 % half-width) and the CPU time of the fit.
"""

import argparse
import sys
import time

import numpy as np

BASE_NOISE = {'paper': (1e-3, 1e-2), 'wrist_belt': (1e-5, 1e-2)}
CASES = [(10.0, 0.0), (10.0, 1.0), (10.0, 3.0), (10.0, 10.0), (3.0, 1.0), (5.0, 1.0)]


def one(which, duration, k, seed):
    from belt_analysis import identify as idf
    from belt_bringup.excite import SETS
    from belt_core.excitation import ExcitationController
    from belt_core.excitation import ExcitationParams
    from belt_core.params import PAPER_PLANT
    from belt_core.params import WRIST_BELT
    from belt_core.scenario import Scenario
    from belt_core.simulate import simulate
    s = SETS[which]
    plant = PAPER_PLANT if which == 'paper' else WRIST_BELT.to_plant()
    exc = ExcitationParams(decay_time=0.2 * duration, excite_time=0.6 * duration,
                           ts=1.0 / s['rate_hz'], **s['excite'])
    sc = Scenario(plant=plant, x0=(s['alpha0'], 0.0), duration=duration, name='id')
    res = simulate(sc, ExcitationController(plant, exc))
    noise = tuple(k * n for n in BASE_NOISE[which])
    data = idf.joint_data_from_sim(res, noise, np.random.default_rng(seed))
    c0 = time.process_time()
    fit, _ = idf.identify(data)
    cpu = time.process_time() - c0
    names = ('omega0_sq', 'mu', 'k2', 'k3', 'b')
    err = {n: abs(fit.value(n) - getattr(plant, n)) / abs(getattr(plant, n)) for n in names}
    z = max(abs(fit.value(n) - getattr(plant, n)) / max(fit.ci95(n), 1e-300) for n in names)
    worst = max(err, key=err.get)
    return noise, err, worst, z, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--set', choices=('paper', 'wrist_belt', 'both'), default='both')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--cases', default=None,
                    help='DURATION:NOISE_FACTOR,... (default: the table of docs/identify.md)')
    ap.add_argument('--no-header', action='store_true')
    args = ap.parse_args(argv)
    cases = CASES if not args.cases else [tuple(float(v) for v in c.split(':'))
                                          for c in args.cases.split(',')]
    sets = ('paper', 'wrist_belt') if args.set == 'both' else (args.set,)
    from belt_analysis.identify import IdentificationError
    if not args.no_header:
        print('| set | duration [s] | noise alpha / alpha_dot | worst error (coefficient) | '
              'omega0_sq | mu | k2 | k3 | b | max abs(err)/ci95 | fit CPU [s] |')
        print('|---|---|---|---|---|---|---|---|---|---|---|')
    for which in sets:
        for duration, k in cases:
            try:
                noise, err, worst, z, cpu = one(which, duration, k, args.seed)
            except IdentificationError as exc:
                print(f'| {which} | {duration:g} | x{k:g} | refused: {exc} |' + ' |' * 7,
                      flush=True)
                continue
            cells = ' | '.join(f'{100 * err[n]:.2g} %' for n in
                               ('omega0_sq', 'mu', 'k2', 'k3', 'b'))
            print(f'| {which} | {duration:g} | {noise[0]:.2g} rad / {noise[1]:.2g} rad/s | '
                  f'{100 * err[worst]:.2g} % ({worst}) | {cells} | {z:.2f} | {cpu:.1f} |',
                  flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
