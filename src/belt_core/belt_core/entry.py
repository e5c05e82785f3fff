"""Console entry points that are quiet from their first instruction (ROS-free, imports nothing).

A console script imports its target module before it calls ``main``: for ``belt_record`` that
is numpy, mcap and rclpy, 0.3-1 s on the 2-core machine, and a Ctrl-C in that window used to
end the process with a KeyboardInterrupt traceback and a SIGINT exit status (1 to 3 of 10
tries at 0.05-0.10 s; docs/nodes.md promises exit 0 and no traceback). The scripts therefore
point here: each function imports its real ``main`` by name inside ``run``, which turns a
KeyboardInterrupt during the import, or before ``main`` has installed its own handler, into
exit status 0 (nothing was started: there is nothing to stop). Interrupts after that are the
executables' own business (``belt_ros.runtime``).

What no Python code can cover is the interpreter's own start before the script's first line
(about 20-30 ms here): an interrupt there is Python's. The table names modules of the packages
above this one as strings only; nothing here imports them until the executable runs.

SIGUSR1 makes every executable write each of its threads' Python stack to stderr and go on
(``faulthandler``, which needs neither the interpreter's lock nor a running thread): the
project's supervisor (``belt_verify.launcher``) asks for it before it kills a child that did not
stop, so a hang leaves where it hung in that child's log.
"""

import faulthandler
import importlib
import signal
import sys

STACKS_SIGNAL = signal.SIGUSR1

TARGETS = {
    'belt_sim': 'belt_analysis.cli:main',
    'belt_report': 'belt_analysis.report:main',
    'belt_sweep': 'belt_analysis.sweep:main',
    'belt_identify': 'belt_analysis.identify:main',
    'belt_record': 'belt_bag.record_node:main',
    'belt_replay': 'belt_bag.replay_node:main',
    'belt_bag_eval': 'belt_bag.evaluate:main',
    'belt_demo': 'belt_bringup.demo:main',
    'belt_composed': 'belt_control.composed:main',
    'belt_faults': 'belt_verify.faults:main',
    'belt_soak': 'belt_verify.soak:main',
    'belt_excite': 'belt_bringup.excite:main',
    'belt_excitation': 'belt_excitation_node.excitation_node:main',
    'belt_control': 'belt_control.control_node:main',
    'belt_live': 'belt_live.live_node:main',
    'belt_mpc': 'belt_mpc_node.mpc_node:main',
    'belt_plant': 'belt_plant_node.plant_node:main',
    'belt_smc': 'belt_smc_node.smc_node:main',
}


def run(name):
    """Import and call the ``main`` of executable ``name``; its exit status.

    During the import a SIGINT only sets a flag: an exception raised inside a library's import
    may be swallowed by a broad ``except`` there (the interrupt lost, the program running on)
    or leave a half-imported module behind. After the import, a flagged interrupt ends the
    program with status 0 before anything starts; a later one, before ``main`` installs its
    own handler, is a KeyboardInterrupt that ends it the same way."""
    module, _, func = TARGETS[name].partition(':')
    faulthandler.register(STACKS_SIGNAL, all_threads=True)
    pending = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    try:
        main = getattr(importlib.import_module(module), func)
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending:
        return 0
    try:
        return main()
    except KeyboardInterrupt:  # Ctrl-C while starting: quiet, as after start-up
        return 0


def _entry(name):
    def entry():
        return run(name)
    entry.__name__ = name
    entry.__doc__ = f'Console script {name} ({TARGETS[name]}).'
    return entry


for _name in TARGETS:  # belt_core.entry:belt_record, ... (the setup.py console_scripts)
    globals()[_name] = _entry(_name)

if __name__ == '__main__':
    sys.exit(run(sys.argv.pop(1)))
