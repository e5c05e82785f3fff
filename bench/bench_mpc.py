"""Benchmark of the MPC step (a script, no assertions): python bench/bench_mpc.py [--quick].

Prints Markdown tables:
1. The full MpcController.compute() step (linearise, build, solve, extract) in the closed loop
   of the paper set (paper preset, Ts = 10 ms) and of the physical wrist_belt set (recommended
   preset, Ts = 1 ms), N = 5 / 20 / 50, on each backend (daqp, osqp), next to the solver's own
   update+solve time and the same QP written the way a typical user would (cvxpy Parameters,
   solver OSQP, same tolerances) replayed on the same states: ratios against ours.
2. The step called once per 10 ms period with idle time in between (as an executor calls it).
3. 'current' (paper) vs 'trajectory' (RTI-style) linearisation: quality and cost.
4. Where the physical belt's step goes (wrist_belt preset, N = 20, Ts = 1 ms): each section's
   wall and CPU time, the same QP repeated (the machine's own spread on identical work) and a
   pure-Python reference loop (the interpreter's speed on this machine).
5. Real-time factor of the headless closed loop (belt_core.simulate: plant at 1 kHz with 10
   RK4 sub-steps, MPC N = 20 at Ts = 10 ms and 1 ms), with the plant integrator's share, on
   the reference (numpy / Python) step and loop, the compiled (belt_native) step in the
   Python loop, and the compiled step in the C loop, and a short robustness study on the
   reference and the compiled path.
6. The compiled step (step_impl='compiled') against the reference and against the same QP
   handed to daqp.solve in one call, timed in the same run: the issue-22 ratios; and where
   its p99 comes from (steps with constraints active against the others, and each step's
   least time over replays: the spread of the work without most of the machine's).
Timings depend on the machine; run it on a quiet one.
"""

import argparse
import contextlib
import math
import subprocess
import os
import sys
import time

import numpy as np

for _pkg in ('belt_core', 'belt_ros'):
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'src', _pkg))

from belt_core import mpc as mpc_module  # noqa: E402
from belt_core.model import disturbance_accel  # noqa: E402
from belt_core.mpc import augmented_model  # noqa: E402
from belt_core.mpc import lqr_delta_u  # noqa: E402
from belt_core.mpc import MPC_PRESETS  # noqa: E402
from belt_core.mpc import MpcController  # noqa: E402
from belt_core.params import PAPER_PLANT  # noqa: E402
from belt_core.params import WRIST_BELT  # noqa: E402
from belt_core.plant import PlantSim  # noqa: E402
from belt_core.stats import percentile  # noqa: E402
from belt_core.gcpause import GcPauses  # noqa: E402

X0 = (math.pi / 3, -2.0)


def pct(a, q):
    """Percentile in microseconds."""
    return percentile(a, q) * 1e6


SETS = {  # name: (plant, preset, Ts, x0): the paper scenario and the physical belt at 1 kHz
    'paper': (PAPER_PLANT, 'paper', 0.01, X0),
    'wrist_belt': (WRIST_BELT.to_plant(), 'recommended', 0.001, (0.02, -2.0)),
}


def set_params(name, **changes):
    plant, preset, ts, x0 = SETS[name]
    return plant, MPC_PRESETS[preset](plant).replace(ts=ts, **changes), x0


@contextlib.contextmanager
def reference_everywhere():
    """Inside: every step_impl='compiled' resolves to the reference (belt_core.native), for
    code that builds its own controllers and plants (the robustness study)."""
    from belt_core import native
    native.kernels()
    saved = dict(native._state)
    native._state.update(kernels=None, told=True, why='benchmark: the reference path')
    try:
        yield
    finally:
        native._state.clear()
        native._state.update(saved)


def run_closed_loop(params, steps, public_api=False, plant=PAPER_PLANT, x0=X0, gc_pauses=None):
    """Closed loop; per-step wall time, the solver's own time, states, results.

    ``gc_pauses`` (a ``belt_core.gcpause.GcPauses``): counts the garbage collections that ran
    during the loop (the plant's steps included)."""
    ctrl = MpcController(plant, params)
    if public_api:
        ctrl.qp._ext = None
    sim = PlantSim(plant, x0, params.ts, substeps=10)
    wall, own, states, results = [], [], [], []
    if gc_pauses is not None:
        gc_pauses.install()
    try:
        for _ in range(steps):
            x = sim.measure()
            u_prev = sim.u
            t0 = time.perf_counter()
            res = ctrl.compute(sim.t, x, u_prev)
            wall.append(time.perf_counter() - t0)
            own.append(ctrl.last_solution.solver_time)
            states.append((x.copy(), u_prev))
            results.append(res)
            sim.step(res.u)
    finally:
        if gc_pauses is not None:
            gc_pauses.uninstall()
    return np.array(wall), np.array(own), states, results


