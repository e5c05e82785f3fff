"""belt_control: the joint and both controllers in one process, one real-time loop thread.

The ros2_control arrangement (docs/nodes.md, "Arrangements"): a dedicated thread runs
``belt_core.control_loop.ControlLoop`` at absolute deadlines (``Pacer``: sleep to ``spin_margin``
before the deadline, then a short spin), read -> update -> write in the same cycle, no message
and no executor inside the cycle. The executor (in the main thread) only serves ROS I/O:
parameters, the reset service, /diagnostics and controller rebuilds.

The graph is the one of the separate nodes: the process hosts parameter nodes named
``belt_plant``, ``belt_mpc`` and ``belt_smc`` with the very parameters, descriptors and
validation of ``belt_plant``, ``belt_mpc`` and ``belt_smc`` (their classes' own tables and
bridges), so ``ros2 param set /belt_plant active_controller smc`` swaps and ``ros2 param set
/belt_mpc horizon 30`` retunes exactly as before, and ``belt_plant/reset`` resets. Every cycle
publishes ``belt/joint_state``; every control step of a controller publishes its
``torque_cmd`` and status (the controller node's own publishing code); /diagnostics carries the
same statuses as the separate nodes plus ``belt_control: loop`` (overruns: count, worst, last;
skipped ticks; cycle-start lateness and work time).

Loop node parameters (``belt_control``): ``keep_hot`` (the inactive controller computes every
step, so a swap takes its latest command; false: it is reset to the applied torque at the swap),
``realtime_priority`` (0: normal scheduling; 1..99: SCHED_FIFO for the loop thread when the
process may, else a warning), ``spin_margin`` (s of busy wait before a deadline),
``switch_interval`` (s, ``sys.setswitchinterval``: how long another thread may hold the GIL
before the loop thread gets it; docs/benchmarks_nodes.md measures it).

Missed deadlines: a cycle that runs past its period is an overrun; the cycles whose deadlines
passed meanwhile are skipped (the joint ticks on, holding the last command until the watchdog's
``command_timeout``, then the safe torque), so the joint stays locked to wall time.

Lockstep (``belt_plant`` ``lockstep: true``): no pacing; cycles run back to back on sim time
(stamps k*dt, /clock published) until ``lockstep_duration``: the run equals
``belt_core.simulate`` bit for bit.
"""

import sys
import threading
import time

from belt_core import realtime
from belt_core import topics
from belt_core.control_loop import ControlLoop
from belt_core.control_loop import CycleStats
from belt_core.control_loop import Pacer
from belt_core.control_loop import SimJoint
from belt_core.control_loop import Sections
from belt_core.control_loop import SOURCE_NONE
from belt_core.controller import SAFE_TORQUE
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.params import ParameterError
from belt_core.plant import PlantSim
from belt_core.scenario import ticks_per
from belt_mpc_node.mpc_node import MpcNode
from belt_plant_node.plant_node import build_config as build_plant_config
from belt_plant_node.plant_node import plant_specs
from belt_plant_node.plant_node import create_plant_publishers
from belt_ros import diagnostics
from belt_ros import gcpause
from belt_ros.cdr import joint_state_patcher
from belt_ros.guard import GuardedNode
from belt_ros.params import ParameterBridge
from belt_ros.params import ParamSpec
from belt_ros.runtime import autostart
from belt_ros.runtime import run_nodes
from belt_ros.usage import node_usage
from belt_smc_node.smc_node import SmcNode
from builtin_interfaces.msg import Time
import numpy as np
import rclpy
from rclpy.lifecycle import LifecycleNode
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

CONTROL_NODE = 'belt_control'
REBUILD_PERIOD = 0.05  # s, how often the executor picks up accepted controller parameters


