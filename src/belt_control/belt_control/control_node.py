"""belt_control: the joint and both controllers in one real-time loop, ROS beside it.

The ros2_control arrangement (docs/nodes.md, "Arrangements"): one loop runs
``belt_core.control_loop.ControlLoop`` at absolute deadlines (``Pacer``: sleep to ``spin_margin``
before the deadline, then a short spin), read -> update -> write in the same cycle, no message
and no executor inside the cycle. By default the loop runs in a child process that imports no
rclpy (``belt_core.loop_process``; ``loop_process: false`` runs the same code in a thread
here): this process's interpreter lock, held by the executor and by DDS callbacks, cannot stall
it. The loop hands each cycle's record to this process through a shared-memory ring that never
makes it wait (a record that finds the ring full is dropped and counted); a thread here
publishes the records; parameter changes, rebuilt controllers and resets go to the loop's
mailbox, which it takes at the start of a cycle without waiting.

The graph is the one of the separate nodes: the process hosts parameter nodes named
``belt_plant``, ``belt_mpc`` and ``belt_smc`` with the very parameters, descriptors and
validation of ``belt_plant``, ``belt_mpc`` and ``belt_smc`` (their classes' own tables and
bridges; a command source's node class is the registry's, ``belt_core.kinds``, made a
parameter node by its ``hosted(belt_control)`` and driven through its public methods only), so
``ros2 param set /belt_plant active_controller smc`` swaps and ``ros2 param set
/belt_mpc horizon 30`` retunes exactly as before, and ``belt_plant/reset`` resets.
``--sources mpc,smc,excite`` chooses the command sources hosted (default: mpc, smc); ``excite``
adds the excitation source ``belt_excitation``, whose schedule the loop computes from its recipe
like a controller's (time origin: the loop's first cycle). Every cycle
publishes ``belt/joint_state``; every control step of a controller publishes its
``torque_cmd`` and its row of the status window (the controller node's own ``finish_step``);
/diagnostics carries the same statuses as the separate nodes plus ``belt_control: loop``
(overruns: count, worst, last; skipped ticks; cycle-start lateness and work time; the ring's
dropped records).

Loop node parameters (``belt_control``): ``keep_hot`` (the inactive controller computes every
step, so a swap takes its latest command; false: it is reset to the applied torque at the swap),
``loop_process``, ``realtime_priority`` (0: normal scheduling; 1..99: SCHED_FIFO for the loop
when the process may, else a warning), ``lock_memory``, ``cpu_affinity``, ``spin_margin`` (s of
busy wait before a deadline), ``switch_interval`` (s, ``sys.setswitchinterval``).

Missed deadlines: a cycle that runs past its period is an overrun; the cycles whose deadlines
passed meanwhile are skipped (the joint ticks on, holding the last command until the watchdog's
``command_timeout``, then the safe torque), so the joint stays locked to wall time.

Lockstep (``belt_plant`` ``lockstep: true``): no pacing; cycles run back to back on sim time
(stamps k*dt, /clock published) until ``lockstep_duration``, the ring waiting for the
publisher instead of dropping: the run equals ``belt_core.simulate`` bit for bit.
"""

import sys
import threading
import time

from belt_core import kinds
from belt_core import loop_process
from belt_core import realtime
from belt_core import topics
from belt_core.control_loop import Sections
from belt_core.params import ParameterError
from belt_core.scenario import ticks_per
from belt_plant_node.plant_node import build_config as build_plant_config
from belt_plant_node.plant_node import plant_specs
from belt_plant_node.plant_node import create_plant_publishers
from belt_plant_node.plant_node import reset_message
from belt_plant_node.plant_node import take_changes
from belt_ros import diagnostics
from belt_ros.cdr import joint_state_patcher
from belt_ros.guard import GuardedNode
from belt_ros.params import ParameterBridge
from belt_ros.params import ParamSpec
from belt_ros.runtime import autostart
from belt_ros.runtime import run_nodes
from belt_ros.usage import node_usage
from belt_ros.usage import sources_arg
from belt_ros.usage import wants_help
from builtin_interfaces.msg import Time
import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

CONTROL_NODE = 'belt_control'
REBUILD_PERIOD = 0.05  # s, how often the executor picks up accepted controller parameters
THREAD_STOP_WAIT = 10.0  # s, longest wait for the publishing thread at shutdown (~0.1 s typical)


def hosted_class(kind):
    """The node class of command source ``kind`` (the registry's) as a parameter node of this
    loop: its parameters and publishers, no state subscription, no timer (its ``hosted``)."""
    return kinds.node_class(kind).hosted(CONTROL_NODE)