def cvxpy_step_factory(params, plant=PAPER_PLANT):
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
        cons += [cp.abs(du[i]) <= params.du_max, cp.abs(xi[i + 1, 2]) <= plant.u_max,
                 cp.abs(xi[i + 1, 0]) <= params.alpha_max + s[i, 0],
                 cp.abs(xi[i + 1, 1]) <= params.alpha_dot_max + s[i, 1]]
        if i + 1 < n_h:
            cost += params.q_alpha * cp.square(xi[i + 1, 0])
            cost += params.q_alpha_dot * cp.square(xi[i + 1, 1])
        cost += params.r_du * cp.square(du[i])
    if params.terminal == 'riccati':
        cost += cp.quad_form(xi[n_h], cp.psd_wrap(lqr_delta_u(plant, params)[0]))
    else:
        cost += (params.f_alpha * cp.square(xi[n_h, 0])
                 + params.f_alpha_dot * cp.square(xi[n_h, 1]))
    cost += params.soft_penalty * (cp.sum(s) + cp.sum_squares(s))
    prob = cp.Problem(cp.Minimize(cost), cons)

    def step(x, u_prev):
        w = disturbance_accel(plant)
        a, b, e = augmented_model(plant, params.ts, x, w, params.discretization)
        ab.value, bb.value, eb.value = a, b, e
        xi0.value = np.array([x[0], x[1], u_prev])
        prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=params.eps_abs,
                   eps_rel=params.eps_rel, max_iter=params.max_iter,
                   polishing=params.polishing, verbose=False)
        return float(du.value[0]) if du.value is not None else math.nan

    return step


def table_step(horizons, steps, cvx_steps):
    print('## Full MPC step in the closed loop, paper and physical (wrist_belt) sets\n')
    print(f'{steps} steps per row; cvxpy (solver OSQP, same eps) replayed on the first '
          f'{cvx_steps} states. paper: preset paper, Ts = 10 ms, x0 = [pi/3, -2]; wrist_belt: '
          'preset recommended, Ts = 1 ms, x0 = [0.02, -2]. "solver own" is the backend\'s '
          'update + solve calls (DAQP: timed around them; OSQP: its reported update, solve and '
          'polish times); the full step adds linearisation, condensing / gathering and '
          'extraction. "max |du - du_ref|": first move against DAQP in the same run. "gc": '
          "Python's garbage collections during the row's closed loop (count, longest pause; "
          'belt_core.gcpause).\n')
    print('| set | solver | N | full step p50 / p99 / max (us) | solver own p50 / p99 (us) '
          '| full / own (p50) | cvxpy+OSQP p50 (us) | cvxpy / ours | max iter '
          '| not solved | max abs(du - du_daqp) | gc |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|')
    for name in SETS:
        for n_h in horizons:
            ref = None
            for solver in ('daqp', 'osqp'):
                plant, params, x0 = set_params(name, horizon=n_h, solver=solver)
                pauses = GcPauses()
                wall, own, states, results = run_closed_loop(params, steps, plant=plant, x0=x0,
                                                             gc_pauses=pauses)
                if ref is None:
                    ref = (states, results)
                    step = cvxpy_step_factory(params, plant)
                    cvx = []
                    for x, u_prev in states[:cvx_steps]:
                        t0 = time.perf_counter()
                        step(x, u_prev)
                        cvx.append(time.perf_counter() - t0)
                    cvx = cvx[1:]  # the first cvxpy call compiles the problem
                # Replay the reference run's states on this solver, warm, in order.
                ctrl = MpcController(plant, params)
                diff = max(abs(ctrl.compute(0.0, x, u).du - r.du)
                           for (x, u), r in zip(*ref))
                failed = sum(r.status != 'solved' for r in results)
                its = max(r.iterations for r in results)
                print(f'| {name} | {solver} | {n_h} | {pct(wall, 50):.0f} / {pct(wall, 99):.0f} '
                      f'/ {wall.max() * 1e6:.0f} | {pct(own, 50):.0f} / {pct(own, 99):.0f} '
                      f'| {pct(wall, 50) / pct(own, 50):.2f} | {pct(cvx, 50):.0f} '
                      f'| {pct(cvx, 50) / pct(wall, 50):.0f} | {its} | {failed} '
                      f'| {diff:.1e} | {sum(pauses.count)} ({max(pauses.max_s) * 1e3:.2f} ms) |')
    print()


