"""The controller manager's loop without ROS: read -> update -> write, once per plant tick.

This is what ``belt_control`` runs in its loop thread (the ros2_control arrangement: one
process owns the joint and the controllers; no message crosses a transport inside a cycle).

The joint is behind a small interface, so hardware I/O can replace the simulation::

    joint.dt                      # s, the tick (the loop period)
    joint.read() -> (t, y, u)     # sample instant (s), measured state, torque applied over
                                  #  the tick that just ended (N*m)
    joint.write(u) -> applied     # torque for the tick that starts now (the sim steps here);
                                  #  returns the torque really applied (saturated, finite)
    joint.t, joint.u              # current sample instant (s) and applied torque (N*m),
                                  #  without taking a measurement
    joint.reset(x0)               # back to a state (simulation only; hardware may refuse)

``SimJoint`` is that interface over ``belt_core.plant.PlantSim`` (the class ``simulate`` uses).

``ControlLoop.cycle()`` is one tick k: read; every controller whose control period this tick
is the first cycle of (period j = k // m, m = its ts / dt: the tick ``k % m == 0`` when it ran,
else the first cycle after the skipped ticks that held it) and that is active or kept hot
computes from the same sample
with ``u_prev`` = the applied torque; the active controller's command becomes the held torque;
the watchdog replaces a held command older than ``command_timeout`` (by stamp) with
SAFE_TORQUE; write. With one controller, no swap and no noise on an inactive controller's
extra instants this is ``belt_core.simulate``'s loop operation for operation, so a lockstep run
reproduces it bit for bit.

``skip(n)`` advances the joint n ticks without any controller update (the cycles a late loop
missed): the actuator holds the last command until the watchdog's timeout, then the safe torque.
A control instant among the skipped ticks is served by the first cycle that runs, as the
phase-locked controller nodes serve a control period on its first state that arrives: so a
run of short stalls that each hold a control instant (a busy host steals the CPU for a few ms
while the controllers compute) does not age the held command by a whole period each time
(the hour soak of 2026-12-21: two watchdog trips at "command 0.051 s old" with no stall over
10 ms, five control instants in a row lost to skips of 4-6 ticks).

A swap (``set_active``) takes effect at the next cycle: a hot controller's latest command is held
at once (the plant node does the same with the latest command of the new controller); a cold one
is reset to the applied torque and takes over at its next control instant, the old command held
until then. Either way the torque does not jump at the swap.

``Pacer`` gives absolute deadlines start + k*period: it sleeps to ``spin`` before a deadline,
then busy-waits the rest (short, so a SCHED_FIFO thread never spins long). ``CycleStats``
counts, per cycle, the start lateness, the work time and the overruns (count, worst, last).
"""

import collections
from dataclasses import dataclass
import math
import time
from typing import Optional

from belt_core.controller import Reference
from belt_core.controller import SAFE_TORQUE
from belt_core.model import ALPHA
from belt_core.model import ALPHA_DOT
from belt_core.plant import PlantSim
from belt_core.stats import summary

import numpy as np

TRIP_LOG_LENGTH = 64  # watchdog trips kept between two reads of ``trip_log``
SOURCE_SAFE = 'safe'  # the applied torque came from the watchdog
SOURCE_NONE = 'none'  # open loop (no active controller)


class SimJoint:
    """The joint interface over a ``PlantSim``: read the sample, write the torque, step."""

    def __init__(self, sim: PlantSim):
        self.sim = sim
        self.dt = sim.dt

    def read(self):
        return self.sim.t, self.sim.measure(), self.sim.u

    def write(self, u):
        self.sim.step(u)
        return self.sim.u

    @property
    def t(self):
        return self.sim.t

    @property
    def u(self):
        return self.sim.u

    def reset(self, x0):
        self.sim.reset(np.asarray(x0, dtype=float), t0=self.sim.t)

    @property
    def state(self):
        """True state (simulation only), [alpha, alpha_dot]."""
        return self.sim.x


@dataclass
class Command:
    """A controller's latest command."""

    stamp: float  # s, sample instant it was computed from
    u: float  # N*m


@dataclass
class Cycle:
    """What one cycle did (for publishing)."""

    tick: int  # k, the tick this cycle started at
    t: float  # s, sample instant t_k
    y: np.ndarray  # measured state at t_k
    u_prev: float  # N*m, torque applied over the tick before t_k
    results: dict  # controller name -> ControlResult (those that computed this cycle)
    u: float  # N*m, torque written for [t_k, t_k+1) (after the actuator's saturation)
    source: str  # controller name, SOURCE_SAFE or SOURCE_NONE


