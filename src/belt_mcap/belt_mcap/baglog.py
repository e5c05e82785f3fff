"""A beltdrive bag as numpy arrays, plus the events in it (swaps, resets, faults); no rclpy.

What the graph records (docs/reports.md has the details):

- ``/belt/joint_state`` (sensor_msgs/JointState): position[0] = alpha (rad), velocity[0] =
  alpha_dot (rad/s), effort[0] = the torque applied over the tick that ended at the stamp
  (N*m); header stamp = the sample instant;
- ``/belt/<c>/torque_cmd`` (geometry_msgs/WrenchStamped): torque.z = u, stamp = the stamp of
  the state it was computed from;
- ``/belt/<c>/status`` (std_msgs/String, JSON: stamp_ns, status, source, u, du, solve_time_s,
  iterations, cost, slack, state_age_s, message);
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): loop statistics of every node
  (deadline_misses_total, watchdog_tripped, active_controller, preset, ...);
- ``/parameter_events`` (rcl_interfaces/ParameterEvent): a change of ``active_controller`` of
  ``/belt_plant`` is a swap.

Times: every array holds absolute seconds of two clocks, ``stamp`` (header stamps: the plant's
clock, wall or sim time) and ``log`` (receive time at the recorder, wall). ``BagData.t0`` (the
first state stamp) is the origin of all plots and reports.

Events (``find_events``):

- swap: from /parameter_events (source 'bag'); else from the caller's event list (a demo's
  ``(wall time, 'swap->smc')``); else from increments of the plant's ``swaps_total``;
- reset: a jump of the recorded state that the dynamics cannot explain (|alpha[k+1] - alpha[k]
  - mean velocity * dt| > ``RESET_JUMP`` rad, or a velocity jump > ``RESET_VEL_JUMP`` rad/s in
  one sample), snapped to the caller's reset event when one is within ``SNAP`` s;
- fault: the plant's watchdog (diagnostics ``watchdog_tripped`` / ``watchdog_trips_total``),
  and gaps in the active controller's command stream longer than the plant's
  ``command_timeout`` (the watchdog then applies the safe torque).

Every problem with a file is a :class:`BagLogError` naming the file and what is wrong.
"""

from dataclasses import dataclass
from dataclasses import field
import json
import math
import os
from typing import Optional

import numpy as np

from belt_core import topics
from belt_core.status import expand

STATE_TOPIC = '/' + topics.JOINT_STATE
CMD_TOPICS = {'/' + topics.torque_cmd(c): c for c in topics.CONTROLLERS}
STATUS_TOPICS = {'/' + topics.controller_status(c): c for c in topics.CONTROLLERS}
DIAG_TOPIC = topics.DIAGNOSTICS
PARAM_TOPIC = '/parameter_events'
PLANT_NODE = '/' + topics.PLANT_NODE

EXPECTED_TYPES = {
    STATE_TOPIC: 'sensor_msgs/msg/JointState',
    DIAG_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    PARAM_TOPIC: 'rcl_interfaces/msg/ParameterEvent',
}
EXPECTED_TYPES.update({t: 'geometry_msgs/msg/WrenchStamped' for t in CMD_TOPICS})
EXPECTED_TYPES.update({t: 'std_msgs/msg/String' for t in STATUS_TOPICS})

MIN_STATES = 10  # fewer joint-state samples than this is not a usable bag
RESET_JUMP = 0.02  # rad, state-jump threshold of a reset (normal motion: ~1e-5 rad per 1 ms)
RESET_VEL_JUMP = 0.5  # rad/s per sample (|accel| <= ~40 rad/s^2 -> 0.04 rad/s per 1 ms)
SNAP = 0.3  # s, a caller's event this close to a detected reset names it
DEFAULT_COMMAND_TIMEOUT = 0.05  # s, belt_plant's default watchdog timeout


class BagLogError(Exception):
    """A bag that cannot be used for a report; the message names the file and the problem."""