class _Sections:
    """Wall and thread-CPU time of each section of MpcController.compute (bench only).

    Wraps the controller's QP (update, solve) and the module's stage_models; ``restore()``
    puts them back. CPU time (CLOCK_THREAD_CPUTIME_ID) leaves out the time the thread was not
    running: preemption, and on a VM the hypervisor's steal where the guest accounts it.
    """

    NAMES = ('linearise', 'condense', 'solver own', 'extract', 'rest of compute', 'full step')

    def __init__(self, ctrl):
        self.rows = []
        self._cur = {}
        self._ctrl = ctrl
        qp = ctrl.qp
        self._orig = (mpc_module.stage_models, qp.update, qp.solve)
        sm, up, so = self._orig
        cur = self._cur

        def timed(key, fn):
            def call(*a):
                w, c = time.perf_counter(), time.thread_time()
                out = fn(*a)
                cur[key] = (time.perf_counter() - w, time.thread_time() - c)
                return out
            return call

        mpc_module.stage_models = timed('linearise', sm)
        qp.update = timed('condense', up)
        qp.solve = timed('solve', so)

    def step(self, t, x, u_prev):
        w, c = time.perf_counter(), time.thread_time()
        res = self._ctrl.compute(t, x, u_prev)
        full = (time.perf_counter() - w, time.thread_time() - c)
        cur = self._cur
        own = self._ctrl.last_solution.solver_time  # wall time only: CPU stays unsplit
        lin, cond, solve = cur['linearise'], cur['condense'], cur['solve']
        rest = tuple(f - a - b - c for f, a, b, c in zip(full, lin, cond, solve))
        nan = float('nan')
        self.rows.append((lin, cond, (own, nan), (solve[0] - own, nan), rest, full))
        return res

    def restore(self):
        mpc_module.stage_models = self._orig[0]
        for attr in ('update', 'solve'):  # the instance's wrappers; the class's methods return
            self._ctrl.qp.__dict__.pop(attr, None)


def table_sections(steps):
    """The physical belt's step by section; the machine's spread and speed beside it."""
    plant = WRIST_BELT.to_plant()
    params = MPC_PRESETS['wrist_belt'](plant)
    print(f"## Where the physical belt's reference step goes (preset wrist_belt, "
          f'step_impl=reference, N = {params.horizon}, Ts = {params.ts * 1e3:g} ms)\n')
    print(f'{steps} closed-loop steps from x0 = [0.02, -2]. Wall time (perf_counter) and the '
          "thread's CPU time (thread_time: not counting preemption or the hypervisor's steal). "
          '"solver own" is the update + solve of DAQP; "extract" the plan, slack and cost from '
          'its answer (CPU time "-": DAQP times its own part in wall time only); "rest" the '
          'controller around them (state checks, reference, result). '
          '"same QP repeated": one warm state solved again and again, identical work each '
          'call, so its p99 / p50 is the spread this machine adds by itself. "reference loop": '
          '3,000 iterations of a pure-Python add: the speed of the interpreter here.\n')
    ctrl = MpcController(plant, params.replace(step_impl='reference'))  # numpy's sections
    sec = _Sections(ctrl)
    sim = PlantSim(plant, (0.02, -2.0), params.ts, substeps=10)
    try:
        for _ in range(steps):
            x = sim.measure()
            res = sec.step(sim.t, x, sim.u)
            sim.step(res.u)
        rows = np.array(sec.rows)  # (steps, section, wall/cpu)
        x_rep, u_rep = sim.measure(), sim.u
        for _ in range(steps):
            sec.step(0.0, x_rep, u_rep)
        rep = np.array(sec.rows[steps:])
    finally:
        sec.restore()

    def loop():
        s = 0
        for i in range(3000):
            s += i
        return s

    ref = []
    for _ in range(steps):
        w, c = time.perf_counter(), time.thread_time()
        loop()
        ref.append((time.perf_counter() - w, time.thread_time() - c))
    ref = np.array(ref)
    print('| section | wall p50 / p99 (us) | CPU p50 / p99 (us) | share of the step (p50) |')
    print('|---|---|---|---|')
    full50 = pct(rows[:, -1, 0], 50)
    for k, name in enumerate(_Sections.NAMES):
        w, c = rows[:, k, 0], rows[:, k, 1]
        cpu = '-' if np.isnan(c).all() else f'{pct(c, 50):.0f} / {pct(c, 99):.0f}'
        print(f'| {name} | {pct(w, 50):.0f} / {pct(w, 99):.0f} | {cpu} '
              f'| {pct(w, 50) / full50:.0%} |')
    print(f'| same QP repeated (solver own) | {pct(rep[:, 2, 0], 50):.0f} / '
          f'{pct(rep[:, 2, 0], 99):.0f} | - | |')
    for name, arr in (('same QP repeated (full step)', rep[:, -1]), ('reference loop', ref)):
        print(f'| {name} | {pct(arr[:, 0], 50):.0f} / {pct(arr[:, 0], 99):.0f} | '
              f'{pct(arr[:, 1], 50):.0f} / {pct(arr[:, 1], 99):.0f} | |')
    print(f'\nfull / own (p50): {full50 / pct(rows[:, 2, 0], 50):.2f}; same QP repeated, '
          f'p99 / p50 of the full step: {pct(rep[:, -1, 0], 99) / pct(rep[:, -1, 0], 50):.2f}\n')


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