def control_specs():
    """Parameters of the loop node itself."""
    return [
        ParamSpec('keep_hot', True, 'The inactive controller computes every step (swap takes '
                  'its latest command); false: reset to the applied torque at the swap.',
                  read_only=True),
        ParamSpec('loop_process', True, 'Run the loop in a child process that imports no '
                  'rclpy (its own interpreter lock: the ROS side cannot stall it); false: in a '
                  'thread of this process (docs/benchmarks_nodes.md compares the two).',
                  read_only=True),
        ParamSpec('realtime_priority', realtime.DEFAULT_PRIORITY, 'SCHED_FIFO priority of '
                  'the loop, 1..99 (0: normal scheduling); the thread that publishes its '
                  'records and the executor run one below. Where the process may not (no '
                  'CAP_SYS_NICE, RLIMIT_RTPRIO too low) it warns once and runs with normal '
                  'scheduling.', 0, 99, read_only=True),
        ParamSpec('lock_memory', True, 'mlockall the loop (no page faults in the loop); '
                  'refused: a warning.', read_only=True),
        ParamSpec('cpu_affinity', -1, 'CPU number to pin the loop to (-1: any CPU).',
                  -1, 1023, read_only=True),
        ParamSpec('spin_margin', 0.0002, 'Busy wait before each deadline after the sleep, s.',
                  0.0, 0.002, read_only=True),
        ParamSpec('switch_interval', 0.0001, 'Python GIL switch interval (sys.'
                  'setswitchinterval) of the loop and of this process, s: how long another '
                  'thread (a controller rebuild in the loop process) may hold the lock the '
                  'loop wants.', 1e-5, 0.1, read_only=True),
    ]


def _build_control(values):
    return {s.name: values[s.name] for s in control_specs()}


