"""The soak's figures: per time window, drift tests and stall attribution (pure, no ROS).

``belt_verify.soak`` runs the graph for minutes to hours with swaps and injected faults and
hands over what it saw (``Run``): the bag's state and command streams and /diagnostics, the
fault windows, per-process RSS and CPU samples, the machine's steal time and the stalls of
the soak process itself. ``analyse(run)`` cuts the run into windows and returns a ``Report``:

- per window: deadline misses per minute outside the fault windows (each controller; the
  ``belt_control`` loop's overruns + skipped ticks in that arrangement), watchdog trips at
  faults and outside them, state ticks missing outside the fault windows, state-to-command
  latency p50/p99 (recorder arrival minus the command's stamp, i.e. the sample instant it was
  computed from), CPU % and RSS per process, the machine's steal %;
- drift tests (``drift``) on the misses, latency p99 and missing ticks of the windows after the
  warm-up window: least-squares slope, and first third against last third;
- RSS slope per process after the warm-up (least squares, kB/min);
- every watchdog trip outside a fault window, with its cause (the node's own reason and the
  stall or event next to it), and every stall of the state stream over ``stall_ms``, with the
  process it came from (``attribute_stall``).

All times are wall-clock ns (the plant's stamps are wall-clock based; the recorder's log time
and the soak's samples are the wall clock), so the streams line up to about a millisecond.
"""

from dataclasses import dataclass
from dataclasses import field
import math
from typing import Optional

import numpy as np

from belt_core.stats import percentile

NS = 1_000_000_000
FAULT_BEFORE_NS = 50_000_000  # a trip this long before a fault's start still belongs to it
FAULT_AFTER_NS = 500_000_000  # ... and this long after its end (the first fresh command)


@dataclass
class Run:
    """What one soak run saw (all times wall-clock ns)."""

    arrangement: str  # 'nodes' | 'control'
    t0_ns: int
    t1_ns: int
    plant_dt_ns: int
    faults: list  # [(start_ns, end_ns)] of the injected stalls of the active controller
    events: list  # [(t_ns, what)]: swaps and resets the soak made
    states: list  # [(stamp_ns, log_ns)] of /belt/joint_state in the bag
    commands: dict  # controller -> [(stamp_ns, log_ns)]
    misses: dict  # loop name -> [(log_ns, cumulative misses)] (diagnostics)
    trips: list  # [(stamp_ns, why)] watchdog trips (the plant's or the loop's trip log)
    trips_total: int  # trips logged + trips the bounded log lost (from the node's count)
    procs: dict  # process -> [(t_ns, rss_kb, cpu_s)]
    steal: list = field(default_factory=list)  # [(t_ns, cumulative steal s, all CPUs)]
    soak_stalls: list = field(default_factory=list)  # [(start_ns, length_s)] of the soak itself
    behind: list = field(default_factory=list)  # [(t_ns, ticks)]: 'fell N ticks behind' lines
    cpus: int = 1
    # [(wall ns, late s)]: wake-ups of the floor probe (belt_core.floor.watch, the loop's
    # rate and priority, beside the graph) later than the watchdog's command timeout; None
    # when no probe ran (then a trip outside a fault is a failure whatever its cause).
    floor_stalls: Optional[list] = None
    command_timeout_s: float = 0.05
    # belt_control's loop: its own stalls over 10 ms, [(stamp ns of the tick it ended at,
    # stall ms, on CPU ms, waiting for a CPU ms, steal ms of all CPUs, verdict)]
    # (belt_core.stalls); empty in the nodes arrangement.
    loop_stalls: list = field(default_factory=list)
    # s, the longest control period of the controllers: a command is up to one period old when
    # a stall begins, so a stall of (command_timeout_s - control_period_s) can trip the watchdog.
    control_period_s: float = 0.0

    def tripping_stall_s(self):
        """The shortest stall of the machine that can trip the watchdog."""
        return max(0.0, self.command_timeout_s - self.control_period_s)


@dataclass
class Limits:
    window_s: float = 300.0
    stall_ms: float = 100.0
    max_rss_slope_kb_min: float = 10.0
    rss_warmup_s: float = 300.0  # RSS slopes are judged after this (imports, caches, pools)
    drift_sigma: float = 3.0  # a drift must exceed this many standard errors ...
    drift_rel: float = 0.25  # ... and this fraction of the first third's mean ...
    floors: dict = field(default_factory=lambda: {  # ... and this absolute amount
        'misses_per_min': 5.0, 'latency_p99_ms': 0.5, 'missing_ticks': 20.0})


