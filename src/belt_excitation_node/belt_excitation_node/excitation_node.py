"""belt_excitation: the designed identification input as a command source (a thin shell).

The registry's kind ``excite`` (belt_core.kinds): a command source that is not a feedback
controller. The node is a shell around ``belt_core.excitation.ExcitationController`` (built
like every controller from a ``belt_core.controllers.Recipe``, preset ``default`` with every
schedule field from the parameters). On every ``belt/joint_state`` sample whose stamp is a
control instant (a multiple of ``ts`` after the first stamp it saw) it publishes the scheduled
torque on ``belt/excite/torque_cmd``, stamped with that state's stamp, the way a controller
does; the plant applies it when ``active_controller`` is ``excite`` (in real time or in
lockstep). The torque depends on the stamp only, so no message can make it send anything but
the schedule, and |u| <= min(amplitude, u_max).

Hostile input (``belt_ros.guard``): every callback runs guarded. A state that does not
deserialize, has an invalid stamp, or is stamped before the first one is rejected, counted on
/diagnostics (``belt_excitation: command source``, every ``diagnostics_period``) and logged
(throttled); the schedule goes on.

Every arrangement hosts it: its own executable ``belt_excitation``; ``belt_composed --sources
mpc,smc,excite`` (this class, unchanged); ``belt_control --sources mpc,smc,excite``
(``ExcitationNode.hosted('belt_control')``: the parameters and the publisher here, the schedule
computed in belt_control's loop from ``recipe_built``, its time origin the loop's first cycle,
pacing left to the loop).
"""

from dataclasses import dataclass
from dataclasses import fields
import math
import sys
import time

from belt_core import cdr
from belt_core import controllers
from belt_core import topics
from belt_core.controller import SAFE_TORQUE
from belt_core.excitation import ExcitationParams
from belt_core.params import check_nonnegative
from belt_ros import diagnostics
from belt_ros import qos
from belt_ros.guard import GuardedNode
from belt_ros.guard import Rejected
from belt_ros.params import build_plant_params
from belt_ros.params import model_specs
from belt_ros.params import ParameterBridge
from belt_ros.params import ParamSpec
from belt_ros.params import spec_from_field
from belt_ros.runtime import run_nodes
from belt_ros.usage import node_usage
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

PRESET = 'default'  # belt_core.excitation.EXCITATION_PRESETS; the parameters give every field


@dataclass(frozen=True)
class ExciteConfig:
    """What belt_excitation runs with."""

    plant: object  # PlantParams (u_max bounds the torque)
    excitation: ExcitationParams
    pace: float  # stamp seconds per wall second at most (0: as fast as the plant goes)
    diagnostics_period: float = 1.0  # s

    @property
    def ts(self):
        """Command period, s (the control instants)."""
        return self.excitation.ts

    @property
    def rate_hz(self):
        return 1.0 / self.excitation.ts


def excite_specs():
    """Parameters of the node: the model (for u_max), every ExcitationParams field, pacing."""
    q = ExcitationParams()
    text = {
        'signal': ('Excitation signal: multisine (Schroeder phases) or chirp (linear).', None,
                   None),
        'amplitude': ('Peak torque of the excitation, N*m.', 0.0, None),
        'f_min': ('Lowest tone / chirp start, Hz.', 0.0, None),
        'f_max': ('Highest tone / chirp end, Hz (<= 1/(2 ts)).', 0.0, None),
        'tones': ('Multisine: number of tones over [f_min, f_max].', 1, 1000),
        'decay_time': ('Zero input at the start (free decay), s.', 0.0, None),
        'excite_time': ('Length of the excitation phase, s.', 0.0, None),
        'ts': ('Command period (control instants), s.', 0.0, None),
    }
    specs = model_specs()
    for f in fields(ExcitationParams):
        desc, low, high = text[f.name]
        specs.append(spec_from_field(q, f.name, desc, low, high, read_only=True))
    specs.append(ParamSpec('pace', 0.0, 'Hold each command until the wall clock since the '
                           'first state reaches stamp/pace (a lockstep plant then runs at pace '
                           'x real time, which a recorder can follow); 0.0: no pacing. '
                           'Ignored inside belt_control (its loop keeps the time).', 0.0,
                           1000.0, read_only=True))
    specs.append(ParamSpec('diagnostics_period', 1.0, 'Period of /diagnostics, s.', 0.05,
                           60.0, read_only=True))
    return specs


