"""Recorder throughput, CPU, file size and replay timing of belt_record / belt_replay.

    source tools/env.sh && python bench/bench_bag.py [--seconds 10]

Publishes the demo's traffic from this process (1 kHz JointState, 2 x 100 Hz WrenchStamped,
1 Hz DiagnosticArray) and 10x that, records it with belt_record (zstd and uncompressed), and
replays the bag with belt_replay. Prints Markdown tables. ``--executors`` instead records the
demo x1 load (zstd) once per recorder executor and prints the CPU ratio events /
single_threaded. Timings depend on the machine's load (shared 2-core machines: indicative
only); no assertion is made.
"""

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, '..', 'tests'))

from belt_core import procstat  # noqa: E402
from belt_core import topics  # noqa: E402
import harness  # noqa: E402


def publish(scale, seconds, env):
    """Publish demo traffic x scale for ``seconds``; returns messages published."""
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_LOG_DIR')})
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = Node('bench_pub')
    js = node.create_publisher(JointState, '/' + topics.JOINT_STATE, 100)
    cmds = [node.create_publisher(WrenchStamped, '/' + topics.torque_cmd(c), 100)
            for c in topics.CONTROLLERS]
    diag = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    deadline = time.monotonic() + 20.0
    while js.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    msg = JointState(name=['belt_torsion'], position=[0.0], velocity=[0.0], effort=[0.0])
    cmd = WrenchStamped()
    d = DiagnosticArray(status=[DiagnosticStatus(name='belt', message='ok')])
    n = 0
    t0 = time.monotonic()
    k = 0
    rate = 1000 * scale
    while True:
        now = time.monotonic() - t0
        if now >= seconds:
            break
        due = int(now * rate)
        while k < due:
            stamp = node.get_clock().now().to_msg()
            msg.header.stamp = stamp
            msg.position[0] = k * 1e-6
            js.publish(msg)
            n += 1
            if k % 10 == 0:
                cmd.header.stamp = stamp
                for p in cmds:
                    p.publish(cmd)
                    n += 1
            if k % 1000 == 0:
                diag.publish(d)
                n += 1
            k += 1
        time.sleep(0.0005)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    return n, time.monotonic() - t0 - 1.0


def run_record(scale, seconds, compression, tmp, executor='events'):
    env = harness.ros_environ(harness.next_domain_id(), os.path.join(tmp, 'log'))
    out = os.path.join(tmp, f'bag_{scale}_{compression}_{executor}')
    rec = subprocess.Popen(
        [os.path.join(harness.VENV_BIN, 'belt_record'), '--ros-args', '-p', f'output:={out}',
         '-p', 'regex:=^/belt/|^/diagnostics$', '-p', f'compression:={compression}',
         '-p', f'executor:={executor}'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        start_new_session=True)
    time.sleep(1.5)
    cpu0 = procstat.cpu_seconds(rec.pid)
    child = subprocess.run(
        [sys.executable, __file__, '--publish', str(scale), '--seconds', str(seconds)],
        env=env, capture_output=True, text=True, timeout=seconds + 60)
    cpu1 = procstat.cpu_seconds(rec.pid)
    sent, wall = (float(v) for v in child.stdout.split())
    os.kill(rec.pid, signal.SIGINT)
    stdout, _ = rec.communicate(timeout=30)
    recorded = sum(int(m) for m in re.findall(r': (\d+) recorded', stdout))
    dropped = int(re.search(r'dropped total: (\d+)', stdout).group(1))
    size = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out))
    data = sum(len(m.data) for m in __import__('belt_mcap.bagio', fromlist=['x']).BagReader(
        out).messages())
    return dict(scale=scale, compression=compression, executor=executor, sent=int(sent),
                recorded=recorded,
                dropped=dropped, wall=wall, cpu=(cpu1 - cpu0) / wall, size=size, data=data,
                out=out, env=env)


def run_replay(run, tmp):
    rep = subprocess.run(
        [os.path.join(harness.VENV_BIN, 'belt_replay'), '--ros-args', '-p', f'bag:={run["out"]}'],
        env=run['env'], capture_output=True, text=True, timeout=600)
    m = re.search(r'published (\d+) messages; lateness p50 ([\d.]+) ms, p99 ([\d.]+) ms, '
                  r'max ([\d.]+) ms', rep.stdout)
    return m.groups() if m else ('?', '?', '?', '?')


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--publish', type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument('--executors', action='store_true',
                    help='compare the recorder executors at the demo load')
    args = ap.parse_args()
    if args.publish:
        n, wall = publish(args.publish, args.seconds, os.environ)
        print(n, wall)
        return
    tmp = tempfile.mkdtemp(prefix='bench_bag_')
    if args.executors:
        runs = [run_record(1, args.seconds, 'zstd', tmp, ex)
                for ex in ('single_threaded', 'events')]
        print('| recorder executor | published | recorded | dropped | recorder CPU (% of a '
              'core) | CPU ratio |')
        print('| --- | --- | --- | --- | --- | --- |')
        for r in runs:
            print(f'| {r["executor"]} | {r["sent"]} | {r["recorded"]} | {r["dropped"]} | '
                  f'{100 * r["cpu"]:.0f} | {r["cpu"] / runs[0]["cpu"]:.2f} |')
        return
    runs = [run_record(1, args.seconds, 'zstd', tmp), run_record(1, args.seconds, 'none', tmp),
            run_record(10, args.seconds, 'zstd', tmp)]
    print('| load | compression | published | recorded | dropped | msgs/s | MB/s (CDR) '
          '| recorder CPU (% of a core) | file MB per minute |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- | --- |')
    for r in runs:
        print(f'| demo x{r["scale"]} | {r["compression"]} | {r["sent"]} | {r["recorded"]} | '
              f'{r["dropped"]} | {r["recorded"] / r["wall"]:.0f} | '
              f'{r["data"] / r["wall"] / 1e6:.3f} | {100 * r["cpu"]:.0f} | '
              f'{r["size"] / r["wall"] * 60 / 1e6:.2f} |')
    print()
    print('| replayed bag | messages | lateness p50 (ms) | p99 (ms) | max (ms) |')
    print('| --- | --- | --- | --- | --- |')
    for r in runs[:1] + runs[2:]:
        n, p50, p99, mx = run_replay(r, tmp)
        print(f'| demo x{r["scale"]} | {n} | {p50} | {p99} | {mx} |')


if __name__ == '__main__':
    main()
