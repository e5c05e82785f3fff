"""Benchmark of the MPC step (a script, no assertions): python bench/bench_mpc.py [--quick].

Prints Markdown tables:
1. The full MpcController.compute() step (linearise, update, solve, extract) on the paper
   scenario closed loop (x0 = [pi/3, -2], Ts = 10 ms, paper settings, N = 5 / 20 / 50), next to
   OSQP's own reported update+solve time for the same QP, the same step through OSQP's public
   Python API, and the same QP written the way a typical user would (cvxpy Parameters, solver
   OSQP, same tolerances) replayed on the same states: ratios against ours.
2. The step called once per 10 ms period with idle time in between (as an executor calls it).
3. 'current' (paper) vs 'trajectory' (RTI-style) linearisation: quality and cost.
4. Real-time factor of the headless closed loop (belt_core.simulate: plant at 1 kHz with 10
   RK4 sub-steps, MPC N = 20 at Ts = 10 ms and 1 ms), with the plant integrator's share.
Timings depend on the machine; run it on a quiet one.
"""

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'src',
                                'belt_core'))

from belt_core.model import disturbance_accel  # noqa: E402
from belt_core.mpc import augmented_model  # noqa: E402
from belt_core.mpc import MPC_PRESETS  # noqa: E402
from belt_core.mpc import MpcController  # noqa: E402
from belt_core.params import PAPER_PLANT  # noqa: E402
from belt_core.plant import PlantSim  # noqa: E402

X0 = (math.pi / 3, -2.0)


def pct(a, q):
    """Percentile in microseconds."""
    return float(np.percentile(np.asarray(a), q)) * 1e6


def run_closed_loop(params, steps, public_api=False):
    """Paper scenario closed loop; per-step wall time, OSQP's own time, states, results."""
    ctrl = MpcController(PAPER_PLANT, params)
    if public_api:
        ctrl._ext = None
    sim = PlantSim(PAPER_PLANT, X0, params.ts, substeps=10)
    wall, own, states, results = [], [], [], []
    for _ in range(steps):
        x = sim.measure()
        u_prev = sim.u
        t0 = time.perf_counter()
        res = ctrl.compute(sim.t, x, u_prev)
        wall.append(time.perf_counter() - t0)
        info = ctrl._solver._solver.info
        own.append(info.update_time + info.solve_time + info.polish_time)
        states.append((x.copy(), u_prev))
        results.append(res)
        sim.step(res.u)
    return np.array(wall), np.array(own), states, results


def cvxpy_step_factory(params):
    """The same sparse delta-u QP in cvxpy with Parameters (a typical user's version)."""
    import cvxpy as cp
    n_h = params.horizon
    ab = cp.Parameter((3, 3))
    bb = cp.Parameter(3)
    eb = cp.Parameter(3)
    xi0 = cp.Parameter(3)
    xi = cp.Variable((n_h + 1, 3))
    du = cp.Variable(n_h)
    s = cp.Variable((n_h, 2))
    cost = 0
    cons = [xi[0] == xi0, s >= 0]
    for i in range(n_h):
        cons.append(xi[i + 1] == ab @ xi[i] + bb * du[i] + eb)
        cons += [cp.abs(du[i]) <= params.du_max, cp.abs(xi[i + 1, 2]) <= PAPER_PLANT.u_max,
                 cp.abs(xi[i + 1, 0]) <= params.alpha_max + s[i, 0],
                 cp.abs(xi[i + 1, 1]) <= params.alpha_dot_max + s[i, 1]]
        if i + 1 < n_h:
            cost += params.q_alpha * cp.square(xi[i + 1, 0])
            cost += params.q_alpha_dot * cp.square(xi[i + 1, 1])
        cost += params.r_du * cp.square(du[i])
    cost += params.f_alpha * cp.square(xi[n_h, 0]) + params.f_alpha_dot * cp.square(xi[n_h, 1])
    cost += params.soft_penalty * (cp.sum(s) + cp.sum_squares(s))
    prob = cp.Problem(cp.Minimize(cost), cons)

    def step(x, u_prev):
        w = disturbance_accel(PAPER_PLANT)
        a, b, e = augmented_model(PAPER_PLANT, params.ts, x, w, params.discretization)
        ab.value, bb.value, eb.value = a, b, e
        xi0.value = np.array([x[0], x[1], u_prev])
        prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=params.eps_abs,
                   eps_rel=params.eps_rel, max_iter=params.max_iter,
                   polishing=params.polishing, verbose=False)
        return float(du.value[0]) if du.value is not None else math.nan

    return step


