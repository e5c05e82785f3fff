"""The floor of the separate arrangement's state-to-command latency on this machine.

The smallest rclpy program doing the round trip that belt_plant times (docs/nodes.md,
``command_latency_*``): a "plant" process publishes a JointState at 1 kHz stamped with its
clock; a "controller" process answers the first state of each control period with a
WrenchStamped carrying that stamp (phase-locked, as belt_mpc and belt_smc do, with no law);
the plant takes the arrival time minus the stamp. The same QoS (reliable, depth 1), the same
EventsExecutor and the same scheduling (SCHED_FIFO on the executor thread after the node is
built, and on the process's other threads, the DDS ones, as ``realtime_middleware`` does;
memory locked), the same spin (``belt_ros.runtime.spin_executor``) and the same wire
handling (pre-serialized messages from ``belt_ros.cdr``, stamps read from the bytes with
``belt_core.cdr``) as the project's nodes; nothing else of beltdrive. What the nodes add to
this is theirs to answer for. Each
rate runs on a ROS_DOMAIN_ID of its own (a random one, localhost discovery only).

    tools/bench latency --rates 250,1000 --seconds 15 [--priority 50] [--graph]

Prints one Markdown row per rate: commands, p50 / p99 / max latency (ms), and the p99 of the
0.5 s windows (median and worst), the way bench_nodes reads belt_plant's figures.

``--graph`` runs the separate arrangement's whole shape with the recorder on, still with no
law and nothing else of beltdrive: the plant, two controllers (each its own process and
command topic, both answered by the plant) and an observer that subscribes to the three
topics as belt_record does (reliable, depth 1000, raw bytes kept, normal scheduling). It
prints each controller's latency at the plant, the instants the observer lacks per topic over
the plant's window (the stamps step by one period; a step of k periods is k - 1 lost) and
each process's CPU over the window (% of one core, utime + stime from /proc): what the
machine allows for that work, beside ``tools/bench nodes --arrangements separate --recorder``.
"""

import argparse
import os
import subprocess
import sys
import time

from belt_core import procstat
from belt_core import stats
import numpy as np

PLANT_HZ = 1000.0
WINDOW_S = 0.5  # belt_plant's /diagnostics window in the bench


def _node_setup(name, priority):
    import rclpy
    from rclpy.experimental.events_executor import EventsExecutor
    rclpy.init()
    node = rclpy.create_node(name)
    ex = EventsExecutor()
    ex.add_node(node)
    if priority > 0:
        from belt_core import realtime
        rt = realtime.apply(priority, memory=True, others=priority)
        for why in rt.warnings:
            print(f'{name}: {why}', file=sys.stderr)
    return rclpy, node, ex


def plant(seconds, priority, out, controllers=1, readers=1):
    from belt_ros.qos import COMMAND_QOS
    from belt_ros.qos import STATE_QOS
    from belt_core.cdr import header_stamp
    from belt_ros.cdr import joint_state_patcher
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    rclpy, node, ex = _node_setup('floor_plant', priority)
    pub = node.create_publisher(JointState, 'floor/joint_state', STATE_QOS)
    lat = []  # (arrival ns, latency ns, controller)
    t_end = [None]

    def on_cmd(data, k):  # the stamp from the bytes, as belt_plant reads a command
        now = time.time_ns()
        sec, nsec = header_stamp(data)
        if t_end[0] is not None:
            lat.append((now, now - (sec * 1_000_000_000 + nsec), k))

    for k in range(controllers):
        node.create_subscription(WrenchStamped, command_topic(k, controllers),
                                 lambda data, k=k: on_cmd(data, k), COMMAND_QOS, raw=True)
    state = joint_state_patcher('alpha')  # pre-serialized, as belt_plant publishes

    def tick():
        now = time.time_ns()
        sec, nsec = divmod(now, 1_000_000_000)
        pub.publish(state.bytes_for(sec, nsec, 0.0, 0.0, 0.0))
        if t_end[0] is None and pub.get_subscription_count() >= readers:  # all matched
            t_end[0] = time.monotonic() + 2.0 + seconds  # 2 s to settle, then the window
            lat.clear()
            with open(out + '.started', 'w') as f:  # for the CPU window of measure()
                f.write(str(time.monotonic()))

    node.create_timer(1.0 / PLANT_HZ, tick)
    try:
        while t_end[0] is None or time.monotonic() < t_end[0]:
            ex.spin_once(timeout_sec=0.1)
    finally:
        arr = np.array(lat, dtype=np.int64).reshape(-1, 3)
        t0 = arr[0, 0] + 2_000_000_000 if len(arr) else 0
        np.save(out, arr[arr[:, 0] >= t0])
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def command_topic(k, controllers):
    """The k-th controller's command topic (one controller: the plain name)."""
    return 'floor/torque_cmd' if controllers == 1 else f'floor/c{k}/torque_cmd'