@dataclass
class Drift:
    name: str
    first: float
    last: float
    slope_per_h: float
    noise: float  # the standard error of last - first from the windows' own spread
    threshold: float
    drifting: bool
    # With the steal regressed out (nan when the steal did not vary): the trend per hour, its
    # standard error, and the threshold its rise over the run is judged against.
    trend_per_h: float = math.nan
    trend_se_per_h: float = math.nan
    trend_threshold: float = math.nan

    def line(self):
        verdict = 'DRIFT' if self.drifting else 'no drift'
        trend = 'n/a' if not math.isfinite(self.trend_per_h) else \
            f'{self.trend_per_h:+.2f} +- {self.trend_se_per_h:.2f}'
        return (f'| {self.name} | {self.first:.2f} | {self.last:.2f} | '
                f'{self.last - self.first:+.2f} | {self.noise:.2f} | {self.threshold:.2f} | '
                f'{self.slope_per_h:+.2f} | {trend} | {verdict} |')


@dataclass
class Report:
    lines: list
    ok: bool
    failures: list
    windows: list  # one dict per window (the table's values)
    drifts: list
    rss_slopes: dict
    trips_outside: list  # [(stamp_ns, why, cause)]
    stalls: list  # [dict(start_ns, length_ms, missing, source)]


def slope_per_min(points):
    """Least-squares slope of [(t_ns, y)] in y per minute (nan below 3 points)."""
    if len(points) < 3:
        return math.nan
    t0 = points[0][0]  # relative times: wall-clock ns as floats lose digits in the fit
    t = np.array([p[0] - t0 for p in points], dtype=float) / NS
    y = np.array([p[1] for p in points], dtype=float)
    if np.ptp(t) == 0:
        return math.nan
    return 60.0 * float(np.polyfit(t, y, 1)[0])


