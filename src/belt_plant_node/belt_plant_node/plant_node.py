"""belt_plant: the belt joint simulated in real time (or in lockstep), as a ROS 2 node.

Thin shell around ``belt_core.plant.PlantSim`` (the class ``belt_core.simulate`` uses):

- every tick (``rate_hz``, default 1 kHz) it steps the plant by dt = 1/rate_hz with the torque
  of the active controller held over the tick, then publishes ``sensor_msgs/JointState`` on
  ``belt/joint_state``: position = alpha (rad), velocity = alpha_dot (rad/s), effort = the
  torque actually applied over the tick that ended at the stamp (N*m), stamped at the sample
  instant;
- it listens to ``belt/<c>/torque_cmd`` of every command source c (``WrenchStamped``,
  torque.z) and applies the one named by ``active_controller`` (``mpc`` | ``smc`` | ``excite``
  (the identification input of belt_excitation, which belt_excite starts) | ``none``); a
  change takes effect at the next tick;
- watchdog: an active command whose stamp is older than ``command_timeout`` (or none at all)
  is replaced by SAFE_TORQUE; /diagnostics says so; fresh commands restore control by
  themselves.

Time base: without sim time the stamps are ``origin + k*dt`` on the node clock, on the phase of
the plant's own timer: a sample is stamped with the instant its timer was due (the grid is
taken from the timer at its first wake-up, and again after a resync), so a state is published
a callback's run time after its stamp, and the count of ticks due at a wake-up does not flicker
with wake-up jitter. The plant catches up missed timer ticks so it stays locked to wall time.
With ``publish_clock`` the plant is the time source: stamps are the simulation time k*dt and
/clock carries it.

Lockstep (``lockstep: true``, implies publish_clock): no wall timer paces the plant. It runs
tick after tick as fast as it can and, at each control instant (every rate_hz/control_rate_hz
ticks), publishes the state and waits until the active controller's command stamped with that
state's stamp arrives; that command is then held for the control period. This is exactly the
loop of ``belt_core.simulate.simulate``, so a lockstep run reproduces it. Controllers in
lockstep compute on the arrival of a state whose stamp is one of their control instants
instead of on their timer. While waiting, the plant republishes the state every 0.1 s (wall)
so a controller that starts late still gets it; sim time does not advance meanwhile.

Hostile input (``belt_ros.guard``): every callback runs guarded. A command that does not
deserialize, carries an invalid stamp or a non-finite torque, is stamped after the current
sample (it cannot come from a state of this plant) or before the command already held, is
dropped on arrival, counted on /diagnostics and logged (throttled); the held command stays. A
swap to a controller that sent nothing for ``SWAP_FRESHNESS`` s (inactive, finalized, dead) is
refused with the reason. ``use_sim_time`` is refused at start-up and live: the plant is the
time source (``publish_clock``), it cannot follow one. Another publisher on the state topic (a
second plant) is an ERROR on /diagnostics.
"""

from dataclasses import dataclass
import math
import sys
import time

from belt_core import topics
from belt_core.cdr import read_wrench_stamped
from belt_core.stats import LatencyWindow
from belt_core.stats import LoopStats
from belt_core.control_loop import Sections
from belt_core.control_loop import grid_floor
from belt_core.control_loop import joint_values
from belt_core.control_loop import Watchdog
from belt_core.controller import SAFE_TORQUE
from belt_core.disturbance import Disturbance
from belt_core.disturbance import MeasurementNoise
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.params import check_finite
from belt_core.params import check_positive
from belt_core.params import ParameterError
from belt_core.params import PlantParams
from belt_core.plant import PlantSim
from belt_core.scenario import PAPER_X0
from belt_core.scenario import ticks_per
from belt_ros import diagnostics
from belt_core import gcpause
from belt_ros import qos
from belt_ros.cdr import joint_state_patcher
from belt_ros.guard import GuardedNode
from belt_ros.guard import Rejected
from belt_ros.params import build_plant_params
from belt_ros.params import check_choices
from belt_ros.params import field_values
from belt_ros.params import model_specs
from belt_ros.params import model_summary
from belt_ros.params import ParameterBridge
from belt_ros.params import ParamSpec
from belt_ros.params import spec_from_field
from belt_ros.runtime import DEFAULT_EXECUTOR
from belt_ros.runtime import EXECUTORS
from belt_ros.runtime import middleware_spec
from belt_ros.runtime import realtime_spec
from belt_ros.runtime import run_nodes
from belt_ros.usage import node_usage
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