@dataclass
class Event:
    """Something that happened during a run (times: absolute s on the state-stamp clock)."""

    t: float  # s
    kind: str  # 'swap', 'reset', 'fault'
    what: str  # e.g. 'swap -> smc', 'reset', 'watchdog', 'command gap (mpc)'
    source: str  # 'bag' (recorded), 'events' (caller's list), 'detected' (from the data)
    t_end: Optional[float] = None  # s, end of a fault span (None: an instant)
    to: str = ''  # controller a swap goes to
    k: Optional[int] = None  # index of the first state sample after a detected reset


@dataclass
class Segment:
    """A stretch of the run between two swap/reset events, with one active controller."""

    name: str
    controller: str  # 'mpc', 'smc', 'none' or '?' (unknown)
    start: float  # s, absolute
    stop: float  # s, absolute
    after_reset: bool  # True: it starts with a reset (a transient from the initial state)
    k_start: Optional[int] = None  # first state index (the sample after a reset's jump)


@dataclass
class BagData:
    """The arrays of one bag (see the module docstring for the topics and clocks)."""

    path: str
    files: list
    topic_types: dict  # name -> type
    topic_counts: dict  # name -> messages
    problems: list  # e.g. a truncated tail that was read up to its last complete record
    state: dict  # 'stamp', 'log', 'alpha', 'alpha_dot', 'effort': (K,) arrays
    cmds: dict  # c -> {'stamp', 'log', 'u'}
    status: dict  # c -> {'stamp', 'log', 'solve_time', 'iterations', 'slack', 'state_age'}
    #                     plus lists 'status', 'source'
    diagnostics: list  # [(t, name, level, message, {key: value})], t = header stamp
    param_swaps: list  # [(t, value)] changes of /belt_plant active_controller
    events: list = field(default_factory=list)  # filled by find_events

    @property
    def t0(self):
        """The first state stamp, s (origin of the report's time axes)."""
        return float(self.state['stamp'][0])

    @property
    def t_end(self):
        """The last state stamp, s."""
        return float(self.state['stamp'][-1])

    @property
    def wall_clock(self):
        """True when the plant stamps are wall time (they lag the recorder by < 1 s)."""
        lag = self.state['log'] - self.state['stamp']
        return bool(abs(float(np.median(lag))) < 1.0)

    def stamp_of_wall(self, t_wall):
        """State-stamp time of a wall-clock instant (identity for wall stamps; else mapped
        through the recorder's receive times)."""
        if self.wall_clock:
            return float(t_wall)
        return float(np.interp(t_wall, self.state['log'], self.state['stamp']))

    def diag_values(self, name_prefix):
        """[(t, level, message, values)] of the diagnostics whose name starts with the prefix."""
        return [(t, lvl, msg, vals) for t, name, lvl, msg, vals in self.diagnostics
                if name.startswith(name_prefix)]


def _stamp(header):
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _level(level):
    if isinstance(level, (bytes, bytearray)):
        return level[0] if level else 0
    return int(level)


def _param_value(value):
    """The Python value of an rcl_interfaces/ParameterValue (strings only matter here)."""
    return getattr(value, 'string_value', '')


