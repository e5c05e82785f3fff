"""Tier 1: belt_analysis.report / baglog / plots on small synthetic bags (no ROS).

The bag is built from headless runs (belt_core.simulate) so its truths are known: an MPC
transient after a reset at 0.2 s, a swap mpc -> smc at 2.2 s (a /parameter_events change), a
reset at 2.5 s, the SMC transient, and a 100 ms gap of the SMC's commands at 3.5 s with the
plant's watchdog tripped in /diagnostics. Serialized with rosbags, written with bagio.BagWriter
(what belt_record writes).
"""

import json
import math
import os
import re

from belt_mcap import bagio
from belt_mcap import baglog
from belt_analysis import plots
from belt_analysis import report
from belt_core.controllers import make_controller
from belt_analysis.metrics import compute_metrics
from belt_core.scenario import paper_scenario
from belt_core.simulate import simulate
import numpy as np
import pytest
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
JS = 'sensor_msgs/msg/JointState'
WS = 'geometry_msgs/msg/WrenchStamped'
STR = 'std_msgs/msg/String'
DIAG = 'diagnostic_msgs/msg/DiagnosticArray'
PEV = 'rcl_interfaces/msg/ParameterEvent'
T_BASE = 1_700_000_000.0  # s, wall clock of the first sample
RESET1, SWAP, RESET2, GAP = 0.2, 2.2, 2.5, (3.5, 3.6)  # s after T_BASE
SEG = 2.0  # s of each transient
PLANT_MODEL = ('plant_set=paper damping=physical (d=+1) omega0_sq=25 1/s^2 mu=1 1/s k2=2.5 '
               'k3=2.5 b=1 b_load=1 u_max=5 N*m')


def _time(t):
    ns = int(round(t * 1e9))
    return T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(t):
    return T['std_msgs/msg/Header'](stamp=_time(t), frame_id='belt_torsion')


def _cdr(msg, msgtype):
    return bytes(TS.serialize_cdr(msg, msgtype))


def _kv(d):
    return [T['diagnostic_msgs/msg/KeyValue'](key=k, value=str(v)) for k, v in d.items()]


def _diag(t, name, values, level=0, message='ok'):
    st = T['diagnostic_msgs/msg/DiagnosticStatus'](level=level, name=name, message=message,
                                                   hardware_id='belt_torsion',
                                                   values=_kv(values))
    return T[DIAG](header=_header(t), status=[st])


def _param_event(t, value):
    pv = T['rcl_interfaces/msg/ParameterValue'](
        type=4, bool_value=False, integer_value=0, double_value=0.0, string_value=value,
        byte_array_value=np.zeros(0, dtype=np.uint8), bool_array_value=np.zeros(0, bool),
        integer_array_value=np.zeros(0, dtype=np.int64),
        double_array_value=np.zeros(0, dtype=np.float64), string_array_value=[])
    p = T['rcl_interfaces/msg/Parameter'](name='active_controller', value=pv)
    return T[PEV](stamp=_time(t), node='/belt_plant', new_parameters=[],
                  changed_parameters=[p], deleted_parameters=[])


def timeline():
    """Headless pieces of the synthetic run: [(t_start, SimResult or None, controller)]."""
    sc = paper_scenario(duration=SEG)
    mpc = simulate(sc, make_controller('mpc', 'paper', sc.plant))
    smc = simulate(sc, make_controller('smc', 'paper', sc.plant))
    return mpc, smc