ACTIVE_CHOICES = tuple(topics.COMMAND_SOURCES) + (topics.OPEN_LOOP,)
MAX_CATCH_UP = 50  # ticks stepped in one timer callback before the plant resyncs to wall time
LOCKSTEP_BUDGET = 500  # ticks advanced per callback in lockstep before yielding the executor
LOCKSTEP_REPUBLISH = 0.1  # s (wall), republish period of the awaited state in lockstep
# A swap is refused to a controller whose newest command is older than this (plant time) or
# absent: it is inactive, finalized or dead. Looser than command_timeout on purpose: a live
# controller's command can be a few periods late on a loaded machine.
SWAP_FRESHNESS = 1.0  # s
SIM_TIME_REASON = ('use_sim_time must stay false on belt_plant: it is the time source '
                   '(publish_clock / lockstep publish /clock), it cannot follow one')


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant node runs with (built and validated from its parameters)."""

    plant: PlantParams
    plant_set: str
    rate_hz: float  # Hz
    substeps: int
    active_controller: str
    command_timeout: float  # s
    disturbance: Disturbance
    noise: MeasurementNoise
    noise_seed: int
    x0: tuple  # (rad, rad/s)
    publish_clock: bool
    lockstep: bool
    control_rate_hz: float  # Hz, control instants in lockstep
    lockstep_duration: float  # s of sim time after which lockstep stops (0: never)
    diagnostics_period: float  # s

    @property
    def dt(self):
        return 1.0 / self.rate_hz

    @property
    def control_ticks(self):
        return ticks_per(1.0 / self.control_rate_hz, self.dt, 'control_rate_hz',
                         'the plant period 1/rate_hz')


def plant_specs():
    """The plant node's parameters (defaults from the core dataclasses)."""
    dist = Disturbance()
    noise = MeasurementNoise()
    return model_specs() + [
        ParamSpec('rate_hz', 1000.0, 'Plant tick rate, Hz (dt = 1/rate_hz).', 1.0, 20000.0,
                  read_only=True),
        ParamSpec('substeps', 10, 'RK4 sub-steps per plant tick.', 1, 1000, read_only=True),
        ParamSpec('active_controller', 'mpc', 'Controller whose command is applied (none: '
                  'open loop, safe torque); takes effect at the next tick.',
                  choices=ACTIVE_CHOICES),
        ParamSpec('command_timeout', 0.05, 'Watchdog: an active command older than this '
                  '(by stamp) is replaced by the safe torque, s.', 1e-4, 10.0),
        spec_from_field(dist, 'load_step_torque', 'Load-torque step on the driven pulley, '
                        'N*m.'),
        spec_from_field(dist, 'load_step_time', 'Time of the load step (plant time), s.',
                        0.0, None),
        spec_from_field(dist, 'drive_sine_amplitude', 'Drive-torque ripple amplitude, N*m.'),
        spec_from_field(dist, 'drive_sine_frequency', 'Drive-torque ripple frequency, Hz.',
                        0.0, None),
        spec_from_field(dist, 'drive_sine_phase', 'Drive-torque ripple phase, rad.'),
        spec_from_field(noise, 'alpha_std', 'Measurement noise std of alpha, rad.', 0.0, None),
        spec_from_field(noise, 'alpha_dot_std', 'Measurement noise std of alpha_dot, rad/s.',
                        0.0, None),
        ParamSpec('noise_seed', 0, 'Seed of the noise Generator.', 0, 2 ** 31 - 1,
                  read_only=True),
        ParamSpec('initial_alpha', float(PAPER_X0[0]), 'Initial (and reset) alpha, rad.'),
        ParamSpec('initial_alpha_dot', float(PAPER_X0[1]), 'Initial (and reset) alpha_dot, '
                  'rad/s.'),
        ParamSpec('publish_clock', False, 'Publish /clock with the simulation time (other '
                  'nodes then run with use_sim_time).', read_only=True),
        ParamSpec('lockstep', False, 'Deterministic lockstep: advance to the next control '
                  'instant only when the active command for the current one has arrived '
                  '(implies publish_clock).', read_only=True),
        ParamSpec('control_rate_hz', 100.0, 'Control rate the plant waits for in lockstep, '
                  'Hz (rate_hz must be an integer multiple).', 0.01, 20000.0, read_only=True),
        ParamSpec('lockstep_duration', 0.0, 'Lockstep stops advancing at this sim time, s '
                  '(0.0: never).', 0.0, None, read_only=True),
        ParamSpec('diagnostics_period', 1.0, 'Period of /diagnostics, s.', 0.05, 60.0,
                  read_only=True),
        ParamSpec('executor', DEFAULT_EXECUTOR, 'rclpy executor of main(): events '
                  '(rclpy.experimental.EventsExecutor) or single_threaded.', read_only=True,
                  choices=EXECUTORS),
        realtime_spec('the plant tick'),
        middleware_spec(),
    ]