def build_excite_config(values):
    """ExciteConfig from a parameter dict (raises ParameterError naming the field)."""
    plant = build_plant_params(values)
    exc = ExcitationParams(**{f.name: values[f.name] for f in fields(ExcitationParams)})
    return ExciteConfig(plant=plant, excitation=exc,
                        pace=check_nonnegative('pace', values['pace']),
                        diagnostics_period=float(values['diagnostics_period']))


class ExcitationNode(GuardedNode, Node):
    """belt_excitation: the schedule published as the ``excite`` command source.

    The public methods are those belt_control uses on every hosted command source (the
    controller nodes have the same): ``recipe``, ``apply_pending``, ``active``,
    ``finish_step``, ``step_values``, ``diagnostic_status``, ``stagger_status``, ``hosted``."""

    kind = topics.EXCITATION
    node_name = topics.EXCITE_NODE
    diagnostics_name = f'{topics.EXCITE_NODE}: command source'
    hosted_by = ''  # the node whose loop drives this one (``hosted``); empty: its own

    @classmethod
    def hosted(cls, host):
        """This node class as a parameter node inside ``host``: no state subscription, no
        timers, no /diagnostics of its own (the host publishes ``step_values``)."""
        return type('Hosted' + cls.__name__, (cls,), {
            'hosted_by': host,
            '__doc__': f'{cls.node_name} inside {host}: parameters and publisher, no loop.'})

    def __init__(self, **kwargs):
        super().__init__(self.node_name, **kwargs)
        self.bridge = ParameterBridge(self, excite_specs(), build_excite_config)
        cfg = self.cfg = self.bridge.config
        # recipe_built: what a host's loop process builds its own copy from (controller_node's)
        self.recipe_built, self.controller = self.recipe().build_recorded()
        self.period_ns = int(round(cfg.excitation.ts * 1e9))
        self.t0_ns = None
        self.t0_wall = None
        self.pace = 0.0 if self.hosted_by else cfg.pace
        self.pending = None  # (due monotonic s, message) held back by pacing
        self.sent = 0  # commands published
        self.safe_commands = 0
        self.last_u = 0.0
        self.pub = self.create_publisher(
            WrenchStamped, topics.torque_cmd(self.kind), qos.copy_of(qos.COMMAND_QOS),
            qos_overriding_options=qos.publisher_options())
        self.sub = self.timer = self.diag_timer = self.diag_pub = None
        if not self.hosted_by:
            self.sub = self.create_subscription(JointState, topics.JOINT_STATE,
                                                self._on_state, qos.STATE_QOS,
                                                reader=cdr.read_joint_state)
            if self.pace > 0.0:
                self.timer = self.create_timer(0.001, self._flush)
            self.diag_pub = self.create_publisher(diagnostics.DiagnosticArray,
                                                  topics.DIAGNOSTICS, qos.DIAGNOSTICS_QOS)
            self.diag_timer = self.create_timer(cfg.diagnostics_period,
                                                self._publish_diagnostics)
        q = cfg.excitation
        where = f' inside {self.hosted_by}' if self.hosted_by else ''
        self.get_logger().info(
            f'{q.signal} |u| <= {q.amplitude:g} N*m over {q.f_min:g}-'
            f'{q.f_max:g} Hz, free decay {q.decay_time:g} s, excitation {q.excite_time:g} s,'
            f' ts {q.ts * 1e3:g} ms, u_max {cfg.plant.u_max:g} N*m{where}')
        self.guard_existing()

    # -- what a host uses (belt_control) ------------------------------------------------

    def recipe(self):
        """What the schedule is built from (``belt_core.controllers.Recipe``)."""
        cfg = self.cfg
        return controllers.Recipe(self.kind, PRESET, cfg.plant, cfg.excitation.as_dict(),
                                  0.0, cfg.excitation.ts)

    def apply_pending(self):
        """Nothing: every parameter is read-only, the schedule never changes."""

    @property
    def active(self):
        """Always: a plain node publishes whenever it runs (the plant chooses the source)."""
        return True

    def stagger_status(self, k, n):
        """Nothing: no status topic to spread over the cycles."""

    def executor_priority(self):
        return 0

    def finish_step(self, stamp_ns, res, status, why, now_ns):
        """Everything that follows a step (this node's own and a host's loop): the torque (a
        missing or non-finite one becomes the safe torque, counted), then the command, stamped
        with the state it answers (held back by pacing when ``pace`` > 0). Returns it, N*m."""
        u = res.u if res is not None and math.isfinite(res.u) else SAFE_TORQUE
        if res is None or u != res.u:
            self.safe_commands += 1
        self.last_u = u
        out = WrenchStamped()
        out.header.stamp.sec = stamp_ns // 1_000_000_000
        out.header.stamp.nanosec = stamp_ns % 1_000_000_000
        out.header.frame_id = topics.JOINT_NAME
        out.wrench.torque.z = float(u)
        if self.pace > 0.0:
            self.pending = (self.t0_wall + (stamp_ns - self.t0_ns) * 1e-9 / self.pace, out)
            self._flush()
            return u
        self.pub.publish(out)
        self.sent += 1
        return u

    def step_values(self):
        """The /diagnostics values of the source: commands and the schedule (one builder for
        this node's diagnostics and belt_control's). Returns (values, {})."""
        q = self.cfg.excitation
        return {'commands_total': self.sent, 'safe_commands_total': self.safe_commands,
                'fallbacks_total': 0, 'signal': q.signal, 'amplitude_nm': q.amplitude,
                'excitation_end_s': q.decay_time + q.excite_time,
                'rate_nominal_hz': self.cfg.rate_hz, 'last_torque_nm': self.last_u}, {}

    # -- its own loop ---------------------------------------------------------------------

    def _on_state(self, js):
        """A decoded JointState (``belt_core.cdr.JointStateFields``): only its stamp counts."""
        if js.sec < 0 or js.nanosec >= 1_000_000_000:
            raise Rejected('bad_stamp', f'stamp sec={js.sec} nanosec={js.nanosec}')
        ns = js.sec * 1_000_000_000 + js.nanosec
        if self.t0_ns is None:
            self.t0_ns = ns
            self.t0_wall = time.monotonic()
        rel = ns - self.t0_ns
        if rel < 0:
            raise Rejected('early_stamp', f'state stamped {rel * 1e-9:.3f} s before the '
                           'first one')
        if rel % self.period_ns:
            return  # not a control instant
        res = self.controller.compute(rel * 1e-9, None, self.last_u)
        self.finish_step(ns, res, res.status, res.message,
                         self.get_clock().now().nanoseconds)

    def _flush(self):
        if self.pending is not None and time.monotonic() >= self.pending[0]:
            self.pub.publish(self.pending[1])
            self.pending = None
            self.sent += 1

    def diagnostic_status(self, extra=None):
        """The source's one /diagnostics status, for every arrangement (its own timer, a
        host's snapshots): ``step_values``, its rejections, level and message from
        ``diagnostics.source_status`` (the rules of the controllers; a schedule has no state
        to lack and no fallback). ``extra``: the host's values, listed last."""
        values, window = self.step_values()
        values.update(self.guard.values())
        values.update(extra or {})
        label = 'waiting for the first state' if self.t0_ns is None and not self.hosted_by \
            else 'running'
        return diagnostics.source_status(self.diagnostics_name, label, values, window,
                                         self.guard.take_window(), self.bridge.problem)

    def _publish_diagnostics(self):
        diagnostics.publish(self.diag_pub, self.get_clock().now().nanoseconds,
                            [self.diagnostic_status()])

    @classmethod
    def usage(cls):
        """``--help`` text (belt_ros.usage)."""
        specs = excite_specs()
        n_model = len(model_specs())
        return node_usage(
            cls.node_name, f'{cls.node_name} (node {cls.node_name}): the designed '
            "identification input, published as the plant's command source "
            f'{cls.kind!r} (docs/identify.md).',
            [('Model (read-only; u_max bounds the torque):', specs[:n_model]),
             ('Schedule (read-only):', specs[n_model:])],
            [f'subscribes {topics.JOINT_STATE} (sensor_msgs/msg/JointState: the stamps)',
             f'publishes  {topics.torque_cmd(cls.kind)} (geometry_msgs/msg/WrenchStamped, '
             'torque.z in N*m, stamped with the state it answers)',
             f'publishes  {topics.DIAGNOSTICS} (diagnostic_msgs/msg/DiagnosticArray)'])


def main(args=None):
    """Entry point of belt_excitation (the node)."""
    def build():
        return [ExcitationNode()], 'single_threaded'
    return run_nodes(topics.EXCITE_NODE, build, args, usage=ExcitationNode.usage)


if __name__ == '__main__':
    sys.exit(main())