def _hosted(cls):
    """A controller node class whose loop is belt_control's: parameters, publishers, no timer."""

    class Hosted(cls):
        # No transport between the loop's sample and its write: no input delay to compensate.
        default_delay_compensation = 0.0

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.destroy_timer(self.diag_timer)  # belt_control publishes its diagnostics
            self.compute_stats = None

        def _subscribe_state(self, cfg):
            """None: the loop thread hands each sample to the controller."""

        def _configured_where(self, cfg):
            return f' inside {CONTROL_NODE}'

        def executor_priority(self):
            return 0  # belt_control's loop thread has its own realtime_priority

        def refresh_subscribers(self, force=False):
            """Nothing: inside belt_control every step is published (see ControlNode)."""

        def on_activate(self, state):
            LifecycleNode.on_activate(self, state)
            self._active = True
            return TransitionCallbackReturn.SUCCESS

        def on_deactivate(self, state):
            self._active = False
            return LifecycleNode.on_deactivate(self, state)

    Hosted.__name__ = 'Hosted' + cls.__name__
    return Hosted


HostedMpc = _hosted(MpcNode)
HostedSmc = _hosted(SmcNode)


def control_specs():
    """Parameters of the loop node itself."""
    return [
        ParamSpec('keep_hot', True, 'The inactive controller computes every step (swap takes '
                  'its latest command); false: reset to the applied torque at the swap.',
                  read_only=True),
        ParamSpec('realtime_priority', realtime.DEFAULT_PRIORITY, 'SCHED_FIFO priority of '
                  'the loop thread, 1..99 (0: normal scheduling). Where the process may not '
                  '(no CAP_SYS_NICE, RLIMIT_RTPRIO too low) it warns once and runs with normal '
                  'scheduling.', 0, 99, read_only=True),
        ParamSpec('lock_memory', True, 'mlockall the process (no page faults in the loop); '
                  'refused: a warning.', read_only=True),
        ParamSpec('cpu_affinity', -1, 'CPU number to pin the loop thread to (-1: any CPU).',
                  -1, 1023, read_only=True),
        ParamSpec('spin_margin', 0.0002, 'Busy wait before each deadline after the sleep, s.',
                  0.0, 0.002, read_only=True),
        ParamSpec('switch_interval', 0.0005, 'Python GIL switch interval (sys.'
                  'setswitchinterval), s.', 1e-5, 0.1, read_only=True),
    ]


def _build_control(values):
    return {s.name: values[s.name] for s in control_specs()}


