"""belt_demo: the README's main job.

1. The paper scenario headless (belt_core.simulate) for the open loop, SMC and MPC presets,
   printed next to the paper's claims.
2. The same joint as ROS 2 processes: the recorder, the plant and both controllers start as
   separate processes on a private domain (localhost discovery only). Both controllers run hot;
   the demo resets the plant to the paper's initial state and swaps the active controller live
   through the plant's parameter service, in both directions, one swap in mid-transient.
3. Everything is stopped by PID (SIGINT), the MCAP bag is read back and a report is written:
   metrics per segment, the torque jump at each swap, loop latency, and where the files are.

Timeline (wall seconds after the first reset; options change it):
    0.0  reset, active mpc           (MPC starts the paper transient)
    0.8  swap mpc -> smc             (mid-transient, torque unsaturated: SMC takes over)
    3.0  reset                       (SMC starts the paper transient)
    3.8  swap smc -> mpc             (mid-transient: MPC takes over)
    6.0  stop
"""

import argparse
import json
import os
import random
import sys
import time

from belt_bringup.launcher import Supervisor

DEFAULT_PARAMS = ('paper.yaml', 'demo.yaml')


def config_dir():
    """The parameter YAML directory: the installed share/ copy, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('belt_bringup'), 'config')
        if os.path.isdir(path):
            return path
    except (ImportError, LookupError, KeyError, ValueError):
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.normpath(os.path.join(here, '..', 'config'))


def parse_args(argv):
    """Command line of belt_demo."""
    ap = argparse.ArgumentParser(
        prog='belt_demo',
        description='Run the paper scenario headless and as ROS 2 processes with live '
                    'controller swaps, record it to MCAP and write a report.')
    ap.add_argument('--out', default='out/demo', help='output directory (default: %(default)s)')
    ap.add_argument('--params-file', action='append', default=None,
                    help='ROS parameter YAML for all nodes, repeatable (default: '
                         'config/paper.yaml then config/demo.yaml)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID for the run (default: a random one in 1..100)')
    ap.add_argument('--swap-at', type=float, default=0.8,
                    help='s after the first reset: swap mpc -> smc (default: %(default)s)')
    ap.add_argument('--second-reset-at', type=float, default=3.0,
                    help='s: reset to the initial state again, SMC active (default: %(default)s)')
    ap.add_argument('--swap-back-at', type=float, default=3.8,
                    help='s: swap smc -> mpc (default: %(default)s)')
    ap.add_argument('--duration', type=float, default=6.0,
                    help='s of the ROS run after the first reset (default: %(default)s)')
    ap.add_argument('--skip-headless', action='store_true', help='only the ROS 2 run')
    ap.add_argument('--skip-ros', action='store_true', help='only the headless comparison')
    args = ap.parse_args(argv)
    if not (0.0 < args.swap_at < args.second_reset_at < args.swap_back_at < args.duration):
        ap.error('need 0 < --swap-at < --second-reset-at < --swap-back-at < --duration')
    if args.domain_id is not None and not 0 <= args.domain_id <= 101:
        ap.error(f'--domain-id={args.domain_id} is invalid: must be in [0, 101]')
    return args


def ros_environment(domain_id, log_dir):
    """Environment of the demo's ROS processes: private domain, localhost only."""
    env = dict(os.environ)
    env.update({
        'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_LOG_DIR': log_dir,
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_COLORIZED_OUTPUT': '0',
    })
    env.pop('ROS_LOCALHOST_ONLY', None)
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        prefixes.insert(0, sys.prefix)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    return env


