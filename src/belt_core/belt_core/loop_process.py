"""belt_control's loop in a process of its own, with no ROS in it, and its I/O with the ROS side.

In one process the loop thread shares the interpreter's lock (the GIL) with the executor
thread and with DDS's Python callbacks: whatever holds it inside a C call (a publish, a
parameter service, a /diagnostics array) stalls the loop for that long, whatever the loop's
priority. Here the loop runs in a child process that imports ``belt_core`` only (numpy, the
compiled step; no rclpy): the ROS side cannot hold its lock. This is ros2_control's split of
its real-time thread from the rest, taken one step further because Python has a GIL.

Between the two sides (both ROS-free here; ``belt_control.control_node`` is the ROS side):

- **Records, loop -> ROS:** one fixed-size record per cycle (``Ring``): sample instant and
  stamp, measured state, applied torque and its source, and each controller's result of that
  cycle (torque, status, source, solve time, iterations, cost, slack, message). The ring lives
  in a memfd mapped by both processes; two eventfd counters (free slots, filled slots) make it
  a bounded buffer whose reader may lag. The writer never waits in real time: with no free
  slot the record is dropped and counted (``handoff_dropped_total``; realtime_tools'
  RealtimePublisher does the same), so a stalled ROS side costs the loop nothing. In lockstep
  (not real time, nothing may be lost) the writer waits for a free slot instead.
- **Changes, ROS -> loop:** a pipe of small messages (active controller, plant settings,
  rebuilt controller recipes, reset, start, stop). A thread of the loop process receives them
  and leaves the latest of each kind in a mailbox; the loop takes the mailbox at the start of
  a cycle without waiting on anything (ros2_control's double buffer). Controllers are built in
  that thread from their ``Recipe`` (a rebuild takes about 1 ms), never in the loop.
- **Snapshots, loop -> ROS:** every ``snapshot_period`` the loop leaves a dict of its counts
  and window statistics (overruns, lateness, work, sections, watchdog trips, the true state)
  for the same thread to send; the ROS side turns it into /diagnostics.

``LoopHost`` is the ROS side's handle: it starts the loop in a child process (``process``
True) or, for comparison, in a thread of the calling process (the same code, the same ring
and pipe), and gives ``send``, ``read`` (the next record, or None) and ``snapshot``.

The child ignores SIGINT (a Ctrl-C reaches the whole process group; the ROS side stops it in
order) and stops cleanly on SIGTERM, on ``stop`` and when the pipe closes (its parent died).
Both signals stay blocked from the fork until the child has its handlers, so an interrupt
during its start-up is never a traceback.
"""

import argparse
from dataclasses import dataclass
from dataclasses import field
import math
import mmap
import os
import pickle
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection

from belt_core import gcpause
from belt_core import memo
from belt_core import realtime
from belt_core import stalls
from belt_core.control_loop import ControlLoop
from belt_core.control_loop import CycleStats
from belt_core.control_loop import joint_values
from belt_core.control_loop import Pacer
from belt_core.control_loop import Sections
from belt_core.control_loop import SimJoint
from belt_core.control_loop import SOURCE_NONE
from belt_core.control_loop import SOURCE_SAFE
from belt_core.controller import SOURCE_LAW
from belt_core.controller import SOURCE_QP
from belt_core.controller import SOURCE_SAFE_LAW
from belt_core.controller import SOURCE_SAFE_TORQUE
from belt_core.controller import SOURCE_SHIFTED_PLAN
from belt_core.controller import STATUSES
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.plant import PlantSim
from belt_core.stats import LoopStats

import numpy as np

RING_SLOTS = 4096  # records: 4 s at 1 kHz before a stalled reader costs a record
MESSAGE_BYTES = 120  # of a controller's message (UTF-8, cut at a character boundary)
LOCKSTEP_REPUBLISH = 0.1  # s (wall): the final state of a finished lockstep run, again
STALL_PERIODS, STALL_MIN_S = 10, 0.01  # a stall: this many periods, and this long at least
REC_CYCLE, REC_FINAL = 0, 1  # record types: a cycle; the final state of a lockstep run
RESULT_SOURCES = (SOURCE_LAW, SOURCE_QP, SOURCE_SHIFTED_PLAN, SOURCE_SAFE_LAW,
                  SOURCE_SAFE_TORQUE)
