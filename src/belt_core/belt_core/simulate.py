"""Headless closed loop: one plant, one controller, decoupled rates, arrays out.

The plant is ``belt_core.plant.PlantSim``, the same class the ROS plant node steps, so a plant
node in lockstep mode reproduces ``simulate`` sample by sample if it follows the loop of
``simulate``'s docstring.
"""

from collections import deque
from dataclasses import dataclass
from dataclasses import field
import math
import time
from typing import Optional

import numpy as np

from belt_core import native
from belt_core.controller import Reference
from belt_core.controller import SAFE_TORQUE
from belt_core.controller import SOURCE_QP
from belt_core.controller import STATUS_SOLVED
from belt_core.disturbance import MeasurementNoise
from belt_core.integrators import rk4_args
from belt_core.model import ALPHA
from belt_core.plant import PlantSim
from belt_core.scenario import ticks_per


@dataclass
class SimResult:
    """Arrays of one run. Plant samples k = 0..K-1, control steps j = 0..J-1."""

    t: np.ndarray  # s, (K,) plant sample times t_k = k * plant_dt
    x: np.ndarray  # (K, 2) true state [alpha, alpha_dot] at t_k
    u: np.ndarray  # N*m, (K,) torque applied on [t_k, t_k+1); u[K-1] = the one still held
    t_ctrl: np.ndarray  # s, (J,) control instants
    x_meas: np.ndarray  # (J, 2) measured state the controller saw (true state + noise)
    u_cmd: np.ndarray  # N*m, (J,) command returned by the controller
    du: np.ndarray  # N*m, (J,) the controller's reported du (u_cmd - u_prev)
    status: np.ndarray  # (J,) str, ControlResult.status
    source: np.ndarray  # (J,) str, ControlResult.source
    solve_time: np.ndarray  # s, (J,) wall time of compute() (not a timing claim)
    iterations: np.ndarray  # (J,) int, solver iterations (0 for explicit laws)
    slack: np.ndarray  # (J,) largest soft-constraint violation of the plan
    scenario: object = None  # the Scenario
    controller: dict = field(default_factory=dict)  # kind, preset, ts, params
    ctrl_ts: Optional[float] = None  # s, controller sample time (None: open loop)

    def as_arrays(self):
        """Dict of the numeric/str arrays (what ``numpy.savez`` writes)."""
        names = ('t', 'x', 'u', 't_ctrl', 'x_meas', 'u_cmd', 'du', 'status', 'source',
                 'solve_time', 'iterations', 'slack')
        return {n: getattr(self, n) for n in names}


def describe_controller(controller, ctrl_ts=None):
    """Plain dict naming the controller: kind, preset, ts and its params (if any)."""
    if controller is None:
        return {'kind': 'open_loop', 'preset': '', 'ts': None, 'params': {}}
    params = getattr(controller, 'params', None)
    if params is not None and hasattr(params, 'as_dict'):
        pdict = params.as_dict()
    elif params is not None and hasattr(params, '__dataclass_fields__'):
        pdict = {k: getattr(params, k) for k in params.__dataclass_fields__}
    else:
        pdict = {}
    pdict = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in pdict.items()}
    return {
        'kind': getattr(controller, 'name', type(controller).__name__),
        'preset': getattr(controller, 'preset', ''),
        'ts': ctrl_ts,
        'params': pdict,
    }


def controller_ts(controller, ctrl_ts=None):
    """The control sample time: the controller's ``params.ts``, or ``ctrl_ts`` if it has none."""
    params = getattr(controller, 'params', None)
    own = getattr(params, 'ts', None) if params is not None else None
    if own is not None and ctrl_ts is not None and not math.isclose(own, ctrl_ts, rel_tol=1e-12):
        raise ValueError(f'ctrl_ts={ctrl_ts!r} is invalid: the controller was designed for '
                         f'ts = {own!r} s (build it with that ts instead)')
    ts = own if own is not None else ctrl_ts
    if ts is None:
        raise ValueError('ctrl_ts is required: the controller has no params.ts')
    return float(ts)