def load_bag(path, allow_truncated=False):
    """Read one bag (a .mcap file or a rosbag2 directory) into :class:`BagData`.

    Raises :class:`BagLogError` for a missing, unreadable, truncated (unless
    ``allow_truncated``), foreign (no /belt/joint_state, or wrong types) or too short bag.
    """
    from belt_mcap import bagio
    path = os.path.abspath(os.path.expanduser(str(path)))
    if not os.path.exists(path):
        raise BagLogError(f'{path}: no such file or directory')
    state, diags, swaps = [], [], []
    cmds = {c: [] for c in topics.CONTROLLERS}
    status = {c: [] for c in topics.CONTROLLERS}
    try:
        with bagio.BagReader(path) as bag:
            types = {n: t.msgtype for n, t in bag.topics.items()}
            counts = {n: t.count for n, t in bag.topics.items()}
            files = list(bag.files)
            problems = list(bag.problems)
            if problems and (not allow_truncated or STATE_TOPIC not in types):
                raise BagLogError(f'{path}: incomplete bag: {"; ".join(problems)}'
                                  + ('' if STATE_TOPIC in types else
                                     f'; no complete {STATE_TOPIC} data before the cut')
                                  + ('' if allow_truncated else
                                     ' (use --allow-truncated to report the readable part)'))
            if STATE_TOPIC not in types:
                listed = ', '.join(sorted(types)) or 'none'
                raise BagLogError(f'{path}: not a beltdrive bag: no {STATE_TOPIC} topic '
                                  f'(topics: {listed})')
            for name, want in EXPECTED_TYPES.items():
                if name in types and types[name] != want:
                    raise BagLogError(f'{path}: topic {name} has type {types[name]}, '
                                      f'expected {want}')
            wanted = set(EXPECTED_TYPES) & set(types)
            for m in bag.messages(topics=wanted, decode=True):
                msg = m.decoded
                log = m.log_time * 1e-9
                if m.topic == STATE_TOPIC:
                    if not (msg.position and msg.velocity and msg.effort):
                        continue
                    state.append((_stamp(msg.header), log, msg.position[0], msg.velocity[0],
                                  msg.effort[0]))
                elif m.topic in CMD_TOPICS:
                    cmds[CMD_TOPICS[m.topic]].append((_stamp(msg.header), log,
                                                      msg.wrench.torque.z))
                elif m.topic in STATUS_TOPICS:
                    try:
                        doc = json.loads(msg.data)
                    except ValueError:
                        continue
                    # One row per control step, whatever the status rate (belt_core.status).
                    status[STATUS_TOPICS[m.topic]].extend((log, d) for d in expand(doc))
                elif m.topic == DIAG_TOPIC:
                    t = _stamp(msg.header)
                    for st in msg.status:
                        diags.append((t, st.name, _level(st.level), st.message,
                                      {kv.key: kv.value for kv in st.values}))
                elif m.topic == PARAM_TOPIC:
                    if msg.node != PLANT_NODE:
                        continue
                    for p in list(msg.new_parameters) + list(msg.changed_parameters):
                        if p.name == 'active_controller':
                            swaps.append((msg.stamp.sec + 1e-9 * msg.stamp.nanosec,
                                          _param_value(p.value), m.topic))
            problems += [p for p in bag.problems if p not in problems]
    except bagio.BagError as exc:
        raise BagLogError(str(exc)) from None
    if problems and not allow_truncated:
        raise BagLogError(f'{path}: incomplete bag: {"; ".join(problems)} '
                          '(use --allow-truncated to report the readable part)')
    if len(state) < MIN_STATES:
        raise BagLogError(f'{path}: only {len(state)} {STATE_TOPIC} messages with position, '
                          f'velocity and effort (need >= {MIN_STATES})')
    st = np.array(sorted(state), dtype=float)
    data = BagData(
        path=path, files=files, topic_types=types, topic_counts=counts, problems=problems,
        state={'stamp': st[:, 0], 'log': st[:, 1], 'alpha': st[:, 2], 'alpha_dot': st[:, 3],
               'effort': st[:, 4]},
        cmds={c: _cmd_arrays(v) for c, v in cmds.items()},
        status={c: _status_arrays(v) for c, v in status.items()},
        diagnostics=sorted(diags, key=lambda d: d[0]),
        param_swaps=[(t, v) for t, v, _ in sorted(swaps)])
    if not np.all(np.isfinite(st[:, 2:5])):
        data.problems.append(f'{path}: non-finite values in {STATE_TOPIC}')
    return data


def _cmd_arrays(rows):
    a = np.array(sorted(rows), dtype=float) if rows else np.zeros((0, 3))
    return {'stamp': a[:, 0], 'log': a[:, 1], 'u': a[:, 2]}


