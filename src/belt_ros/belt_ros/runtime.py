"""How every beltdrive executable runs: executor choice, spinning, start-up errors, shutdown.

``run_nodes(prog, build, args)`` is the body of each ``main()``: rclpy.init, build the nodes,
spin them on one executor (the start-up heap frozen out of the garbage collector's scans,
``belt_core.gcpause``), shut down cleanly on SIGINT. A start-up problem (a parameter file
rclpy cannot parse, a value of the wrong type or out of range, a set the core rejects) ends
with one line ``<prog>: error: ...`` on stderr and exit code 2, never a traceback.
"""

import signal
import sys

from belt_core import realtime
from belt_core.params import ParameterError
from belt_core import gcpause
from belt_ros.params import ParamSpec
from belt_ros.usage import print_help
from belt_ros.usage import wants_help
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

EXECUTORS = ('single_threaded', 'events')
# The default, chosen with numbers (docs/benchmarks_nodes.md): on the 2-core machine the
# EventsExecutor halved the latency p99 and the CPU of every node against the
# SingleThreadedExecutor at 100 and 250 Hz, and lost 5x fewer control instants at 1 kHz.
DEFAULT_EXECUTOR = 'events'
SPIN_SLICE = 0.1  # s, longest wait of one EventsExecutor.spin_once in spin_executor()
SHUTDOWN_WAIT = 2.0  # s, longest wait for a running callback in tear_down (none runs: we spun)
EXIT_BAD_CONFIG = 2
# What a node's construction raises for bad parameters: rclpy's type/range checks, the core's
# validation (ParameterError is a ValueError), and conversions.
STARTUP_ERRORS = (ParameterException, ParameterError, ValueError, TypeError)