_HEAD = struct.Struct('<BqqdddddB')  # type, tick, stamp_ns, t, alpha, alpha_dot, u_prev, u, src
_RESULT = struct.Struct(f'<BddBBdidd{MESSAGE_BYTES}s')  # computed, u, du, status, source,
#                                              solve_time, iterations, cost, slack, message


@dataclass
class Result:
    """A controller's step as the ROS side gets it (the fields ``finish_step`` reads)."""

    u: float
    du: float
    status: str
    source: str
    solve_time: float
    iterations: int
    cost: float
    slack: float
    message: str

    @property
    def ok(self):
        return self.source in (SOURCE_QP, SOURCE_LAW)


@dataclass
class Record:
    """One cycle (or the final state of a lockstep run)."""

    kind: int  # REC_CYCLE or REC_FINAL
    tick: int
    stamp_ns: int
    t: float  # s, sample instant
    alpha: float  # rad, measured (REC_FINAL: true state)
    alpha_dot: float  # rad/s
    u_prev: float  # N*m, applied over the tick before the sample
    u: float  # N*m, written for the tick that starts at the sample
    source: str  # controller name, 'safe' or 'none'
    results: dict  # controller name -> Result, those that computed this cycle


def _cut(text, n):
    raw = text.encode('utf-8')
    return raw if len(raw) <= n else raw[:n].decode('utf-8', 'ignore').encode('utf-8')


class Ring:
    """Single-producer single-consumer ring of cycle records in a memfd (see the module text).

    ``counters`` are two eventfds in semaphore mode: ``free`` starts at the number of slots,
    ``filled`` at 0; a slot is written only after taking one ``free``, read only after taking one
    ``filled``. Each is a system call, which also orders the slot's bytes between the sides."""

    def __init__(self, kinds, slots=RING_SLOTS, fds=None):
        self.kinds = tuple(kinds)
        self.slots = int(slots)
        self.sources = self.kinds + (SOURCE_SAFE, SOURCE_NONE)
        self.size = _HEAD.size + _RESULT.size * len(self.kinds)
        nbytes = self.size * self.slots
        if fds is None:
            mem = os.memfd_create('belt_control_ring')
            os.ftruncate(mem, nbytes)
            flags = os.EFD_SEMAPHORE | os.EFD_CLOEXEC
            fds = (mem, os.eventfd(self.slots, flags), os.eventfd(0, flags))
        self.fds = tuple(fds)
        self.mem = mmap.mmap(self.fds[0], nbytes)
        self.head = 0  # writer: records written
        self.tail = 0  # reader: records read
        self.dropped = 0  # writer: records that found no free slot
        self._free, self._filled = self.fds[1], self.fds[2]
        for fd in (self._free, self._filled):
            os.set_blocking(fd, False)
        self._source_index = {s: i for i, s in enumerate(self.sources)}
        self._status_index = {s: i for i, s in enumerate(STATUSES)}
        self._result_index = {s: i for i, s in enumerate(RESULT_SOURCES)}
        self._empty = _RESULT.pack(0, 0.0, 0.0, 0, 0, 0.0, 0, 0.0, 0.0, b'')

    # -- writer ---------------------------------------------------------------------------

    def _take(self, fd, timeout):
        """One count of eventfd ``fd``; False when none (after ``timeout`` s; 0: at once)."""
        while True:
            try:
                os.eventfd_read(fd)
                return True
            except BlockingIOError:
                if timeout <= 0.0 or not select.select([fd], [], [], timeout)[0]:
                    return False
                timeout = 0.0 if math.isinf(timeout) else timeout

    def write(self, kind, tick, stamp_ns, t, y, u_prev, u, source, results, wait=0.0):
        """Write one record; False (counted in ``dropped``) when no slot is free within
        ``wait`` s (0: never waits)."""
        if not self._take(self._free, wait):
            self.dropped += 1
            return False
        off = (self.head % self.slots) * self.size
        mem = self.mem
        _HEAD.pack_into(mem, off, kind, tick, stamp_ns, t, float(y[ALPHA]), float(y[ALPHA_DOT]),
                        u_prev, u, self._source_index[source])
        off += _HEAD.size
        for name in self.kinds:
            res = results.get(name)
            if res is None:
                mem[off:off + _RESULT.size] = self._empty
            else:
                _RESULT.pack_into(mem, off, 1, res.u, res.du, self._status_index[res.status],
                                  self._result_index[res.source], res.solve_time,
                                  int(res.iterations), res.cost, res.slack,
                                  _cut(res.message, MESSAGE_BYTES) if res.message else b'')
            off += _RESULT.size
        self.head += 1
        os.eventfd_write(self._filled, 1)
        return True

    # -- reader ---------------------------------------------------------------------------

    def read(self, timeout=0.0):
        """The next record (a ``Record``), or None when none comes within ``timeout`` s."""
        if not self._take(self._filled, timeout):
            return None
        off = (self.tail % self.slots) * self.size
        mem = self.mem
        kind, tick, stamp, t, a, ad, u_prev, u, src = _HEAD.unpack_from(mem, off)
        off += _HEAD.size
        results = {}
        for name in self.kinds:
            (on, ru, du, status, rsrc, solve, iters, cost, slack,
             msg) = _RESULT.unpack_from(mem, off)
            off += _RESULT.size
            if on:
                results[name] = Result(ru, du, STATUSES[status], RESULT_SOURCES[rsrc], solve,
                                       iters, cost, slack,
                                       msg.rstrip(b'\0').decode('utf-8', 'replace'))
        self.tail += 1
        os.eventfd_write(self._free, 1)
        return Record(kind, tick, stamp, t, a, ad, u_prev, u, self.sources[src], results)

    def close(self):
        self.mem.close()