def _status_arrays(rows):
    rows = sorted(rows, key=lambda r: (r[1].get('stamp_ns', 0), r[0]))

    def num(doc, key):
        v = doc.get(key)
        return float(v) if isinstance(v, (int, float)) and v is not None else math.nan
    return {
        'stamp': np.array([num(d, 'stamp_ns') * 1e-9 for _, d in rows]),
        'log': np.array([t for t, _ in rows]),
        'solve_time': np.array([num(d, 'solve_time_s') for _, d in rows]),
        'iterations': np.array([num(d, 'iterations') for _, d in rows]),
        'slack': np.array([num(d, 'slack') for _, d in rows]),
        'state_age': np.array([num(d, 'state_age_s') for _, d in rows]),
        'status': [str(d.get('status', '')) for _, d in rows],
        'source': [str(d.get('source', '')) for _, d in rows],
    }


# --------------------------------------------------------------------------- events

def detect_resets(data, jump_rad=RESET_JUMP, vel_jump=RESET_VEL_JUMP):
    """[(stamp s, index)] of the state samples that start a reset (a jump the dynamics
    cannot make: an angle ``jump_rad`` off the trapezoidal prediction, or a velocity step of
    ``vel_jump`` rad/s); the plant republishes at reset, so the stamp may equal the one
    before. The defaults suit the paper set's 1 rad transients; a plant with mrad torsion
    (wrist_belt) needs smaller thresholds."""
    s = data.state
    t, a, v = s['stamp'], s['alpha'], s['alpha_dot']
    if t.size < 2:
        return []
    dt = np.diff(t)
    med = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
    pred = 0.5 * (v[1:] + v[:-1]) * dt
    jump = np.abs(np.diff(a) - pred)
    vjump = np.abs(np.diff(v))
    short = dt <= 3.0 * med + 1e-12  # after a long gap a big change is not a reset
    hit = short & ((jump > jump_rad) | (vjump > vel_jump))
    out = []
    for k in np.flatnonzero(hit):
        tk = float(t[k + 1])
        if not out or tk - out[-1][0] > 5.0 * max(med, 1e-3):
            out.append((tk, int(k + 1)))
    return out


def _diag_increments(data, prefix, key):
    """Stamps of diagnostics where the integer value ``key`` grew, with the increment."""
    out = []
    last = None
    for t, _lvl, _msg, vals in data.diag_values(prefix):
        try:
            v = int(float(vals[key]))
        except (KeyError, ValueError):
            continue
        if last is not None and v > last:
            out.append((t, v - last))
        last = v
    return out


def _active_at_start(data, swap_list, caller_events):
    """Active controller at the first sample: diagnostics, else caller, else the torque match."""
    first = data.diag_values(topics.PLANT_NODE)
    if first:
        t, _, _, vals = first[0]
        act = vals.get('active_controller')
        if act and not [s for s in swap_list if s[0] < t]:
            return act
    if swap_list and swap_list[0][0] <= data.t0:
        return swap_list[0][1]
    if caller_events:
        return 'mpc'  # belt_demo starts the plant with active_controller:=mpc
    return infer_controller(data, data.t0, data.t_end)


def infer_controller(data, start, stop):
    """The controller whose commands best match the applied torque over [start, stop)."""
    s = data.state
    sel = (s['stamp'] >= start) & (s['stamp'] < stop)
    if not np.any(sel):
        return '?'
    best, err_best = '?', math.inf
    for c, cmd in data.cmds.items():
        if cmd['log'].size == 0:
            continue
        idx = np.searchsorted(cmd['log'], s['log'][sel]) - 1
        ok = idx >= 0
        if np.count_nonzero(ok) < 0.5 * np.count_nonzero(sel):
            continue
        err = float(np.median(np.abs(cmd['u'][idx[ok]] - s['effort'][sel][ok])))
        if err < err_best:
            best, err_best = c, err
    return best