def build_config(values):
    """PlantConfig from a parameter dict (raises ParameterError naming the field)."""
    specs = plant_specs()
    check_choices(values, [s for s in specs if s.choices])
    plant = build_plant_params(values)
    check_positive('rate_hz', values['rate_hz'])
    check_positive('command_timeout', values['command_timeout'])
    x0 = (check_finite('initial_alpha', values['initial_alpha']),
          check_finite('initial_alpha_dot', values['initial_alpha_dot']))
    cfg = PlantConfig(
        plant=plant,
        plant_set=values['plant_set'],
        rate_hz=float(values['rate_hz']),
        substeps=int(values['substeps']),
        active_controller=values['active_controller'],
        command_timeout=float(values['command_timeout']),
        disturbance=Disturbance(**field_values(values, Disturbance, specs)),
        noise=MeasurementNoise(**field_values(values, MeasurementNoise, specs)),
        noise_seed=int(values['noise_seed']),
        x0=x0,
        publish_clock=bool(values['publish_clock']) or bool(values['lockstep']),
        lockstep=bool(values['lockstep']),
        control_rate_hz=float(values['control_rate_hz']),
        lockstep_duration=float(values['lockstep_duration']),
        diagnostics_period=float(values['diagnostics_period']),
    )
    if abs(cfg.dt * 1e9 - round(cfg.dt * 1e9)) > 1e-3:
        raise ParameterError('rate_hz', cfg.rate_hz, 'such that 1/rate_hz is a whole number '
                             'of nanoseconds')
    if cfg.lockstep:
        _ = cfg.control_ticks  # raises unless rate_hz is a multiple of control_rate_hz
    return cfg


def take_changes(bridge, active, logger):
    """belt_plant's parameter set accepted since the last call (None: none), a change of the
    active controller logged: one rule for the plant node's tick and belt_control's loop,
    which each apply the set to their own joint (the simulator here, the loop's mailbox
    there). ``active``: the controller active until now."""
    cfg = bridge.take()
    if cfg is not None and cfg.active_controller != active:
        logger.info(f'active_controller {active} -> {cfg.active_controller}')
    return cfg


def reset_message(x0):
    """The reset service's answer (and log line) for a reset to ``x0`` (alpha, alpha_dot)."""
    return f'reset to alpha={x0[0]:g} rad, alpha_dot={x0[1]:g} rad/s'


@dataclass
class _Command:
    stamp_ns: int  # stamp of the state the command was computed from
    u: float  # N*m
    received: float  # monotonic s


def create_plant_publishers(node, cfg):
    """(state, /clock or None, /diagnostics) publishers of whatever node plays belt_plant."""
    state = node.create_publisher(JointState, topics.JOINT_STATE, qos.copy_of(qos.STATE_QOS),
                                  qos_overriding_options=qos.publisher_options())
    clock = (node.create_publisher(Clock, topics.CLOCK, qos.CLOCK_QOS)
             if cfg.publish_clock else None)
    diag = node.create_publisher(diagnostics.DiagnosticArray, topics.DIAGNOSTICS,
                                 qos.DIAGNOSTICS_QOS)
    return state, clock, diag


