"""The lifecycle controller node shared by belt_mpc and belt_smc (a thin shell).

A subclass names its controller ``kind`` ('mpc' | 'smc'), its node name, its default rate and
a descriptor table for the tuning fields of its params dataclass; everything else is here.

Lifecycle (rclpy.lifecycle, demos lifecycle_py/talker.py):
- configure: build the controller with ``belt_core.controllers.make_controller`` from the
  validated config, create the command/status publishers and the state subscription. A bad
  config (parameters rejected at startup, or a controller that cannot be built) logs the
  reason and returns FAILURE.
- activate: lifecycle publishers on, then the fixed-rate timer (``rate_hz``; ts = 1/rate_hz).
  Phase-locked (``phase_locked``, default true): the controller computes when the first state
  of each control period (stamp // ts) arrives, so a command never waits for a free-running
  tick; the timer then only acts when no state started a period for 1.5 periods.
- deactivate: timer off, one SAFE_TORQUE command, publishers off.
- cleanup: destroy what configure made. shutdown: the same, after (from active) the safe
  torque and a log line, as deactivate does.
``autostart`` (default true) configures and activates in ``main()`` so ``ros2 run`` works.

Each tick: the latest state (JointState: alpha, alpha_dot, effort = the applied torque);
``compute(t, x, u_prev=effort, ref)``; publish WrenchStamped (torque.z = u, stamp = the
state's stamp) and a JSON status. Because u_prev is always the torque the plant really
applies, whichever controller is active, both controllers run hot and a swap is bumpless.
Missing, stale (older than ``state_timeout`` on the node clock) or non-finite state: the
safe torque and an error status; a non-finite torque is never published.

Tuning parameters (preset, weights, gains, horizon, ...) change live, validated as a whole by
``ParameterBridge``; an accepted set is applied at the start of the next tick by rebuilding the
controller (reset to the applied torque, so the rebuild is bumpless too). Setting ``preset``
rewrites every tuning parameter to that preset's values (unless given in the same request).

Lockstep (``lockstep: true``, used with a lockstep plant and use_sim_time): no timer; the
node computes when a state arrives whose stamp is one of its control instants (a multiple of
1/rate_hz), once per stamp (a republished state gets the same command again).

Hostile input (``belt_ros.guard``): every callback runs guarded. A state that does not
decode (``belt_core.cdr.read_joint_state``: from the bytes, as strict as rclpy), has no joint
``belt_torsion``, arrays whose lengths do not match the names, an invalid stamp, or (not in
lockstep) a stamp more than ``state_timeout`` ahead of the node clock is rejected on arrival,
counted on /diagnostics and logged (throttled); the previous state stays, so a stream of
rejected states goes stale and gives the safe torque. A lifecycle
transition that is not available from the present state is rejected the same way. More than
one publisher on the state topic (a second plant) is an ERROR on /diagnostics.

Hosted (``NodeClass.hosted(host)``, belt_control): the same node as a parameter node of a host
that runs the loop itself. The host hands each step's result to ``finish_step`` and publishes
the diagnostics (``step_values``, ``guard``); the node has no state subscription, no timer, no
/diagnostics of its own and compensates no input delay by default (no transport between the
loop's sample and its write). The host uses only the public methods of this class.
"""

from dataclasses import dataclass
from dataclasses import fields
import json
import math
import time

from belt_core import cdr
from belt_core import controllers
from belt_core import status as status_doc
from belt_core import topics
from belt_core.stats import LoopStats
from belt_core.control_loop import Sections
from belt_core.controller import invalid_state_result
from belt_core.controller import Reference
from belt_core.controller import SAFE_TORQUE
from belt_core.controller import STATUS_FALLBACK_SAFE
from belt_core.controller import STATUS_FALLBACK_SHIFTED
from belt_core.controller import STATUS_NO_STATE
from belt_core.controller import STATUS_STALE_STATE
from belt_core.delay import check_delay
from belt_core.params import check_finite
from belt_core.params import check_positive
from belt_core.params import PAPER_PLANT
from belt_core.params import PlantParams
from belt_ros import diagnostics
from belt_core import gcpause
from belt_ros import qos
from belt_ros import usage
from belt_ros.cdr import wrench_torque_z_patcher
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
from belt_ros.runtime import autostart
from belt_ros.runtime import DEFAULT_EXECUTOR
from belt_ros.runtime import EXECUTORS
from belt_ros.runtime import middleware_spec
from belt_ros.runtime import realtime_spec
from belt_ros.runtime import run_nodes
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode
from rclpy.lifecycle import LifecycleState
from rclpy.lifecycle import TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import String