class Watchdog:
    """The actuator's one rule, for every arrangement (belt_plant's tick and this loop):
    the held command may be applied only while it is fresh.

    ``fresh(key, u, age)``: u is the held command's torque (None: no command yet), age how long
    before the sample it was computed, s (negative: stamped after the sample, which no state of
    this plant can have produced: a clock mix-up or a stray publisher). Fresh means a finite
    torque with 0 <= age <= ``timeout``. The first stale sample after a fresh one is a trip:
    counted in ``trips``, kept as (key, why) in ``trip_log`` (bounded; the host drains it into
    its diagnostics) and flagged in ``just_tripped`` for the host to log; the first fresh one
    after a trip sets ``just_cleared``."""

    def __init__(self, timeout, log_length=TRIP_LOG_LENGTH):
        self.timeout = float(timeout)  # s
        self.tripped = False
        self.trips = 0
        self.trip_log = collections.deque(maxlen=log_length)
        self.just_tripped = None  # why, on the sample that tripped; else None
        self.just_cleared = False

    @staticmethod
    def why(u, age):
        if u is None:
            return 'no command yet'
        if not math.isfinite(u):
            return 'non-finite command'
        if age < 0.0:
            return 'command stamped in the future'
        return f'command {age:.3f} s old'

    def fresh(self, key, u, age):
        ok = u is not None and math.isfinite(u) and 0.0 <= age <= self.timeout + 1e-12
        self.just_tripped = None
        self.just_cleared = ok and self.tripped
        if ok:
            self.tripped = False
            return True
        if not self.tripped:
            self.tripped = True
            self.trips += 1
            self.just_tripped = self.why(u, age)
            self.trip_log.append((key, self.just_tripped))
        return False

    def take_trips(self, stamp_of=None):
        """Drain ``trip_log`` into one diagnostics value, 'stamp_ns:why;stamp_ns:why' (empty
        when none; the deque's maxlen bounds it), ``stamp_of(key)`` turning a key into its
        stamp (the key is the stamp when None). Entries are taken one by one with
        ``popleft``, so the thread that steps the watchdog may append meanwhile."""
        items = []
        log = self.trip_log
        while True:
            try:
                key, why = log.popleft()
            except IndexError:
                break
            items.append(f'{key if stamp_of is None else stamp_of(key)}:{why}')
        return ';'.join(items)


def parse_trips(text):
    """[(stamp_ns, why)] from a ``Watchdog.take_trips`` value (malformed items are skipped)."""
    out = []
    for item in filter(None, str(text).split(';')):
        stamp, _, why = item.partition(':')
        try:
            out.append((int(stamp), why))
        except ValueError:
            continue
    return out


# The joint's values every arrangement reports on ``belt_plant: loop`` (the plant node's own
# tick, and belt_control's loop through its snapshot): ``joint_values`` builds them.
PLANT_JOINT_KEYS = ('active_controller', 'applied_source', 'applied_torque_nm',
                    'watchdog_tripped', 'watchdog_trips_total', 'watchdog_recent_trips',
                    'command_timeout_s', 'swaps_total', 'resets_total', 'sim_time_s',
                    'alpha_rad', 'alpha_dot_rad_s')


def joint_values(active, source, sim, watchdog, trips, command_timeout, swaps, resets):
    """The joint's ``PLANT_JOINT_KEYS`` values: the active controller and the applied source,
    the simulator's (``PlantSim``) torque, time and state, the watchdog's flag and count,
    ``trips`` (its ``take_trips`` value), the command timeout (s) and the swap and reset
    counts."""
    return {
        'active_controller': active, 'applied_source': source,
        'applied_torque_nm': float(sim.u), 'watchdog_tripped': watchdog.tripped,
        'watchdog_trips_total': watchdog.trips, 'watchdog_recent_trips': trips,
        'command_timeout_s': command_timeout, 'swaps_total': swaps, 'resets_total': resets,
        'sim_time_s': sim.t, 'alpha_rad': float(sim.x[ALPHA]),
        'alpha_dot_rad_s': float(sim.x[ALPHA_DOT]),
    }


