"""belt_ros.runtime's teardown order, in a real rclpy process.

Every executable ends through ``run_nodes``' ``tear_down``: node threads stopped, then the
executor shut down (its middleware callbacks removed), then the nodes destroyed, then the
context shut down *and finalized* before the interpreter exits. The last step is what keeps the
Fast DDS graph-listener thread from running into a participant that the C++ exit handlers
delete (the SIGSEGV / heap-corruption aborts at SIGINT and SIGTERM, docs/reliability.md).
"""

import json
import subprocess
import sys

import harness
import pytest

SCRIPT = r"""
import json
import os
import sys

import rclpy
from rclpy.node import Node
from belt_ros import runtime

events = []


class Probe(Node):
    def __init__(self):
        super().__init__('teardown_probe')
        self.create_subscription(__import__('std_msgs.msg').msg.String, 'chatter',
                                 lambda m: None, 10)
        self.create_timer(0.3, lambda: rclpy.get_default_context().try_shutdown())

    def stop_threads(self):
        events.append('stop_threads')

    def destroy_node(self):
        events.append(f'destroy_node: executor has {len(self.executor.get_nodes())} nodes')
        return super().destroy_node()


def build():
    from belt_smc_node.smc_node import SmcNode
    smc = SmcNode()  # a lifecycle controller node, active
    runtime.autostart(smc)
    return [Probe(), smc], sys.argv[1]


def dds_threads():
    names = []
    for t in os.listdir('/proc/self/task'):
        with open(f'/proc/self/task/{t}/comm') as f:
            names.append(f.read().strip())
    # dds.shm.wdog: Fast DDS's one shared-memory watchdog of the process, not a participant's.
    return sorted(n for n in names if n.startswith('dds.') and n != 'dds.shm.wdog')


code = runtime.run_nodes('teardown_probe', build, ['teardown_probe'])
print(json.dumps({'code': code, 'events': events, 'dds_threads_left': dds_threads()}))
"""


@pytest.mark.parametrize('executor', ['events', 'single_threaded'])
def test_teardown_stops_threads_then_executor_then_nodes_and_finalizes_the_context(
        executor, ros_env):
    p = subprocess.run([sys.executable, '-c', SCRIPT, executor], env=ros_env,
                       capture_output=True, text=True, timeout=60)  # ~2 s typical
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out['code'] == 0
    assert out['events'] == ['stop_threads', 'destroy_node: executor has 0 nodes']
    # Finalized: the DDS participant's threads (Fast DDS names them dds.*) joined before the
    # interpreter exits, so the exit handlers find no participant to delete under them.
    assert out['dds_threads_left'] == [], out
    assert 'Traceback' not in p.stderr


def test_a_child_asked_for_its_stacks_writes_them_and_runs_on(procs):
    """What the supervisor does before it kills a child that did not stop (launcher.Child.stop):
    SIGUSR1 makes the executable write every thread's Python stack to stderr; it goes on."""
    plant = procs.start(['belt_plant'])
    harness.wait_for(lambda: 'belt_plant:' in ''.join(plant.output()), 60.0,
                     what='belt_plant up')
    assert plant.stacks_on_request

    def stacks_show_the_executor():  # asked again until the main thread is in its spin
        plant.dump_stacks(wait=0.3)
        return 'in spin_executor' in plant.output()[1]
    harness.wait_for(stacks_show_the_executor, 30.0, what="the executor's frame in the stacks")
    err = plant.output()[1]
    assert 'most recent call first' in err and 'belt_plant_node/plant_node.py' in err
    assert plant.alive()
    assert plant.stop() == 0
    assert 'Traceback' not in plant.output()[1]