def make_executor(kind):
    """The executor named by the ``executor`` parameter."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_executor(executor):
    """Spin ``executor`` until rclpy shuts down (SIGINT raises out of it as usual).

    ``EventsExecutor.spin()`` without a timeout busy-waits in the Jazzy rclpy 7.1.6 wheel (its
    queue waits until ``steady_clock::time_point::max()``, which libstdc++ built for glibc 2.28
    turns into an already expired deadline) and starves every timer, subscription and the SIGINT
    wake-up. Bounded ``spin_once`` calls do not hit that path.

    Before the first spin, the start-up heap is frozen out of the garbage collector's scans (a
    full collection of it took 35 ms) and the collector's pauses are timed (``belt_core.gcpause``).
    """
    if gcpause.freeze_wanted():
        gcpause.freeze()
    gcpause.PAUSES.install()
    if isinstance(executor, SingleThreadedExecutor):
        executor.spin()
        return
    while rclpy.ok():
        executor.spin_once(timeout_sec=SPIN_SLICE)


def autostart(node):
    """Configure and activate a lifecycle controller node if its ``autostart`` is set."""
    if node.autostart:
        if node.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            node.trigger_activate()


def one_line(exc):
    """An exception as one short line (rcl errors carry multi-line context)."""
    text = ' '.join(str(exc).split())
    return text if len(text) <= 400 else text[:397] + '...'


def _quiet_sigint(signum, frame):
    """Python's part of SIGINT: nothing. rclpy's own handler (installed by rclpy.init, which
    calls this one after its work) shuts the context down and the spin ends; the default
    handler would raise KeyboardInterrupt at whatever bytecode runs, even at the first line of
    a guarded callback, and the EventsExecutor logs that as FATAL."""


def init_rclpy(prog, args=None):
    """rclpy.init; False (after one line on stderr) when rcl refuses the arguments."""
    signal.signal(signal.SIGINT, _quiet_sigint)
    try:
        rclpy.init(args=args)
    except RCLError as exc:
        sys.stderr.write(f'{prog}: error: cannot start: {one_line(exc)}\n')
        return False
    return True


def realtime_spec(what):
    """The ``realtime_priority`` parameter of a node whose executor thread runs ``what``."""
    return ParamSpec('realtime_priority', realtime.DEFAULT_PRIORITY,
                     f'SCHED_FIFO priority of the executor thread ({what}), 1..99, with the '
                     'process memory locked (mlockall); 0: normal scheduling. Where the process '
                     'may not (no CAP_SYS_NICE, RLIMIT_RTPRIO too low) it warns once and runs '
                     'with normal scheduling. Ignored inside belt_control (its loop thread has '
                     'its own).', 0, 99, read_only=True)


def middleware_spec():
    """The ``realtime_middleware`` parameter of belt_plant, belt_mpc and belt_smc."""
    return ParamSpec('realtime_middleware', True,
                     "Whether the process's other threads get the executor thread's "
                     'realtime_priority too: the middleware threads (Fast DDS receives every '
                     'state and command in a thread of its own before the executor sees it; its '
                     "event and watchdog threads) and the executor's timer thread. Under normal "
                     'scheduling the recorder and a viewer delay them (docs/benchmarks_nodes.md: '
                     'it halved the latency p99 at the plant). false: the DDS threads keep the '
                     'normal policy (the executor thread and the threads it starts get it). '
                     'Ignored inside belt_control.',
                     read_only=True)


def make_realtime(nodes):
    """Real-time scheduling for the calling (executor) thread at the highest
    ``executor_priority()`` of ``nodes`` (0 or none: nothing changes), and for the process's
    other threads (the DDS ones, which exist by now) at the highest ``middleware_priority()``
    (0 or none: they keep the normal policy). Logs the outcome once; a refusal is a warning
    and the node runs on (belt_core.realtime)."""
    prio = max([n.executor_priority() for n in nodes if hasattr(n, 'executor_priority')],
               default=0)
    if prio <= 0 or not nodes:
        return None
    others = max([n.middleware_priority() for n in nodes if hasattr(n, 'middleware_priority')],
                 default=0)
    rt = realtime.apply(prio, memory=True, others=others)
    log = nodes[0].get_logger()
    for why in rt.warnings:
        log.warn(f'executor thread: {why}; running without it')
    threads = f'; {rt.others} other threads (DDS, timers) at SCHED_FIFO {others}' \
        if rt.others else ''
    log.info(f'executor thread: {rt.policy}, memory '
             f'{"locked" if rt.memory_locked else "not locked"}{threads}')
    for n in nodes:
        n.executor_policy = rt.policy  # /diagnostics: executor_scheduling
        n.middleware_threads = rt.others  # /diagnostics: middleware_threads_fifo
    return rt


def run_nodes(prog, build, args=None, usage=None):
    """Init, ``build() -> (nodes, executor kind)``, spin, shut down; return the exit code.

    ``usage() -> str``: printed (exit 0, nothing started) when the program's own arguments,
    not the ``--ros-args`` ones, hold ``-h`` or ``--help`` (``belt_ros.usage``).
    """
    if usage is not None and wants_help(args):
        print_help(usage())
        return 0
    if not init_rclpy(prog, args):
        return EXIT_BAD_CONFIG
    nodes = []
    executor = None
    try:
        try:
            nodes, kind = build()
        except Exception as exc:  # noqa: B902 - sorted below
            if not rclpy.ok():
                # A SIGINT/SIGTERM during start-up: rclpy's handler shut the context down and
                # the next node could not be created (NotInitializedException, an RCLError).
                # A requested stop, not a failure: quiet, exit 0.
                return 0
            if isinstance(exc, STARTUP_ERRORS):
                sys.stderr.write(f'{prog}: error: invalid parameters: {one_line(exc)}\n')
                return EXIT_BAD_CONFIG
            raise
        executor = make_executor(kind)
        for node in nodes:
            executor.add_node(node)
        make_realtime(nodes)  # after the DDS threads exist (middleware_priority: theirs too)
        spin_executor(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():  # a publish racing the SIGINT shutdown is not an error
            raise
    finally:
        tear_down(executor, nodes)
    return 0


def tear_down(executor, nodes):
    """Take a graph down in the one order that leaves no thread inside a destroyed entity.

    1. Each node's own threads stop (``stop_threads()``, where a node has threads that publish:
       belt_control's loop and its publishing thread).
    2. The executor shuts down: no callback runs any more and the EventsExecutor removes the
       listener callbacks it gave the middleware and the timers of its timer thread (left to
       its destructor, that removal would come after the nodes are destroyed, on their freed
       subscriptions and timers).
    3. The nodes are destroyed, newest first.
    4. The context shuts down (rclpy's signal handler may have done that already) and is
       finalized (``finish_rclpy``).
    """
    for node in nodes:
        stop = getattr(node, 'stop_threads', None)
        if stop is not None:
            stop()
    if executor is not None:
        executor.shutdown(timeout_sec=SHUTDOWN_WAIT)
    for node in reversed(nodes):
        node.destroy_node()
    finish_rclpy()


def finish_rclpy(context=None):
    """Shut ``context`` (default: rclpy's default one) down and finalize it while the process
    still runs.

    rclpy shuts a context down (``rcl_shutdown``) but finalizes it (``rcl_context_fini``: the
    DDS participant deleted, the middleware's graph-listener thread joined) only when its
    handle is garbage-collected, which the default context's is not before the interpreter
    exits. Then the C++ exit handlers delete the Fast DDS participant factory, and with it the
    still-living participant, while that listener thread still waits on the participant's
    readers: a core dump of belt_smc after SIGINT (2026-12-21) shows exactly that, the main
    thread in ``exit()`` -> ``~DomainParticipantFactory`` -> ``RTPSParticipantImpl::disable``
    and the listener in ``__rmw_wait`` -> ``DataReaderHistory::get_first_untaken_info``, where
    it crashed (SIGSEGV; glibc's 'malloc_consolidate()' abort is the same use after free seen
    from the allocator). Finalizing here joins the listener first. Every node and entity must
    be destroyed before (their handles keep the context in use)."""
    context = context if context is not None else rclpy.get_default_context()
    rclpy.try_shutdown(context=context)
    if context.handle is not None:
        context.destroy()