def table_step(horizons, steps, cvx_steps):
    print('## Full MPC step, paper scenario closed loop (paper settings, Ts = 10 ms)\n')
    print(f'{steps} steps per horizon; cvxpy replayed on the first {cvx_steps} states.\n')
    print('| N | ours p50 / p99 / max (us) | OSQP own update+solve p50 (us) | ours / OSQP own '
          '| public-API step p50 (us) | cvxpy+OSQP p50 (us) | cvxpy / ours | max iter '
          '| failed solves | max abs(du - du_cvxpy) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for n_h in horizons:
        params = MPC_PRESETS['paper'](PAPER_PLANT).replace(horizon=n_h)
        wall, own, states, results = run_closed_loop(params, steps)
        pub, _, _, _ = run_closed_loop(params, steps, public_api=True)
        step = cvxpy_step_factory(params)
        cvx, diff = [], 0.0
        for (x, u_prev), res in zip(states[:cvx_steps], results[:cvx_steps]):
            t0 = time.perf_counter()
            du0 = step(x, u_prev)
            cvx.append(time.perf_counter() - t0)
            diff = max(diff, abs(du0 - (res.u - u_prev)))
        cvx = cvx[1:]  # the first cvxpy call compiles the problem
        failed = sum(r.status not in ('solved', 'solved_inaccurate') for r in results)
        its = max(r.iterations for r in results)
        print(f'| {n_h} | {pct(wall, 50):.0f} / {pct(wall, 99):.0f} / {wall.max() * 1e6:.0f} '
              f'| {pct(own, 50):.0f} | {pct(wall, 50) / pct(own, 50):.2f} | {pct(pub, 50):.0f} '
              f'| {pct(cvx, 50):.0f} | {pct(cvx, 50) / pct(wall, 50):.0f} | {its} | {failed} '
              f'| {diff:.1e} |')
    print()


def table_idle(horizons, steps):
    print('## Step called once per 10 ms period (sleep to the next boundary, then compute)\n')
    print('| N | back-to-back p50 / p99 (us) | periodic p50 / p99 / max (us) |')
    print('|---|---|---|')
    period = 0.01
    for n_h in horizons:
        params = MPC_PRESETS['paper'](PAPER_PLANT).replace(horizon=n_h)
        wall, _, states, _ = run_closed_loop(params, steps)
        ctrl = MpcController(PAPER_PLANT, params)
        periodic = []
        for x, u_prev in states:
            now = time.monotonic()
            time.sleep(period - (now % period))
            t0 = time.perf_counter()
            ctrl.compute(0.0, x, u_prev)
            periodic.append(time.perf_counter() - t0)
        periodic = np.array(periodic)
        print(f'| {n_h} | {pct(wall, 50):.0f} / {pct(wall, 99):.0f} | {pct(periodic, 50):.0f} / '
              f'{pct(periodic, 99):.0f} / {periodic.max() * 1e6:.0f} |')
    print()


def settling(t, sig, band):
    """First time after which |sig| stays inside band (None if never)."""
    out = np.abs(sig) > band
    if not out.any():
        return 0.0
    if out[-1]:
        return None
    return float(t[np.nonzero(out)[0][-1] + 1])


def table_linearisation(steps):
    print("## Linearisation: 'current' (paper) vs 'trajectory' (RTI-style), paper scenario\n")
    print('| preset | linearization | IAE (rad s) | settling 0.01 rad (s) | alpha at end (rad) '
          '| step p50 / p99 (us) |')
    print('|---|---|---|---|---|---|')
    for preset in ('paper', 'recommended'):
        for lin in ('current', 'trajectory'):
            params = MPC_PRESETS[preset](PAPER_PLANT).replace(linearization=lin)
            wall, _, states, _ = run_closed_loop(params, steps)
            alpha = np.array([s[0][0] for s in states])
            t = np.arange(len(alpha)) * params.ts
            iae = float(np.sum(np.abs(alpha)) * params.ts)
            ts = settling(t, alpha, 0.01)
            ts_txt = 'not settled' if ts is None else f'{ts:.2f}'
            print(f'| {preset} | {lin} | {iae:.4f} | {ts_txt} | {alpha[-1]:.2e} '
                  f'| {pct(wall, 50):.0f} / {pct(wall, 99):.0f} |')
    print()


def table_realtime(duration):
    """Simulated seconds per wall second of simulate(), and what the plant alone costs."""
    from belt_core.controllers import make_controller
    from belt_core.scenario import paper_scenario
    from belt_core.simulate import simulate
    sc = paper_scenario(duration=duration)

    def timed(ctrl):
        t0 = time.perf_counter()
        simulate(sc, ctrl)
        return time.perf_counter() - t0

    plant_only = min(timed(None) for _ in range(3))
    print(f'### Headless closed loop, real-time factor ({duration:g} s paper scenario, plant '
          f'1 kHz x 10 RK4 sub-steps)\n')
    print('| controller | Ts | wall [s] | real-time factor | plant integrator share |')
    print('|---|---|---:|---:|---:|')
    print(f'| open loop (plant only) | - | {plant_only:.3f} | {duration / plant_only:.0f}x | '
          '100 % |')
    for preset, ts in (('recommended', 0.01), ('recommended', 0.001), ('paper', 0.01)):
        over = {'ts': ts}
        if preset == 'paper':
            over['horizon'] = 20
        wall = min(timed(make_controller('mpc', preset, sc.plant, **over)) for _ in range(2))
        label = f'MPC {preset}, N = 20'
        print(f'| {label} | {ts * 1e3:g} ms | {wall:.3f} | {duration / wall:.0f}x | '
              f'{100.0 * plant_only / wall:.0f} % |')
    print()


def main(argv=None):
    """Print the benchmark tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short smoke run')
    args = ap.parse_args(argv)
    if args.quick:
        horizons, steps, cvx_steps, idle_steps = (5, 20), 200, 30, 50
    else:
        horizons, steps, cvx_steps, idle_steps = (5, 20, 50), 1000, 300, 500
    import osqp
    print(f'python {sys.version.split()[0]}, numpy {np.__version__}, osqp {osqp.__version__}, '
          f'cpus {os.cpu_count()}{", QUICK run" if args.quick else ""}\n')
    table_step(horizons, steps, cvx_steps)
    table_idle(horizons, idle_steps)
    table_linearisation(steps)
    table_realtime(2.0 if args.quick else 10.0)


if __name__ == '__main__':
    main()
