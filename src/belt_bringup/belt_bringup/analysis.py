"""Read the demo's MCAP bag back and measure what happened (no rclpy needed).

Segments come from the demo's event log (wall clock, the same clock as the plant's stamps when
sim time is off). For each segment the core metrics are computed on the recorded state; for
each swap, the torque jump: the largest tick-to-tick change of the applied torque within
[-12 ms, +3 ms] of the swap (the tick it took effect, and one control period before), next
to the largest such change of the same run away from swaps
(what the controllers do by themselves), and the gap between the two controllers' commands at
that instant (what a naive switch would have applied as a step).
"""

import math
import os

import numpy as np

from belt_core import topics
from belt_core.metrics import compute_metrics
from belt_core.metrics import format_table

SWAP_WINDOW = (-0.012, 0.003)  # s around a swap: one control period before, 3 ticks after


def canonical_states(rows):
    """(stamp, log_time, alpha, alpha_dot, effort) rows -> one row per stamp, in stamp order.

    A reset republishes the sample instant it happened at with the new state, so a stamp can
    occur twice; the later-received message is the state the joint continued from.
    """
    latest = {}
    for stamp, log_time, *values in rows:
        if stamp not in latest or log_time >= latest[stamp][0]:
            latest[stamp] = (log_time, values)
    if not latest:
        return np.zeros((0, 4))
    return np.array([[stamp, *latest[stamp][1]] for stamp in sorted(latest)])


def read_demo_bag(path):
    """Arrays from the bag: state (t, alpha, alpha_dot, effort) and commands per controller."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    state_topic = '/' + topics.JOINT_STATE
    cmd_topics = {'/' + topics.torque_cmd(c): c for c in topics.CONTROLLERS}
    state = []
    cmds = {c: [] for c in topics.CONTROLLERS}
    counts = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, ros_msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == state_topic:
                st = ros_msg.header.stamp
                state.append((st.sec + 1e-9 * st.nanosec, message.log_time,
                              ros_msg.position[0], ros_msg.velocity[0], ros_msg.effort[0]))
            elif channel.topic in cmd_topics:
                st = ros_msg.header.stamp
                cmds[cmd_topics[channel.topic]].append(
                    (st.sec + 1e-9 * st.nanosec, message.log_time * 1e-9,
                     ros_msg.wrench.torque.z))
    state = canonical_states(state)
    cmds = {c: (np.array(sorted(v)) if v else np.zeros((0, 3))) for c, v in cmds.items()}
    return state, cmds, counts


def align_resets(state, events):
    """Move each reset event onto the state sample where the reset happened.

    The demo logs a reset when the service answers, a little after the plant reset itself; the
    reset is the largest jump of alpha in the 0.2 s before that.
    """
    t, alpha = state[:, 0], state[:, 1]
    out = []
    for te, what in events:
        if what == 'reset':
            sel = np.nonzero((t > te - 0.2) & (t <= te + 0.01))[0]
            if len(sel) > 1:
                k = sel[1:][np.argmax(np.abs(np.diff(alpha[sel])))]
                te = float(t[k])
        out.append((te, what))
    return out


def transients_from_events(events, t_end):
    """[(label, t_start, t_stop)]: one transient per reset, labelled with its swaps."""
    out = []
    active = 'mpc'
    resets = [i for i, (_t, what) in enumerate(events) if what == 'reset']
    for n, i in enumerate(resets):
        t0 = events[i][0]
        stop = events[resets[n + 1]][0] if n + 1 < len(resets) else t_end
        label = active
        for te, what in events[i + 1:]:
            if te >= stop:
                break
            if what.startswith('swap->'):
                active = what.split('->', 1)[1]
                label += f' -> {active} at {te - t0:.2f} s'
        out.append((f'reset {n + 1}: {label}', t0, stop))
    return out


def swap_jumps(state, cmds, events):
    """Per swap: jump of the applied torque, the run's normal largest step, command gap."""
    t, effort = state[:, 0], state[:, 3]
    du = np.abs(np.diff(effort))
    near_any = np.zeros(du.shape, dtype=bool)
    swaps = [(te, what.split('->', 1)[1]) for te, what in events if what.startswith('swap->')]
    resets = [te for te, what in events if what == 'reset']
    for te in [s[0] for s in swaps] + resets:
        near_any |= (t[1:] >= te + SWAP_WINDOW[0]) & (t[1:] <= te + SWAP_WINDOW[1])
    normal = float(du[~near_any].max()) if np.any(~near_any) else math.nan
    out = []
    for te, new in swaps:
        sel = (t[1:] >= te + SWAP_WINDOW[0]) & (t[1:] <= te + SWAP_WINDOW[1])
        jump = float(du[sel].max()) if np.any(sel) else math.nan
        old = [c for c in topics.CONTROLLERS if c != new][0]
        gap = math.nan
        if len(cmds[new]) and len(cmds[old]):
            i_new = np.searchsorted(cmds[new][:, 0], te) - 1
            i_old = np.searchsorted(cmds[old][:, 0], te) - 1
            if i_new >= 0 and i_old >= 0:
                gap = float(abs(cmds[new][i_new, 2] - cmds[old][i_old, 2]))
        out.append({'t': te, 'to': new, 'jump_nm': jump, 'normal_max_step_nm': normal,
                    'command_gap_nm': gap})
    return out