def find_events(data, events=None):
    """Swaps, resets and faults of the run, sorted by time (also stored in ``data.events``).

    ``events``: optional caller's list of ``(wall time s, what)`` with what = 'reset' or
    'swap-><controller>' (what belt_demo logs).
    """
    caller = []
    for t_wall, what in events or ():
        t = data.stamp_of_wall(t_wall)
        if what == 'reset':
            caller.append((t, 'reset', ''))
        elif what.startswith('swap->'):
            caller.append((t, 'swap', what.split('->', 1)[1]))
    out = []
    # swaps
    if data.param_swaps:
        swaps = [(t, v, 'bag') for t, v in data.param_swaps]
    elif any(k == 'swap' for _, k, _ in caller):
        swaps = [(t, to, 'events') for t, k, to in caller if k == 'swap']
    else:
        swaps = [(t, '?', 'detected')
                 for t, _ in _diag_increments(data, topics.PLANT_NODE, 'swaps_total')]
    active = _active_at_start(data, [(t, v) for t, v, _ in swaps], caller)
    prev = active
    for t, to, src in swaps:
        if to == prev and src == 'bag':
            continue  # a parameter set to its current value: no swap
        if t < data.t0 or t > data.t_end:
            prev = to
            continue
        out.append(Event(t, 'swap', f'swap {prev} -> {to}', src, to=to))
        prev = to
    # resets
    detected = detect_resets(data)
    caller_resets = [t for t, k, _ in caller if k == 'reset']
    used = set()
    for t, k in detected:
        near = [c for c in caller_resets if abs(c - t) <= SNAP]
        used.update(near)
        out.append(Event(t, 'reset', 'reset', 'detected' if not near else 'events', k=k))
    for c in caller_resets:
        if c not in used and data.t0 <= c <= data.t_end:
            out.append(Event(c, 'reset', 'reset (no state jump)', 'events'))
    # faults: watchdog from diagnostics
    trips = data.diag_values(topics.PLANT_NODE)
    open_t = None
    for t, _lvl, _msg, vals in trips:
        tripped = vals.get('watchdog_tripped') == 'True'
        if tripped and open_t is None:
            open_t = t
        elif not tripped and open_t is not None:
            out.append(Event(open_t, 'fault', 'watchdog (diagnostics)', 'bag', t_end=t))
            open_t = None
    if open_t is not None:
        out.append(Event(open_t, 'fault', 'watchdog (diagnostics)', 'bag', t_end=data.t_end))
    # faults: gaps in the active controller's command stream
    timeout = command_timeout(data)
    segs = _segments_from(out, data, active)
    for seg in segs:
        cmd = data.cmds.get(seg.controller)
        if cmd is None:
            continue
        sel = (cmd['stamp'] >= seg.start) & (cmd['stamp'] <= seg.stop)
        ts = np.concatenate(([seg.start], cmd['stamp'][sel], [seg.stop]))
        gaps = np.diff(ts)
        for k in np.flatnonzero(gaps > timeout):
            if k == len(gaps) - 1 and seg.stop >= data.t_end:
                continue  # the run ended: no more commands expected
            out.append(Event(float(ts[k]), 'fault',
                             f'command gap ({seg.controller}, {gaps[k] * 1e3:.0f} ms)',
                             'detected', t_end=float(ts[k + 1])))
    out.sort(key=lambda e: (e.t, e.kind))
    data.events = out
    data.initial_controller = active
    return out


def _segments_from(events, data, active):
    marks = sorted((e for e in events if e.kind in ('swap', 'reset')), key=lambda e: e.t)
    segs = []
    start, after_reset, name, k0 = data.t0, False, 'start', None
    for e in marks:
        if e.t > start:
            segs.append(Segment(f'{name} ({active})', active, start, e.t, after_reset, k0))
        if e.kind == 'swap':
            active = e.to
            name, after_reset, k0 = e.what, False, None
        else:
            name, after_reset, k0 = 'reset', True, e.k
        start = max(start, e.t)
    if data.t_end > start:
        segs.append(Segment(f'{name} ({active})', active, start, data.t_end, after_reset, k0))
    return segs


def segments(data):
    """Segments between swap/reset events (call ``find_events`` first)."""
    active = getattr(data, 'initial_controller', None) or infer_controller(data, data.t0,
                                                                           data.t_end)
    segs = _segments_from(data.events, data, active)
    for i, s in enumerate(segs):
        s.name = f'{i + 1}: {s.name}'
    return segs