def table_realtime(duration, draws):
    """Simulated seconds per wall second of simulate(), reference and compiled step."""
    from belt_core.controllers import make_controller
    from belt_core.scenario import paper_scenario
    from belt_core.simulate import simulate
    sc = paper_scenario(duration=duration)

    variants = {'reference': ('reference', 'reference'), 'python loop': ('compiled', 'reference'),
                'compiled': ('compiled', 'compiled')}  # name: (step_impl, loop_impl)

    def timed(variant, preset=None, **over):
        impl, loop = variants[variant]
        ctrl = (None if preset is None
                else make_controller('mpc', preset, sc.plant, step_impl=impl, **over))
        t0 = time.perf_counter()
        simulate(sc, ctrl, plant_step_impl=impl, loop_impl=loop)
        return time.perf_counter() - t0

    print(f'## Headless closed loop, real-time factor ({duration:g} s paper scenario, plant '
          f'1 kHz x 10 RK4 sub-steps)\n')
    print('Best of 2 (3 for the plant alone) per cell; "reference": step_impl=reference for '
          'the plant and the MPC (the numpy / Python step) and the Python loop of simulate; '
          '"compiled steps, Python loop": the C steps of belt_native in the Python loop '
          "(loop_impl='reference'); \"compiled\": the C steps in the C loop (loop_impl="
          "'compiled'), the default where built. Plant share: the wall time of the plant-only "
          'run over the row, same implementation.\n')
    print('| controller | Ts | reference wall [s] / RTF | compiled steps, Python loop wall [s] '
          '/ RTF | compiled wall [s] / RTF | compiled / reference speed '
          '| plant share (ref / compiled) |')
    print('|---|---|---:|---:|---:|---:|---:|')
    plant_only = {v: min(timed(v) for _ in range(3)) for v in variants}
    rows = [('open loop (plant only)', '-', plant_only)]
    for preset, ts in (('recommended', 0.01), ('recommended', 0.001), ('paper', 0.01)):
        over = {'ts': ts}
        if preset == 'paper':
            over['horizon'] = 20
        walls = {v: min(timed(v, preset, **over) for _ in range(2)) for v in variants}
        rows.append((f'MPC {preset}, N = 20', f'{ts * 1e3:g} ms', walls))
    for label, ts_txt, w in rows:
        r, pl, c = w['reference'], w['python loop'], w['compiled']
        print(f'| {label} | {ts_txt} | {r:.3f} / {duration / r:.0f}x | {pl:.3f} / '
              f'{duration / pl:.0f}x | {c:.3f} / {duration / c:.0f}x | {r / c:.1f}x '
              f'| {100.0 * plant_only["reference"] / r:.0f} % '
              f'/ {100.0 * plant_only["compiled"] / c:.0f} % |')
    print()
    from belt_analysis import robustness as rob
    study = rob.SETS['paper']
    controllers = rob.default_controllers(study)
    tasks = rob.tasks_of(study, controllers, draws, 0, 0.3, 3)
    walls, rows_of = {}, {}
    for impl in ('reference', 'compiled'):
        ctx = reference_everywhere() if impl == 'reference' else contextlib.nullcontext()
        with ctx:
            t0 = time.perf_counter()
            rows_of[impl] = rob.run_study(tasks, workers=1, progress=_Silent())
            walls[impl] = time.perf_counter() - t0
    diff = max((abs(a[m] - b[m]) for a, b in zip(rows_of['reference'], rows_of['compiled'])
                for m in ('iae', 'peak_abs_u') if not a.get('error') and not b.get('error')),
               default=float('nan'))
    print(f'Robustness study (belt_sweep --preset robustness, paper set, {len(controllers)} '
          f'controllers x {draws} draws = {len(tasks)} runs, 1 worker): reference '
          f'{walls["reference"]:.1f} s, compiled {walls["compiled"]:.1f} s: '
          f'{walls["reference"] / walls["compiled"]:.1f}x faster; largest difference of IAE / '
          f'peak |u| between the two: {diff:.1e}\n')


