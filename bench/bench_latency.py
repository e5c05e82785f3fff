"""The floor of the separate arrangement's state-to-command latency on this machine.

The smallest rclpy program doing the round trip that belt_plant times (docs/nodes.md,
``command_latency_*``): a "plant" process publishes a JointState at 1 kHz stamped with its
clock; a "controller" process answers the first state of each control period with a
WrenchStamped carrying that stamp (phase-locked, as belt_mpc and belt_smc do, with no law);
the plant takes the arrival time minus the stamp. The same QoS (reliable, depth 1), the same
EventsExecutor and the same scheduling (SCHED_FIFO on the executor thread after the node is
built, memory locked), the same spin (``belt_ros.runtime.spin_executor``) and the same wire
handling (pre-serialized messages from ``belt_ros.cdr``, stamps read from the bytes with
``belt_core.cdr``) as the project's nodes; nothing else of beltdrive. What the nodes add to
this is theirs to answer for. Each
rate runs on a ROS_DOMAIN_ID of its own (a random one, localhost discovery only).

    tools/bench latency --rates 250,1000 --seconds 15 [--priority 50]

Prints one Markdown row per rate: commands, p50 / p99 / max latency (ms), and the p99 of the
0.5 s windows (median and worst), the way bench_nodes reads belt_plant's figures.
"""

import argparse
import os
import subprocess
import sys
import time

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
        rt = realtime.apply(priority, memory=True)
        for why in rt.warnings:
            print(f'{name}: {why}', file=sys.stderr)
    return rclpy, node, ex


def plant(seconds, priority, out):
    from belt_ros.qos import COMMAND_QOS
    from belt_ros.qos import STATE_QOS
    from belt_core.cdr import header_stamp
    from belt_ros.cdr import joint_state_patcher
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    rclpy, node, ex = _node_setup('floor_plant', priority)
    pub = node.create_publisher(JointState, 'floor/joint_state', STATE_QOS)
    lat = []  # (arrival ns, latency ns)
    t_end = [None]

    def on_cmd(data):  # the stamp from the bytes, as belt_plant reads a command
        now = time.time_ns()
        sec, nsec = header_stamp(data)
        if t_end[0] is not None:
            lat.append((now, now - (sec * 1_000_000_000 + nsec)))

    node.create_subscription(WrenchStamped, 'floor/torque_cmd', on_cmd, COMMAND_QOS, raw=True)
    state = joint_state_patcher('alpha')  # pre-serialized, as belt_plant publishes

    def tick():
        now = time.time_ns()
        sec, nsec = divmod(now, 1_000_000_000)
        pub.publish(state.bytes_for(sec, nsec, 0.0, 0.0, 0.0))
        if t_end[0] is None and pub.get_subscription_count() > 0:
            t_end[0] = time.monotonic() + 2.0 + seconds  # 2 s to settle, then the window
            lat.clear()

    node.create_timer(1.0 / PLANT_HZ, tick)
    try:
        while t_end[0] is None or time.monotonic() < t_end[0]:
            ex.spin_once(timeout_sec=0.1)
    finally:
        arr = np.array(lat, dtype=np.int64).reshape(-1, 2)
        t0 = arr[0, 0] + 2_000_000_000 if len(arr) else 0
        np.save(out, arr[arr[:, 0] >= t0])
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def controller(rate, priority):
    from belt_core.cdr import header_stamp
    from belt_ros.cdr import wrench_torque_z_patcher
    from belt_ros.qos import COMMAND_QOS
    from belt_ros.qos import STATE_QOS
    from belt_ros.runtime import spin_executor
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    rclpy, node, ex = _node_setup('floor_controller', priority)
    pub = node.create_publisher(WrenchStamped, 'floor/torque_cmd', COMMAND_QOS)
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


def measure(rate, seconds, priority, tmp):
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + int.from_bytes(os.urandom(1), 'little') % 100),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = os.path.join(tmp, f'lat_{int(rate)}.npy')
    ctl = subprocess.Popen([sys.executable, __file__, '--role', 'controller', '--rates',
                            str(rate), '--priority', str(priority)], env=env)
    try:
        subprocess.run([sys.executable, __file__, '--role', 'plant', '--seconds', str(seconds),
                        '--priority', str(priority), '--out', out], env=env, check=True,
                       timeout=seconds + 60)
    finally:
        ctl.send_signal(2)
        try:
            ctl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            ctl.kill()
            ctl.wait()
    arr = np.load(out)
    if len(arr) < 10:
        raise SystemExit(f'bench_latency: {len(arr)} commands at {rate:g} Hz: no round trip')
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
    ap.add_argument('--role', choices=('plant', 'controller'), help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == 'plant':
        return plant(args.seconds, args.priority, args.out)
    if args.role == 'controller':
        return controller(float(args.rates), args.priority)
    import tempfile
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


if __name__ == '__main__':
    sys.exit(main())