class PlantNode(GuardedNode, Node):
    """The plant simulator node."""

    def executor_priority(self):
        """SCHED_FIFO priority wanted for the executor thread (belt_ros.runtime); none in
        lockstep (as fast as it can, not real time: at FIFO it starves the machine)."""
        if self.get_parameter('lockstep').value:
            return 0
        return self.get_parameter('realtime_priority').value

    def middleware_priority(self):
        """SCHED_FIFO priority wanted for the process's other threads (belt_ros.runtime)."""
        return self.executor_priority() if self.get_parameter('realtime_middleware').value \
            else 0

    def __init__(self, **kwargs):
        super().__init__(topics.PLANT_NODE, **kwargs)
        if self.get_parameter('use_sim_time').value:
            raise ParameterError('use_sim_time', True, 'false on belt_plant (it is the time '
                                 'source: use publish_clock)')
        self.bridge = ParameterBridge(self, plant_specs(), build_config)
        self.cfg = self.bridge.config
        cfg = self.cfg
        self.dt_ns = int(round(cfg.dt * 1e9))
        self.sim = PlantSim(cfg.plant, np.array(cfg.x0), cfg.dt, cfg.substeps,
                            cfg.disturbance, cfg.noise,
                            rng=np.random.default_rng(cfg.noise_seed))
        self.ticks = 0  # plant ticks since start (never reset: time is monotonic)
        self.sections = Sections(('step', 'publish_state'))
        # The state's CDR, serialized once; each tick patches stamp and values in (belt_ros.cdr).
        self._state_cdr = joint_state_patcher(topics.JOINT_NAME)
        self.origin_ns = 0 if cfg.publish_clock else self.get_clock().now().nanoseconds
        self.commands = {c: None for c in topics.COMMAND_SOURCES}
        self.received = {c: 0 for c in topics.COMMAND_SOURCES}
        # State-to-command latency at arrival (wall clock minus the command's stamp), where
        # stamps are wall-clock sample instants (not in lockstep or on sim time).
        self.latency = None if cfg.lockstep or cfg.publish_clock \
            else LatencyWindow(topics.COMMAND_SOURCES)
        self.active = cfg.active_controller
        self.source = 'safe'  # what the last tick applied: a controller name or 'safe'
        # The one watchdog (belt_core.control_loop): its trip log keeps (stamp_ns, why) since
        # the last diagnostics, so a soak or an operator can tell a trip at an injected fault
        # from one in normal running.
        self.watchdog = Watchdog(cfg.command_timeout)
        self.swaps = 0
        self.resets = 0
        self.u_hold = SAFE_TORQUE  # lockstep: command held over the control period

        self.state_pub, self.clock_pub, self.diag_pub = create_plant_publishers(self, cfg)
        self.cmd_subs = [
            self.create_subscription(WrenchStamped, topics.torque_cmd(c),
                                     lambda w, c=c: self._on_command(c, w),
                                     qos.COMMAND_QOS, reader=read_wrench_stamped)
            for c in topics.COMMAND_SOURCES]
        self.reset_srv = self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
        self.stats = LoopStats(cfg.dt)
        self.diag_timer = self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._check_swap)
        self.reject_live_sim_time(SIM_TIME_REASON)
        self.guard_existing()

        self.get_logger().info(
            f'belt_plant: {model_summary(cfg.plant, cfg.plant_set)}; rate {cfg.rate_hz:g} Hz, '
            f'{cfg.substeps} RK4 substeps, active_controller={self.active}, '
            f'command_timeout={cfg.command_timeout:g} s, x0={list(cfg.x0)}, '
            f'publish_clock={cfg.publish_clock}, lockstep={cfg.lockstep}'
            + (f' (control every {cfg.control_ticks} ticks)' if cfg.lockstep else ''))

        self._publish_state()
        if cfg.lockstep:
            self._waiting_since = None
            self._last_republish = 0.0
            self.timer = self.create_timer(0.001, self._lockstep_poll)
        else:
            if not cfg.publish_clock:  # stamps = wall-clock sample instants from now on
                self.origin_ns = self.get_clock().now().nanoseconds - self.ticks * self.dt_ns
            # Node-clock instant of tick 0 on the timer's grid: set at the first wake-up and at
            # a resync (_anchor); the ticks due at a wake-up are counted on it.
            self._grid0_ns = None
            self.timer = self.create_timer(cfg.dt, self._on_timer)

    # -- time -----------------------------------------------------------------------------

    def stamp_ns(self):
        """Stamp of the current sample (the state after ``self.ticks`` ticks), ns."""
        return self.origin_ns + self.ticks * self.dt_ns

    @staticmethod
    def _to_msg_time(ns):
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    # -- inputs ---------------------------------------------------------------------------

    def _on_command(self, controller, w):
        """A decoded WrenchStamped (``belt_core.cdr.WrenchStampedFields``) from ``controller``."""
        if w.sec < 0 or w.nanosec >= 1_000_000_000:
            raise Rejected('bad_stamp', f'{controller} command stamp sec={w.sec} '
                           f'nanosec={w.nanosec}')
        stamp_ns = w.sec * 1_000_000_000 + w.nanosec
        u = w.torque[2]
        if not math.isfinite(u):
            raise Rejected('non_finite_command', f'{controller} command torque {u}')
        now_ns = self.stamp_ns()
        if stamp_ns > now_ns:
            raise Rejected('future_command', f'{controller} command stamped '
                           f'{(stamp_ns - now_ns) * 1e-9:.3f} s after the current sample')
        held = self.commands[controller]
        if held is not None and stamp_ns < held.stamp_ns:
            raise Rejected('out_of_order_command', f'{controller} command stamped '
                           f'{(held.stamp_ns - stamp_ns) * 1e-9:.3f} s before the one held')
        self.commands[controller] = _Command(stamp_ns, u, time.monotonic())
        self.received[controller] += 1
        if self.latency is not None:
            self.latency.add(controller, time.time_ns() - stamp_ns)
        if self.cfg.lockstep and controller == self.active:
            self._lockstep_advance()

    def _on_reset(self, request, response):
        x0 = self.cfg.x0
        self.sim.reset(np.array(x0), t0=self.sim.t)
        self.u_hold = SAFE_TORQUE
        self.resets += 1
        self._publish_state()
        response.success = True
        response.message = reset_message(x0)
        self.get_logger().info(response.message)
        return response

    def _check_swap(self, params):
        """Refuse a live swap to a controller that is not sending commands."""
        from rcl_interfaces.msg import SetParametersResult
        for p in params:
            if p.name != 'active_controller' or p.value not in topics.CONTROLLERS \
                    or p.value == self.active:
                continue
            cmd = self.commands[p.value]
            age = None if cmd is None else (self.stamp_ns() - cmd.stamp_ns) * 1e-9
            if age is None or age > SWAP_FRESHNESS:
                why = ('no command received from it yet' if age is None else
                       f'its newest command is {age:.2f} s old')
                reason = (f'active_controller={p.value!r} refused: {why} (inactive, '
                          f'finalized or not running?); {self.active} stays active')
                self.guard.reject('swap_refused', reason)
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_pending(self):
        cfg = take_changes(self.bridge, self.active, self.get_logger())
        if cfg is None:
            return
        if cfg.active_controller != self.active:
            self.active = cfg.active_controller
            self.swaps += 1
        self.sim.disturbance = cfg.disturbance
        self.sim.noise = cfg.noise
        self.cfg = cfg

    def _select(self, stamp_ns):
        """(torque, source) for the tick starting at sample ``stamp_ns``: watchdog applied."""
        if self.active == topics.OPEN_LOOP:
            return SAFE_TORQUE, 'none'
        cmd = self.commands[self.active]
        wd = self.watchdog
        wd.timeout = self.cfg.command_timeout
        # A command stamped after this sample cannot have been computed from a state of this
        # plant (clock mix-up or a stray publisher): it is as unusable as a stale one.
        if wd.fresh(stamp_ns, None if cmd is None else cmd.u,
                    None if cmd is None else (stamp_ns - cmd.stamp_ns) * 1e-9):
            if wd.just_cleared:
                self.guard.log('watchdog_clear', 'info',
                               f'watchdog: commands from {self.active} are fresh again')
            return cmd.u, self.active
        if wd.just_tripped:
            # Throttled: under load the watchdog can trip and clear many times a second;
            # every trip is counted (watchdog_trips_total), one line per period is logged.
            self.guard.log('watchdog_trip', 'warning',
                           f'watchdog: {wd.just_tripped} from {self.active} (timeout '
                           f'{self.cfg.command_timeout:g} s): applying safe torque '
                           f'{SAFE_TORQUE:g} N*m (trip {wd.trips})')
        return SAFE_TORQUE, 'safe'

    # -- real time ------------------------------------------------------------------------

    def _anchor(self):
        """Put the tick grid on the timer's phase at its first wake-up: the tick this wake-up
        steps is sampled at the latest instant the timer was due."""
        self._set_grid(self._timer_due_ns() - (self.ticks + 1) * self.dt_ns)

    def _timer_due_ns(self):
        """The latest instant the timer was due (node clock, ns): now plus its time until the
        next call, read between two clock reads; a pair more than 20 us apart (the thread was
        preempted between them) is read again, so the phase is right to 20 us."""
        clock = self.get_clock()
        for _ in range(5):
            before = clock.now().nanoseconds
            until = self.timer.time_until_next_call()
            after = clock.now().nanoseconds
            if until is None:
                return after
            if after - before < 20_000:
                break
        return grid_floor(after, before + until, self.dt_ns)

    def _resync(self, now_ns):
        """After a stall: the next tick is the latest one due on the same grid (rcl keeps a
        timer's calls on start + k*period), so the stamps move by whole ticks."""
        self._set_grid(grid_floor(now_ns, self._grid0_ns, self.dt_ns)
                       - (self.ticks + 1) * self.dt_ns)

    def _set_grid(self, grid0_ns):
        self._grid0_ns = grid0_ns
        if not self.cfg.publish_clock:  # wall-clock stamps: the sample instants themselves
            self.origin_ns = grid0_ns

    def _on_timer(self):
        start = self.stats.tick_start()
        self._apply_pending()
        now_ns = self.get_clock().now().nanoseconds
        if self._grid0_ns is None:
            self._anchor()
        n = (now_ns - self._grid0_ns) // self.dt_ns - self.ticks
        if n < 1:  # woken before the next tick is due: nothing to step
            self.stats.tick_end(start)
            return
        if n > MAX_CATCH_UP:
            self.guard.log('resync', 'warning',
                           f'plant fell {n} ticks behind wall time; resyncing')
            self._resync(now_ns)
            n = 1
        # Every tick's sample is published, the caught-up ones too: a late timer must not
        # leave gaps in the state stream (a recorder keeps them all; depth-1 readers see the
        # newest).
        pc = time.thread_time_ns
        sec = self.sections
        for _ in range(n):
            t0 = pc()
            u, self.source = self._select(self.stamp_ns())
            self.sim.step(u)
            self.ticks += 1
            t1 = pc()
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=self._to_msg_time(self.stamp_ns())))
            self._publish_state()
            sec.add('step', t1 - t0)
            sec.add('publish_state', pc() - t1)
            sec.cycle()
        self.stats.tick_end(start)

    # -- lockstep -------------------------------------------------------------------------

    def _lockstep_poll(self):
        self._apply_pending()
        if not self._lockstep_done():
            # Returns at once while the awaited command is missing; advances when it came, or
            # when active_controller changed meanwhile (to 'none', or to a controller whose
            # command for this instant is already here).
            self._lockstep_advance()
        if self._waiting_since is not None or self._lockstep_done():
            now = time.monotonic()
            if now - self._last_republish > LOCKSTEP_REPUBLISH:
                self._last_republish = now
                self._publish_state()

    def _lockstep_done(self):
        d = self.cfg.lockstep_duration
        return d > 0.0 and self.ticks * self.dt_ns >= round(d * 1e9)

    def _lockstep_advance(self):
        """Step until a control instant whose command is missing (or the budget is used)."""
        m = self.cfg.control_ticks
        for _ in range(LOCKSTEP_BUDGET):
            if self._lockstep_done():  # hold the final state; _lockstep_poll republishes it
                self._waiting_since = None
                return
            if self.active != topics.OPEN_LOOP and self.ticks % m == 0:
                cmd = self.commands[self.active]
                if cmd is None or cmd.stamp_ns != self.stamp_ns():
                    if self._waiting_since is None:
                        self._waiting_since = time.monotonic()
                        self._last_republish = self._waiting_since
                    return
                self.u_hold = cmd.u
                self.source = self.active
            elif self.active == topics.OPEN_LOOP:
                self.u_hold = SAFE_TORQUE
                self.source = 'none'
            self._waiting_since = None
            start = self.stats.tick_start()
            self.sim.step(self.u_hold)
            self.ticks += 1
            self.clock_pub.publish(Clock(clock=self._to_msg_time(self.stamp_ns())))
            self._publish_state()
            self.stats.tick_end(start)

    # -- outputs --------------------------------------------------------------------------

    def _publish_state(self):
        y = self.sim.measure()
        ns = self.stamp_ns()
        self.state_pub.publish(self._state_cdr.bytes_for(
            ns // 1_000_000_000, ns % 1_000_000_000, float(y[ALPHA]), float(y[ALPHA_DOT]),
            float(self.sim.u)))

    def _publish_diagnostics(self):
        cfg = self.cfg
        publishers = self.state_publishers('controllers mix the streams')
        cmd_publishers = {c: self.other_publishers(topics.torque_cmd(c))
                          for c in topics.CONTROLLERS}
        waiting = None
        if cfg.lockstep and self._waiting_since is not None:
            waiting = (f'lockstep: waiting {time.monotonic() - self._waiting_since:.1f} s for '
                       f'the {self.active} command at t={self.sim.t:.3f} s')
        first, then = diagnostics.plant_findings(self.source, self.guard.take_window(),
                                                 publishers, cmd_publishers, waiting)
        joint = joint_values(self.active, self.source, self.sim, self.watchdog,
                             self.watchdog.take_trips(), cfg.command_timeout, self.swaps,
                             self.resets)
        values = dict(self.stats.report())
        values.update({
            'damping': f'{cfg.plant.damping} (d={cfg.plant.d:+.0f})',
            'model': model_summary(cfg.plant, cfg.plant_set),
            'lockstep': cfg.lockstep,
            'state_publishers': publishers,
        })
        values.update({f'commands_{c}': n for c, n in self.received.items()})
        if self.latency is not None:
            values.update(self.latency.report())
        values.update({f'command_publishers_{c}': n for c, n in cmd_publishers.items()})
        values.update(self.guard.values())
        values['executor_scheduling'] = getattr(self, 'executor_policy', 'SCHED_OTHER')
        values['middleware_threads_fifo'] = getattr(self, 'middleware_threads', 0)
        # Mean time per plant tick: the step (watchdog + RK4) and the state's publish, us.
        values.update(self.sections.report())
        values.update(gcpause.PAUSES.report())  # the collector's pauses in this process
        st = diagnostics.plant_status(joint, values, first, then)
        diagnostics.publish(self.diag_pub, self.get_clock().now().nanoseconds, [st])