class _Silent:
    """A progress object that prints nothing."""

    def update(self, *a, **k):
        pass


def one_call_daqp(qps):
    """Wall time of daqp.solve on each saved QP (H, f, A, bu, bl, sense), in one call each."""
    import daqp
    out = []
    for h, f, a, bu, bl, sense in qps:
        t0 = time.perf_counter()
        daqp.solve(h, f, a, bu, bl, sense)
        out.append(time.perf_counter() - t0)
    return np.array(out)


def table_native(horizons, steps):
    """The issue-22 ratios: compiled step against reference and against one daqp.solve."""
    print('## Compiled MPC step (step_impl=compiled) against the reference and one daqp.solve\n')
    print(f'{steps} closed-loop steps per row on the reference step (step_impl=reference); '
          'the compiled step replays the same states in order (warm); the QP of each compiled '
          'step (H, f, A, bounds, sense) is then handed to daqp.solve in one call (a QP built '
          'outside the project: set-up, factorisation and a cold solve, no Python around '
          'it). wrist_belt: preset wrist_belt, Ts = 1 ms, x0 = [0.02, -2]; paper: preset paper, '
          'Ts = 10 ms, x0 = [pi/3, -2]. "DAQP update + solve": the update and solve of DAQP '
          'inside the compiled step (warm working set; its C functions daqp_update_ldp and '
          'daqp_solve where the kernel is attached, else Model.update and Model.solve), timed '
          'in C. '
          'Targets of issue 22: compiled / one call <= 3 (N = 20),'
          ' <= 4 (N = 50); compiled p99 / p50 <= 2.\n')
    print('| set | N | reference p50 / p99 (us) | compiled p50 / p99 / max (us) '
          '| of it DAQP update + solve p50 / p99 (us) '
          '| one-call daqp.solve p50 / p99 (us) | compiled / one call (p50) '
          '| compiled p99 / p50 | reference / compiled (p50) | max abs(du - du_ref) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    spread = []
    for name in ('wrist_belt', 'paper'):
        plant, _, _, x0 = SETS[name]
        for n_h in horizons:
            base = MPC_PRESETS[name](plant).replace(horizon=n_h)
            wall_r, _, states, results = run_closed_loop(base.replace(step_impl='reference'),
                                                         steps, plant=plant, x0=x0)
            ctrl = MpcController(plant, base.replace(step_impl='compiled'))
            if ctrl.qp.step_impl != 'compiled':
                from belt_core import native
                print(f'| {name} | {n_h} | compiled step not available: '
                      f'{native.unavailable()} |')
                continue
            qp = ctrl.qp
            wall_c, own_c, qps, diff = [], [], [], 0.0
            for (x, u), ref in zip(states, results):
                t0 = time.perf_counter()
                res = ctrl.compute(0.0, x, u)
                wall_c.append(time.perf_counter() - t0)
                own_c.append(ctrl.last_solution.solver_time)
                diff = max(diff, abs(res.du - ref.du))
                qps.append((qp._h.copy(), qp._f.copy(), qp._a.copy(), qp._bu.copy(),
                            qp._bl.copy(), qp._sense0.copy()))
            wall_c = np.array(wall_c)
            one = one_call_daqp(qps)
            c50, c99 = pct(wall_c, 50), pct(wall_c, 99)
            print(f'| {name} | {n_h} | {pct(wall_r, 50):.0f} / {pct(wall_r, 99):.0f} '
                  f'| {c50:.1f} / {c99:.1f} / {wall_c.max() * 1e6:.0f} '
                  f'| {pct(own_c, 50):.1f} / {pct(own_c, 99):.1f} '
                  f'| {pct(one, 50):.1f} / {pct(one, 99):.1f} | {c50 / pct(one, 50):.2f} '
                  f'| {c99 / c50:.2f} | {pct(wall_r, 50) / c50:.1f} | {diff:.1e} |')
            spread.append((name, n_h, wall_c, replay_min(plant, base, states, wall_c),
                           unconstrained_feasible(qps)))
    print()
    print('Where the p99 comes from (same run): "free" steps are those whose QP has its '
          'unconstrained optimum inside every bound (DAQP ends its update there: no R^-1, no '
          'M = A R^-1, one iteration); the others have constraints active. "per-step minimum": '
          f'the least time of each step over {REPLAYS} replays of the same states (a fresh '
          'controller each), which leaves the work of each step and little of the noise of the '
          'machine; its '
          'p99 / p50 is the spread of the work itself.\n')
    print('| set | N | free steps | free p50 (us) | constrained p50 / max (us) '
          '| per-step minimum p50 / p99 (us) | its p99 / p50 |')
    print('|---|---|---|---|---|---|---|')
    for name, n_h, wall_c, low, free in spread:
        con = wall_c[~free]
        con_txt = (f'{pct(con, 50):.1f} / {con.max() * 1e6:.0f}' if len(con) else '-')
        print(f'| {name} | {n_h} | {int(free.sum())} of {len(free)} '
              f'| {pct(wall_c[free], 50):.1f} | {con_txt} '
              f'| {pct(low, 50):.1f} / {pct(low, 99):.1f} | {pct(low, 99) / pct(low, 50):.2f} |')
    print()


REPLAYS = 5


def replay_min(plant, base, states, first):
    """Per step, the least wall time over REPLAYS replays of ``states`` in order, each on a
    fresh compiled controller (``first``: the times of one replay already made)."""
    best = np.array(first, dtype=float)
    for _ in range(REPLAYS - 1):
        ctrl = MpcController(plant, base.replace(step_impl='compiled'))
        for i, (x, u) in enumerate(states):
            t0 = time.perf_counter()
            ctrl.compute(0.0, x, u)
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def unconstrained_feasible(qps, tol=1e-6):
    """Per saved QP: whether -H^-1 f lies inside every bound (DAQP's early-exit test)."""
    out = []
    for h, f, a, bu, bl, _ in qps:
        x = -np.linalg.solve(h, f)
        n = len(x)
        ax = np.concatenate((x, a @ x))
        out.append(bool(np.all(ax <= bu + tol) and np.all(ax >= bl - tol)) and len(bu) >= n)
    return np.array(out)


def table_import():
    """Start-up: a fresh interpreter importing the controllers, with and without belt_native."""
    code = ('import time; t = time.perf_counter(); import belt_core.controllers, belt_core.mpc; '
            't1 = time.perf_counter(); import belt_native; t2 = time.perf_counter(); '
            'print(t1 - t, t2 - t1, belt_native.KERNELS is not None)')
    runs = []
    for _ in range(5):
        out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                             timeout=120, check=True).stdout.split()
        runs.append((float(out[0]), float(out[1]), out[2]))
    ctl_s = min(r[0] for r in runs)
    nat_s = min(r[1] for r in runs)
    print(f'Import (fresh interpreter, best of 5): belt_core.controllers + belt_core.mpc '
          f'{ctl_s * 1e3:.0f} ms; belt_native on top (loads the extension, checks its source '
          f'hash; done on the first controller or plant built) {nat_s * 1e3:.2f} ms; '
          f'kernels usable: {runs[0][2]}\n')


def main(argv=None):
    """Print the benchmark tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short smoke run')
    ap.add_argument('--only-native', action='store_true',
                    help='only the compiled-step tables (6., 5. and the import time)')
    args = ap.parse_args(argv)
    if args.quick:
        horizons, steps, cvx_steps, idle_steps, draws = (5, 20), 200, 30, 50, 1
    else:
        horizons, steps, cvx_steps, idle_steps, draws = (5, 20, 50), 1000, 300, 500, 3
    import daqp  # noqa: F401
    import osqp
    from importlib.metadata import version
    print(f'python {sys.version.split()[0]}, numpy {np.__version__}, osqp {osqp.__version__}, '
          f'daqp {version("daqp")}, '
          f'cpus {os.cpu_count()}{", QUICK run" if args.quick else ""}\n')
    table_native((20, 50), steps)
    table_import()
    if not args.only_native:
        table_step(horizons, steps, cvx_steps)
        table_idle(horizons, idle_steps)
        table_linearisation(steps)
        table_sections(steps)
    table_realtime(2.0 if args.quick else 10.0, draws)


if __name__ == '__main__':
    main()