# Phase-locked: the timer computes only when no state started a control period for this many
# periods (the plant stopped or the link broke); then the stale-state rules give the safe torque.
WATCHDOG_PERIODS = 1.5
# Timed parts of a control tick (mean us per tick in /diagnostics as section_<name>_us):
# decoding the state (phase-locked real time only), the law, the command, the JSON status.
TICK_SECTIONS = ('decode', 'compute', 'publish_command', 'publish_status')
# s between checks whether anyone subscribes to the command and status topics: a topic nobody
# reads is not published (no message built, no JSON); a new subscriber gets samples from at
# most this long after it matched.
SUBSCRIBERS_REFRESH = 0.1
DELAY_LIMIT = 0.1  # s, the largest delay_compensation (100 plant ticks)
SAFE_ACK_TIMEOUT = 0.5  # s, longest wait for the readers to acknowledge the safe command
# Hz, default of status_rate_hz: a 1 kHz controller publishes a status every 20 steps (each
# document carries the 20 steps), a 100 Hz one every 2.
DEFAULT_STATUS_RATE = 50.0


def _cdr_stamp_ns(data):
    """header.stamp of a serialized JointState in ns, without decoding the rest; None when the
    bytes cannot be one (belt_core.cdr)."""
    try:
        sec, nsec = cdr.header_stamp(data)
    except cdr.CdrError:
        return None
    if sec < 0 or nsec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nsec


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller node runs with (built and validated from its parameters)."""

    plant: PlantParams
    plant_set: str
    rate_hz: float  # Hz
    state_timeout: float  # s
    lockstep: bool
    reference: Reference
    preset: str
    params: object  # MpcParams | SmcParams, with ts = 1/rate_hz
    diagnostics_period: float  # s
    phase_locked: bool = True
    delay_compensation: float = 0.0  # s, input delay predicted over (0: off)
    status_steps: int = 1  # control steps per JSON status (belt_core.status)

    @property
    def ts(self):
        return 1.0 / self.rate_hz


@dataclass
class _State:
    stamp_ns: int
    x: np.ndarray  # [alpha, alpha_dot]
    effort: float  # N*m, applied torque
    received: float  # monotonic s


def ros_value(value, spec):
    """A dataclass value as a ROS parameter value (None -> spec.none_value, tuple -> list)."""
    if value is None:
        return spec.none_value
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, int) and not isinstance(value, bool) and isinstance(spec.default,
                                                                             float):
        return float(value)
    return value


def parse_joint_state(js):
    """(stamp_ns, x, effort) of the ``belt_torsion`` joint of a decoded JointState
    (``belt_core.cdr.JointStateFields``); Rejected if malformed."""
    names = js.name
    if topics.JOINT_NAME not in names:
        raise Rejected('malformed_state', f'no joint {topics.JOINT_NAME!r} in name '
                       f'{names[:4]}{"..." if len(names) > 4 else ""}')
    for field in ('position', 'velocity', 'effort'):
        n = len(getattr(js, field))
        if n != len(names):
            raise Rejected('malformed_state', f'{field} has {n} entries for {len(names)} '
                           'joint names')
    if js.sec < 0 or js.nanosec >= 1_000_000_000:
        raise Rejected('bad_stamp', f'stamp sec={js.sec} nanosec={js.nanosec}')
    i = names.index(topics.JOINT_NAME)
    x = np.array([js.position[i], js.velocity[i]], dtype=float)
    return js.sec * 1_000_000_000 + js.nanosec, x, float(js.effort[i])


class ControllerNode(GuardedNode, LifecycleNode):
    """Lifecycle shell around one belt_core controller. Subclasses set the class attributes."""

    kind = ''  # 'mpc' | 'smc'
    node_name = ''
    default_rate_hz = 100.0
    default_preset = 'paper'
    # s, the input delay compensated by default (docs/nodes.md, "Delay compensation"): none, as
    # on the paper set at 100 Hz it does not measurably help (IAE -0.02 % at 1 ms).
    default_delay_compensation = 0.0
    # field -> (description with unit, low, high[, none_value]); fields not listed (but ts)
    # are declared with a generic description.
    tuning_table = {}
    # The name of the node whose loop drives this one (``hosted``); empty: its own loop.
    hosted_by = ''

    @property
    def diagnostics_name(self):
        """Name of this node's status on /diagnostics (a host publishes it under it too)."""
        return f'{self.node_name}: control loop'

    @classmethod
    def hosted(cls, host):
        """This node class as a parameter node inside ``host`` (see the module text)."""
        return type('Hosted' + cls.__name__, (cls,), {
            'hosted_by': host, 'default_delay_compensation': 0.0,
            '__doc__': f'{cls.node_name} inside {host}: parameters, publishers, no loop.'})

    def __init__(self, **kwargs):
        super().__init__(self.node_name, **kwargs)
        self.controller = None
        self.recipe_built = None  # the controller's recipe, with what its build solved
        self.state = None
        self._raw_state = None  # newest serialized JointState not decoded yet
        self.timer = None
        self.cmd_pub = None
        self.status_pub = None
        self.state_sub = None
        self._last_stamp = None
        self._last_bucket = None  # control period (stamp // period) of the last computation
        self._last_compute = -math.inf  # monotonic s of the last phase-locked computation
        self._last_cmd = None
        self._active = False
        self.cmd_wanted = True  # someone subscribes to torque_cmd / the status (refreshed)
        self.status_wanted = True
        self._subs_checked = -math.inf
        # The command's CDR, serialized once; each step patches stamp and torque in.
        self._cmd_cdr = wrench_torque_z_patcher(topics.JOINT_NAME)
        self.counts = diagnostics.StatusCounts()
        self.solve_times = diagnostics.SampleWindow()
        self.status_window = status_doc.StatusWindow()
        self.sections = Sections(TICK_SECTIONS)
        self.safe_commands = 0
        self.rebuilds = 0
        self._tuning_specs = self._make_tuning_specs()
        self._choice_specs = [s for s in self._specs() if s.choices]  # fixed once built
        self.bridge = ParameterBridge(self, self._specs(), self._build_config,
                                      strict_declare=False, expand=self._expand_preset)
        self.autostart = self.get_parameter('autostart').value
        self.executor_kind = self.get_parameter('executor').value
        self.stats = LoopStats(1.0 / self.get_parameter('rate_hz').value)
        self.diag_pub = self.create_publisher(diagnostics.DiagnosticArray, topics.DIAGNOSTICS,
                                              qos.DIAGNOSTICS_QOS)
        # Hosted: the host publishes this node's diagnostics.
        self.diag_timer = None if self.hosted_by else self.create_timer(
            self.get_parameter('diagnostics_period').value, self._publish_diagnostics)
        if self.bridge.problem:
            self.get_logger().error(f'invalid parameters: {self.bridge.problem} '
                                    '(configure will fail until fixed)')
        self.reject_live_sim_time('use_sim_time is read-only at runtime: the state stamps and '
                                  'the staleness check would mix two time bases; restart the '
                                  'node with it')
        change = self._service_change_state
        change.callback = self._check_transition(change.callback)
        self.guard_existing()

    def _check_transition(self, handler):
        """Reject a ChangeState whose transition is not available now (rclpy would raise)."""
        def on_change_state(request, response):
            t = request.transition
            available = self._state_machine.available_transitions
            if t.label:
                ok = any(a[1] == t.label for a in available)
            else:
                ok = any(a[0] == t.id for a in available)
            if not ok:
                raise Rejected('invalid_transition', f'transition id={t.id} '
                               f'label={t.label!r} is not available from '
                               f'{self._state_machine.current_state[1]}')
            return handler(request, response)
        return on_change_state

    # -- parameters -----------------------------------------------------------------------

    def _startup_values(self):
        """Model values and preset as configured at startup (defaults + overrides)."""
        overrides = getattr(self, '_parameter_overrides', {}) or {}
        values = {s.name: s.default for s in model_specs()}
        for name in values:
            if name in overrides:
                values[name] = overrides[name].value
        preset = self.default_preset
        if 'preset' in overrides:
            preset = overrides['preset'].value
        return values, preset

    def _make_tuning_specs(self):
        values, preset = self._startup_values()
        try:
            plant = build_plant_params(values)
        except ValueError:
            plant = PAPER_PLANT
        return self.tuning_specs(preset, plant)

    @classmethod
    def tuning_specs(cls, preset, plant):
        """Specs of the tuning fields, defaults from ``preset`` (the default one if unknown)."""
        try:
            base = controllers.make_params(cls.kind, preset, plant)
        except (ValueError, TypeError):
            base = controllers.make_params(cls.kind, cls.default_preset, plant)
        specs = []
        for f in fields(base):
            if f.name == 'ts':
                continue  # ts = 1/rate_hz
            row = cls.tuning_table.get(f.name, (f'{cls.kind} parameter {f.name}.',))
            desc = row[0]
            if len(row) > 1 and isinstance(row[1], tuple):  # (description, allowed strings)
                specs.append(spec_from_field(base, f.name, desc, choices=row[1]))
                continue
            low = row[1] if len(row) > 1 else None
            high = row[2] if len(row) > 2 else None
            none_value = row[3] if len(row) > 3 else None
            specs.append(spec_from_field(base, f.name, desc, low, high,
                                         none_value=none_value))
        return specs

    def _specs(self):
        return model_specs() + self.node_specs() + self._tuning_specs

    @classmethod
    def node_specs(cls):
        """The controller-node parameters that are not model or tuning values."""
        return [
            ParamSpec('rate_hz', float(cls.default_rate_hz), 'Control rate, Hz (the '
                      'controller sample time ts = 1/rate_hz).', 0.1, 10000.0,
                      read_only=True),
            ParamSpec('autostart', True, 'Configure and activate at start (ros2 run).',
                      read_only=True),
            ParamSpec('executor', DEFAULT_EXECUTOR, 'rclpy executor of main(): events '
                      '(rclpy.experimental.EventsExecutor) or single_threaded.',
                      read_only=True, choices=EXECUTORS),
            ParamSpec('phase_locked', True, 'Real time: compute when the first state of each '
                      'control period arrives (the timer only covers a missing state); false: '
                      'compute on the free-running timer.', read_only=True),
            ParamSpec('lockstep', False, 'Compute on the arrival of a state at a control '
                      'instant instead of on the timer (with a lockstep plant).',
                      read_only=True),
            ParamSpec('state_timeout', 0.05, 'A state older than this (node clock minus '
                      'stamp) is stale: safe torque, s.', 1e-4, 10.0),
            ParamSpec('reference_alpha', 0.0, 'Torsion setpoint alpha_ref, rad.'),
            ParamSpec('delay_compensation', float(cls.default_delay_compensation),
                      'Input delay to compensate, s: the controller computes from the state '
                      'the model predicts this long after the sample, with the commands in '
                      'flight (belt_core.delay); 0.0: off. Not applied in lockstep (no delay '
                      'there).', 0.0, DELAY_LIMIT),
            ParamSpec('diagnostics_period', 1.0, 'Period of /diagnostics, s.', 0.05, 60.0,
                      read_only=True),
            ParamSpec('status_rate_hz', DEFAULT_STATUS_RATE, 'Rate of the JSON status topic, '
                      'Hz: one document per round(rate_hz / status_rate_hz) control steps, '
                      'carrying every step of its window (belt_core.status); at or above '
                      'rate_hz: one per step.', 0.1, 10000.0, read_only=True),
            realtime_spec('the control step'),
            middleware_spec(),
            ParamSpec('preset', cls.default_preset, 'Tuning preset; setting it rewrites every '
                      'tuning parameter to the preset values.',
                      choices=tuple(controllers.presets(cls.kind))),
        ]

    @classmethod
    def usage(cls):
        """``--help`` text, generated from the declared specs (belt_ros.usage)."""
        name = cls.node_name
        return usage.node_usage(
            name, f'{name}: the {cls.kind.upper()} controller as a lifecycle node '
            f'(autostart configures and activates it).',
            [('Model (read-only; shared with belt_plant):', model_specs()),
             ('Node:', cls.node_specs()),
             (f'Tuning (defaults of preset {cls.default_preset!r}; setting preset rewrites '
              'them all):', cls.tuning_specs(cls.default_preset, PAPER_PLANT))],
            [f'subscribes {topics.JOINT_STATE} (sensor_msgs/msg/JointState)',
             f'publishes  {topics.torque_cmd(cls.kind)} (geometry_msgs/msg/WrenchStamped, '
             'torque.z in N*m)',
             f'publishes  {topics.controller_status(cls.kind)} (std_msgs/msg/String, JSON)',
             f'publishes  {topics.DIAGNOSTICS} (diagnostic_msgs/msg/DiagnosticArray)',
             f'services   {name}/change_state, {name}/get_state, ... (lifecycle: '
             f'ros2 lifecycle set /{name} deactivate)'])

    def _build_config(self, values):
        check_choices(values, self._choice_specs)
        plant = build_plant_params(values)
        rate = check_positive('rate_hz', values['rate_hz'])
        check_positive('state_timeout', values['state_timeout'])
        ref = Reference(alpha=check_finite('reference_alpha', values['reference_alpha']))
        delay = check_delay('delay_compensation', values['delay_compensation'], DELAY_LIMIT)
        steps = status_doc.steps_per_status(rate, check_positive('status_rate_hz',
                                                                 values['status_rate_hz']))
        base = controllers.make_params(self.kind, values['preset'], plant)
        kwargs = field_values(values, type(base), self._tuning_specs)
        kwargs['ts'] = 1.0 / rate
        params = base.replace(**kwargs)
        return ControllerConfig(plant=plant, plant_set=values['plant_set'], rate_hz=rate,
                                state_timeout=float(values['state_timeout']),
                                lockstep=bool(values['lockstep']), reference=ref,
                                phase_locked=bool(values['phase_locked']),
                                delay_compensation=delay, status_steps=steps,
                                preset=values['preset'], params=params,
                                diagnostics_period=float(values['diagnostics_period']))

    def _expand_preset(self, params, values):
        preset = [p for p in params if p.name == 'preset']
        if not preset:
            return []
        try:
            plant = build_plant_params(values)
            base = controllers.make_params(self.kind, preset[-1].value, plant)
        except (ValueError, TypeError):
            return []  # the on-set callback rejects the preset with the reason
        return [(s.name, ros_value(getattr(base, s.name), s)) for s in self._tuning_specs]

    # -- lifecycle ------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.bridge.problem:
            self.get_logger().error(f'configure failed: {self.bridge.problem}')
            return TransitionCallbackReturn.FAILURE
        cfg = self.bridge.config
        self.bridge.take()
        try:
            self.recipe_built, self.controller = self._make_controller(cfg)
        except Exception as exc:  # any build failure is a FAILURE, not a crash
            self.get_logger().error(f'configure failed: cannot build the {self.kind} '
                                    f'controller: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.cfg = cfg
        self.period_ns = int(round(cfg.ts * 1e9))
        self.stats = LoopStats(cfg.ts)
        self.status_window = status_doc.StatusWindow(cfg.status_steps)
        self.cmd_pub = self.create_lifecycle_publisher(
            WrenchStamped, topics.torque_cmd(self.kind), qos.copy_of(qos.COMMAND_QOS),
            qos_overriding_options=qos.publisher_options())
        self.status_pub = self.create_lifecycle_publisher(
            String, topics.controller_status(self.kind), qos.STATUS_QOS)
        self._subscribe_state(cfg)
        self.get_logger().info(
            f'configured {self.kind} preset={cfg.preset} at {cfg.rate_hz:g} Hz '
            f'(ts={cfg.ts:g} s){self._configured_where(cfg)}; '
            f'{model_summary(cfg.plant, cfg.plant_set)}; params={cfg.params.as_dict()}')
        return TransitionCallbackReturn.SUCCESS

    def _subscribe_state(self, cfg):
        """The state subscription (none when hosted: the host hands each step over)."""
        if self.hosted_by:
            return
        if cfg.lockstep:  # every state may be a control instant: decode each one
            self.state_sub = self.create_subscription(JointState, topics.JOINT_STATE,
                                                      self._on_state, qos.STATE_QOS,
                                                      reader=cdr.read_joint_state)
        else:
            # The plant publishes at 1 kHz, the controller needs the latest state only at its
            # ticks: keep the serialized bytes and decode once per tick (docs/nodes.md).
            self.state_sub = self.create_subscription(JointState, topics.JOINT_STATE,
                                                      self._on_state_raw, qos.STATE_QOS,
                                                      raw=True)

    def _configured_where(self, cfg):
        """The tail of the 'configured' log line: how this node gets its samples."""
        if self.hosted_by:
            return f' inside {self.hosted_by}'
        return f', lockstep={cfg.lockstep}, delay_compensation={cfg.delay_compensation:g} s'

    def recipe(self, cfg=None):
        """What this node's controller is built from (``belt_core.controllers.Recipe``)."""
        cfg = self.cfg if cfg is None else cfg
        # Lockstep: the plant applies each command at the sample it came from (no delay).
        return controllers.Recipe(self.kind, cfg.preset, cfg.plant, cfg.params.as_dict(),
                                  0.0 if cfg.lockstep else cfg.delay_compensation, cfg.ts)

    def _make_controller(self, cfg):
        """(the recipe carrying what its build solved, the controller reset to the applied
        torque). The recipe is what belt_control's loop process builds its own copy from."""
        recipe, ctrl = self.recipe(cfg).build_recorded()
        self._take_raw_state()
        u0 = self.state.effort if self.state is not None else SAFE_TORQUE
        ctrl.reset(u0 if math.isfinite(u0) else SAFE_TORQUE)
        return recipe, ctrl

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        super().on_activate(state)
        self._active = True
        if self.hosted_by:  # the host's loop computes; nothing to start
            return TransitionCallbackReturn.SUCCESS
        if not self.cfg.lockstep:
            self.timer = self.create_timer(self.cfg.ts, self._on_timer)
        self.get_logger().info(f'{self.kind} active')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_timer()
        self._active = False
        if self.hosted_by:  # the host's loop decides the torque (its watchdog, its swaps)
            return super().on_deactivate(state)
        self._take_raw_state()
        stamp = self.state.stamp_ns if self.state is not None else \
            self.get_clock().now().nanoseconds
        self.refresh_subscribers(force=True)
        self.flush_status()
        self._send_safe_torque(stamp)
        self.get_logger().info(f'{self.kind} inactive: sent safe torque {SAFE_TORQUE:g} N*m')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy()
        self.get_logger().info(f'{self.kind} cleaned up')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._active:  # shutdown from active: stop as deactivate does
            self._stop_timer()
            self._active = False
            self._take_raw_state()
            stamp = self.state.stamp_ns if self.state is not None else \
                self.get_clock().now().nanoseconds
            self.flush_status()
            self._send_safe_torque(stamp)
            self.get_logger().info(f'{self.kind} shutting down from active: sent safe torque '
                                   f'{SAFE_TORQUE:g} N*m')
        self._destroy()
        self.get_logger().info(f'{self.kind} finalized')
        return TransitionCallbackReturn.SUCCESS

    def _send_safe_torque(self, stamp_ns):
        """The one safe-torque command of a deactivation or shutdown, delivered: wait (at
        most SAFE_ACK_TIMEOUT) until every reliable reader acknowledged it, before the
        publisher is deactivated or destroyed (a writer deleted first took an unacknowledged
        sample with it: the reader never got the safe torque, seen under load)."""
        self._publish_command(stamp_ns, SAFE_TORQUE)
        if self.cmd_pub is not None and self.cmd_wanted:
            self.cmd_pub.wait_for_all_acked(Duration(seconds=SAFE_ACK_TIMEOUT))

    def _stop_timer(self):
        if self.timer is not None:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = None

    def _destroy(self):
        self._stop_timer()
        self._active = False
        if self.state_sub is not None:
            self.destroy_subscription(self.state_sub)
            self.state_sub = None
        for pub in (self.cmd_pub, self.status_pub):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        self.cmd_pub = None
        self.status_pub = None
        self.controller = None
        self.recipe_built = None

    # -- the loop -------------------------------------------------------------------------

    def _on_state(self, js):
        try:
            stamp, x, effort = parse_joint_state(js)
            cfg = getattr(self, 'cfg', None)
            if cfg is not None and not cfg.lockstep:
                ahead = stamp - self.get_clock().now().nanoseconds
                if ahead > cfg.state_timeout * 1e9:
                    raise Rejected('future_stamp', f'state stamped {ahead * 1e-9:.3f} s '
                                   f'ahead of the node clock (tolerance state_timeout = '
                                   f'{cfg.state_timeout:g} s)')
        except Rejected as r:  # the old state stays (and goes stale)
            self.guard.reject(r.key, r.why)
            return
        self.state = _State(stamp, x, effort, time.monotonic())
        if self._active and self.cfg.lockstep and stamp % self.period_ns == 0:
            if stamp == self._last_stamp and self._last_cmd is not None:
                self._publish_command(stamp, self._last_cmd)  # republished state: same answer
            else:
                self._tick()

    def _on_state_raw(self, data):
        if not self._active or not self.cfg.phase_locked:
            self._raw_state = data  # the timer decodes the newest one and judges it
            return
        stamp = _cdr_stamp_ns(data)
        if stamp is None:  # cannot be a JointState: rejected now, the old state stays
            self.guard.reject('malformed', f'{len(data)} bytes on {topics.JOINT_STATE} that '
                              'cannot be a JointState (no CDR header and stamp)')
            return
        # Hostile input must not buy computations: only a period later than the last one, and
        # not beyond state_timeout in the future: that state is rejected now, counted and the
        # old state kept, as its decoding would (kept as the newest bytes instead, it was
        # overwritten by the next state before anything looked at it: never counted).
        ahead = stamp - self.get_clock().now().nanoseconds
        if ahead > self.cfg.state_timeout * 1e9:
            self.guard.reject('future_stamp', f'state stamped {ahead * 1e-9:.3f} s ahead of '
                              f'the node clock (tolerance state_timeout = '
                              f'{self.cfg.state_timeout:g} s)')
            return
        self._raw_state = data
        bucket = stamp // self.period_ns
        if self._last_bucket is None or bucket > self._last_bucket:  # a new period: compute
            self._last_bucket = bucket
            self._last_compute = time.monotonic()
            t0 = time.thread_time_ns()
            self._take_raw_state()
            self.sections.add('decode', time.thread_time_ns() - t0)
            self._tick()

    def _take_raw_state(self):
        data, self._raw_state = self._raw_state, None
        if data is None:
            return
        js = self.guard.decode(topics.JOINT_STATE, data, cdr.read_joint_state)
        if js is not None:  # else counted as malformed; the old state stays
            self._on_state(js)

    def _on_timer(self):
        if self.cfg.phase_locked:
            if time.monotonic() - self._last_compute < WATCHDOG_PERIODS * self.cfg.ts:
                return  # states arrive and drive the computation; the timer only watches
            self._take_raw_state()
            st = self.state
            if st is not None and st.stamp_ns // self.period_ns == self._last_bucket and \
                    (self.get_clock().now().nanoseconds - st.stamp_ns) * 1e-9 \
                    <= self.cfg.state_timeout:
                # This period was computed already and its state is not stale: one computation
                # per control period; a stale one gets the safe torque from _tick.
                return
        else:
            self._take_raw_state()
        self._tick()

    def destroy_node(self):
        """Destroy the node and its lifecycle state machine.

        rclpy's LifecycleNode leaves its state machine (a native handle holding the node's
        handle, which holds the context's) alive after ``destroy_node()``: the context could
        then not be finalized before exit and the DDS participant was deleted by the C++ exit
        handlers under its running listener thread (SIGSEGV / heap-corruption aborts at
        SIGINT and SIGTERM; ``belt_ros.runtime.finish_rclpy``)."""
        result = super().destroy_node()
        machine = getattr(self, '_state_machine', None)  # rclpy's attribute (Jazzy 7.1)
        if machine is not None:
            machine.destroy_when_not_in_use()
        return result

    def executor_priority(self):
        """SCHED_FIFO priority wanted for the executor thread (belt_ros.runtime); none in
        lockstep, which runs as fast as it can and is not real time (at FIFO it starved every
        normal process of the machine, the probe waiting for it among them)."""
        if self.hosted_by or self.get_parameter('lockstep').value:
            return 0  # hosted: the host's loop thread has its own realtime_priority
        return self.get_parameter('realtime_priority').value

    def middleware_priority(self):
        """SCHED_FIFO priority wanted for the process's other threads (belt_ros.runtime);
        none when hosted (belt_control's DDS threads keep the normal policy: its loop runs in
        a process of its own) or in lockstep."""
        if self.hosted_by or not self.get_parameter('realtime_middleware').value:
            return 0
        return self.executor_priority()

    @property
    def active(self):
        """Whether the node is in the lifecycle state 'active' (it publishes commands)."""
        return self._active

    def apply_pending(self):
        """Build the controller of an accepted parameter set, if any (in the caller's thread;
        the running one stays when the build fails)."""
        cfg = self.bridge.take()
        if cfg is None:
            return
        try:
            recipe, ctrl = self._make_controller(cfg)
        except Exception as exc:  # noqa: B902 - any failure keeps the running controller
            # The parameters were accepted but cannot be built: say so on /diagnostics too
            # (ERROR until a later set builds), and keep running the old controller.
            self.bridge.problem = f'rebuild failed, running the previous controller: {exc}'
            self.get_logger().error(self.bridge.problem)
            return
        self.bridge.problem = ''
        self.controller, self.recipe_built = ctrl, recipe
        if cfg.status_steps != self.status_window.steps:
            self.flush_status()
            self.status_window = status_doc.StatusWindow(cfg.status_steps)
        self.cfg = cfg
        self.rebuilds += 1
        # Throttled (belt_ros.guard.ThrottledLog): a user's sets each get their line; a storm
        # of them (50 a second in tools/bench nodes --storm) one line per LOG_PERIOD, which
        # says how many it held back, instead of a /rosout message of every parameter each.
        self.guard.log('rebuilt', 'info', f'{self.kind} rebuilt: preset={cfg.preset} '
                       f'params={cfg.params.as_dict()}')

    def _tick(self):
        start = self.stats.tick_start()
        self.apply_pending()
        self.refresh_subscribers()
        st = self.state
        now_ns = self.get_clock().now().nanoseconds
        if st is None:
            stamp, res, status = now_ns, None, STATUS_NO_STATE
            why = 'no state received yet'
        elif not self.cfg.lockstep and abs(now_ns - st.stamp_ns) * 1e-9 > self.cfg.state_timeout:
            stamp, res, status = st.stamp_ns, None, STATUS_STALE_STATE
            why = (f'state is {(now_ns - st.stamp_ns) * 1e-9:.3f} s old (timeout '
                   f'{self.cfg.state_timeout:g} s)')
        else:
            u_prev = st.effort if math.isfinite(st.effort) else SAFE_TORQUE
            stamp = st.stamp_ns
            if not math.isfinite(st.effort):
                res = invalid_state_result(SAFE_TORQUE, f'effort is not finite: {st.effort}')
            else:
                c0 = time.thread_time_ns()
                res = self.controller.compute(stamp * 1e-9, st.x, u_prev, self.cfg.reference)
                self.sections.add('compute', time.thread_time_ns() - c0)
            status = res.status
            why = res.message
        self.finish_step(stamp, res, status, why, now_ns)
        self.sections.cycle()
        self.stats.tick_end(start)

    def finish_step(self, stamp_ns, res, status, why, now_ns):
        """Everything that follows a control step, for every arrangement (this node's own
        tick and ``belt_control``'s loop): the torque (a missing or non-finite one becomes the
        safe torque, counted), the throttled warning of a step that did not come from the
        primary law, the command, the status counts and solve times, and the step's row of the
        status window (a JSON document when the window is full). ``res`` is the
        ``ControlResult`` (None: no state to compute from; ``status`` and ``why`` say why).
        Returns the torque commanded, N*m."""
        u = res.u if res is not None and math.isfinite(res.u) else SAFE_TORQUE
        if res is None or u != res.u or not res.ok:
            if res is None or u == SAFE_TORQUE:
                self.safe_commands += 1
            if why:
                # Our own throttle (belt_ros.guard.ThrottledLog), not rclpy's: rclpy looks up
                # the caller's frame on every call, throttled or not (1.7 ms here), which at
                # 250 Hz took 40 % of a core from a controller waiting for its plant.
                self.guard.log(f'step:{status}', 'warning', f'{self.kind}: {status}: {why}')
        p0 = time.thread_time_ns()
        self._publish_command(stamp_ns, u)
        p1 = time.thread_time_ns()
        self._last_stamp = stamp_ns
        self._last_cmd = u
        self.counts.add(status)
        if res is not None:
            self.solve_times.add(res.solve_time)
        self._record_status(stamp_ns, u, status, res, why, now_ns)
        sec = self.sections
        sec.add('publish_command', p1 - p0)
        sec.add('publish_status', time.thread_time_ns() - p1)
        return u

    def refresh_subscribers(self, force=False):
        """Whether the command and status topics have subscribers (every 0.1 s at most).
        Hosted: nothing (every step is published; the host's thread must not query the
        graph)."""
        if self.hosted_by:
            return
        now = time.monotonic()
        if not force and now - self._subs_checked < SUBSCRIBERS_REFRESH:
            return
        self._subs_checked = now
        cmd, status = self.cmd_pub, self.status_pub
        self.cmd_wanted = cmd is not None and cmd.get_subscription_count() > 0
        self.status_wanted = status is not None and status.get_subscription_count() > 0

    def _publish_command(self, stamp_ns, u):
        if self.cmd_pub is None or not self.cmd_wanted:
            return
        self.cmd_pub.publish(self._cmd_cdr.bytes_for(
            stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000, float(u)))

    def _record_status(self, stamp_ns, u, status, res, why, now_ns):
        """The step's row of the status window (belt_core.status); publish when it is full."""
        if self.status_pub is None or not self.status_wanted:
            return
        if res is None:
            row = (stamp_ns, status, 'safe_torque', u, None, 0.0, 0, None, 0.0)
        else:
            row = (stamp_ns, status, res.source, u, res.du, res.solve_time, res.iterations,
                   res.cost if math.isfinite(res.cost) else None, res.slack)
        if self.status_window.add(*row, (now_ns - stamp_ns) * 1e-9, why):
            self.flush_status()

    def stagger_status(self, k, n):
        """The ``k``-th of ``n`` controllers in one loop: its first status window is shorter
        by k/n of a window, so the n documents of a window go out in different cycles."""
        steps = self.status_window.steps
        self.status_window = status_doc.StatusWindow(steps, first=steps - k * steps // n)

    def flush_status(self):
        """Publish the status document of the steps not yet published (if any)."""
        doc = self.status_window.doc()
        if doc is not None and self.status_pub is not None:
            self.status_pub.publish(String(data=json.dumps(doc)))

    def step_values(self):
        """The /diagnostics values of this controller's steps over the window since the last
        call (solve times, statuses) and in total (fallbacks, safe commands, rebuilds, status
        documents): one builder for the node's own diagnostics and belt_control's.
        Returns (values, the window's status counts)."""
        p50, p99, pmax = self.solve_times.take()
        window = self.counts.take()
        total = dict(self.counts.total)
        values = {
            'solve_time_p50_ms': p50 * 1e3,
            'solve_time_p99_ms': p99 * 1e3,
            'solve_time_max_ms': pmax * 1e3,
            'fallbacks_total': sum(total.get(s, 0) for s in (STATUS_FALLBACK_SHIFTED,
                                                             STATUS_FALLBACK_SAFE)),
            'safe_commands_total': self.safe_commands,
            'rebuilds_total': self.rebuilds,
            'status_documents_total': self.status_window.documents,
            'status_steps': self.status_window.steps,
        }
        values.update({f'status_{k}': v for k, v in window.items()})
        values.update({f'status_total_{k}': v for k, v in total.items()})
        if getattr(self, 'cfg', None) is not None:
            values['preset'] = self.cfg.preset
            values['delay_compensation_s'] = self.cfg.delay_compensation
            values['damping'] = f'{self.cfg.plant.damping} (d={self.cfg.plant.d:+.0f})'
        return values, window

    def diagnostic_status(self, extra=None):
        """This controller's one /diagnostics status, for every arrangement: its own timer
        publishes it, a host (belt_control) publishes it with each of its snapshots. The
        window's step values (``step_values``), rejections, sections and collector pauses;
        the level and message from ``diagnostics.source_status`` (a stray state publisher,
        invalid parameters, steps without a usable state, fallbacks, rejected input). A node
        with a loop of its own adds its tick figures, sections and the state topic's publisher
        count; hosted, none of them (the host's loop and publishing thread are timed on its
        own status, and its threads do not query the graph). ``extra``: the host's values,
        listed last."""
        label = self._state_machine.current_state[1] if hasattr(self, '_state_machine') \
            else 'unknown'
        steps, window = self.step_values()
        rejected = self.guard.take_window()
        values = {}
        publishers = None
        if not self.hosted_by:
            values.update(self.stats.report())
            publishers = self.state_publishers('states from all of them are mixed')
        values['lifecycle_state'] = label
        values.update(steps)
        if publishers is not None:
            values['state_publishers'] = publishers
            values['executor_scheduling'] = getattr(self, 'executor_policy', 'SCHED_OTHER')
            values['middleware_threads_fifo'] = getattr(self, 'middleware_threads', 0)
        else:
            values['rate_nominal_hz'] = self.cfg.rate_hz if getattr(self, 'cfg', None) \
                else self.get_parameter('rate_hz').value
        values.update(self.guard.values())
        if not self.hosted_by:  # hosted, the host times its publishing thread
            values.update(self.sections.report())
        values.update(gcpause.PAUSES.report())  # the collector's pauses in this process
        values.update(extra or {})
        return diagnostics.source_status(self.diagnostics_name, label, values, window,
                                         rejected, self.bridge.problem, publishers,
                                         self._active)

    def _publish_diagnostics(self):
        diagnostics.publish(self.diag_pub, self.get_clock().now().nanoseconds,
                            [self.diagnostic_status()])


def run(node_cls, args=None):
    """main() of a controller executable: init, optional autostart, spin, clean shutdown."""
    def build():
        node = node_cls()
        autostart(node)
        return [node], node.executor_kind
    return run_nodes(node_cls.node_name, build, args, usage=node_cls.usage)