def usage():
    """``--help`` text, generated from plant_specs() (belt_ros.usage)."""
    specs = plant_specs()
    n_model = len(model_specs())
    return node_usage(
        topics.PLANT_NODE, 'belt_plant: the belt joint simulated in real time (or in '
        "lockstep), applying the active controller's torque.",
        [('Model (read-only):', specs[:n_model]), ('Node:', specs[n_model:])],
        [f'publishes  {topics.JOINT_STATE} (sensor_msgs/msg/JointState: position = alpha '
         'rad, velocity = alpha_dot rad/s, effort = applied torque N*m)',
         f'subscribes {", ".join(topics.torque_cmd(c) for c in topics.COMMAND_SOURCES)} '
         '(geometry_msgs/msg/WrenchStamped, torque.z in N*m)',
         f'publishes  {topics.CLOCK} (rosgraph_msgs/msg/Clock; publish_clock or lockstep)',
         f'publishes  {topics.DIAGNOSTICS} (diagnostic_msgs/msg/DiagnosticArray)',
         f'service    {topics.RESET_SERVICE} (std_srvs/srv/Trigger: back to the initial '
         'state)'])


def main(args=None):
    def build():
        node = PlantNode()
        return [node], node.get_parameter('executor').value
    return run_nodes(topics.PLANT_NODE, build, args, usage=usage)


if __name__ == '__main__':
    sys.exit(main())
