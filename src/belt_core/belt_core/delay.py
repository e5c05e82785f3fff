"""Input delay: what it does to the loop, and its compensation by model prediction.

The *input delay* D is the time from a state's sample instant t_k to the moment the torque
computed from that state starts to act on the joint. It is a whole number of plant ticks,
``D = delay_ticks * dt``: the simulator's ``Scenario.input_delay_ticks`` (a pure transport delay
in the actuator path), one plant tick or the measured state-to-command latency rounded up in a
ROS run (docs/nodes.md, "Delay compensation").

``predict_state`` steps the model over the delay with the torques that will act meanwhile
(the commands already sent but not yet acting, else the torque applied now), with the same RK4
sub-steps per tick as ``PlantSim``, so with an exact model and no unknown disturbance it
reproduces the plant's state at t_k + D bit for bit.

``DelayCompensated`` wraps any controller of the one interface (belt_core.controller): it keeps
the commands it issued over the last D, predicts x(t_k + D) and calls the wrapped controller at
that time and state with ``u_prev`` = the torque that will act just before its command does. So
MPC and SMC share one predictor (a Smith-predictor-like scheme with the nonlinear model). When
its own commands are not what the joint receives (it is not the active controller, or a stale
command was overridden), the measured applied torque ``u_prev`` stands in for the whole window.
"""

from collections import deque
import math

from belt_core.controller import ControlResult
from belt_core.controller import Reference
from belt_core.controller import state_problem
from belt_core.disturbance import Disturbance
from belt_core.integrators import integrate_hold

import numpy as np

# |own command - applied torque| above which the torque acting now is not this controller's
# (a swap or the watchdog's safe torque): N*m, relative to u_max. Commands are copied as
# float64 through the plant (saturation is a no-op on them), so a match is exact in practice.
FOREIGN_RTOL = 1e-9


def check_delay_ticks(name, value):
    """``value`` as an int >= 0, or ValueError naming ``name``."""
    if isinstance(value, bool) or int(value) != value or value < 0:
        raise ValueError(f'{name}={value!r} is invalid: must be an integer >= 0 (plant ticks)')
    return int(value)


def delay_ticks(delay, dt):
    """Plant ticks of a delay in seconds: ceil(delay/dt) (a torque acts from the next tick).

    ``delay`` within 1e-9 of a whole number of ticks counts as that number.
    """
    if not math.isfinite(delay) or delay < 0.0:
        raise ValueError(f'input_delay={delay!r} is invalid: must be a finite number >= 0 s')
    ratio = delay / dt
    n = round(ratio)
    return int(n) if abs(ratio - n) <= 1e-9 * max(1.0, ratio) else int(math.ceil(ratio))


def predict_state(plant, t, x, torques, dt, substeps=10, load_torque=0.0):
    """The model's state after len(torques) ticks from (t, x), torques[i] held over tick i.

    ``load_torque`` (N*m) is the known load, held over the window. Returns a new array.
    """
    dist = None if load_torque == 0.0 else Disturbance(load_step_torque=load_torque)
    xp = np.asarray(x, dtype=float)
    for i, u in enumerate(torques):
        xp = integrate_hold(t + i * dt, xp, u, dt, plant, substeps, dist)
    return xp