@dataclass
class LoopSpec:
    """What the loop needs to build the joint and run (picklable)."""

    plant: object  # PlantParams
    x0: tuple
    dt: float  # s, the tick
    substeps: int
    disturbance: object
    noise: object
    noise_seed: int
    recipes: dict  # controller name -> belt_core.controllers.Recipe
    control_ticks: dict  # controller name -> ticks per control period
    active: str
    command_timeout: float = 0.05
    keep_hot: bool = True
    lockstep: bool = False
    lockstep_duration: float = 0.0  # s of sim time (0: never ends)
    publish_clock: bool = False  # stamps from 0 (sim time) instead of the wall clock
    priority: int = realtime.DEFAULT_PRIORITY  # SCHED_FIFO of the loop (0: normal)
    lock_memory: bool = True
    cpu: int = -1
    spin_margin: float = 2e-4  # s
    switch_interval: float = 1e-4  # s (sys.setswitchinterval)
    snapshot_period: float = 1.0  # s
    slots: int = RING_SLOTS
    sections: tuple = field(default=())  # filled by the loop


class Runner:
    """The loop side: joint, controllers, pacing, mailbox and snapshots. ``run()`` blocks."""

    def __init__(self, spec, conn, ring, stop=None, own_process=False):
        self.spec = spec
        self.own_process = own_process
        self.conn = conn
        self.ring = ring
        self.dt_ns = int(round(spec.dt * 1e9))
        self.sim = PlantSim(spec.plant, np.array(spec.x0, dtype=float), spec.dt, spec.substeps,
                            spec.disturbance, spec.noise,
                            rng=np.random.default_rng(spec.noise_seed))
        ctrls = {name: r.build() for name, r in spec.recipes.items()}
        self.loop = ControlLoop(SimJoint(self.sim), ctrls, spec.control_ticks, spec.active,
                                command_timeout=spec.command_timeout, keep_hot=spec.keep_hot)
        self.stats = CycleStats(spec.dt)
        self.plant_stats = LoopStats(spec.dt)  # belt_plant's rate, jitter and misses
        self.sections = Sections(('changes',) + self.loop.section_names() + ('handoff',))
        self.loop.sections = self.sections
        self.gc = gcpause.GcPauses()
        self.stalls = None  # belt_core.stalls.StallWatch of the loop thread (real time only)
        self.origin_ns = 0
        self.resets = 0
        self.rebuilds = 0  # controllers built from the ROS side's recipes (mailbox thread)
        self.started = threading.Event()  # lockstep: the ROS side has a reader
        self.stop = stop if stop is not None else threading.Event()
        self.mailbox = {}  # latest value of each kind of change; the loop pops them
        self.outbox = None  # the latest snapshot, for the mailbox thread to send
        self.outbox_ready = threading.Event()
        self.policy = 'SCHED_OTHER'
        self.memory_locked = False
        self.warnings = []
        self._send_lock = threading.Lock()

    # -- the mailbox thread ---------------------------------------------------------------

    def _send(self, msg):
        with self._send_lock:
            try:
                self.conn.send(msg)
            except (OSError, EOFError, ValueError):
                self.stop.set()

    def _helper_priority(self):
        """The mailbox and snapshot threads one step below the loop (SCHED_FIFO): under
        normal scheduling a busy machine starved them for hundreds of ms, and a swap or a reset
        waited that long (tests/e2e/test_control.py, on 2 cores at load 12)."""
        prio = 0 if self.spec.lockstep else self.spec.priority
        if prio > 1:
            realtime.apply(prio - 1, memory=False)  # refused: the loop's warning says so

    def receive(self):
        """Take changes from the pipe until ``stop`` or EOF (the mailbox's only writer)."""
        self._helper_priority()
        while not self.stop.is_set():
            try:
                if not self.conn.poll(0.1):
                    continue
                msg = self.conn.recv()
            except (OSError, EOFError, ValueError):  # the ROS side is gone
                self.stop.set()
                break
            what = msg[0]
            if what == 'stop':
                self.stop.set()
            elif what == 'start':
                self.started.set()
            elif what == 'controller':
                name, recipe = msg[1], msg[2]
                try:
                    # Holds this process's lock (the loop's) while it runs: the recipe
                    # carries its solutions (belt_core.memo), so this only looks them up.
                    self.mailbox['controller:' + name] = recipe.build()
                    self.rebuilds += 1
                except Exception as exc:  # noqa: B902 - the old controller runs on
                    self._send(('log', 'error', f'{name}: rebuild failed in the loop '
                                f'process, running the previous controller: {exc}'))
            elif what == 'reset':
                self.mailbox['reset'] = np.array(msg[1], dtype=float)
            elif what in ('active', 'plant'):
                self.mailbox[what] = msg[1:]

    def send_snapshots(self):
        self._helper_priority()
        while not self.stop.is_set():
            if not self.outbox_ready.wait(0.1):
                continue
            self.outbox_ready.clear()
            snap, self.outbox = self.outbox, None
            if snap is not None:
                self._send(('snapshot', snap))

    # -- the loop thread ------------------------------------------------------------------

    def _take_changes(self):
        box = self.mailbox
        loop = self.loop
        if 'active' in box:
            loop.set_active(box.pop('active')[0])
        if 'plant' in box:
            self.sim.disturbance, self.sim.noise, loop.command_timeout = box.pop('plant')
        for name in loop.controllers:
            ctrl = box.pop('controller:' + name, None)
            if ctrl is not None:
                loop.replace_controller(name, ctrl)
        x0 = box.pop('reset', None)
        if x0 is not None:
            # The held command stays until the active controller's next control instant (at
            # most one control period): clearing it tripped the watchdog at every reset.
            loop.joint.reset(x0)
            self.resets += 1

    def _cycle(self, wait=0.0, tick=None, start=None):
        sec = self.sections
        pc = time.thread_time_ns
        began = self.plant_stats.tick_start()
        t0 = pc()
        if start is not None:  # real time: was the time since the last cycle a stall?
            self.stalls.cycle(int(start * 1e9), t0, tick)
        if self.mailbox:
            self._take_changes()
        t1 = pc()
        c = self.loop.cycle()
        t2 = pc()
        self.ring.write(REC_CYCLE, c.tick, self.origin_ns + c.tick * self.dt_ns, c.t, c.y,
                        c.u_prev, c.u, c.source, c.results, wait)
        sec.add('changes', t1 - t0)
        sec.add('handoff', pc() - t2)
        sec.cycle()
        self.plant_stats.tick_end(began)

    def _snapshot(self):
        """The counts and the raw windows, taken in the loop thread at O(1) cost: the maths
        (percentiles of a window, 0.9 ms for 500 cycles) is ``complete``'s, on the ROS side."""
        loop, s, sim = self.loop, self.stats, self.sim
        trips = loop.watchdog.take_trips(self._stamp_of)
        stalled = {'loop_stalls_total': 0, 'loop_recent_stalls': ''}
        if self.stalls is not None:  # the stalls since the last snapshot, then new baselines
            stalled = {'loop_stalls_total': self.stalls.total,
                       'loop_recent_stalls': self.stalls.take(self._stamp_of)}
            self.stalls.sample()
        return {
            **joint_values(loop.active, loop.source, sim, loop.watchdog, trips,
                           loop.command_timeout, loop.swaps, self.resets),
            'cycles_total': s.cycles_total, 'overruns_total': s.overruns_total,
            'overrun_worst_ms': s.overrun_worst * 1e3, 'overrun_last_ms': s.overrun_last * 1e3,
            'overrun_last_tick': s.overrun_last_tick, 'skipped_ticks_total': s.skipped_total,
            'late_worst_ms': s.late_worst * 1e3, 'scheduling': self.policy,
            'memory_locked': self.memory_locked, 'keep_hot': loop.keep_hot,
            'switch_interval_s': sys.getswitchinterval(),
            'rebuilds_total': self.rebuilds, 'memo_solves_total': memo.solves(),
            'handoff_dropped_total': self.ring.dropped, 'handoff_slots': self.ring.slots,
            'loop_pid': os.getpid(), 'loop_rclpy_loaded': 'rclpy' in sys.modules,
            'cycle_window': s.take_window(), 'plant_window': self.plant_stats.take_window(),
            'sections': self.sections.take(), **self.gc.report(), **stalled,
        }

    def _stamp_of(self, tick):
        """The stamp of a tick, ns (the plant's wall-clock based stamps)."""
        return self.origin_ns + tick * self.dt_ns

    def _publish_snapshot(self):
        self.outbox = self._snapshot()
        self.outbox_ready.set()

    def _set_realtime(self):
        spec = self.spec
        # Lockstep runs cycles back to back: not real time, and at FIFO it would starve every
        # normal process of the machine.
        prio = 0 if spec.lockstep else spec.priority
        rt = realtime.apply(prio, memory=spec.lock_memory,
                            cpus=(spec.cpu,) if spec.cpu >= 0 else ())
        self.policy, self.memory_locked = rt.policy, rt.memory_locked
        for why in rt.warnings:
            self._send(('log', 'warn', f'loop: {why}; running without it'))
        self._send(('log', 'info', f'loop (pid {os.getpid()}): {rt.policy}, memory '
                    f'{"locked" if rt.memory_locked else "not locked"}'
                    + (f', CPU {spec.cpu}' if rt.cpus else '')))

    def run(self):
        threads = [threading.Thread(target=self.receive, name='belt_loop_mailbox', daemon=True),
                   threading.Thread(target=self.send_snapshots, name='belt_loop_snapshots',
                                    daemon=True)]
        for th in threads:
            th.start()
        sys.setswitchinterval(self.spec.switch_interval)
        self._set_realtime()
        if self.own_process:  # a thread's process has its own (belt_ros.runtime)
            if gcpause.freeze_wanted():
                gcpause.freeze()
            self.gc.install()
        try:
            if self.spec.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self.stop.set()
            self._publish_snapshot()  # the run's last counts
            self.send_snapshots_once()
            if self.stalls is not None:
                self.stalls.close()
            for th in threads:
                th.join(timeout=1.0)

    def send_snapshots_once(self):
        snap, self.outbox = self.outbox, None
        if snap is not None:
            self._send(('snapshot', snap))

    def _run_realtime(self):
        spec = self.spec
        pacer = Pacer(spec.dt, spin=spec.spin_margin)
        self.origin_ns = 0 if spec.publish_clock else time.time_ns()
        # Stalls of this thread of STALL_PERIODS periods and more (10 ms at 1 kHz), with what
        # it was doing meanwhile (belt_core.stalls); made here: it watches this thread.
        self.stalls = stalls.StallWatch(max(STALL_MIN_S, STALL_PERIODS * spec.dt))
        pacer.begin()
        every = max(1, int(round(spec.snapshot_period / spec.dt)))
        next_snap = every
        k = 0
        loop, stats = self.loop, self.stats
        while not self.stop.is_set():
            late = pacer.wait(k)
            start = time.monotonic()
            # A stall is keyed by the deadline it ends at (where this wake-up is).
            self._cycle(tick=k + int(late / spec.dt), start=start)
            stats.add(k, late, time.monotonic() - start)
            k += 1
            due = pacer.due()
            if due >= k + 1:  # deadlines k .. due-1 passed during this cycle: skip them
                loop.skip(due - k)
                stats.add_skipped(due - k)
                k = due
            if k >= next_snap:
                next_snap = k + every
                self._publish_snapshot()

    def _run_lockstep(self):
        spec = self.spec
        while not self.started.wait(0.1):  # the ROS side starts it once a reader listens
            if self.stop.is_set():
                return
        d = spec.lockstep_duration
        end = round(d * 1e9) if d > 0.0 else None
        every = max(1, int(round(spec.snapshot_period / spec.dt)))
        loop, stats = self.loop, self.stats
        last_snap = time.monotonic()
        while not self.stop.is_set():
            if end is not None and loop.tick * self.dt_ns >= end:
                self.ring.write(REC_FINAL, loop.tick, self.origin_ns + loop.tick * self.dt_ns,
                                self.sim.t, self.sim.x, self.sim.u, self.sim.u, loop.source,
                                {}, wait=LOCKSTEP_REPUBLISH)
                self._publish_snapshot()
                self.stop.wait(LOCKSTEP_REPUBLISH)
                continue
            start = time.monotonic()
            self._cycle(wait=math.inf)
            stats.add(loop.tick - 1, 0.0, time.monotonic() - start)
            if loop.tick % every == 0 or time.monotonic() - last_snap > spec.snapshot_period:
                last_snap = time.monotonic()
                self._publish_snapshot()