class ControlNode(GuardedNode, Node):
    """belt_control: owns the loop thread; the parameter nodes it hosts are built with it."""

    def __init__(self, plant_host, hosts, **kwargs):
        super().__init__(CONTROL_NODE, **kwargs)
        self.bridge = ParameterBridge(self, control_specs(), _build_control)
        self.opts = self.bridge.config
        self.plant_host = plant_host
        self.hosts = hosts  # kind -> hosted controller node
        cfg = plant_host.bridge.config
        self.pcfg = cfg
        self.dt_ns = int(round(cfg.dt * 1e9))
        self.sim = PlantSim(cfg.plant, np.array(cfg.x0), cfg.dt, cfg.substeps,
                            cfg.disturbance, cfg.noise,
                            rng=np.random.default_rng(cfg.noise_seed))
        ctrls, ticks = {}, {}
        for kind, host in hosts.items():
            if host.controller is None:
                raise ParameterError(host.get_name(), 'unconfigured',
                                     'a controller that configures (see its log)')
            ctrls[kind] = host.controller
            ticks[kind] = ticks_per(host.cfg.ts, cfg.dt, f'{host.get_name()}.rate_hz',
                                    'the plant period 1/rate_hz')
        self.loop = ControlLoop(SimJoint(self.sim), ctrls, ticks, cfg.active_controller,
                                command_timeout=cfg.command_timeout,
                                keep_hot=self.opts['keep_hot'])
        for k, host in enumerate(hosts.values()):  # their JSON documents in different cycles
            host.stagger_status(k, len(hosts))
        self.cycle_stats = CycleStats(cfg.dt)
        self.sections = Sections(('changes',) + self.loop.section_names()
                                 + ('publish_state', 'publish_commands'))
        self.loop.sections = self.sections
        # Every cycle publishes, whoever listens: counting the subscribers of five topics every
        # 50 ms held the GIL in the executor thread for 150-750 us each time (p50, p90; 3 ms
        # at worst), and the loop thread waited for it; a write to no reader costs DDS little.
        self._state_cdr = joint_state_patcher(topics.JOINT_NAME)  # patched per tick
        self.plant_stats = diagnostics.LoopStats(cfg.dt)
        self.received = {c: 0 for c in topics.CONTROLLERS}
        self.resets = 0
        self._reset_requested = False
        self.rt_policy = 'SCHED_OTHER'
        self.memory_locked = False
        self.origin_ns = 0 if cfg.publish_clock else self.get_clock().now().nanoseconds
        self.state_pub, self.clock_pub, self.diag_pub = create_plant_publishers(self, cfg)
        self.reset_srv = plant_host.create_service(Trigger, topics.RESET_SERVICE,
                                                   self._on_reset)
        self.diag_timer = self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)
        self.rebuild_timer = self.create_timer(REBUILD_PERIOD, self._rebuild)
        self._stop = threading.Event()
        sys.setswitchinterval(self.opts['switch_interval'])
        self.get_logger().info(
            f'{CONTROL_NODE}: loop at {cfg.rate_hz:g} Hz, controllers '
            + ', '.join(f'{k} every {m} ticks' for k, m in ticks.items())
            + f', active={cfg.active_controller}, keep_hot={self.opts["keep_hot"]}, '
            f'lockstep={cfg.lockstep}')
        self.guard_existing()
        self.thread = threading.Thread(target=self._run, name='belt_control_loop',
                                       daemon=True)
        self.thread.start()

    # -- executor side (ROS I/O) ----------------------------------------------------------

    def executor_priority(self):
        """The executor thread one step below the loop thread (SCHED_FIFO; belt_ros.runtime).

        The two share one GIL. An executor thread under normal scheduling that the kernel
        preempts while it holds the GIL (the recorder and a viewer want the CPU too) stalls
        the loop thread for a whole time slice, 1-8 ms measured: priority inversion. One step
        below, it is never preempted by a normal process, and the loop still preempts it."""
        prio = 0 if self.pcfg.lockstep else self.opts['realtime_priority']
        return prio - 1 if prio > 1 else 0

    def _on_reset(self, request, response):
        self._reset_requested = True
        x0 = self.pcfg.x0
        response.success = True
        response.message = f'reset to alpha={x0[0]:g} rad, alpha_dot={x0[1]:g} rad/s'
        self.get_logger().info(response.message)
        return response

    def _rebuild(self):
        for host in self.hosts.values():
            host.apply_pending()  # builds here, in the executor thread, not in the loop

    def stop(self):
        """Stop the loop thread (before any publisher goes away)."""
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=2.0)

    def destroy_node(self):
        self.stop()
        return super().destroy_node()

    # -- the loop thread ------------------------------------------------------------------

    def _set_realtime(self):
        cpu = self.opts['cpu_affinity']
        # Lockstep runs cycles back to back, as fast as it can: not real time, and at FIFO it
        # would starve every normal process of the machine.
        prio = 0 if self.pcfg.lockstep else self.opts['realtime_priority']
        rt = realtime.apply(prio, memory=self.opts['lock_memory'],
                            cpus=(cpu,) if cpu >= 0 else ())
        self.rt_policy = rt.policy
        self.memory_locked = rt.memory_locked
        for why in rt.warnings:  # once, at start: the loop runs on without it
            self.get_logger().warn(f'loop thread: {why}; running without it')
        self.get_logger().info(f'loop thread: {rt.policy}, memory '
                               f'{"locked" if rt.memory_locked else "not locked"}'
                               + (f', CPU {cpu}' if rt.cpus else ''))

    def _run(self):
        try:
            self._set_realtime()
            if self.pcfg.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        except Exception as exc:  # noqa: B902 - a publish racing shutdown, or a real fault
            if not self._stop.is_set() and rclpy.ok():
                self.get_logger().error(f'loop thread stopped: {exc!r}')

    def _run_realtime(self):
        pacer = Pacer(self.pcfg.dt, spin=self.opts['spin_margin'])
        self.origin_ns = self.get_clock().now().nanoseconds
        pacer.begin()
        k = 0
        while not self._stop.is_set():
            late = pacer.wait(k)
            start = time.monotonic()
            self._cycle()
            self.cycle_stats.add(k, late, time.monotonic() - start)
            k += 1
            due = pacer.due()
            if due >= k + 1:  # deadlines k .. due-1 passed during this cycle: skip them
                self.loop.skip(due - k)
                self.cycle_stats.add_skipped(due - k)
                k = due

    def _run_lockstep(self):
        # Deterministic runs are for recording: start once someone listens to the state (the
        # separate lockstep plant waits for its controller the same way).
        while not self._stop.is_set() and self.state_pub.get_subscription_count() == 0:
            self._stop.wait(0.05)
        self._stop.wait(0.2)  # let the other topics of that subscriber match too
        d = self.pcfg.lockstep_duration
        end = round(d * 1e9) if d > 0.0 else None
        while not self._stop.is_set():
            if end is not None and self.loop.tick * self.dt_ns >= end:
                self._publish_state(self.loop.tick, self.sim.x)  # the final state, again
                self._stop.wait(0.1)
                continue
            start = time.monotonic()
            self._cycle()
            self.cycle_stats.add(self.loop.tick - 1, 0.0, time.monotonic() - start)
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=_msg_time(self._stamp(self.loop.tick))))

    def _stamp(self, tick):
        return self.origin_ns + tick * self.dt_ns

    def _take_changes(self):
        cfg = self.plant_host.bridge.take()
        if cfg is not None:
            if cfg.active_controller != self.loop.active:
                self.get_logger().info(f'active_controller {self.loop.active} -> '
                                       f'{cfg.active_controller}')
                self.loop.set_active(cfg.active_controller)
            self.sim.disturbance = cfg.disturbance
            self.sim.noise = cfg.noise
            self.loop.command_timeout = cfg.command_timeout
            self.pcfg = cfg
        for kind, host in self.hosts.items():
            if host.controller is not None and host.controller is not self.loop.controllers[kind]:
                self.loop.replace_controller(kind, host.controller)
        if self._reset_requested:
            self._reset_requested = False
            # The held command stays until the active controller's next control instant (at
            # most one control period), as on belt_plant: clearing it tripped the watchdog
            # ('no command yet') at every reset (found by belt_soak).
            self.loop.joint.reset(self.pcfg.x0)
            self.resets += 1

    def _cycle(self):
        pc = time.thread_time_ns
        sec = self.sections
        began = self.plant_stats.tick_start()
        t0 = pc()
        self._take_changes()
        tick = self.loop.tick
        stamp = self._stamp(tick)
        t1 = pc()
        c = self.loop.cycle()
        t2 = pc()
        # The sample of this cycle, as the plant node publishes it (effort: the torque applied
        # over the tick that ended at the stamp).
        self._publish_state(tick, c.y, c.u_prev)
        t3 = pc()
        if c.results:
            now_ns = self.get_clock().now().nanoseconds
            for kind, res in c.results.items():
                host = self.hosts[kind]
                if host.active:  # the controller node's own post-step path
                    host.finish_step(stamp, res, res.status, res.message, now_ns)
                    self.received[kind] += 1
        t4 = pc()
        sec.add('changes', t1 - t0)
        sec.add('publish_state', t3 - t2)
        sec.add('publish_commands', t4 - t3)
        sec.cycle()
        self.plant_stats.tick_end(began)

    def _publish_state(self, tick, y, effort=None):
        ns = self._stamp(tick)
        self.state_pub.publish(self._state_cdr.bytes_for(
            ns // 1_000_000_000, ns % 1_000_000_000, float(y[ALPHA]), float(y[ALPHA_DOT]),
            float(self.sim.u if effort is None else effort)))

    # -- diagnostics ----------------------------------------------------------------------

    def _publish_diagnostics(self):
        cfg = self.pcfg
        loop = self.loop
        stamp_ns = self.get_clock().now().nanoseconds
        statuses = []
        level, message = diagnostics.OK, f'running, applying {loop.source}'
        if loop.watchdog_tripped and loop.active != SOURCE_NONE:
            level = diagnostics.ERROR
            message = (f'watchdog: no fresh command from {loop.active}, applying safe '
                       f'torque {SAFE_TORQUE:g} N*m')
        values = dict(self.plant_stats.report())
        values.update({
            'active_controller': loop.active, 'applied_source': loop.source,
            'applied_torque_nm': float(self.sim.u), 'watchdog_tripped': loop.watchdog_tripped,
            'watchdog_trips_total': loop.watchdog_trips,
            'watchdog_recent_trips': diagnostics.take_trip_log(loop.trip_log, self._stamp),
            'command_timeout_s': loop.command_timeout, 'swaps_total': loop.swaps,
            'resets_total': self.resets, 'sim_time_s': self.sim.t,
            'alpha_rad': float(self.sim.x[ALPHA]),
            'alpha_dot_rad_s': float(self.sim.x[ALPHA_DOT]), 'lockstep': cfg.lockstep,
            'hosted_by': CONTROL_NODE})
        values.update({f'commands_{c}': n for c, n in self.received.items()})
        # Rejections of this node and of the hosted belt_plant (its parameters, reset service).
        guards = (self.guard, self.plant_host.guard)
        values['rejected_total'] = sum(sum(g.rejected.values()) for g in guards)
        values['callback_errors_total'] = sum(g.errors for g in guards)
        for g in guards:
            for key, n in g.rejected.items():
                values[f'rejected_{key}_total'] = values.get(f'rejected_{key}_total', 0) + n
        statuses.append(diagnostics.status(f'{topics.PLANT_NODE}: loop', level, message,
                                           values, hardware_id=topics.JOINT_NAME))
        for host in self.hosts.values():
            statuses.append(self._controller_status(host))
        statuses.append(self._loop_status())
        diagnostics.publish(self.diag_pub, stamp_ns, statuses)

    def _controller_status(self, host):
        values = {'lifecycle_state': 'active' if host.active else 'inactive'}
        values.update(host.step_values()[0])  # the controller node's own builder
        values.update({'hosted_by': CONTROL_NODE, 'rate_nominal_hz': host.cfg.rate_hz})
        level = diagnostics.ERROR if host.bridge.problem else diagnostics.OK
        message = host.bridge.problem or ('active' if host.active else 'inactive')
        return diagnostics.status(f'{host.node_name}: control loop', level, message, values,
                                  hardware_id=topics.JOINT_NAME)

    def _loop_status(self):
        s = self.cycle_stats
        w = s.take()
        values = {
            'cycles_total': s.cycles_total, 'overruns_total': s.overruns_total,
            'overrun_worst_ms': s.overrun_worst * 1e3, 'overrun_last_ms': s.overrun_last * 1e3,
            'overrun_last_tick': s.overrun_last_tick, 'skipped_ticks_total': s.skipped_total,
            'overruns': w['overruns'], 'cycles': w['cycles'],
            'memory_locked': self.memory_locked,
            'late_p50_ms': w['late'][0] * 1e3, 'late_p99_ms': w['late'][1] * 1e3,
            'late_max_ms': w['late'][2] * 1e3, 'late_worst_ms': s.late_worst * 1e3,
            'work_p50_ms': w['work'][0] * 1e3, 'work_p99_ms': w['work'][1] * 1e3,
            'work_max_ms': w['work'][2] * 1e3, 'scheduling': self.rt_policy,
            'executor_scheduling': getattr(self, 'executor_policy', 'SCHED_OTHER'),
            'keep_hot': self.opts['keep_hot'], 'switch_interval_s': sys.getswitchinterval(),
            'loop_thread_alive': self.thread.is_alive()}
        # Mean time per cycle in each section of the loop thread, us (the rest of the cycle's
        # work is pacing and bookkeeping; the executor thread and DDS are outside it).
        values.update(self.sections.report())
        values.update(gcpause.PAUSES.report())  # the collector's pauses in this process
        level, message = diagnostics.OK, 'running'
        if not self.thread.is_alive() and not self._stop.is_set():
            level, message = diagnostics.ERROR, 'loop thread stopped'
        elif w['overruns']:
            level, message = diagnostics.WARN, f'{w["overruns"]} overruns in the last window'
        return diagnostics.status(f'{CONTROL_NODE}: loop', level, message, values,
                                  hardware_id=topics.JOINT_NAME)