def simulate(scenario, controller=None, ctrl_ts=None, plant_step_impl='compiled',
             loop_impl='compiled'):
    """Run ``scenario`` in closed loop with ``controller`` (None: open loop, u = 0).

    Rates: the plant ticks every ``scenario.plant_dt`` (RK4, ``scenario.substeps`` steps per
    tick, disturbance evaluated inside the tick); the controller runs every ``Ts`` =
    ``controller.params.ts`` (or ``ctrl_ts`` for a controller without params), which must be an
    integer multiple ``m`` of plant_dt (else ``ValueError`` naming ``ctrl_ts``). The loop is,
    exactly (a lockstep ROS plant node must do the same):

        plant = PlantSim(plant params, x0, plant_dt, substeps, disturbance, noise,
                         rng=numpy.random.default_rng(seed))   # plant.u = 0 (u_{-1} = 0)
        controller.reset(plant.u)
        u_hold = 0
        for k in 0 .. K-2:                        # K = duration/plant_dt + 1 samples
            if k % m == 0:                        # control instant t_k = k*plant_dt
                y = plant.measure()               # true x_k + noise (one rng draw of 2 normals
                                                  #  per control instant, only if noise != 0)
                ref = scenario.reference          # with load_torque = disturbance.load_torque(t_k)
                                                  #  if scenario.feed_forward_load
                res = controller.compute(t_k, y, plant.u, ref)   # u_prev = torque applied
                u_hold = res.u                    #  during the last tick (actuator's effort)
            plant.step(u_hold)                    # actuator saturates/sanitises, RK4 over tick
            # recorded: u[k] = plant.u (applied on [t_k, t_k+1)), x[k+1] = plant.x

    So the command computed from the measurement at t_k acts from t_k on (no computation
    delay) and is held for m plant ticks. With ``scenario.input_delay_ticks`` = d > 0 the
    actuator path delays every command by d ticks: the command of t_k acts from t_{k+d} on
    (until the next one acts), and before the first one acts the plant holds u = 0; the
    controller's ``u_prev`` is still plant.u, the torque applied over the last tick. d = 0 is
    the loop above exactly. ``belt_core.delay.compensated(controller, plant, d, plant_dt,
    substeps)`` gives a controller that predicts over the delay. Open loop: no control steps,
    u = 0 throughout. The final sample's u[K-1] repeats the last applied torque (the hold
    continues). ``plant_step_impl`` is the PlantSim's ``step_impl`` ('compiled': the same bits
    as 'reference', belt_core.native); the controller's own is in its params. ``loop_impl``:
    'compiled' (with a compiled plant step and a plain Disturbance and MeasurementNoise) runs
    this loop in C (belt_native's closed_loop: the plant ticks, and the control steps of an
    MpcController on the compiled DAQP step whenever its QP is solved; every other control
    step calls ``controller.compute`` as above), with the same results bit for bit;
    'reference' the Python loop above.
    """
    sc = scenario
    n_ticks = sc.n_ticks
    if controller is not None:
        ts = controller_ts(controller, ctrl_ts)
        m = ticks_per(ts, sc.plant_dt, 'ctrl_ts')
    else:
        ts = None
        m = 0
    if loop_impl not in native.STEP_IMPLS:
        raise ValueError(f'loop_impl={loop_impl!r} is invalid: must be one of '
                         f'{native.STEP_IMPLS}')
    rng = np.random.default_rng(sc.seed)
    plant = PlantSim(sc.plant, np.array(sc.x0), sc.plant_dt, sc.substeps, sc.disturbance,
                     sc.noise, rng=rng, step_impl=plant_step_impl)
    t = np.arange(n_ticks + 1) * sc.plant_dt
    if loop_impl == 'compiled' and plant.step_impl == 'compiled':
        out = _native_loop(sc, controller, plant, m)
        if out is not None:
            return SimResult(t=t, **out, scenario=sc,
                             controller=describe_controller(controller, ts), ctrl_ts=ts)
    # Plain lists while running (an append costs a fraction of a numpy item assignment),
    # arrays at the end: the same values.
    xs = [plant.x]
    us = []
    steps = []  # per control step: (t_k, y, u_cmd, du, status, source, solve_time, its, slack)
    ref = sc.reference
    if controller is not None:
        controller.reset(plant.u)
    u_hold = SAFE_TORQUE
    delay = sc.input_delay_ticks
    in_flight = deque()  # (tick from which it acts, u) of commands not acting yet
    control = controller is not None
    step = plant.step
    for k in range(n_ticks):
        if control and k % m == 0:
            tk = plant.t
            y = plant.measure()
            if sc.feed_forward_load:
                ref = Reference(alpha=sc.reference.alpha,
                                load_torque=sc.disturbance.load_torque(tk))
            res = controller.compute(tk, y, plant.u, ref)
            in_flight.append((k + delay, res.u))
            steps.append((tk, y, res.u, res.du, res.status, res.source, res.solve_time,
                          res.iterations, res.slack))
        while in_flight and in_flight[0][0] <= k:
            u_hold = in_flight.popleft()[1]
        xs.append(step(u_hold))
        us.append(plant.u)
    us.append(plant.u)
    cols = list(zip(*steps)) if steps else [()] * 9

    def floats(i):
        return np.array(cols[i], dtype=float)

    return SimResult(
        t=t, x=np.array(xs, dtype=float).reshape(n_ticks + 1, 2),
        u=np.array(us, dtype=float), t_ctrl=floats(0),
        x_meas=np.array(cols[1], dtype=float).reshape(len(steps), 2), u_cmd=floats(2),
        du=floats(3), status=np.array(cols[4], dtype=str),
        source=np.array(cols[5], dtype=str), solve_time=floats(6),
        iterations=np.array(cols[7], dtype=np.int64), slack=floats(8), scenario=sc,
        controller=describe_controller(controller, ts), ctrl_ts=ts)