def latencies(state, cmds):
    """State-stamp to command-arrival (at the recorder) latency per controller, s."""
    out = {}
    for c, arr in cmds.items():
        if len(arr) == 0:
            continue
        lat = arr[:, 1] - arr[:, 0]
        lat = lat[(lat >= 0.0) & (lat < 1.0)]
        if len(lat):
            out[c] = {'p50_ms': 1e3 * float(np.percentile(lat, 50)),
                      'p99_ms': 1e3 * float(np.percentile(lat, 99)),
                      'commands': int(len(arr))}
    return out


def analyse_demo_bag(path, events, out_dir):
    """Print and write (report.md) what the demo run did; return the summary dict."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f'the demo bag {path} was not written')
    state, cmds, counts = read_demo_bag(path)
    if len(state) < 10:
        raise RuntimeError(f'{path}: only {len(state)} joint-state messages recorded')
    t_end = float(state[-1, 0]) + 1e-9
    events = align_resets(state, events)
    segs = transients_from_events(events, t_end)
    metrics = {}
    for name, t0, t1 in segs:
        sel = (state[:, 0] >= t0) & (state[:, 0] < t1)
        if np.count_nonzero(sel) < 10:
            continue
        tt = state[sel, 0] - state[sel, 0][0]
        metrics[name] = compute_metrics(tt, state[sel, 1:3], state[sel, 3])
    jumps = swap_jumps(state, cmds, events)
    lat = latencies(state, cmds)
    dt = np.diff(state[:, 0])
    rate = 1.0 / float(np.median(dt)) if len(dt) else math.nan
    lines = ['# beltdrive demo run', '', f'Bag: `{path}`', '',
             '## Messages recorded', '', '| topic | messages |', '| --- | ---: |']
    lines += [f'| `{k}` | {v} |' for k, v in sorted(counts.items())]
    lines += ['', f'Plant state rate (median period): {rate:.1f} Hz; largest gap between state '
              f'samples {1e3 * float(dt.max()):.1f} ms.', '',
              '## Transients (metrics from each reset)', '',
              format_table(metrics), '', '## Swaps', '',
              '| t after start (s) | to | applied-torque jump (N*m) | largest step elsewhere '
              '(N*m) | gap between commands (N*m) |', '| ---: | --- | ---: | ---: | ---: |']
    t_first = events[0][0] if events else 0.0
    lines += [f"| {j['t'] - t_first:.2f} | {j['to']} | {j['jump_nm']:.4f} | "
              f"{j['normal_max_step_nm']:.4f} | {j['command_gap_nm']:.4f} |" for j in jumps]
    lines += ['', '## Latency (state stamp to command at the recorder)', '',
              '| controller | p50 (ms) | p99 (ms) | commands |', '| --- | ---: | ---: | ---: |']
    lines += [f"| {c} | {v['p50_ms']:.2f} | {v['p99_ms']:.2f} | {v['commands']} |"
              for c, v in lat.items()]
    report = '\n'.join(lines) + '\n'
    report_path = os.path.join(out_dir, 'report.md')
    with open(report_path, 'w') as f:
        f.write(report)
    print(report)
    print(f'[ros] bag:    {path}')
    print(f'[ros] report: {report_path}')
    return {'bag': path, 'report': report_path, 'counts': counts, 'swaps': jumps,
            'events': events,
            'latency': lat, 'state_rate_hz': rate, 'segments': list(metrics)}