class DelayCompensated:
    """A controller that computes from the state predicted over a known input delay."""

    def __init__(self, controller, plant, delay_ticks, dt, substeps=10):
        self.inner = controller
        self.plant = plant
        self.delay_ticks = check_delay_ticks('delay_ticks', delay_ticks)
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.name = getattr(controller, 'name', type(controller).__name__)
        self.params = getattr(controller, 'params', None)
        self.kind = getattr(controller, 'kind', self.name)
        self.preset = getattr(controller, 'preset', '')
        self.last_prediction = None  # the predicted state of the last compute()
        self.foreign = 0  # computes whose window used the applied torque (not in charge)
        self._sent = deque()  # (activation time s, u) of own commands, oldest first

    def __getattr__(self, name):
        # Anything else (the MPC's qp, the SMC's last_s, ...) is the wrapped controller's.
        if name == 'inner':
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def delay(self):
        """The compensated delay, s."""
        return self.delay_ticks * self.dt

    def reset(self, u_applied=0.0):
        self.inner.reset(u_applied)
        self._sent.clear()
        self.last_prediction = None

    def _window(self, t, u_prev):
        """Torques acting on ticks t, t+dt, ..., t+D-dt (own commands, else u_prev)."""
        tol = 0.5 * self.dt
        sent = self._sent
        # Forget commands superseded before t - dt (keep the one acting over [t - dt, t)).
        while len(sent) > 1 and sent[1][0] <= t - self.dt + tol:
            sent.popleft()
        acting = [u for (ta, u) in sent if ta <= t - self.dt + tol]
        if sent and acting:
            limit = FOREIGN_RTOL * max(1.0, self.plant.u_max)
            if abs(acting[-1] - u_prev) > limit:
                self.foreign += 1
                sent.clear()  # our plan is not what the joint gets: start over from u_prev
        torques = []
        for i in range(self.delay_ticks):
            s = t + i * self.dt
            u = u_prev
            for ta, uc in sent:
                if ta <= s + tol:
                    u = uc
            torques.append(u)
        return torques

    def compute(self, t, x, u_prev, ref=Reference()):
        d = self.delay_ticks
        if d == 0 or state_problem(x) or not math.isfinite(u_prev):
            return self.inner.compute(t, x, u_prev, ref)
        torques = self._window(t, u_prev)
        xp = predict_state(self.plant, t, x, torques, self.dt, self.substeps,
                           ref.load_torque)
        self.last_prediction = xp
        u_last = torques[-1]
        res = self.inner.compute(t + d * self.dt, xp, u_last, ref)
        self._sent.append((t + d * self.dt, res.u))
        if u_last == u_prev:
            return res
        # du relative to the torque applied now, as every caller reads it.
        return ControlResult(u=res.u, du=res.u - u_prev, status=res.status, source=res.source,
                             solve_time=res.solve_time, iterations=res.iterations,
                             cost=res.cost, slack=res.slack, predicted=res.predicted,
                             message=res.message)


def compensated(controller, plant, delay_ticks, dt, substeps=10):
    """``controller`` wrapped in ``DelayCompensated`` (itself when delay_ticks is 0)."""
    if check_delay_ticks('delay_ticks', delay_ticks) == 0:
        return controller
    return DelayCompensated(controller, plant, delay_ticks, dt, substeps)


def check_delay(name, value, limit=1.0):
    """``value`` as a float delay in [0, limit] s, or ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not 0.0 <= value <= limit:
        raise ValueError(f'{name}={value!r} is invalid: must be a finite delay in '
                         f'[0, {limit:g}] s')
    return float(value)


def prediction_grid(delay, ts):
    """(steps, step s) to predict over ``delay`` s for a controller of period ``ts``.

    Steps of one control period when the delay spans several (the commands in flight act on
    that grid), else one step of the whole delay; 0 steps for no delay.
    """
    delay = check_delay('delay_compensation', delay)
    if delay == 0.0:
        return 0, ts
    steps = max(1, delay_ticks(delay, ts))
    return steps, delay / steps


def compensated_for(controller, plant, delay, ts, step_dt=1e-3, substeps=10):
    """``controller`` compensating an input delay of ``delay`` s (the nodes' parameter).

    The RK4 sub-step of the prediction is at most ``step_dt / substeps`` (the plant's: 1 ms
    ticks, 10 sub-steps), so a delay of one plant tick is predicted exactly as the plant steps.
    """
    steps, step = prediction_grid(delay, ts)
    if steps == 0:
        return controller
    sub = max(1, int(math.ceil(step / step_dt * substeps - 1e-9)))
    return DelayCompensated(controller, plant, steps, step, sub)