def run(spec, conn, ring, stop=None, own_process=False):
    """Build and run the loop until stopped (the body of the thread or of the child); 0 when
    it ran and stopped, 1 when it could not start or failed (said on the pipe, no traceback)."""
    def say(*msgs):
        for msg in msgs:
            try:
                conn.send(msg)
            except (OSError, EOFError, ValueError):
                return

    try:
        runner = Runner(spec, conn, ring, stop, own_process)
    except Exception as exc:  # noqa: B902 - reported to the ROS side
        say(('log', 'error', f'loop: cannot start: {exc!r}'), ('failed', repr(exc)))
        return 1
    try:
        runner.run()
    except Exception:  # noqa: B902 - a fault of the loop: said, and the loop is stopped
        say(('log', 'error', 'loop stopped: ' + traceback.format_exc(limit=4)),
            ('failed', 'loop stopped'))
        return 1
    return 0


def complete(snap):
    """A snapshot as the loop sent it -> the /diagnostics values (window percentiles, section
    means, the collector's figures); the raw windows go."""
    w = CycleStats.summarize(snap.pop('cycle_window'))
    snap['plant'] = LoopStats.summarize(snap.pop('plant_window'))
    snap.update({'overruns': w['overruns'], 'cycles': w['cycles'],
                 'late_p50_ms': w['late'][0] * 1e3, 'late_p99_ms': w['late'][1] * 1e3,
                 'late_max_ms': w['late'][2] * 1e3, 'work_p50_ms': w['work'][0] * 1e3,
                 'work_p99_ms': w['work'][1] * 1e3, 'work_max_ms': w['work'][2] * 1e3})
    means, n = snap.pop('sections')
    snap.update({f'section_{k}_us': v for k, v in means.items()})
    snap['section_cycles'] = n
    return snap