class ControlLoop:
    """Joint + controllers, one cycle per tick. Not thread-safe: one thread drives it."""

    def __init__(self, joint, controllers, control_ticks, active, command_timeout=0.05,
                 keep_hot=True, reference=Reference()):
        if active not in controllers and active != SOURCE_NONE:
            raise ValueError(f'active={active!r} is invalid: must be one of '
                             f'{tuple(controllers) + (SOURCE_NONE,)}')
        self.joint = joint
        self.controllers = dict(controllers)
        self.control_ticks = {n: int(control_ticks[n]) for n in self.controllers}
        self.active = active
        self.watchdog = Watchdog(command_timeout)
        self.keep_hot = bool(keep_hot)
        self.reference = reference
        self.tick = 0
        self.commands = {n: None for n in self.controllers}
        self.held: Optional[Command] = None
        self.source = SOURCE_NONE
        self.swaps = 0
        self.skipped_ticks = 0
        self._served = {n: -1 for n in self.controllers}  # newest control period served
        self._pending_active = None
        self.sections = None  # a Sections to time read / compute_<name> / write into
        self._compute_section = {n: f'compute_{n}' for n in self.controllers}
        u0 = joint.u
        for ctrl in self.controllers.values():
            ctrl.reset(u0)

    def set_active(self, name):
        """Swap at the start of the next cycle (name: a controller or 'none')."""
        if name not in self.controllers and name != SOURCE_NONE:
            raise ValueError(f'active={name!r} is invalid')
        self._pending_active = name

    def replace_controller(self, name, controller):
        """A rebuilt controller (new tuning) takes over at the next cycle, reset to the applied
        torque: bumpless like the controller nodes' rebuild."""
        u_applied = self.joint.u
        controller.reset(u_applied if math.isfinite(u_applied) else SAFE_TORQUE)
        self.controllers[name] = controller

    def _apply_swap(self, u_applied):
        name, self._pending_active = self._pending_active, None
        if name is None or name == self.active:
            return
        self.active = name
        self.swaps += 1
        if name == SOURCE_NONE:
            return
        if self.keep_hot and self.commands[name] is not None:
            self.held = self.commands[name]
        else:
            self.controllers[name].reset(u_applied)

    def _is_running(self, name):
        return name == self.active or self.keep_hot

    # The watchdog's trip log holds (tick, why): a soak tells trips at injected faults from
    # trips in normal running.
    command_timeout = property(lambda self: self.watchdog.timeout,
                               lambda self, v: setattr(self.watchdog, 'timeout', float(v)))

    def _watchdog(self, t):
        """The torque to write at sample instant t, and its source."""
        if self.active == SOURCE_NONE:
            return SAFE_TORQUE, SOURCE_NONE
        held = self.held
        if self.watchdog.fresh(self.tick, None if held is None else held.u,
                               None if held is None else t - held.stamp):
            return held.u, self.active
        return SAFE_TORQUE, SOURCE_SAFE

    def section_names(self):
        """The sections ``cycle`` times into ``self.sections`` (a ``Sections``) when set."""
        return ('read',) + tuple(self._compute_section.values()) + ('write',)

    def cycle(self, compute=True):
        """One tick: read -> update the due controllers -> write. Returns a ``Cycle``."""
        sec = self.sections
        pc = time.thread_time_ns
        t0 = pc()
        if compute:
            t, y, u_prev = self.joint.read()
        else:  # a skipped cycle takes no measurement (the noise stream stays the same)
            t, y, u_prev = self.joint.t, None, self.joint.u
        if sec is not None:
            sec.add('read', pc() - t0)
        u_prev_ok = u_prev if math.isfinite(u_prev) else SAFE_TORQUE
        self._apply_swap(u_prev_ok)
        results = {}
        if compute:
            k = self.tick
            for name, ctrl in self.controllers.items():
                period = k // self.control_ticks[name]
                if period <= self._served[name]:
                    continue
                # Served while not running too: a cold controller swapped in takes over at
                # its next control instant, as before.
                self._served[name] = period
                if not self._is_running(name):
                    continue
                c0 = pc()
                res = ctrl.compute(t, y, u_prev_ok, self.reference)
                if sec is not None:
                    sec.add(self._compute_section[name], pc() - c0)
                results[name] = res
                self.commands[name] = Command(t, res.u)
                if name == self.active:
                    self.held = self.commands[name]
        u, self.source = self._watchdog(t)
        w0 = pc()
        applied = self.joint.write(u)
        if sec is not None:
            sec.add('write', pc() - w0)
        self.tick += 1
        return Cycle(tick=self.tick - 1, t=t, y=y, u_prev=u_prev, results=results,
                     u=float(applied), source=self.source)

    def skip(self, n):
        """Advance the joint n ticks with no controller update (missed cycles)."""
        for _ in range(int(n)):
            self.cycle(compute=False)
            self.skipped_ticks += 1