def drift(name, values, limits, floor, steal=None):
    """Is a per-window figure rising over the run? ``values``: one per window, in order.

    First third against last third, and the least-squares slope per hour of windows. With
    ``steal`` (the machine's steal % per window, the same length) and steal that varies, the
    trend is taken with the steal regressed out (``value ~ a + b steal + c window``; on this VM
    the misses follow the steal with r = 0.985, which widens the raw comparison so much that a
    real drift could hide in it): the verdict is then ``c`` over the run against max(3 of its
    standard errors, the relative and absolute floors)."""
    pairs = [(x, (steal[i] if steal is not None else 0.0)) for i, x in enumerate(values)]
    pairs = [(x, st) for x, st in pairs if math.isfinite(x) and math.isfinite(st)]
    v = np.array([x for x, _ in pairs], dtype=float)
    if v.size < 3:
        return Drift(name, math.nan, math.nan, math.nan, math.nan, math.nan, False)
    k = max(1, v.size // 3)
    a, b = v[:k], v[-k:]
    se = math.sqrt((a.var(ddof=1) if a.size > 1 else 0.0) / a.size
                   + (b.var(ddof=1) if b.size > 1 else 0.0) / b.size)
    rel = limits.drift_rel * abs(float(a.mean()))
    thr = max(limits.drift_sigma * se, rel, floor)
    i = np.arange(v.size, dtype=float)
    slope = float(np.polyfit(i, v, 1)[0])
    per_h = slope * 3600.0 / limits.window_s
    st = np.array([x for _, x in pairs], dtype=float)
    if steal is not None and v.size >= 5 and np.ptp(st) > 0:
        x = np.column_stack([np.ones_like(i), st, i])
        coef = np.linalg.lstsq(x, v, rcond=None)[0]
        resid = v - x @ coef
        sigma2 = float(resid @ resid) / (v.size - 3)
        se_c = math.sqrt(max(0.0, sigma2 * float(np.linalg.inv(x.T @ x)[2, 2])))
        rise = float(coef[2]) * (v.size - 1)  # the steal-free trend over the windows
        thr_c = max(limits.drift_sigma * se_c * (v.size - 1), rel, floor)
        return Drift(name, float(a.mean()), float(b.mean()), per_h, se, thr, rise > thr_c,
                     float(coef[2]) * 3600.0 / limits.window_s,
                     se_c * 3600.0 / limits.window_s, thr_c)
    return Drift(name, float(a.mean()), float(b.mean()), per_h, se, thr,
                 float(b.mean() - a.mean()) > thr)


def in_fault(t_ns, faults, before=FAULT_BEFORE_NS, after=FAULT_AFTER_NS):
    return any(a - before <= t_ns <= b + after for a, b in faults)


def overlaps_fault(t0, t1, faults, margin=FAULT_AFTER_NS):
    return any(t0 <= b + margin and a - margin <= t1 for a, b in faults)


def state_gaps(states, dt_ns):
    """[(prev_log_ns, log_ns, prev_stamp, stamp, missing ticks)] for states consecutive in
    their stamps: the gaps of the producer (the plant's tick did not run)."""
    s = sorted(states)
    out = []
    for (a, la), (b, lb) in zip(s, s[1:]):
        out.append((la, lb, a, b, max(0, round((b - a) / dt_ns) - 1)))
    return out


def arrival_gaps(states, longer_than_ns):
    """[(prev_log_ns, log_ns)] of the states consecutive in their arrival at the recorder that
    arrived more than ``longer_than_ns`` apart: the stalls of delivery. A stall of the
    producer shows here too, but a delivery stall can also hide one: the states after it
    arrive in a burst, so the stamps' gap lies between two states that arrived together."""
    logs = sorted(lg for _, lg in states)
    return [(a, b) for a, b in zip(logs, logs[1:]) if b - a > longer_than_ns]


def skipped_in(gaps, t0, t1):
    """(missing ticks, longest stamp gap ns) of the producer's gaps overlapping t0..t1."""
    inside = [(b - a, m) for _, _, a, b, m in gaps if m > 0 and a < t1 and b > t0]
    return sum(m for _, m in inside), max((g for g, _ in inside), default=0)


def attribute_stall(run, g0, g1, missing):
    """The process a stall of the state stream (arrival gap g0..g1 at the recorder) came from.

    - the soak process was stalled at the same time: the machine (every process stopped);
    - the plant's stamps jumped (it resynced after not running): the plant's process
      (belt_plant, or belt_control in that arrangement);
    - the stamps are contiguous across the gap: the plant ran on time, the samples reached the
      recorder late: belt_record (or DDS delivery to it).
    The steal time of the machine over the gap is added when there was any."""
    soak = [(s, d) for s, d in run.soak_stalls if s <= g1 and s + d * NS >= g0]
    steal = steal_between(run.steal, g0 - NS, g1 + NS)
    plant = 'belt_control' if run.arrangement == 'control' else 'belt_plant'
    if soak:
        src = f'machine (the soak process stalled {max(d for _, d in soak) * 1e3:.0f} ms too)'
    elif missing > 0:
        logged = [n for t, n in run.behind if g0 - NS <= t <= g1 + 2 * NS]
        src = f'{plant} (stamps skip {missing} ticks' + (
            f'; it logged falling {max(logged)} ticks behind)' if logged else ')')
    else:
        src = 'belt_record (stamps contiguous: the plant was on time, delivery was late)'
    if steal > 0.01:
        src += f'; machine steal {steal * 1e3:.0f} ms of CPU around it'
    return src


def steal_between(steal, t0, t1):
    """Steal seconds (all CPUs) between t0 and t1 from cumulative samples."""
    pts = [(t, s) for t, s in steal if t0 <= t <= t1]
    if len(pts) < 2:
        return 0.0
    return max(0.0, pts[-1][1] - pts[0][1])


def _fmt(x, digits=1):
    return 'n/a' if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f'{x:.{digits}f}'


def analyse(run, limits=Limits()):
    """Windows, drift tests, RSS slopes, trips and stalls of a ``Run``: a ``Report``."""
    w_ns = int(limits.window_s * NS)
    # Whole windows; a tail shorter than half a window joins the last one.
    n_win = max(1, int(round((run.t1_ns - run.t0_ns) / w_ns)))
    edges = [run.t0_ns + i * w_ns for i in range(n_win)] + [run.t1_ns]
    gaps = state_gaps(run.states, run.plant_dt_ns)
    failures = []

    # Watchdog trips: at an injected fault, or outside (a failure, with its cause).
    trips_in, trips_out = [], []
    for stamp, why in run.trips:
        if not run.t0_ns <= stamp <= run.t1_ns:
            continue
        (trips_in if in_fault(stamp, run.faults) else trips_out).append((stamp, why))
    faults_tripped = sum(1 for a, b in run.faults
                         if any(a - FAULT_BEFORE_NS <= s <= b + FAULT_AFTER_NS
                                for s, _ in run.trips))
    # Stalls of the state stream over stall_ms, outside the fault windows, attributed: the
    # delivery's (arrival gaps, with the producer's gaps inside them: a stall of the plant
    # that a longer delivery stall hides) and the producer's own (stamp gaps) outside those.
    stall_ns = limits.stall_ms * 1e6
    stalls = []
    for la, lb in arrival_gaps(run.states, stall_ns):
        if run.t0_ns <= lb <= run.t1_ns and not overlaps_fault(la, lb, run.faults, 0):
            # The states stamped during the stall arrive after it: their stamps lie in
            # la - (one stall of latency) .. lb.
            missing, _ = skipped_in(gaps, la - stall_ns, lb)
            stalls.append({'start_ns': la, 'length_ms': (lb - la) / 1e6, 'missing': missing,
                           'source': attribute_stall(run, la, lb, missing)})
    for la, lb, a, b, missing in gaps:
        if (b - a) > stall_ns and run.t0_ns <= b <= run.t1_ns \
                and not overlaps_fault(a, b, run.faults, 0) \
                and not any(s['start_ns'] - stall_ns < b and a < s['start_ns']
                            + s['length_ms'] * 1e6 for s in stalls):
            stalls.append({'start_ns': a, 'length_ms': (b - a) / 1e6, 'missing': missing,
                           'source': attribute_stall(run, a, b, missing)})
    stalls.sort(key=lambda s: s['start_ns'])
    trips_outside = []
    trips_floor = 0  # of those, the ones the floor probe explains
    for stamp, why in trips_out:
        near = [s for s in stalls if s['start_ns'] - NS <= stamp <= s['start_ns']
                + s['length_ms'] * 1e6 + NS]
        ev = [f'{what} {abs(stamp - t) / 1e6:.0f} ms {"before" if t > stamp else "after"}'
              for t, what in run.events if abs(stamp - t) < 2 * NS]
        soak = [d for s, d in run.soak_stalls if abs(s - stamp) < NS]
        # A floor probe saw the machine stall long enough to trip the watchdog within the
        # same second: the trip is the machine's, not the graph's.
        floor_near = [late for t, late in (run.floor_stalls or ()) if abs(t - stamp) < NS]
        floor = [late for late in floor_near if late >= run.tripping_stall_s()]
        if floor:
            trips_floor += 1
        # The producer's own gap before the trip: in the control arrangement the plant's
        # stamps are the loop's ticks, so a gap there is the loop not running.
        skipped, longest = skipped_in(gaps, stamp - NS, stamp + run.plant_dt_ns)
        plant = 'belt_control' if run.arrangement == 'control' else 'belt_plant'
        # The loop's own account of a stall that could trip it: what it was doing.
        own = [x for x in run.loop_stalls if stamp - NS <= x[0] and x[0] - x[1] * 1e6
               <= stamp + NS and x[1] >= run.tripping_stall_s() * 1e3]
        own = max(own, key=lambda x: x[1]) if own else None
        steal = steal_between(run.steal, stamp - NS, stamp + NS)
        cause = '; '.join(
            ([f'the loop stalled {own[1]:.0f} ms before it ({own[5]}: on its CPU '
              f'{own[2]:.1f} ms, waiting for a CPU {own[3]:.1f} ms, steal {own[4]:.1f} ms of '
              'all CPUs)'] if own else []) +
            ([f'the floor probe woke {max(floor) * 1e3:.0f} ms late within 1 s (machine)']
             if floor else
             [f'the floor probe woke at most {max(floor_near) * 1e3:.0f} ms late within 1 s']
             if floor_near else [])
            + ([f'stall of {near[0]["length_ms"]:.0f} ms from {near[0]["source"]}']
               if near else [])
            + ([f'the state stamps skip {skipped} ticks within 1 s before it (longest gap '
                f'{longest / 1e6:.0f} ms: {plant} did not run)'] if longest
               >= run.tripping_stall_s() * NS and not near else [])
            + ([f'machine steal {steal * 1e3:.0f} ms of CPU within 1 s']
               if steal > 0.01 and not near else [])
            + ([f'the soak process stalled {max(soak) * 1e3:.0f} ms within 1 s'] if soak else [])
            + ev) or 'no stall or event next to it: a late command'
        trips_outside.append((stamp, why, cause))

    windows = []
    for i in range(n_win):
        w0, w1 = edges[i], edges[i + 1]
        minutes = (w1 - w0) / NS / 60.0
        row = {'i': i, 't0_min': (w0 - run.t0_ns) / NS / 60.0,
               't1_min': (w1 - run.t0_ns) / NS / 60.0}
        for loop, pts in sorted(run.misses.items()):
            n = 0
            for (ta, ca), (tb, cb) in zip(pts, pts[1:]):
                if w0 <= tb < w1 and not overlaps_fault(ta, tb, run.faults):
                    n += max(0, cb - ca)
            row[f'misses/min {loop}'] = n / minutes if minutes > 0 else math.nan
        row['trips at faults'] = sum(1 for s, _ in trips_in if w0 <= s < w1)
        row['trips outside'] = sum(1 for s, _, _ in trips_outside if w0 <= s < w1)
        row['missing ticks'] = sum(m for la, lb, a, b, m in gaps
                                   if w0 <= b < w1 and not overlaps_fault(a, b, run.faults))
        for c, pts in sorted(run.commands.items()):
            lat = [(lg - st) / 1e6 for st, lg in pts if w0 <= st < w1
                   and not in_fault(st, run.faults, FAULT_BEFORE_NS, NS)]
            row[f'latency p50 {c}'] = percentile(lat, 50)
            row[f'latency p99 {c}'] = percentile(lat, 99)
        for name, pts in sorted(run.procs.items()):
            inside = [p for p in pts if w0 <= p[0] <= w1]
            if len(inside) >= 2:
                cpu = (inside[-1][2] - inside[0][2]) / ((inside[-1][0] - inside[0][0]) / NS)
                row[f'cpu % {name}'] = 100.0 * cpu
                row[f'rss MB {name}'] = inside[-1][1] / 1024.0
        st = steal_between(run.steal, w0, w1)
        row['steal %'] = 100.0 * st / max(1e-9, (w1 - w0) / NS * run.cpus)
        windows.append(row)

    # Drift: the windows after the first (warm-up), the last one only if it is full length.
    full = [r for r in windows[1:] if (r['t1_min'] - r['t0_min']) * 60.0
            >= 0.9 * limits.window_s] or windows
    drifts = []
    for key in windows[0]:
        if key.startswith('misses/min'):
            floor = limits.floors['misses_per_min']
        elif key.startswith('latency p99'):
            floor = limits.floors['latency_p99_ms']
        elif key == 'missing ticks':
            floor = limits.floors['missing_ticks']
        else:
            continue
        d = drift(key, [r.get(key, math.nan) for r in full], limits, floor,
                  [r.get('steal %', math.nan) for r in full])
        drifts.append(d)
        if d.drifting:
            failures.append(f'{key} drifts: {d.first:.2f} -> {d.last:.2f} (threshold '
                            f'{d.threshold:.2f})')
    rss_slopes = {}
    for name, pts in sorted(run.procs.items()):
        after = [(t, kb) for t, kb, _ in pts if t >= run.t0_ns + limits.rss_warmup_s * NS]
        s = slope_per_min(after)
        rss_slopes[name] = s
        if math.isfinite(s) and s > limits.max_rss_slope_kb_min:
            failures.append(f'{name} RSS grows {s:.1f} kB/min after the warm-up '
                            f'(limit {limits.max_rss_slope_kb_min:g})')
    if run.floor_stalls is None and trips_outside:
        failures.append(f'{len(trips_outside)} watchdog trips outside the fault windows')
    elif len(trips_outside) > trips_floor:
        failures.append(f'{len(trips_outside) - trips_floor} watchdog trips outside the fault '
                        'windows with no stall of the floor probe in the same second '
                        f'({trips_floor} more had one)')
    unexplained = [s for s in stalls if not s['source'].startswith('machine')]
    if unexplained:
        failures.append(f'{len(unexplained)} stalls over {limits.stall_ms:g} ms of the state '
                        'stream that the machine does not explain')
    if faults_tripped < len(run.faults):
        failures.append(f'only {faults_tripped} of {len(run.faults)} injected faults tripped '
                        'the watchdog')
    if run.trips_total > len(run.trips):
        failures.append(f'the trip log lost {run.trips_total - len(run.trips)} of '
                        f'{run.trips_total} trips (more than its bound per diagnostics period)')

    lines = _table(windows, limits)
    lines += ['', f'Drift tests (windows 2..{len(windows)}): first third vs last third, and the '
              'trend with the steal of the machine regressed out (figure ~ a + b steal + c '
              'window; when the steal varied, the verdict is the rise of that trend over the run '
              'against '
              f'max({limits.drift_sigma:g} standard errors, {limits.drift_rel:.0%} of the first '
              'third, a floor); else last - first against the same with its standard error):',
              '', '| figure | first third | last third | change | std err | threshold | '
              'slope per h | steal-free trend per h | verdict |',
              '|---|---|---|---|---|---|---|---|---|']
    lines += [d.line() for d in drifts if math.isfinite(d.first)]
    lines += ['', f'RSS slope after {limits.rss_warmup_s:g} s (kB/min; limit '
              f'{limits.max_rss_slope_kb_min:g}): ' + ', '.join(
                  f'{n} {_fmt(s)}' for n, s in rss_slopes.items())]
    lines += ['', f'Watchdog trips: {len(trips_in)} at the {len(run.faults)} injected faults '
              f'({faults_tripped} faults tripped it), {len(trips_outside)} outside; the node '
              f'counted {run.trips_total}.']
    if run.floor_stalls is not None:
        lines.append("The floor probes (a bare loop at the loops' rate and priority on each "
                     'CPU, beside the graph) woke late enough to trip the watchdog (the command '
                     f'timeout {run.command_timeout_s:g} s less the control period '
                     f'{run.control_period_s:g} s: {run.tripping_stall_s() * 1e3:.0f} ms) '
                     f'{sum(1 for _, d in run.floor_stalls if d >= run.tripping_stall_s())} '
                     f'times; they explain {trips_floor} of the trips outside.')
    for stamp, why, cause in trips_outside:
        lines.append(f'- trip outside at {(stamp - run.t0_ns) / NS:.1f} s: {why}; {cause}')
    lines += ['', f'Stalls of the state stream over {limits.stall_ms:g} ms outside the fault '
              f'windows: {len(stalls)}']
    for s in stalls:
        lines.append(f'- at {(s["start_ns"] - run.t0_ns) / NS:.1f} s: {s["length_ms"]:.0f} ms, '
                     f'{s["missing"]} ticks missing; source: {s["source"]}')
    if run.loop_stalls:
        verdicts = {}
        for x in run.loop_stalls:
            verdicts[x[5]] = verdicts.get(x[5], 0) + 1
        at_faults = sum(1 for a, b in run.faults  # a stall that ends after the stop began
                        if any(a <= x[0] <= b + FAULT_AFTER_NS for x in run.loop_stalls))
        lines += ['', f"The loop's own stalls over 10 ms (belt_core.stalls): "
                  f'{len(run.loop_stalls)}, by what it was doing: '
                  + ', '.join(f'{n} {v}' for v, n in sorted(verdicts.items()))
                  + f'; {at_faults} of the {len(run.faults)} injected faults among them; '
                  f'longest outside the faults: ' + (_fmt(max(
                      (x[1] for x in run.loop_stalls if not in_fault(x[0], run.faults)),
                      default=None), 0) + ' ms')]
        outside = sorted((x for x in run.loop_stalls if not in_fault(x[0], run.faults)),
                         key=lambda x: -x[1])
        for x in outside[:10]:  # the longest ten
            lines.append(f'- at {(x[0] - run.t0_ns) / NS:.1f} s: {x[1]:.0f} ms, {x[5]} (on its '
                         f'CPU {x[2]:.1f} ms, waiting for a CPU {x[3]:.1f} ms, steal '
                         f'{x[4]:.1f} ms of all CPUs)')
    if run.soak_stalls:
        lines.append(f'- the soak process itself stalled over 50 ms {len(run.soak_stalls)} '
                     f'times (longest {max(d for _, d in run.soak_stalls) * 1e3:.0f} ms)')
    return Report(lines, not failures, failures, windows, drifts, rss_slopes, trips_outside,
                  stalls)


def _table(windows, limits):
    keys = [k for k in windows[0] if k not in ('i', 't0_min', 't1_min')]
    loop = [k for k in keys if not k.startswith(('cpu %', 'rss MB'))]
    procs = [k for k in keys if k.startswith(('cpu %', 'rss MB'))]
    out = [f'Per window of {limits.window_s / 60:g} min (misses, missing ticks and latency '
           'outside the fault windows; latency = recorder arrival - command stamp, ms):', '']
    for cols in (loop, procs):
        if not cols:
            continue
        out += ['| window (min) | ' + ' | '.join(cols) + ' |',
                '|---|' + '---|' * len(cols)]
        for r in windows:
            cells = [_fmt(r.get(k), 0 if k.startswith(('trips', 'missing')) else 1)
                     for k in cols]
            d = 0 if limits.window_s >= 60 else 1
            out.append(f'| {r["t0_min"]:.{d}f}-{r["t1_min"]:.{d}f} | ' + ' | '.join(cells)
                       + ' |')
        out.append('')
    return out[:-1]