def controller(rate, priority, topic):
    from belt_core.cdr import header_stamp
    from belt_ros.cdr import wrench_torque_z_patcher
    from belt_ros.qos import COMMAND_QOS
    from belt_ros.qos import STATE_QOS
    from belt_ros.runtime import spin_executor
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    rclpy, node, ex = _node_setup('floor_controller', priority)
    pub = node.create_publisher(WrenchStamped, topic, COMMAND_QOS)
    period_ns = int(round(1e9 / rate))
    last = [None]
    cmd = wrench_torque_z_patcher('alpha')

    def on_state(data):  # the stamp from the bytes, as the controllers read it
        sec, nsec = header_stamp(data)
        bucket = (sec * 1_000_000_000 + nsec) // period_ns
        if last[0] is None or bucket > last[0]:  # the first state of a control period
            last[0] = bucket
            pub.publish(cmd.bytes_for(sec, nsec, 0.0))

    node.create_subscription(JointState, 'floor/joint_state', on_state, STATE_QOS, raw=True)
    try:
        spin_executor(ex)  # the nodes' own spin (EventsExecutor.spin() busy-waits in this rclpy)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # the SIGINT that ends the run
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def observer(topic_list, out):
    """Subscribe to every topic as belt_record does (reliable, depth 1000, raw bytes kept,
    normal scheduling, the EventsExecutor); at SIGINT save the stamps seen per topic."""
    from belt_core.cdr import header_stamp
    from belt_ros.runtime import spin_executor
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import HistoryPolicy
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy
    from sensor_msgs.msg import JointState
    rclpy, node, ex = _node_setup('floor_observer', 0)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    kept = {t: [] for t in topic_list}

    def keep(data, seen):
        sec, nsec = header_stamp(data)
        seen.append((sec * 1_000_000_000 + nsec, bytes(data)))  # a recorder keeps the bytes

    for t in topic_list:
        kind = JointState if t.endswith('joint_state') else WrenchStamped
        node.create_subscription(kind, t, lambda data, seen=kept[t]: keep(data, seen), qos,
                                 raw=True)
    try:
        spin_executor(ex)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        np.savez(out, **{t.replace('/', '_'): np.array([st for st, _ in v], dtype=np.int64)
                         for t, v in kept.items()})
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _env():
    """A run's environment: a random ROS_DOMAIN_ID of its own, localhost discovery only."""
    return dict(os.environ, ROS_DOMAIN_ID=str(1 + int.from_bytes(os.urandom(1), 'little') % 100),
                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


def _stop(procs):
    """SIGINT to each process still running, then wait for it (SIGKILL after 10 s)."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(2)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _round_trips(out, rate):
    """The plant's (arrival ns, latency ns, controller) rows; exit when there are none."""
    arr = np.load(out)
    if len(arr) < 10:
        raise SystemExit(f'bench_latency: {len(arr)} commands at {rate:g} Hz: no round trip')
    return arr


def measure_graph(rate, seconds, priority, tmp):
    """The separate arrangement's shape (see the module text): per-controller latency at the
    plant, the observer's lost instants per topic, and each process's CPU over the window."""
    env = _env()
    out = os.path.join(tmp, f'lat_{int(rate)}_graph.npy')
    seen = os.path.join(tmp, f'seen_{int(rate)}.npz')
    cmds = [command_topic(k, 2) for k in range(2)]
    me = [sys.executable, __file__, '--priority', str(priority)]
    procs = {f'controller {k}': subprocess.Popen(
        me + ['--role', 'controller', '--rates', str(rate), '--topic', t], env=env)
        for k, t in enumerate(cmds)}
    procs['observer'] = subprocess.Popen(me + ['--role', 'observer', '--out', seen, '--topic',
                                               ','.join(['floor/joint_state'] + cmds)], env=env)
    plant_p = procs['plant'] = subprocess.Popen(me + ['--role', 'plant', '--seconds', str(seconds),
                                                      '--out', out, '--controllers', '2',
                                                      '--readers', '3'],
                                                env=env)
    cpu = {}
    try:
        deadline = time.monotonic() + 60.0
        while not os.path.exists(out + '.started') and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(2.0)  # the plant's settling time: its window starts now
        c0 = {n: procstat.cpu_seconds(p.pid) for n, p in procs.items()}
        w0 = time.monotonic()
        time.sleep(seconds)
        c1 = {n: procstat.cpu_seconds(p.pid) for n, p in procs.items()}
        w1 = time.monotonic()
        cpu = {n: (100.0 * (c1[n] - c0[n]) / (w1 - w0) if c0[n] is not None
                   and c1[n] is not None else float('nan')) for n in procs}
        plant_p.wait(timeout=60)
    finally:
        _stop(list(procs.values()))
    arr = _round_trips(out, rate)
    stamps = arr[:, 0] - arr[:, 1]  # of the states the window's commands answered
    lo, hi = stamps.min(), stamps.max()
    lats = [stats.summary(arr[arr[:, 2] == k, 1] * 1e-6)[:2] for k in range(2)]
    got = np.load(seen)
    lost = {}
    for t, period in (('floor/joint_state', 1e9 / PLANT_HZ), (cmds[0], 1e9 / rate),
                      (cmds[1], 1e9 / rate)):
        v = got[t.replace('/', '_')]
        v = v[(v >= lo) & (v <= hi)]
        lost[t] = stats.lost_instants(v, period) if v.size > 1 else (0, 0)
    return lats, lost, cpu


def measure(rate, seconds, priority, tmp):
    env = _env()
    out = os.path.join(tmp, f'lat_{int(rate)}.npy')
    ctl = subprocess.Popen([sys.executable, __file__, '--role', 'controller', '--rates',
                            str(rate), '--priority', str(priority), '--topic',
                            command_topic(0, 1)], env=env)
    try:
        subprocess.run([sys.executable, __file__, '--role', 'plant', '--seconds', str(seconds),
                        '--priority', str(priority), '--out', out], env=env, check=True,
                       timeout=seconds + 60)
    finally:
        _stop([ctl])
    arr = _round_trips(out, rate)
    ms = arr[:, 1] * 1e-6
    win = (arr[:, 0] - arr[0, 0]) // int(WINDOW_S * 1e9)
    p99s = [stats.percentile(ms[win == w], 99) for w in np.unique(win) if np.sum(win == w) >= 10]
    return (len(ms), *stats.summary(ms),
            np.median(p99s), max(p99s))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rates', default='250,1000', help='control rates, Hz (comma-separated)')
    ap.add_argument('--seconds', type=float, default=15.0, help='measured window per rate, s')
    ap.add_argument('--priority', type=int, default=50,
                    help='SCHED_FIFO priority of both executor threads (0: SCHED_OTHER)')
    ap.add_argument('--graph', action='store_true',
                    help='two controllers and an observer recording every topic (see above)')
    ap.add_argument('--role', choices=('plant', 'controller', 'observer'),
                    help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    ap.add_argument('--topic', help=argparse.SUPPRESS)
    ap.add_argument('--controllers', type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument('--readers', type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == 'plant':
        return plant(args.seconds, args.priority, args.out, args.controllers, args.readers)
    if args.role == 'controller':
        return controller(float(args.rates), args.priority, args.topic)
    if args.role == 'observer':
        return observer(args.topic.split(','), args.out)
    import tempfile
    if args.graph:
        return main_graph(args)
    print(f'latency floor: plant {PLANT_HZ:g} Hz, {args.seconds:g} s per rate, '
          f'SCHED_FIFO priority {args.priority} (0: SCHED_OTHER)')
    print('\n| ctrl Hz | commands | latency p50 / p99 / max ms | 0.5 s windows p99 median '
          '(max) ms |\n|---|---|---|---|')
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (float(r) for r in args.rates.split(',')):
            n, p50, p99, mx, wp99, wmax = measure(rate, args.seconds, args.priority, tmp)
            print(f'| {rate:g} | {n} | {p50:.3f} / {p99:.3f} / {mx:.2f} | {wp99:.3f} '
                  f'({wmax:.3f}) |', flush=True)
    return 0


def main_graph(args):
    import tempfile
    print(f"the separate arrangement's shape with no law: plant {PLANT_HZ:g} Hz, two "
          f'controllers, an observer recording the three topics; {args.seconds:g} s per rate, '
          f'SCHED_FIFO priority {args.priority} for the plant and controllers (0: SCHED_OTHER), '
          'the observer SCHED_OTHER')
    print('\n| ctrl Hz | latency at the plant p50 / p99 ms, controller 0 ; 1 | lost at the '
          'observer: states ; commands 0 ; 1 | CPU % plant ; controllers ; observer |'
          '\n|---|---|---|---|')
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (float(r) for r in args.rates.split(',')):
            lats, lost, cpu = measure_graph(rate, args.seconds, args.priority, tmp)
            lat = ' ; '.join(f'{a:.3f} / {b:.3f}' for a, b in lats)
            gone = ' ; '.join(f'{n} ({100.0 * n / d:.2f} %)' for n, d in lost.values())
            print(f'| {rate:g} | {lat} | {gone} | {cpu["plant"]:.0f} ; '
                  f'{cpu["controller 0"]:.0f} + {cpu["controller 1"]:.0f} ; '
                  f'{cpu["observer"]:.0f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