def _msg_time(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def build_hosted_plant_config(values):
    """The plant node's config, less the sources this loop does not host (the excitation of
    belt_excite runs against belt_plant only): rejected like any bad value."""
    cfg = build_plant_config(values)
    hosted = tuple(topics.CONTROLLERS) + (topics.OPEN_LOOP,)
    if cfg.active_controller not in hosted:
        raise ParameterError('active_controller', cfg.active_controller,
                             'one of ' + ', '.join(hosted) + ' (belt_control hosts no '
                             'excitation source; run belt_excite against belt_plant)')
    return cfg


class PlantHost(GuardedNode, Node):
    """``belt_plant``'s parameters (the plant node's own table and validation), no loop."""

    def __init__(self, **kwargs):
        super().__init__(topics.PLANT_NODE, **kwargs)
        self.bridge = ParameterBridge(self, plant_specs(), build_hosted_plant_config)
        self.reject_live_sim_time('use_sim_time cannot change while belt_control runs: its '
                                  'loop owns the time (set it at start-up)')
        self.guard_existing()


def build_nodes(**kwargs):
    """The hosted parameter nodes and the loop node, configured; (nodes, executor kind).

    ``kwargs`` go to every node (e.g. ``context``, ``parameter_overrides``)."""
    plant = PlantHost(**kwargs)
    hosts = {}
    nodes = [plant]
    for cls in (HostedMpc, HostedSmc):
        host = cls(**kwargs)
        nodes.append(host)
        if host.bridge.problem:
            raise ParameterError(host.get_name(), host.bridge.problem, 'valid parameters')
        autostart(host)
        hosts[host.kind] = host
    control = ControlNode(plant, hosts, **kwargs)
    nodes.append(control)
    return nodes, plant.get_parameter('executor').value


def usage():
    """``--help``: the loop's parameters, then those of the hosted nodes (belt_ros.usage)."""
    from belt_plant_node import plant_node
    own = node_usage(CONTROL_NODE, 'belt_control: the joint and both controllers in one '
                     'process, one loop thread at absolute deadlines; hosts belt_plant, belt_mpc '
                     'and belt_smc (their parameters below; -p NODE:NAME:=VALUE for one of '
                     'them).', [('Loop:', control_specs())],
                     ['the topics and services of belt_plant, belt_mpc and belt_smc'])
    parts = [plant_node.usage(), MpcNode.usage(), SmcNode.usage()]
    return own + ''.join('\n==== ' + p.split('\n', 1)[1].lstrip('\n') for p in parts)


def main(args=None):
    return run_nodes(CONTROL_NODE, build_nodes, args, usage=usage)


if __name__ == '__main__':
    sys.exit(main())