class LoopHost:
    """The ROS side's handle on the loop (ROS-free): start, send, read, snapshot, stop.

    ``process`` True: a child process (``python -m belt_core.loop_process``) that imports no
    rclpy; False: a thread of this process, with the same ring, pipe and code."""

    def __init__(self, spec, process=True, on_message=None, on_snapshot=None, priority=0):
        self.spec = spec
        self.process = bool(process)
        self.on_message = on_message  # called with ('log', level, text) and ('failed', why)
        self.on_snapshot = on_snapshot  # called with each completed snapshot (a dict)
        self.priority = int(priority)  # SCHED_FIFO of the thread that receives (0: normal)
        self.ring = Ring(spec.recipes, spec.slots)
        self.snapshot = None  # the latest dict the loop sent
        self.failed = None
        ours, theirs = socket.socketpair()
        self.conn = Connection(ours.detach())
        self._their_fd = theirs.detach()
        self.child = None
        self.thread = None
        self._stop = threading.Event()  # a thread's stop (a child gets 'stop' on the pipe)
        self._send_lock = threading.Lock()  # the executor and the drain thread both send
        self._reader = threading.Thread(target=self._receive, name='belt_loop_replies',
                                        daemon=True)

    def start(self):
        if self.process:
            fds = self.ring.fds + (self._their_fd,)
            cmd = [sys.executable, '-m', 'belt_core.loop_process',
                   '--fds', ','.join(str(f) for f in fds), '--slots', str(self.ring.slots)]
            # SIGINT and SIGTERM blocked from the fork to the child's handlers (inherited mask).
            old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            try:
                self.child = subprocess.Popen(cmd, pass_fds=fds, stdin=subprocess.DEVNULL,
                                              close_fds=True)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
            os.close(self._their_fd)
            self.send_spec()
        else:
            conn = Connection(self._their_fd)
            ring = Ring(self.spec.recipes, self.ring.slots, self.ring.fds)
            self.thread = threading.Thread(target=run, args=(self.spec, conn, ring, self._stop),
                                           name='belt_control_loop', daemon=True)
            self.thread.start()
        self._reader.start()

    def send_spec(self):
        with self._send_lock:
            self.conn.send(self.spec)

    def _receive(self):
        # At the priority of the threads it shares this process's interpreter lock with (the
        # publishing thread, the executor): at normal priority, preempted while holding it (a
        # snapshot's maths), it stalled them for a time slice of a busy machine.
        if self.priority > 0:
            realtime.apply(self.priority, memory=False)
        while True:
            try:
                msg = self.conn.recv()
            except (OSError, EOFError, ValueError, TypeError):  # TypeError: closed meanwhile
                return
            if msg[0] == 'snapshot':
                self.snapshot = complete(msg[1])
                if self.on_snapshot is not None:
                    try:
                        self.on_snapshot(self.snapshot)
                    except Exception:  # noqa: B902 - a publish racing shutdown
                        pass
            else:
                if msg[0] == 'failed':
                    self.failed = msg[1]
                if self.on_message is not None:
                    try:
                        self.on_message(msg)
                    except Exception:  # noqa: B902 - a log call racing shutdown
                        pass

    def send(self, *msg):
        """A change for the loop's mailbox (never waits on the loop)."""
        with self._send_lock:
            try:
                self.conn.send(msg)
            except (OSError, EOFError, ValueError):
                pass

    def read(self, timeout=0.0):
        return self.ring.read(timeout)

    @property
    def pid(self):
        return self.child.pid if self.child is not None else os.getpid()

    def alive(self):
        if self.child is not None:
            return self.child.poll() is None
        return self.thread is not None and self.thread.is_alive()

    def stop(self, timeout=2.0):
        """Stop the loop and wait for it (then the child is killed by its PID)."""
        self._stop.set()
        self.send('stop')
        if self.child is not None:
            try:
                self.child.wait(timeout)
            except subprocess.TimeoutExpired:
                self.child.kill()
                self.child.wait(timeout)
        elif self.thread is not None:
            self.thread.join(timeout)
        # The reader ends at the pipe's end-of-file once the loop has gone (and the last
        # snapshot is published, which may take a while on a loaded machine).
        self._reader.join(timeout=5.0)
        try:
            self.conn.close()
        except OSError:
            pass


def main(argv=None):
    """The child process: read the spec from the pipe, run until stopped."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the ROS side stops the loop in order
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    ap = argparse.ArgumentParser(prog='belt_core.loop_process', description="belt_control's "
                                 'loop process (belt_control starts it; not for direct use).')
    ap.add_argument('--fds', required=True, help='memfd,free,filled,pipe file descriptors')
    ap.add_argument('--slots', type=int, default=RING_SLOTS)
    args = ap.parse_args(argv)
    mem, free, filled, pipe = (int(x) for x in args.fds.split(','))
    conn = Connection(pipe)
    try:
        spec = conn.recv()
    except (OSError, EOFError, ValueError, pickle.UnpicklingError):
        return 0  # the ROS side went before it sent anything
    return run(spec, conn, Ring(spec.recipes, args.slots, (mem, free, filled)), stop,
               own_process=True)


if __name__ == '__main__':
    sys.exit(main())