def grid_floor(now, on_grid, period):
    """The latest instant ``on_grid + k*period`` (k any integer) at or before ``now``; integers
    (ns) stay exact."""
    return on_grid + (now - on_grid) // period * period


class Pacer:
    """Absolute deadlines start + k*period: sleep, then a short spin to the deadline."""

    def __init__(self, period, spin=2e-4, clock=time.monotonic, sleep=time.sleep):
        self.period = float(period)
        self.spin = float(spin)
        self.clock = clock
        self.sleep = sleep
        self.start = None

    def begin(self):
        self.start = self.clock()
        return self.start

    def deadline(self, k):
        return self.start + k * self.period

    def wait(self, k):
        """Wait for deadline k; return how late the wait ended, s (>= 0)."""
        deadline = self.deadline(k)
        rest = deadline - self.clock() - self.spin
        if rest > 0.0:
            self.sleep(rest)
        now = self.clock()
        while now < deadline:
            now = self.clock()
        return now - deadline

    def due(self):
        """Index of the latest deadline already passed."""
        return int(math.floor((self.clock() - self.start) / self.period))


class CycleStats:
    """Per-cycle lateness, work time and overruns; windowed samples plus run totals."""

    def __init__(self, period):
        self.period = float(period)
        self.cycles_total = 0
        self.overruns_total = 0
        self.overrun_worst = 0.0  # s, largest time a cycle ran past its period
        self.overrun_last = 0.0  # s, the most recent overrun
        self.overrun_last_tick = -1
        self.skipped_total = 0
        self.late_worst = 0.0  # s
        self._late = []
        self._work = []
        self._overruns = 0

    def add(self, tick, late, work):
        """A cycle started ``late`` s after its deadline and worked ``work`` s."""
        self.cycles_total += 1
        self._late.append(late)
        self._work.append(work)
        self.late_worst = max(self.late_worst, late)
        over = late + work - self.period
        if over > 0.0:
            self.overruns_total += 1
            self._overruns += 1
            self.overrun_last = over
            self.overrun_last_tick = tick
            self.overrun_worst = max(self.overrun_worst, over)

    def add_skipped(self, n):
        self.skipped_total += int(n)

    def take(self):
        """Window percentiles (lateness and work, s) and counts, then a new window."""
        return self.summarize(self.take_window())

    def take_window(self):
        """The window's raw samples (cheap: no maths), then a new window (see ``summarize``)."""
        out = {'late': self._late, 'work': self._work, 'overruns': self._overruns}
        self._late, self._work, self._overruns = [], [], 0
        return out

    @staticmethod
    def summarize(w):
        """``take``'s dict from a ``take_window`` result."""
        return {'late': summary(w['late']), 'work': summary(w['work']),
                'overruns': w['overruns'], 'cycles': len(w['late'])}


class Sections:
    """Where a cycle's CPU goes: named sections timed with ``time.thread_time_ns``.

    The thread's CPU time, not wall time: a section preempted by another process (a loaded
    machine) does not grow, so the profile says what the code costs. ``add(name, ns)`` adds a
    section's time to the current window, ``cycle()`` counts a cycle; ``take()`` returns the
    mean per cycle of each section over the window (us) and starts a new one. A clock read
    costs about a microsecond (a system call), so a cycle of 8 sections spends a few; it stays
    on in every run (docs/benchmarks_nodes.md, "Where each cycle's CPU goes").
    """

    def __init__(self, names):
        self.names = tuple(names)
        self._sum = dict.fromkeys(self.names, 0)
        self._cycles = 0

    def add(self, name, ns):
        self._sum[name] += ns

    def cycle(self):
        self._cycles += 1

    def take(self):
        """({name: mean us per cycle} (NaN without cycles), cycles) of the window; a new one."""
        n = self._cycles
        out = {name: (total * 1e-3 / n if n else math.nan) for name, total in self._sum.items()}
        self._sum = dict.fromkeys(self.names, 0)
        self._cycles = 0
        return out, n

    def report(self):
        """/diagnostics values of the window: section_<name>_us and section_cycles."""
        means, n = self.take()
        values = {f'section_{k}_us': v for k, v in means.items()}
        values['section_cycles'] = n
        return values