class GraphClient:
    """The demo's own rclpy node: waits for the graph, resets the plant, swaps controllers."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rcl_interfaces.srv import SetParameters
        from std_srvs.srv import Trigger
        from belt_core import topics
        self.rclpy = rclpy
        self.topics = topics
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node('belt_demo', context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.set_params = self.node.create_client(
            SetParameters, f'/{topics.PLANT_NODE}/set_parameters')
        self.reset_srv = self.node.create_client(Trigger, '/' + topics.RESET_SERVICE)
        self.events = []  # (wall time, what)

    def spin_for(self, seconds):
        """Serve callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))

    def wait_ready(self, children, timeout=60.0):
        """Until the plant's services exist and both controllers publish commands."""
        deadline = time.monotonic() + timeout
        cmd_topics = ['/' + self.topics.torque_cmd(c) for c in self.topics.CONTROLLERS]
        while time.monotonic() < deadline:
            dead = [c.name for c in children if not c.alive()]
            if dead:
                raise RuntimeError(f'{", ".join(dead)} exited during start-up')
            ready = (self.set_params.service_is_ready() and self.reset_srv.service_is_ready()
                     and all(self.node.count_publishers(t) > 0 for t in cmd_topics))
            if ready:
                return
            self.spin_for(0.1)
        raise RuntimeError(f'the graph was not ready after {timeout:.0f} s')

    def _call(self, client, request, what, timeout=5.0):
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
        if not future.done():
            raise RuntimeError(f'{what}: no answer within {timeout:.0f} s')
        return future.result()

    def reset(self):
        """Call the plant's reset service."""
        from std_srvs.srv import Trigger
        res = self._call(self.reset_srv, Trigger.Request(), 'reset')
        if not res.success:
            raise RuntimeError(f'reset refused: {res.message}')
        self.events.append((time.time(), 'reset'))

    def swap(self, controller):
        """Set the plant's active_controller through its parameter service."""
        from rcl_interfaces.msg import Parameter
        from rcl_interfaces.msg import ParameterType
        from rcl_interfaces.msg import ParameterValue
        from rcl_interfaces.srv import SetParameters
        req = SetParameters.Request()
        req.parameters = [Parameter(name='active_controller', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=controller))]
        res = self._call(self.set_params, req, f'swap to {controller}')
        if not res.results[0].successful:
            raise RuntimeError(f'swap to {controller} refused: {res.results[0].reason}')
        self.events.append((time.time(), f'swap->{controller}'))

    def close(self):
        """Tear the node and context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def run_ros(args, out_dir):
    """Start the graph, drive the timeline, stop everything; return (bag path, events, codes)."""
    domain_id = args.domain_id if args.domain_id is not None else random.randint(1, 100)
    files = args.params_file or [os.path.join(config_dir(), f) for f in DEFAULT_PARAMS]
    for path in files:
        if not os.path.isfile(path):
            raise FileNotFoundError(f'--params-file {path} does not exist')
    log_dir = os.path.join(out_dir, 'logs')
    env = ros_environment(domain_id, log_dir)
    bag_path = os.path.join(out_dir, 'demo.mcap')
    if os.path.exists(bag_path):
        os.remove(bag_path)
    sup = Supervisor(env, log_dir)
    ros_args = ['--ros-args']
    for path in files:
        ros_args += ['--params-file', path]
    print(f'[ros] domain {domain_id}, parameters {" + ".join(files)}, logs {log_dir}',
          flush=True)
    client = None
    try:
        recorder = sup.start('belt_record', 'belt_record',
                             ['--ros-args', '-p', f'output:={bag_path}'])
        plant = sup.start('belt_plant', 'belt_plant', ros_args + ['-p', 'active_controller:=mpc'])
        mpc = sup.start('belt_mpc', 'belt_mpc', ros_args)
        smc = sup.start('belt_smc', 'belt_smc', ros_args)
        client = GraphClient(domain_id)
        client.wait_ready([recorder, plant, mpc, smc])
        client.spin_for(1.0)  # let the recorder discover every topic
        print('[ros] graph ready: recorder, plant, mpc, smc', flush=True)
        timeline = [(0.0, client.reset, ()), (args.swap_at, client.swap, ('smc',)),
                    (args.second_reset_at, client.reset, ()),
                    (args.swap_back_at, client.swap, ('mpc',))]
        t0 = time.monotonic()
        for at, action, action_args in timeline:
            client.spin_for(max(0.0, t0 + at - time.monotonic()))
            action(*action_args)
            print(f'[ros] t={time.monotonic() - t0:5.2f} s  {client.events[-1][1]}', flush=True)
        client.spin_for(max(0.0, t0 + args.duration - time.monotonic()))
    finally:
        if client is not None:
            client.close()
        # Controllers first (the plant's watchdog then holds the safe torque), recorder last.
        codes = {}
        for child in reversed(sup.children):
            codes[child.name] = child.stop()
    bad = {k: v for k, v in codes.items() if v != 0}
    if bad:
        for name in bad:
            print(f'[ros] {name} exited with {bad[name]}; log tail:', file=sys.stderr)
            print(next(c for c in sup.children if c.name == name).tail(), file=sys.stderr)
    events = client.events if client is not None else []
    return bag_path, events, codes


def main(argv=None):
    """Entry point of belt_demo."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    out_dir = os.path.abspath(args.out)
    os.makedirs(out_dir, exist_ok=True)
    status = 0
    if not args.skip_headless:
        from belt_core import cli
        print('== headless: the paper scenario, every controller (belt_sim) ==', flush=True)
        status = cli.main(['--out', os.path.join(out_dir, 'headless')]) or 0
    if not args.skip_ros:
        print('== ROS 2: plant + MPC + SMC as processes, live swaps, recorded to MCAP ==',
              flush=True)
        bag_path, events, codes = run_ros(args, out_dir)
        from belt_bringup import analysis
        summary = analysis.analyse_demo_bag(bag_path, events, out_dir)
        with open(os.path.join(out_dir, 'ros_summary.json'), 'w') as f:
            json.dump(summary, f, indent=2, default=str)
        if any(v != 0 for v in codes.values()):
            status = 1
    return status


if __name__ == '__main__':
    sys.exit(main())