class ControlNode(GuardedNode, Node):
    """belt_control: starts the loop and publishes what it does; hosts the parameter nodes."""

    def __init__(self, plant_host, hosts, **kwargs):
        super().__init__(CONTROL_NODE, **kwargs)
        self.bridge = ParameterBridge(self, control_specs(), _build_control)
        self.opts = self.bridge.config
        self.plant_host = plant_host
        self.hosts = hosts  # kind -> hosted controller node
        cfg = plant_host.bridge.config
        self.pcfg = cfg
        self.dt_ns = int(round(cfg.dt * 1e9))
        ticks = {}
        for kind, host in hosts.items():
            if host.controller is None:
                raise ParameterError(host.get_name(), 'unconfigured',
                                     'a controller that configures (see its log)')
            rate = 'rate_hz' if kinds.get(kind).feedback else 'ts'
            ticks[kind] = ticks_per(host.cfg.ts, cfg.dt, f'{host.get_name()}.{rate}',
                                    'the plant period 1/rate_hz')
        self._controllers = {kind: host.controller for kind, host in hosts.items()}
        prio = 0 if cfg.lockstep else self.opts['realtime_priority']
        spec = loop_process.LoopSpec(
            plant=cfg.plant, x0=tuple(cfg.x0), dt=cfg.dt, substeps=cfg.substeps,
            disturbance=cfg.disturbance, noise=cfg.noise, noise_seed=cfg.noise_seed,
            recipes={kind: host.recipe_built for kind, host in hosts.items()},
            control_ticks=ticks, active=cfg.active_controller,
            command_timeout=cfg.command_timeout, keep_hot=self.opts['keep_hot'],
            lockstep=cfg.lockstep, lockstep_duration=cfg.lockstep_duration,
            publish_clock=cfg.publish_clock, priority=prio,
            lock_memory=self.opts['lock_memory'], cpu=self.opts['cpu_affinity'],
            spin_margin=self.opts['spin_margin'], switch_interval=self.opts['switch_interval'],
            snapshot_period=cfg.diagnostics_period)
        # Each snapshot of the loop becomes one /diagnostics array, published on arrival: a
        # timer of the same period drifted against the loop's and now and then dropped one
        # snapshot, its watchdog trips with it (belt_soak found a fault without its trip).
        self.loop = loop_process.LoopHost(spec, process=self.opts['loop_process'],
                                          on_message=self._on_loop_message,
                                          on_snapshot=self._publish_diagnostics,
                                          priority=self.executor_priority())
        for k, host in enumerate(hosts.values()):  # their JSON documents in different cycles
            host.stagger_status(k, len(hosts))
        self.sections = Sections(('publish_state', 'publish_commands'))
        self._state_cdr = joint_state_patcher(topics.JOINT_NAME)  # patched per record
        self.received = {c: 0 for c in hosts}
        self.published = 0  # records published (cycles and lockstep's final states)
        self.drain_policy = 'SCHED_OTHER'
        self.state_pub, self.clock_pub, self.diag_pub = create_plant_publishers(self, cfg)
        self.reset_srv = plant_host.create_service(Trigger, topics.RESET_SERVICE,
                                                   self._on_reset)
        self.rebuild_timer = self.create_timer(REBUILD_PERIOD, self._rebuild)
        self._stop = threading.Event()
        self._loop_gone_logged = False
        sys.setswitchinterval(self.opts['switch_interval'])
        self.get_logger().info(
            f'{CONTROL_NODE}: loop at {cfg.rate_hz:g} Hz '
            f'({"own process" if self.opts["loop_process"] else "thread"}), controllers '
            + ', '.join(f'{k} every {m} ticks' for k, m in ticks.items())
            + f', active={cfg.active_controller}, keep_hot={self.opts["keep_hot"]}, '
            f'lockstep={cfg.lockstep}')
        self.guard_existing()
        self.loop.start()
        self.thread = threading.Thread(target=self._drain, name='belt_control_publish',
                                       daemon=True)
        self.thread.start()

    # -- executor side (ROS I/O) ----------------------------------------------------------

    def executor_priority(self):
        """The executor thread one step below the loop (SCHED_FIFO; belt_ros.runtime), as the
        thread that publishes the loop's records: the two share this process's GIL, and one
        under normal scheduling that the kernel preempts while it holds the GIL (the recorder
        and a viewer want the CPU too) would stall the other for a whole time slice."""
        prio = 0 if self.pcfg.lockstep else self.opts['realtime_priority']
        return prio - 1 if prio > 1 else 0

    def _on_loop_message(self, msg):
        if msg[0] == 'log':
            level, text = msg[1], msg[2]
            log = self.get_logger()
            {'error': log.error, 'warn': log.warn}.get(level, log.info)(text)

    def _on_reset(self, request, response):
        x0 = self.pcfg.x0
        self.loop.send('reset', tuple(x0))
        response.success = True
        response.message = reset_message(x0)
        self.get_logger().info(response.message)
        return response

    def _rebuild(self):
        for kind, host in self.hosts.items():
            host.apply_pending()  # builds here, in the executor thread, to validate it
            if host.controller is not None and host.controller is not self._controllers[kind]:
                self._controllers[kind] = host.controller
                # The loop builds its own, solving nothing: the recipe carries what this
                # build solved (belt_core.memo; a Riccati solve there stalled the loop).
                self.loop.send('controller', kind, host.recipe_built)

    def _take_changes(self):
        """Accepted belt_plant parameters, to the loop's mailbox (the drain thread, per
        record: a swap reaches the loop within a cycle or two)."""
        cfg = take_changes(self.plant_host.bridge, self.pcfg.active_controller,
                           self.get_logger())
        if cfg is None:
            return
        if cfg.active_controller != self.pcfg.active_controller:
            self.loop.send('active', cfg.active_controller)
        self.loop.send('plant', cfg.disturbance, cfg.noise, cfg.command_timeout)
        self.pcfg = cfg

    def stop_threads(self):
        """Stop the loop, then the thread that publishes its records (belt_ros.runtime's
        tear_down calls it before the executor and the nodes go; again harmless)."""
        self._stop.set()
        self.loop.stop()
        if self.thread.is_alive():
            # It sees the stop within one 0.1 s read. Bounded generously: a thread still
            # publishing here would keep the context in use past finish_rclpy, and the exit
            # handlers would then delete its DDS participant under it (docs/reliability.md).
            self.thread.join(timeout=THREAD_STOP_WAIT)
            if self.thread.is_alive():
                self.get_logger().error(f'the publishing thread did not stop within '
                                        f'{THREAD_STOP_WAIT:g} s')

    def destroy_node(self):
        self.stop_threads()
        return super().destroy_node()

    # -- the thread that publishes the loop's records -------------------------------------

    def _set_realtime(self):
        prio = self.executor_priority()
        rt = realtime.apply(prio, memory=False)
        self.drain_policy = rt.policy
        for why in rt.warnings:
            self.get_logger().warn(f'publishing thread: {why}; running without it')

    def _drain(self):
        try:
            self._set_realtime()
            if self.pcfg.lockstep:
                self._start_lockstep()
            while not self._stop.is_set():
                self._take_changes()
                rec = self.loop.read(0.1)
                if rec is None:
                    if not self.loop.alive() and not self._stop.is_set() \
                            and not self._loop_gone_logged:
                        self._loop_gone_logged = True
                        self.get_logger().error(f'the loop stopped ({self.loop.failed or "exit"}'
                                                '); no more states or commands')
                    continue
                self._publish(rec)
        except Exception as exc:  # noqa: B902 - a publish racing shutdown, or a real fault
            if not self._stop.is_set() and rclpy.ok():
                self.get_logger().error(f'publishing thread stopped: {exc!r}')

    def _start_lockstep(self):
        # Deterministic runs are for recording: start once someone listens to the state (the
        # separate lockstep plant waits for its controller the same way).
        while not self._stop.is_set() and self.state_pub.get_subscription_count() == 0:
            self._stop.wait(0.05)
        self._stop.wait(0.2)  # let the other topics of that subscriber match too
        self.loop.send('start')

    def _publish(self, rec):
        pc = time.thread_time_ns
        sec = self.sections
        t0 = pc()
        ns = rec.stamp_ns
        # The sample of this cycle, as the plant node publishes it (effort: the torque applied
        # over the tick that ended at the stamp).
        self.state_pub.publish(self._state_cdr.bytes_for(
            ns // 1_000_000_000, ns % 1_000_000_000, rec.alpha, rec.alpha_dot, rec.u_prev))
        t1 = pc()
        if rec.results:
            now_ns = self.get_clock().now().nanoseconds
            for kind, res in rec.results.items():
                host = self.hosts[kind]
                if host.active:  # the controller node's own post-step path
                    host.finish_step(ns, res, res.status, res.message, now_ns)
                    self.received[kind] += 1
        if self.clock_pub is not None and rec.kind == loop_process.REC_CYCLE:
            self.clock_pub.publish(Clock(clock=_msg_time(ns + self.dt_ns)))
        sec.add('publish_state', t1 - t0)
        sec.add('publish_commands', pc() - t1)
        sec.cycle()
        self.published += 1

    # -- diagnostics ----------------------------------------------------------------------

    def _publish_diagnostics(self, snap):
        """One /diagnostics array per snapshot of the loop (the thread that receives them)."""
        if self._stop.is_set():
            return
        cfg = self.pcfg
        stamp_ns = self.get_clock().now().nanoseconds
        values = dict(snap['plant'])
        values.update({'lockstep': cfg.lockstep, 'hosted_by': CONTROL_NODE})
        values.update({f'commands_{c}': n for c, n in self.received.items()})
        # This node publishes the joint state: a second publisher of it is the plant node's
        # finding here too (one graph query per snapshot, in this receiving thread; the loop
        # runs in its own process). The commands are the loop's own: no topic to count.
        publishers = self.state_publishers('readers mix the streams')
        values['state_publishers'] = publishers
        # Rejections of this node and of the hosted belt_plant (its parameters, reset service).
        values.update(self.guard.values(self.plant_host.guard))
        first, then = diagnostics.plant_findings(
            snap['applied_source'], self.guard.take_window(self.plant_host.guard), publishers)
        statuses = [diagnostics.plant_status(snap, values, first, then)]
        for host in self.hosts.values():  # each source's own builder, as its node publishes
            statuses.append(host.diagnostic_status({'hosted_by': CONTROL_NODE}))
        statuses.append(self._loop_status(snap))
        diagnostics.publish(self.diag_pub, stamp_ns, statuses)

    def _loop_status(self, snap):
        values = {key: snap[key] for key in LOOP_KEYS}
        values.update({key: v for key, v in snap.items() if key.startswith(('section_', 'gc_'))})
        alive = self.loop.alive()
        values.update({
            'loop_process': self.loop.process, 'loop_pid': snap['loop_pid'],
            'loop_rclpy_loaded': snap['loop_rclpy_loaded'],
            'executor_scheduling': getattr(self, 'executor_policy', 'SCHED_OTHER'),
            'publish_scheduling': self.drain_policy, 'records_published_total': self.published,
            'loop_thread_alive': alive})
        # Mean time per record of the publishing thread here, us.
        values.update({f'publish_{k}': v for k, v in self.sections.report().items()})
        level, message = diagnostics.OK, 'running'
        if not alive and not self._stop.is_set():
            level, message = diagnostics.ERROR, 'loop stopped'
        elif snap['overruns']:
            level, message = diagnostics.WARN, f'{snap["overruns"]} overruns in the last window'
        return diagnostics.status(f'{CONTROL_NODE}: loop', level, message, values,
                                  hardware_id=topics.JOINT_NAME)


# What belt_control's status takes from the loop's snapshot (belt_plant's: diagnostics.
# PLANT_JOINT_KEYS).
LOOP_KEYS = ('cycles_total', 'overruns_total', 'overrun_worst_ms', 'overrun_last_ms',
             'overrun_last_tick', 'skipped_ticks_total', 'overruns', 'cycles', 'memory_locked',
             'late_p50_ms', 'late_p99_ms', 'late_max_ms', 'late_worst_ms', 'work_p50_ms',
             'work_p99_ms', 'work_max_ms', 'scheduling', 'keep_hot', 'switch_interval_s',
             'handoff_dropped_total', 'handoff_slots', 'rebuilds_total', 'memo_solves_total',
             'loop_stalls_total', 'loop_recent_stalls')


def _msg_time(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def build_hosted_plant_config(values, sources=kinds.DEFAULT_HOSTED):
    """The plant node's config, less the command sources this loop does not host (by default
    the excitation of belt_excite: ``--sources`` adds it): rejected like any bad value."""
    cfg = build_plant_config(values)
    hosted = tuple(sources) + (topics.OPEN_LOOP,)
    if cfg.active_controller not in hosted:
        missing = kinds.get(cfg.active_controller).title
        raise ParameterError('active_controller', cfg.active_controller,
                             'one of ' + ', '.join(hosted) + f' (this belt_control hosts no '
                             f'{missing}: start it with --sources '
                             + ','.join(k for k in kinds.ALL
                                        if k in hosted or k == cfg.active_controller) + ')')
    return cfg


class PlantHost(GuardedNode, Node):
    """``belt_plant``'s parameters (the plant node's own table and validation), no loop."""

    def __init__(self, sources=kinds.DEFAULT_HOSTED, **kwargs):
        super().__init__(topics.PLANT_NODE, **kwargs)
        self.bridge = ParameterBridge(self, plant_specs(),
                                      lambda values: build_hosted_plant_config(values, sources))
        self.reject_live_sim_time('use_sim_time cannot change while belt_control runs: its '
                                  'loop owns the time (set it at start-up)')
        self.guard_existing()


def build_nodes(sources=kinds.DEFAULT_HOSTED, **kwargs):
    """The hosted parameter nodes of belt_plant and of the command sources ``sources`` (kinds
    of belt_core.kinds), and the loop node, configured; (nodes, executor kind).

    ``kwargs`` go to every node (e.g. ``context``, ``parameter_overrides``)."""
    plant = PlantHost(sources, **kwargs)
    hosts = {}
    nodes = [plant]
    for kind in sources:
        host = hosted_class(kind)(**kwargs)
        nodes.append(host)
        if host.bridge.problem:
            raise ParameterError(host.get_name(), host.bridge.problem, 'valid parameters')
        if kinds.get(kind).lifecycle:
            autostart(host)
        hosts[host.kind] = host
    control = ControlNode(plant, hosts, **kwargs)
    nodes.append(control)
    return nodes, plant.get_parameter('executor').value


def usage():
    """``--help``: the loop's parameters, then those of the hosted nodes (belt_ros.usage)."""
    from belt_plant_node import plant_node
    nodes = ', '.join((topics.PLANT_NODE,) + tuple(kinds.node_of(k) for k in kinds.DEFAULT_HOSTED))
    own = node_usage(CONTROL_NODE, 'belt_control: the joint and the controllers in one '
                     f'process, one loop thread at absolute deadlines; hosts {nodes} (their '
                     'parameters below; -p NODE:NAME:=VALUE for one of them).',
                     [('Loop:', control_specs())], [f'the topics and services of {nodes}'],
                     notes=['--sources KIND,...: the command sources hosted, of '
                            + ', '.join(kinds.ALL) + ' (default: '
                            + ','.join(kinds.DEFAULT_HOSTED) + '; ' + ','.join(kinds.ALL)
                            + ' adds the excitation source belt_excitation).'])
    parts = [plant_node.usage()] + [kinds.node_class(k).usage() for k in kinds.DEFAULT_HOSTED]
    return own + ''.join('\n==== ' + p.split('\n', 1)[1].lstrip('\n') for p in parts)


def main(args=None):
    sources = kinds.DEFAULT_HOSTED if wants_help(args) else sources_arg(CONTROL_NODE, args)
    return run_nodes(CONTROL_NODE, lambda: build_nodes(sources), args, usage=usage)


if __name__ == '__main__':
    sys.exit(main())