def segment_arrays(data, seg):
    """(t from segment start, x (K, 2), u) with u[k] = the torque applied on [t_k, t_k+1).

    JointState.effort[k] is the torque of the tick that *ended* at stamp k, so the applied
    torque after sample k is effort[k + 1]; the last sample repeats its effort.
    """
    s = data.state
    sel = np.flatnonzero((s['stamp'] >= seg.start) & (s['stamp'] < seg.stop))
    if seg.stop >= data.t_end:
        sel = np.flatnonzero((s['stamp'] >= seg.start) & (s['stamp'] <= seg.stop))
    if seg.k_start is not None:
        sel = sel[sel >= seg.k_start]
    if sel.size == 0:
        return np.zeros(0), np.zeros((0, 2)), np.zeros(0)
    t = s['stamp'][sel] - s['stamp'][sel[0]]
    x = np.column_stack((s['alpha'][sel], s['alpha_dot'][sel]))
    nxt = np.minimum(sel + 1, s['effort'].size - 1)
    u = s['effort'][nxt].copy()
    u[-1] = s['effort'][sel[-1]]
    return t, x, u


# --------------------------------------------------------------------------- timing

def latency(data, controller):
    """Per command: (stamp s, state stamp -> command at the recorder s, state arrival ->
    command arrival s). The first needs wall-clock stamps (else NaN); the second uses only
    the recorder's clock (the state message with the command's stamp)."""
    cmd = data.cmds[controller]
    if cmd['stamp'].size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    by_stamp = data.cmds[controller]['log'] - cmd['stamp']
    if not data.wall_clock:
        by_stamp = np.full(cmd['stamp'].size, math.nan)
    s = data.state
    idx = np.searchsorted(s['stamp'], cmd['stamp'])
    idx = np.clip(idx, 0, s['stamp'].size - 1)
    match = np.abs(s['stamp'][idx] - cmd['stamp']) < 1e-6
    arrive = np.where(match, cmd['log'] - s['log'][idx], math.nan)
    return cmd['stamp'], by_stamp, arrive


def periods(data):
    """{'plant (joint_state)': periods, 'mpc': ..., 'smc': ...} between arrivals at the
    recorder, s (the loops' real periods as seen by the recorder)."""
    out = {'plant': np.diff(data.state['log'])}
    for c, cmd in data.cmds.items():
        if cmd['log'].size > 1:
            out[c] = np.diff(cmd['log'])
    return out


def deadline_misses(data):
    """{node: (misses within the bag, total since the node started)} from /diagnostics."""
    first, last = {}, {}
    for _t, name, _lvl, _msg, vals in data.diagnostics:
        if 'deadline_misses_total' not in vals:
            continue
        try:
            v = int(float(vals['deadline_misses_total']))
        except ValueError:
            continue
        node = name.split(':', 1)[0]
        first.setdefault(node, v)
        last[node] = v
    return {n: (last[n] - first[n], last[n]) for n in last}


def late_ticks(intervals, factor=1.5):
    """Intervals longer than ``factor`` x the median (a late or skipped tick)."""
    intervals = np.asarray(intervals, dtype=float)
    if intervals.size == 0:
        return 0
    return int(np.count_nonzero(intervals > factor * float(np.median(intervals))))


def command_timeout(data):
    """The plant's watchdog timeout, s: its last /diagnostics ``command_timeout_s``, else
    DEFAULT_COMMAND_TIMEOUT."""
    timeout = DEFAULT_COMMAND_TIMEOUT
    for _, _, _, vals in data.diag_values(topics.PLANT_NODE):
        try:
            timeout = float(vals['command_timeout_s'])
        except (KeyError, ValueError):
            pass
    return timeout


def node_info(data):
    """{node: {key: value}} of the last diagnostics of each node (presets, model, rates)."""
    out = {}
    for _t, name, _lvl, _msg, vals in data.diagnostics:
        out.setdefault(name.split(':', 1)[0], {}).update(vals)
    return out