def write_demo_bag(path, truncate=False, runs=None):
    """The synthetic bag described in the module docstring; returns the headless runs."""
    mpc, smc = runs or timeline()
    dt = 1e-3
    states, cmds = [], {'mpc': [], 'smc': []}
    # rest at 0 until RESET1, the MPC run, hold until RESET2, the SMC run
    k_rest = int(round(RESET1 / dt))
    for k in range(k_rest):
        states.append((k * dt, 0.0, 0.0, 0.0))
    for k in range(mpc.t.size):
        eff = mpc.u[k - 1] if k > 0 else 0.0
        states.append((RESET1 + mpc.t[k], mpc.x[k, 0], mpc.x[k, 1], eff))
    a_end = mpc.x[-1, 0]
    t_hold = RESET1 + mpc.t[-1]
    for k in range(1, int(round((RESET2 - t_hold) / dt))):
        states.append((t_hold + k * dt, a_end, 0.0, mpc.u[-1]))
    for k in range(smc.t.size):
        eff = smc.u[k - 1] if k > 0 else 0.0
        states.append((RESET2 + smc.t[k], smc.x[k, 0], smc.x[k, 1], eff))
    for run, t0, active in ((mpc, RESET1, 'mpc'), (smc, RESET2, 'smc')):
        other = 'smc' if active == 'mpc' else 'mpc'
        for j in range(run.t_ctrl.size):
            t = t0 + run.t_ctrl[j]
            if active == 'smc' and GAP[0] <= t < GAP[1]:
                continue
            cmds[active].append((t, run.u_cmd[j], run.status[j], run.solve_time[j]))
            cmds[other].append((t, 0.9 * run.u_cmd[j], 'ok' if other == 'smc' else 'solved',
                                2e-4))
    for t0, t1, u in ((0.0, RESET1, 0.0), (t_hold, RESET2, mpc.u[-1])):  # both run hot
        for t in np.arange(t0, t1 - 1e-9, 0.01):
            if t > t0 or t0 == 0.0:
                for c in ('mpc', 'smc'):
                    cmds[c].append((round(t, 6), u, 'ok' if c == 'smc' else 'solved', 2e-4))
    with bagio.BagWriter(path, chunk_size=(32 << 10) if truncate else (1 << 20)) as w:
        w.add_topic('/belt/joint_state', JS, [bagio.qos_profile('keep_last', 10)])
        for c in ('mpc', 'smc'):
            w.add_topic(f'/belt/{c}/torque_cmd', WS, [bagio.qos_profile('keep_last', 10)])
            w.add_topic(f'/belt/{c}/status', STR, [bagio.qos_profile('keep_last', 10)])
        w.add_topic('/diagnostics', DIAG, [bagio.qos_profile('keep_last', 10)])
        w.add_topic('/parameter_events', PEV, [bagio.qos_profile('keep_last', 10)])
        msgs = []
        for t, a, v, e in states:
            m = T[JS](header=_header(T_BASE + t), name=['belt_torsion'],
                      position=np.array([a]), velocity=np.array([v]), effort=np.array([e]))
            msgs.append((T_BASE + t + 3e-4, '/belt/joint_state', _cdr(m, JS)))
        v3 = T['geometry_msgs/msg/Vector3']
        for c, rows in cmds.items():
            for t, u, status, solve in rows:
                m = T[WS](header=_header(T_BASE + t), wrench=T['geometry_msgs/msg/Wrench'](
                    force=v3(x=0.0, y=0.0, z=0.0), torque=v3(x=0.0, y=0.0, z=float(u))))
                msgs.append((T_BASE + t + 1.5e-3, f'/belt/{c}/torque_cmd', _cdr(m, WS)))
                doc = {'stamp_ns': int(round((T_BASE + t) * 1e9)), 'status': str(status),
                       'source': 'qp' if c == 'mpc' else 'law', 'u': float(u),
                       'solve_time_s': float(solve), 'iterations': 10, 'slack': 0.0,
                       'state_age_s': 1e-3, 'message': ''}
                msgs.append((T_BASE + t + 1.6e-3, f'/belt/{c}/status',
                             _cdr(T[STR](data=json.dumps(doc)), STR)))
        for i, t in enumerate((0.05, 1.05, 2.05, 3.05, 3.55, 4.45)):
            tripped = t == 3.55
            active = 'mpc' if t < SWAP else 'smc'
            vals = {'active_controller': active, 'watchdog_tripped': tripped,
                    'watchdog_trips_total': 1 if t >= 3.55 else 0, 'command_timeout_s': 0.05,
                    'swaps_total': 0 if t < SWAP else 1, 'resets_total': 0,
                    'deadline_misses_total': i, 'model': PLANT_MODEL}
            msgs.append((T_BASE + t, '/diagnostics',
                         _cdr(_diag(T_BASE + t, 'belt_plant: loop', vals,
                                    level=2 if tripped else 0), DIAG)))
            for c, node in (('mpc', 'belt_mpc'), ('smc', 'belt_smc')):
                vals = {'preset': 'paper', 'deadline_misses_total': 2 * i if c == 'mpc' else 0}
                msgs.append((T_BASE + t + 1e-4, '/diagnostics',
                             _cdr(_diag(T_BASE + t, f'{node}: control loop', vals), DIAG)))
        msgs.append((T_BASE + SWAP, '/parameter_events',
                     _cdr(_param_event(T_BASE + SWAP, 'smc'), PEV)))
        for log, topic, data in sorted(msgs, key=lambda m: m[0]):
            w.write(topic, data, int(round(log * 1e9)))
    if truncate:
        data = open(path, 'rb').read()
        with open(path, 'wb') as f:
            f.write(data[:len(data) // 2])
    return mpc, smc


@pytest.fixture(scope='module')
def runs():
    return timeline()


@pytest.fixture(scope='module')
def bag(tmp_path_factory, runs):
    path = tmp_path_factory.mktemp('bag') / 'demo.mcap'
    write_demo_bag(path, runs=runs)
    return path


@pytest.fixture(scope='module')
def reported(tmp_path_factory, bag):
    out = tmp_path_factory.mktemp('report')
    path = report.write_report([bag], str(out), fmt='html')
    return out, path


def test_events_found(bag):
    data = baglog.load_bag(bag)
    evs = baglog.find_events(data)
    rel = [(round(e.t - T_BASE, 3), e.kind) for e in evs]
    assert (RESET1, 'reset') in rel
    assert (RESET2, 'reset') in rel
    swaps = [e for e in evs if e.kind == 'swap']
    assert len(swaps) == 1 and swaps[0].source == 'bag' and swaps[0].to == 'smc'
    assert abs(swaps[0].t - T_BASE - SWAP) < 1e-6
    faults = [e for e in evs if e.kind == 'fault']
    assert any(e.source == 'bag' and 'watchdog' in e.what for e in faults)
    gap = [e for e in faults if 'command gap (smc' in e.what]
    assert len(gap) == 1 and abs(gap[0].t - T_BASE - GAP[0]) < 0.011  # last command before it
    segs = baglog.segments(data)
    assert [(s.controller, s.after_reset) for s in segs] == [
        ('mpc', False), ('mpc', True), ('smc', False), ('smc', True)]


def test_segment_metrics_equal_headless(bag, runs):
    """The reset segments' metrics equal the headless runs they were made of (exact data)."""
    data = baglog.load_bag(bag)
    baglog.find_events(data)
    segs = [s for s in baglog.segments(data) if s.after_reset]
    for seg, run in zip(segs, runs):
        t, x, u = baglog.segment_arrays(data, seg)
        n = run.t.size
        assert t.size >= n - 1
        np.testing.assert_allclose(x[:n - 1], run.x[:n - 1], atol=1e-12)
        np.testing.assert_allclose(u[:n - 2], run.u[:n - 2], atol=1e-12)  # effort shifted
        np.testing.assert_allclose(t[:n - 1], run.t[:n - 1], atol=1e-6)  # ns rounding
        m = compute_metrics(t[:n - 1], x[:n - 1], u[:n - 1])
        ref = compute_metrics(run.t[:n - 1], run.x[:n - 1], run.u[:n - 1])
        assert m.settle_alpha_rel == pytest.approx(ref.settle_alpha_rel, abs=1e-6)
        assert m.iae == pytest.approx(ref.iae, rel=1e-6)


def test_latency_and_timing(bag):
    data = baglog.load_bag(bag)
    assert data.wall_clock
    _, by_stamp, arrive = baglog.latency(data, 'mpc')
    assert np.nanmedian(by_stamp) == pytest.approx(1.5e-3, abs=1e-6)  # log = stamp + 1.5 ms
    assert np.nanmedian(arrive) == pytest.approx(1.2e-3, abs=1e-6)  # state logged at +0.3 ms
    misses = baglog.deadline_misses(data)
    assert misses['belt_plant'] == (5, 5) and misses['belt_mpc'] == (10, 10)
    per = baglog.periods(data)
    assert np.median(per['plant']) == pytest.approx(1e-3, abs=1e-6)
    assert baglog.late_ticks(per['smc']) >= 1  # the 100 ms gap


def test_report_has_every_plot_and_table(reported):
    out, path = reported
    assert path.endswith('report.html') and os.path.isfile(path)
    md = open(os.path.join(out, 'report.md')).read()
    for name in ('timeline.png', 'transient_alpha.png', 'transient_alpha_dot.png',
                 'transient_u.png', 'solve_time_hist.png', 'loop_period_hist.png',
                 'latency_hist.png'):
        assert f']({name})' in md, name
        png = os.path.join(out, name)
        with open(png, 'rb') as f:
            assert f.read(8) == plots.PNG_MAGIC
        w, h = plots.png_size(png)
        assert 400 <= w <= 2000 and 250 <= h <= 1500, (name, w, h)
        assert 10_000 < os.path.getsize(png) < 2_000_000, name
    for heading in ('### Topics', '### Events', '### Metrics per segment', '### Timing per node',
                    '### Swaps', "### Against the paper's claims", '## Assumptions'):
        assert heading in md, heading
    for row in ('settle alpha 2 % [s]', 'overshoot [rad]', 'IAE [rad*s]', 'peak \\|u\\| [N*m]',
                'TV(u) chattering [N*m]', 'deadline misses', 'latency p50 / p99'):
        assert row in md, row
    assert 'swap mpc -> smc' in md and 'command gap (smc' in md and 'watchdog' in md
    assert 'SMC angle stabilises at zero around 6.1 s' in md  # a claim row
    # One line per reset segment against its headless twin. The bag's segments are those
    # headless runs (write_demo_bag; test_headless_twin_matches_bag: equal to 1e-9 sample by
    # sample), but the report interpolates the twin onto the bag's stamps, which moves the
    # figure to ~1e-6 rad (1.4e-6 and 1.2e-6 here): bounded at 1e-5 rad and 1e-4 rad/s, five
    # orders below the 1 rad transient, and a real mismatch (another preset or initial state)
    # is of order 0.1 rad.
    twins = re.findall(r'ROS run vs headless twin, segment (.+?) \(paper, Ts 10 ms, same '
                       r'initial state\): max \|delta alpha\| = (\S+) rad, max \|delta '
                       r'alpha_dot\| = (\S+) rad/s', md)
    assert len(twins) == 2, [ln for ln in md.splitlines() if 'twin' in ln]
    assert all(float(da) < 1e-5 and float(dv) < 1e-4 for _, da, dv in twins), twins
    html_text = open(path).read()
    assert html_text.count('data:image/png;base64,') == 7 and '<table' in html_text
    summary = report.summary_of(str(out))
    assert 'swap mpc -> smc' in summary and 'paper claims' in summary
    doc = json.load(open(os.path.join(out, 'summary.json')))
    assert len(doc['bags'][0]['claims']) > 10


def test_headless_twin_matches_bag(bag):
    """The headless twin of each reset segment reproduces the segment (same presets, x0)."""
    an = report.analyse_bag(bag)
    assert len(an.headless) == 2
    for name, (res, m, preset, ts) in an.headless.items():
        assert preset == 'paper' and ts == pytest.approx(0.01)
        t, x, _ = an.arrays[name]
        n = min(res.t.size, t.size) - 1
        assert float(np.max(np.abs(res.x[:n] - x[:n]))) < 1e-9
    rows = {r.claim.key: r for r in an.claims}
    # the bag's SMC segment lasts 2 s (< the paper's 6.1 s): settling never within it
    assert rows['smc_angle_settle'].verdict == 'no'
    assert rows['mpc_torque_start'].ours == pytest.approx(5.0)
    assert rows['mu_best'].verdict == 'n/a' and rows['mu_best'].verdict_alt in ('yes', 'no')


def test_demo_events_without_parameter_events(tmp_path, runs):
    """Caller's events (belt_demo's wall-clock list) name swaps when the bag has none."""
    path = tmp_path / 'b.mcap'
    write_demo_bag(path, runs=runs)
    data = baglog.load_bag(path)
    data.param_swaps = []
    events = [(T_BASE + RESET1, 'reset'), (T_BASE + SWAP + 0.001, 'swap->smc'),
              (T_BASE + RESET2 + 0.002, 'reset')]
    evs = baglog.find_events(data, events)
    kinds = [(e.kind, e.source) for e in evs if e.kind != 'fault']
    assert kinds == [('reset', 'events'), ('swap', 'events'), ('reset', 'events')]


@pytest.mark.parametrize('case, match', [
    ('missing', 'no such file'),
    ('empty', 'empty file'),
    ('text', 'not an MCAP file'),
    ('foreign', 'not a beltdrive bag: no /belt/joint_state'),
    ('truncated', 'incomplete bag'),
    ('short', 'only 3 /belt/joint_state messages'),
])
def test_bad_bags_clear_errors(tmp_path, case, match, runs, capsys):
    path = tmp_path / f'{case}.mcap'
    if case == 'empty':
        path.write_bytes(b'')
    elif case == 'text':
        path.write_text('hello')
    elif case == 'foreign':
        with bagio.BagWriter(path) as w:
            w.add_topic('/chatter', STR)
            w.write('/chatter', _cdr(T[STR](data='hi'), STR), 1)
    elif case == 'truncated':
        write_demo_bag(path, truncate=True, runs=runs)
    elif case == 'short':
        with bagio.BagWriter(path) as w:
            w.add_topic('/belt/joint_state', JS)
            for k in range(3):
                m = T[JS](header=_header(T_BASE + k), name=['j'], position=np.array([0.0]),
                          velocity=np.array([0.0]), effort=np.array([0.0]))
                w.write('/belt/joint_state', _cdr(m, JS), k + 1)
    with pytest.raises(baglog.BagLogError, match=match) as err:
        baglog.load_bag(path)
    assert str(path) in str(err.value)
    rc = report.main([str(path), '--out', str(tmp_path / 'out'), '--no-headless'])
    captured = capsys.readouterr()
    assert rc == 2
    assert 'Traceback' not in captured.err and str(path) in captured.err
    assert match.split(':')[0] in captured.err


def test_truncated_allowed_reports_readable_part(tmp_path, runs):
    path = tmp_path / 't.mcap'
    write_demo_bag(path, truncate=True, runs=runs)
    out = tmp_path / 'out'
    rc = report.main([str(path), '--out', str(out), '--allow-truncated', '--no-headless'])
    assert rc == 0
    md = (out / 'report.md').read_text()
    assert '**problem**' in md and 'truncated' in md


def test_cli_needs_input(capsys):
    assert report.main([]) == 2
    assert 'give at least one BAG' in capsys.readouterr().err


def test_png_size_rejects_non_png(tmp_path):
    p = tmp_path / 'x.png'
    p.write_bytes(b'GIF89a' + bytes(40))
    with pytest.raises(ValueError, match='not a PNG'):
        plots.png_size(p)


def test_settling_of_decaying_sinusoid():
    """Known answer: e = exp(-t) cos(2 pi t): 2 % band crossed last near ln(50) s."""
    t = np.linspace(0.0, 10.0, 100001)
    a = np.exp(-t) * np.cos(2 * math.pi * t)
    v = np.gradient(a, t)
    m = compute_metrics(t, np.column_stack((a, v)), np.zeros_like(t))
    # |e| <= 0.02 for good after the last peak above 0.02: the envelope bound ln(50) = 3.91
    assert 3.0 < m.settle_alpha_rel <= math.log(50.0) + 1e-3
    # first undershoot at t ~ 0.5: -exp(-0.5) (slightly earlier with the decay)
    assert m.overshoot == pytest.approx(math.exp(-0.5), rel=0.02)