# closed_loop's state vectors (belt_native/_kernels.c: L_* of ist and st)
_K, _DONE, _PLAN, _PLAN_AGE, _WARM, _LAST_C, _FLAG, _ITS = range(8)
_A, _V, _U, _OWN, _DU0, _COST, _SLACK, _XI = 0, 1, 2, 3, 4, 5, 6, 7


def _native_loop(sc, controller, plant, m):
    """simulate()'s loop in C (belt_native's closed_loop), or None where it cannot run (no
    kernels, a disturbance or noise of another type than the plain ones). The arrays of the
    SimResult as a dict. Python runs what the C loop hands back: every control step of a
    controller that is not an MpcController on the compiled DAQP step, and of one that is,
    the first (it sets DAQP up), those with an unusable state or a stage that needs the matrix
    exponential (the whole step), and those whose QP DAQP did not solve (the fallback)."""
    kernels = native.kernels()
    args = rk4_args(plant.dt, plant.params, plant.substeps, plant.disturbance)
    if (kernels is None or args is None or type(plant.noise) is not MeasurementNoise
            or plant.t != 0.0 or plant.ticks != 0):
        return None
    n_ticks = sc.n_ticks
    control = controller is not None
    n_ctrl = (n_ticks + m - 1) // m if control else 0
    xs = np.empty((n_ticks + 1, 2))
    xs[0] = plant.x
    us = np.empty(n_ticks + 1)
    cf = np.zeros((n_ctrl, 7))  # t, y (2), u, du, solve_time, slack per control step
    its = np.zeros(n_ctrl, dtype=np.int64)
    labels = {}  # control step -> (status, source) where Python ran it
    noise = None if plant.noise.is_zero else plant.noise.samples(plant.rng, n_ctrl)
    st = np.zeros(11)
    st[_A:_V + 1] = plant.x
    st[_U] = plant.u
    ist = np.zeros(8, dtype=np.int64)
    ist[_PLAN] = -1
    ref = sc.reference
    if control:
        controller.reset(plant.u)
    mpc = None
    # The class's own method only: not a wrapper's delegation (belt_core.delay's compensator
    # forwards attributes to the MPC it wraps, whose steps it changes) nor a subclass's.
    native_steps = type(controller).__dict__.get('native_steps') if control else None
    if native_steps is not None and not sc.feed_forward_load:
        mpc = controller if native_steps(controller, ref) is not None else None
    plans, p, slack_tol = (None, None), None, 0.0
    if mpc is not None:
        from belt_core.mpc_qp import QpSolution
        from belt_core.mpc_qp_daqp import SLACK_TOL as slack_tol
        plans = (np.empty((mpc.horizon + 1, 3)), np.empty((mpc.horizon + 1, 3)))
        p = mpc.params
    consts = [0.0, plant.dt, plant.params.u_max, mpc.plant.u_max if mpc else 0.0,
              p.du_max if mpc else 0.0, 0.0, slack_tol, m if control else 0,
              sc.input_delay_ticks, int(bool(p and p.warm_start)),
              int(bool(p and p.linearization == 'trajectory'))]
    loop = kernels.closed_loop
    while True:
        kern = None
        if mpc is not None:
            kern, consts[5] = mpc.native_steps(ref)
            if kern is not None:  # the controller's state into the loop's
                plan, plan_age, warm = mpc.native_state()
                ist[_PLAN] = -1
                if plan is not None:
                    plans[0][:] = plan
                    ist[_PLAN] = 0
                ist[_PLAN_AGE] = plan_age
                ist[_WARM] = int(warm)
                ist[_LAST_C] = 0
        why = loop(kern, args, tuple(consts), st, ist, xs, us, cf, its, noise, *plans)
        if kern is not None:  # and back: what the C steps left
            plan = None if ist[_PLAN] < 0 else plans[ist[_PLAN]].copy()
            last = None
            if ist[_LAST_C]:
                last = QpSolution(STATUS_SOLVED, float(st[_DU0]), plan, float(st[_SLACK]),
                                  float(st[_COST]), int(ist[_ITS]), float(st[_OWN]), '')
            mpc.set_native_state(plan, ist[_PLAN_AGE], bool(ist[_WARM]), last)
        k = int(ist[_K])
        plant.x = st[_A:_V + 1].copy()
        plant.u = float(st[_U])
        plant.ticks = k
        plant.t = plant.t0 + k * plant.dt
        if why == 0:
            break
        j = k // m
        tk = plant.t
        if why == 1:  # the whole control step in Python
            y = plant.x + noise[j] if noise is not None else plant.x.copy()
            if sc.feed_forward_load:
                ref = Reference(alpha=sc.reference.alpha,
                                load_torque=sc.disturbance.load_torque(tk))
            res = controller.compute(tk, y, plant.u, ref)
        else:  # the kernel's QP not solved: the controller's fallback, as compute() does
            t_start = time.perf_counter()
            y = st[_XI:_XI + 2].copy()
            sol = mpc.qp.solution_of((int(ist[_FLAG]), int(ist[_ITS]), float(st[_OWN]),
                                      math.nan, math.nan, math.nan), None)
            res = mpc.finish_native_fallback(t_start - float(st[_OWN]), st[_XI:_XI + 3],
                                             float(st[_XI + 3]), sol)
        cf[j] = (tk, y[0], y[1], res.u, res.du, res.solve_time, res.slack)
        its[j] = res.iterations
        labels[j] = (res.status, res.source)
        ist[_DONE] = 1
    status = [STATUS_SOLVED] * n_ctrl
    source = [SOURCE_QP] * n_ctrl
    for j, (a, b) in labels.items():
        status[j] = a
        source[j] = b
    return dict(x=xs, u=us, t_ctrl=cf[:, 0].copy(), x_meas=np.ascontiguousarray(cf[:, 1:3]),
                u_cmd=cf[:, 3].copy(), du=cf[:, 4].copy(), status=np.array(status, dtype=str),
                source=np.array(source, dtype=str), solve_time=cf[:, 5].copy(),
                iterations=its, slack=cf[:, 6].copy())


def final_error(result, alpha_ref=0.0):
    """|alpha(T) - alpha_ref| of a result, rad (a quick check for tests and reports)."""
    return abs(float(result.x[-1, ALPHA]) - alpha_ref)
