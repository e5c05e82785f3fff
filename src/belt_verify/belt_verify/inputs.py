"""Fault cases, inputs: bad states, malformed bytes, a future command, the fuzz.

Every callback of every node is guarded (belt_ros.guard): hostile input must be rejected and
counted, never end a process nor reach the actuator.
"""

import math
import os
import random
import signal
import struct
import time

from belt_verify.probe import PLANT_LOOP
from belt_core import kinds
from belt_core import topics
from belt_verify.common import ARRANGEMENTS
from belt_verify.common import cdr_of
from belt_verify.common import composed_yaml
from belt_verify.common import controlled_after
from belt_verify.common import first_of
from belt_verify.common import lifecycle_state
from belt_verify.common import log_lines
from belt_verify.common import loop_name
from belt_verify.common import next_diag
from belt_verify.common import PLANT_DT_NS
from belt_verify.common import plant_kept_publishing
from belt_verify.common import Result
from belt_verify.common import SAFE_TORQUE
from belt_verify.common import start_arrangement
from belt_verify.common import start_controller
from belt_verify.common import start_loop
from belt_verify.common import state_rate
from belt_verify.common import U_MAX
from belt_verify.common import watchdog_violations


# ---------------------------------------------------------------------------------------------
# Cases: bad state


STATE_PHASES = (
    # name, description, (alpha, alpha_dot, effort) or a keyword
    ('nan_position', 'NaN alpha', (math.nan, 0.0, 0.0)),
    ('inf_velocity', '+Inf alpha_dot', (0.1, math.inf, 0.0)),
    ('out_of_range', 'alpha = 1e7 rad (beyond the 1e6 plausibility limit)', (1e7, 0.0, 0.0)),
    ('nan_effort', 'NaN effort (applied torque)', (0.1, 0.0, math.nan)),
    ('stopped', 'state stream stopped', 'stop'),
    # Rejected on arrival (counted as rejected_<key> on /diagnostics); the old state stays and
    # goes stale, so the answer is the safe torque with stale_state.
    ('empty', 'empty name/position/velocity/effort arrays', 'empty'),
    ('mismatch', 'array lengths not matching the names (1 name, 2 positions, no effort)',
     'mismatch'),
    ('other_joint', "a well-formed state of another joint (no 'belt_torsion')", 'other_joint'),
    ('future', 'stamped 1 s ahead of the clock', 'future'),
)
REJECTED_PHASES = {'empty': 'malformed_state', 'mismatch': 'malformed_state',
                   'other_joint': 'malformed_state', 'future': 'future_stamp'}


def _diag_int(probe, name, key, before=None, after=None):
    """``key`` of status ``name`` in the newest diag before ``before`` / oldest after ``after``."""
    rows = [d for d in probe.diag_log if d[1] == name and key in d[4]]
    if before is not None:
        rows = [d for d in rows if d[0] <= before][-1:]
    if after is not None:
        rows = [d for d in rows if d[0] >= after][:1]
    return int(rows[0][4][key]) if rows else 0


def case_bad_state(env, phase_s=0.6, good_s=0.4, rate_hz=200.0):
    """A test publisher replaces the plant: good states, then each bad kind, then good."""
    p = env.probe
    for c in topics.CONTROLLERS:
        env.procs.start([kinds.get(c).executable, '--ros-args'])
    good = (0.1, 0.0, 0.0)
    marks = []  # (phase, kind, wall0, wall1, stamps)
    period = 1.0 / rate_hz

    def run(seconds, values, phase=None):
        stamps = []
        wall0 = time.time()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if values != 'stop':
                stamp = p.now_ns()
                if values == 'future':
                    stamp += 1_000_000_000
                    p.publish_state(stamp, *good)
                elif isinstance(values, str):
                    p.publish_state(stamp, *good, shape=values)
                else:
                    p.publish_state(stamp, *values)
                stamps.append(stamp)
            p.spin_for(period)
        marks.append((phase, values, wall0, time.time(), set(stamps)))

    # Warm up until both controllers answer good states.
    deadline = time.monotonic() + 30.0
    while not all(any(s[1] in ('ok', 'solved') for s in p.status[c][-5:])
                  for c in topics.CONTROLLERS):
        if time.monotonic() > deadline:
            raise TimeoutError('controllers never answered the test states')
        run(0.2, good)
    for name, _, values in STATE_PHASES:
        run(good_s, good)
        run(phase_s, values, phase=name)
    run(good_s + 0.4, good, phase='final_good')
    p.spin_for(1.2)  # one more /diagnostics
    results = []
    all_cmds = {c: p.commands[c] for c in topics.CONTROLLERS}
    for i, (phase, values, wall0, wall1, stamps) in enumerate(marks):
        if phase is None or phase == 'final_good':
            continue
        desc = next(d for n, d, _ in STATE_PHASES if n == phase)
        goes_stale = values == 'stop' or phase in REJECTED_PHASES
        want = 'stale_state' if goes_stale else 'invalid_state'
        key = REJECTED_PHASES.get(phase)
        r = Result(f'state: {desc} (test publisher instead of the plant)',
                   (f'rejected on arrival, counted as rejected_{key} on /diagnostics; the old '
                    'state goes stale: ' if key else '')
                   + f'both controllers publish SAFE_TORQUE with status {want}, never a '
                   'non-finite command; normal again when good states return')
        after = marks[i + 1]
        detects, recovers, notes = [], [], []
        for c in topics.CONTROLLERS:
            st = p.status[c]
            bad = [s for s in st if wall0 <= s[4] <= wall1 + 0.05 and s[1] == want]
            first = bad[0] if bad else None
            if first is not None:
                detects.append(first[4] - wall0)
            # commands for the bad stamps (or after the stream stopped): all safe and finite
            if goes_stale:
                last = max(marks[i - 1][4]) if marks[i - 1][4] else 0
                unsafe = [x for x in all_cmds[c] if x[0] == last and
                          wall0 + 0.15 < x[2] <= wall1 and x[1] != SAFE_TORQUE]
            else:
                unsafe = [x for x in all_cmds[c] if x[0] in stamps and x[1] != SAFE_TORQUE]
            nonfinite = [x for x in all_cmds[c] if not math.isfinite(x[1])]
            n_bad_cmds = sum(1 for x in all_cmds[c] if x[0] in stamps) if not goes_stale \
                else len(bad)
            if key:
                name = f'{kinds.node_of(c)}: control loop'
                grew = (_diag_int(p, name, f'rejected_{key}_total', after=wall1)
                        - _diag_int(p, name, f'rejected_{key}_total', before=wall0))
                r.check(f'{c}: rejected_{key}_total grew on /diagnostics', grew > 0)
                r.check(f'{c}: no command computed from a rejected state',
                        not any(x[0] in stamps for x in all_cmds[c]))
                notes.append(f'{c}: rejected_{key} +{grew}')
            r.check(f'{c}: status {want} seen', first is not None)
            r.check(f'{c}: only SAFE_TORQUE for the bad input', not unsafe)
            r.check(f'{c}: no non-finite command', not nonfinite)
            ok_back = first_of(st, lambda s: s[4] >= after[2] and s[1] in ('ok', 'solved')
                               and s[0] in after[4])
            r.check(f'{c}: normal status again with good states', ok_back is not None)
            if ok_back is not None:
                recovers.append(ok_back[4] - after[2])
            notes.append(f'{c}: {len(bad)} x {want}' + (f', {n_bad_cmds} safe commands'
                                                        if not goes_stale else ''))
        diag_err = [d for d in p.diag_log if wall0 <= d[0] <= wall1 + 1.2
                    and d[1].endswith('control loop') and d[2] == 2]
        r.details['diag_errors'] = len(diag_err)
        r.detect_s = max(detects) if len(detects) == 2 else math.nan
        r.recover_s = max(recovers) if len(recovers) == 2 else math.nan
        r.happened = '; '.join(notes) + ('; ERROR on /diagnostics' if diag_err else '')
        r.lost = 'n/a (input fault)'
        results.append(r)
    return results


# ---------------------------------------------------------------------------------------------
# Cases: hostile input


def _readers(p, nodes, topic):
    """Those of ``nodes`` that subscribe to ``topic``, from the graph."""
    return {i.node_name for i in p.node.get_subscriptions_info_by_topic('/' + topic)} & set(nodes)


# Who reads what in the arrangements of separate nodes and belt_composed (docs/nodes.md, Graph).
# belt_control reads no topic: the joint and the controllers meet inside its loop, not on DDS.
READS = {topics.PLANT_NODE: tuple(topics.torque_cmd(c) for c in topics.CONTROLLERS),
         **{kinds.node_of(c): (topics.JOINT_STATE,) for c in topics.CONTROLLERS}}


MALFORMED_EXTRA_S = 15.0  # s, >= 10x the 1-2 s a loaded node takes to count a malformed one


def _count(value):
    try:
        return int(value)
    except (TypeError, ValueError):
        return 0


def case_malformed_bytes(env, seconds=1.5, arrangement='nodes'):
    """Bytes that do not deserialize on the state and command topics (issue item 1)."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    p = env.probe
    r = Result(f'malformed serialized bytes on belt/joint_state and both command topics '
               f'({ARRANGEMENTS[arrangement]})',
               'every node alive; each node that reads one of the topics counts the bytes '
               '(controllers: rejected_malformed, the plant: any rejection); the loop keeps '
               'running; no non-finite torque applied')
    children = start_arrangement(env, arrangement)
    p.wait_commands(topics.CONTROLLERS)
    # The controllers count undecodable states as 'malformed'; the plant rejects a hostile
    # command as malformed or, when its bytes happen to decode, by what they say (bad_stamp,
    # non_finite_command, ...): for it every rejection counts.
    key = {n: 'rejected_total' if n == 'belt_plant' else 'rejected_malformed_total'
           for n in children}
    before = {n: int(next_diag(p, n)[2].get(key[n], 0)) for n in children}
    rng = random.Random(11)
    bad = [b'\x00', b'\x00\x01\x00\x00', b'\x00\x01\x00\x00' + b'\xff' * 40,
           cdr_of(JointState(name=['belt_torsion'], position=[0.1]))[:-3]]
    attacked = [topics.JOINT_STATE] + [topics.torque_cmd(c) for c in topics.CONTROLLERS]
    p.raw_publisher(topics.JOINT_STATE, JointState)
    for c in topics.CONTROLLERS:
        p.raw_publisher(topics.torque_cmd(c), WrenchStamped)
    if arrangement != 'control':  # discovery lists a node's endpoints seconds apart, loaded
        try:
            p.spin_until(lambda: all(_graph_shows(p, n, READS[n]) for n in children), 30.0,
                         'the readers in the graph')
        except TimeoutError:
            pass  # judged below
    reads = {n: sorted(tp for tp in attacked if n in _readers(p, children, tp))
             for n in children}
    t0 = time.time()
    sent = 0
    end = time.monotonic() + seconds
    # A reader of depth 1 (the state and command QoS) keeps only the newest sample: a malformed
    # one that the next plant state (1 ms later) replaced before a loaded executor took it is
    # never seen at all, and under load few are (the composed row once counted none while its
    # plant ran at 464 Hz). So the bytes go on, at most MALFORMED_EXTRA_S longer, until every
    # reading node's /diagnostics (1 s period: typically 1-2 s more) counted some; a node that
    # never counts still fails below.
    hard_end = end + MALFORMED_EXTRA_S

    def all_counted():
        return all(_count(p.diag_value(loop_name(n), key[n])) > before[n]
                   for n in children if reads[n])
    while time.monotonic() < end or (time.monotonic() < hard_end and not all_counted()):
        data = rng.choice(bad)
        p.publish_raw(topics.JOINT_STATE, JointState, data)
        for c in topics.CONTROLLERS:
            p.publish_raw(topics.torque_cmd(c), WrenchStamped, rng.choice(bad))
        sent += 3
        p.spin_for(0.005)
    p.drop_raw_publishers()
    t1 = time.time()
    after = {n: int(next_diag(p, n)[2].get(key[n], 0)) for n in children}
    grown = {n: after[n] - before[n] for n in children}
    for n, ch in children.items():
        r.check(f'{n} alive', ch.alive())
        if arrangement != 'control':  # the graph must show the readers it is known to have
            r.check(f'{n} reads {", ".join(READS[n])}', reads[n] == sorted(READS[n]))
        if reads[n]:
            r.check(f'{n}: {key[n]} grew', grown[n] > 0)
    r.check('the loop kept running (plant publishing, SMC commands applied)',
            plant_kept_publishing(p, t0, t1) and controlled_after(p, 'smc', t1) is not None)
    r.check('no non-finite torque applied',
            all(math.isfinite(s[3]) for s in p.states if s[4] >= t0))
    r.happened = (f'{sent} malformed messages in {seconds:g} s; rejected (plant: any '
                  'reason, controllers: malformed): '
                  + ', '.join(f'{n} +{g}' if reads[n] else f'{n} reads none of the topics'
                              for n, g in grown.items())
                  + f'; plant {state_rate(p, t0, t1):.0f} Hz throughout, nodes alive')
    r.lost = 'n/a (input fault)'
    return [r]


def case_future_command(env, offset_s=1.0, hold_s=1.6):
    """One rogue command stamped +1 s while the active controller is hung (issue item 3)."""
    from geometry_msgs.msg import WrenchStamped
    p = env.probe
    r = Result(f'command stamped {offset_s:g} s in the future while the active controller is '
               'hung',
               'dropped on arrival and counted (rejected_future_command); never applied, also '
               'not when its stamp comes due; control resumes after SIGCONT')
    _, smc = start_loop(env.procs)
    p.wait_commands(['smc'])
    p.spin_until(lambda: len(p.states) > 10, 10.0, 'plant states')
    n0 = int(next_diag(p, 'belt_plant')[2].get('rejected_future_command_total', 0))
    smc.signal(signal.SIGSTOP)
    p.spin_for(0.2)
    m = WrenchStamped()
    stamp = p.states[-1][0] + int(offset_s * 1e9)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
    m.wrench.torque.z = 3.21
    t0 = time.time()
    p.publish_raw('belt/smc/torque_cmd', WrenchStamped, cdr_of(m))
    p.spin_for(hold_s)
    applied = [s for s in p.states if s[4] >= t0 and s[3] == 3.21]
    n1 = int(next_diag(p, 'belt_plant')[2].get('rejected_future_command_total', 0))
    smc.signal(signal.SIGCONT)
    t1 = time.time()
    try:
        p.spin_until(lambda: controlled_after(p, 'smc', t1), 10.0, 'control after SIGCONT')
    except TimeoutError:
        pass
    resumed = controlled_after(p, 'smc', t1)
    r.check('never applied', not applied)
    r.check('counted as rejected_future_command', n1 - n0 == 1)
    r.check('logged', bool(log_lines(env.procs.procs[0], 'future_command')))
    r.check('control resumed: a command the SMC sent after SIGCONT applied within 10 s',
            resumed is not None and resumed[3] != 3.21)
    r.happened = (f'applied in {len(applied)} ticks over {hold_s:g} s (its stamp came due after '
                  f'{offset_s:g} s); rejected_future_command +{n1 - n0}')
    r.lost = 'n/a (input fault)'
    return [r]


def _inject_future_states(p, ahead_s, seconds, rate_hz, alpha):
    """Publish states stamped ``ahead_s`` beyond the plant's newest among the plant's own (raw
    bytes: the probe does not record them as the plant's); the set of stamps sent."""
    from sensor_msgs.msg import JointState
    p.raw_publisher(topics.JOINT_STATE, JointState)
    sent = set()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = JointState(name=[topics.JOINT_NAME], position=[alpha], velocity=[0.0],
                       effort=[0.0])
        stamp = (p.states[-1][0] if p.states else p.now_ns()) + int(ahead_s * 1e9) + len(sent)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 10**9)
        p.publish_raw(topics.JOINT_STATE, JointState, cdr_of(m))
        sent.add(stamp)
        p.spin_for(1.0 / rate_hz)
    p.drop_raw_publishers()
    return sent


def case_future_state(env, ahead_s=5.0, seconds=1.5, rate_hz=50.0, alpha=2.0):
    """States stamped seconds ahead on the state topic, among the plant's, in closed loop.

    Once with the SMC active, once with the MPC active (both controllers read every state):
    each controller rejects them on arrival and counts them (rejected_future_stamp); no
    command comes from one (a command carries its state's stamp: it would be stamped
    ``ahead_s`` in the future, and the injected states say alpha = ``alpha`` rad, far from
    the joint's); the plant never sees a future-stamped command and applies only fresh ones.
    """
    p = env.probe
    start_arrangement(env, 'nodes')
    p.wait_commands(topics.CONTROLLERS)
    p.wait_plant_heard(topics.CONTROLLERS)
    key = 'rejected_future_stamp_total'
    rows = []
    current = 'smc'  # the controller start_arrangement makes active
    for active in topics.CONTROLLERS:
        if active != current:
            p.swap(active)
            current = active
        p.reset_plant()
        p.spin_for(0.5)
        node = f'belt_{active}'
        r = Result(f'states stamped {ahead_s:g} s in the future on belt/joint_state among the '
                   f"plant's, {active.upper()} active: {node}",
                   'rejected on arrival and counted (rejected_future_stamp); no command '
                   'computed from one (none stamped in the future), the plant rejects no '
                   'future command and applies only fresh commands; control goes on')
        before = {c: _diag_int(p, f'{kinds.node_of(c)}: control loop', key, before=time.time())
                  for c in topics.CONTROLLERS}
        plant0 = int(next_diag(p, 'belt_plant')[2].get('rejected_future_command_total', 0))
        t0 = time.time()
        sent = _inject_future_states(p, ahead_s, seconds, rate_hz, alpha)
        t1 = time.time()
        p.spin_for(0.3)
        grew = {}
        for c in topics.CONTROLLERS:  # the next /diagnostics of each (1 s period)
            name = f'{kinds.node_of(c)}: control loop'
            try:
                p.spin_until(lambda: any(d[1] == name and d[0] > t1 + 0.3
                                         for d in p.diag_log), 5.0, name)
            except TimeoutError:
                pass
            grew[c] = _diag_int(p, name, key, after=t1 + 0.3) - before[c]
        plant1 = int(next_diag(p, 'belt_plant')[2].get('rejected_future_command_total', 0))
        for c in topics.CONTROLLERS:
            cmds = [x for x in p.commands[c] if t0 <= x[2] <= t1 + 0.3]
            # A command computed from a real state carries a stamp the plant's clock had
            # reached when it was sent (same machine, same clock); one from an injected state
            # would be ahead_s beyond it.
            ahead = [x for x in cmds if x[0] in sent or x[0] * 1e-9 > x[2] + 0.5 * ahead_s]
            r.check(f'{c}: {key} grew (rejected on arrival, counted)', grew[c] > 0)
            r.check(f'{c}: no command computed from a future state', not ahead)
            r.check(f'{c}: kept commanding from the real states', len(cmds) > 0)
        r.check('the plant rejected no future-stamped command', plant1 == plant0)
        r.check(f'watchdog rule held (no torque from a stale {active} command)',
                not watchdog_violations(p, active, t0, t1))
        r.check('no non-finite or beyond-u_max torque applied',
                all(math.isfinite(s[3]) and abs(s[3]) <= U_MAX
                    for s in p.states if t0 <= s[4] <= t1))
        r.check('plant kept publishing', plant_kept_publishing(p, t0, t1))
        try:
            p.spin_until(lambda: controlled_after(p, active, t1), 10.0, 'control after')
        except TimeoutError:
            pass
        r.check(f'{active} in control after the injection',
                controlled_after(p, active, t1) is not None)
        r.happened = (f'{len(sent)} future states sent in {seconds:g} s; '
                      + ', '.join(f'{c}: rejected_future_stamp +{grew[c]}'
                                  for c in topics.CONTROLLERS)
                      + f'; plant rejected_future_command +{plant1 - plant0}')
        r.lost = 'n/a (input fault)'
        rows.append(r)
    return rows


# -- fuzzing ---------------------------------------------------------------------------------

# No empty payload: Fast DDS does not deliver a 0-byte sample and the sending writer's reliable
# stream then stalls (measured: 1 of 50 later samples arrived); it harms only the sender.
MUTATIONS = ('flip', 'truncate', 'huge_length', 'extend', 'header', 'random')
DESTRUCTIVE_TRANSITIONS = (2, 4, 5, 6, 7)  # cleanup, deactivate, *_shutdown: legitimate stops
JUNK_STRINGS = ('', 'x' * 5000, '\x00', '../../../etc/passwd', 'nan', '-1', '🙂', ' ')


def mutate(data, rng):
    """One hostile variant of the serialized message ``data``: (kind, bytes)."""
    kind = rng.choice(MUTATIONS)
    b = bytearray(data)
    if kind == 'flip' and b:
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif kind == 'truncate' and len(b) > 1:
        b = b[:rng.randrange(1, len(b))]
    elif kind == 'huge_length' and len(b) >= 8:
        k = 4 + 4 * rng.randrange((len(b) - 4) // 4)  # a 4-aligned field after the header
        b[k:k + 4] = struct.pack('<I', rng.choice((0xFFFFFFFF, 0x7FFFFFFF, 0x10000000,
                                                   len(b) * 1000)))
    elif kind == 'extend':
        b += rng.randbytes(rng.randint(1, 256))
    elif kind == 'header' and len(b) >= 4:
        b[:4] = rng.randbytes(4)
    elif kind == 'random':
        b = bytearray(rng.randbytes(rng.randint(1, 512)))
    return kind, bytes(b)


def _template(cls, p):
    """A valid message of ``cls`` like the graph's own (newest state stamp)."""
    m = cls()
    stamp = p.states[-1][0] if p.states else p.now_ns()
    if hasattr(m, 'header'):
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp), 10**9)
    if cls.__name__ == 'JointState':
        m.name, m.position, m.velocity, m.effort = [topics.JOINT_NAME], [0.1], [0.0], [0.0]
    elif cls.__name__ == 'WrenchStamped':
        m.wrench.torque.z = 0.5
    return m


def _random_value(ftype, rng, names, depth):
    import importlib
    if ftype.startswith('sequence<'):
        inner = ftype[len('sequence<'):-1].split(',')[0].strip()
        return [_random_value(inner, rng, names, depth) for _ in range(rng.randint(0, 3))]
    if ftype.endswith(']') and '[' in ftype:
        inner, n = ftype[:-1].split('[')
        return [_random_value(inner, rng, names, depth) for _ in range(int(n))]
    if ftype == 'boolean':
        return rng.random() < 0.5
    if ftype in ('float', 'double'):
        return rng.choice((math.nan, math.inf, -math.inf, 0.0, -1.0, 1e308, 1e-300,
                           rng.uniform(-10.0, 10.0)))
    if ftype in ('octet', 'byte'):
        return bytes([rng.randrange(256)])
    if ftype in ('uint8', 'char'):
        return rng.randrange(256)
    if ftype.startswith('uint'):
        return rng.choice((0, 1, 2, 255, 2 ** 31 - 1, rng.randint(0, 1000)))
    if 'int' in ftype:
        return rng.choice((0, 1, -1, 2 ** 31 - 1, -2 ** 31, rng.randint(-1000, 1000)))
    if ftype.startswith('string') or ftype.startswith('wstring'):
        return rng.choice(names + list(JUNK_STRINGS))
    if '/' in ftype and depth < 3:
        pkg, name = ftype.split('/')
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)
        return random_message(cls, rng, names, depth + 1)
    raise TypeError(ftype)


def random_message(cls, rng, names, depth=0):
    """A ``cls`` message with random (often invalid) field values; unsettable fields kept."""
    m = cls()
    for fname, ftype in m.get_fields_and_field_types().items():
        try:
            setattr(m, fname, _random_value(ftype, rng, names, depth))
        except (AssertionError, TypeError, ValueError, OverflowError, ImportError,
                AttributeError):
            pass
    if cls.__name__ == 'ChangeState_Request':  # random, but no legitimate stop of the loop
        if m.transition.id in DESTRUCTIVE_TRANSITIONS:
            m.transition.id = 3
        if m.transition.label in ('cleanup', 'deactivate', 'shutdown'):
            m.transition.label = ''
    return m


def applied_violations(p, wall0, wall1, injected=(), timeout_s=0.05):
    """(non-finite, stale) counts of torques the plant applied in the window.

    A state's effort is the torque applied over the tick that ended at its stamp. Non-finite
    or beyond u_max is a violation. Stale: a non-safe torque at a sample more than
    command_timeout (+ one tick) after the newest command known by stamp, from either
    controller or injected (the watchdog rule of ``watchdog_violations``, over every command
    source: the probe may miss a sample of a depth-1 writer, which only makes this stricter).
    """
    import bisect
    stamps = sorted([x[0] for c in topics.CONTROLLERS for x in p.commands[c]]
                    + [i[0] for i in injected])
    limit = timeout_s * 1e9 + 2 * PLANT_DT_NS
    nonfinite = stale = 0
    for s in p.states:
        if not wall0 <= s[4] <= wall1:
            continue
        if not math.isfinite(s[3]) or abs(s[3]) > U_MAX:
            nonfinite += 1
            continue
        if s[3] == SAFE_TORQUE:
            continue
        k = bisect.bisect_right(stamps, s[0])
        if k == 0 or s[0] - stamps[k - 1] > limit:
            stale += 1
    return nonfinite, stale


def bag_command_stamps(path, wall0, wall1):
    """Stamps of every decodable command a recorder received in the wall window (ns)."""
    from belt_mcap import bagio
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    out = []
    with bagio.BagReader(path) as reader:
        for m in reader.messages(topics=['/' + topics.torque_cmd(c) for c in topics.CONTROLLERS]):
            if not wall0 - 1.0 <= m.log_time * 1e-9 <= wall1 + 1.0:
                continue
            try:
                w = deserialize_message(m.data, WrenchStamped)
            except Exception:  # noqa: B902 - fuzz garbage, recorded as received
                continue
            out.append((w.header.stamp.sec * 10**9 + w.header.stamp.nanosec, w.wrench.torque.z,
                        m.topic.split('/')[-2]))
    return out


def _params_of(p, node):
    from rcl_interfaces.srv import ListParameters
    try:
        names = list(p.call(ListParameters, f'/{node}/list_parameters',
                            ListParameters.Request()).result.names)
    except TimeoutError as exc:  # say what the probe's graph held (discovery, or the node?)
        try:
            nodes = sorted(p.node.get_node_names())
            services = sorted(s for s, _ in p.node.get_service_names_and_types_by_node(node, '/'))
        except Exception as why:  # noqa: B902 - rclpy's NodeNameNonExistentError
            services = f'none ({type(why).__name__})'
        raise TimeoutError(f'{exc}; the probe sees nodes {nodes}; services of {node}: '
                           f'{services}') from None
    return p.get_params(node, *names)


def _graph_shows(p, node, topics_read=()):
    """The graph lists ``node``'s parameter services and its subscriptions to ``topics_read``."""
    try:
        services = {s for s, _ in p.node.get_service_names_and_types_by_node(node, '/')}
        subs = {s for s, _ in p.node.get_subscriber_names_and_types_by_node(node, '/')}
    except Exception:  # noqa: B902 - rclpy's NodeNameNonExistentError: not discovered yet
        return False
    return (f'/{node}/get_parameters' in services
            and all('/' + tp in subs for tp in topics_read))


def fuzz_graph(p, targets, seconds, rng, rate_hz=200.0, request_share=0.5, reads=None):
    """Hostile bytes on every topic ``targets`` subscribe to, random requests to their services.

    ``reads``: node -> the topics it is known to read; the fuzz waits (at most 30 s) until the
    graph shows those and every target's services (a loaded machine discovers a node's
    endpoints seconds apart: fuzzing a half-discovered node would send it nothing).
    Returns per node: messages sent on its topics, requests sent and answered; and the
    injected commands that decode (so the torque check can tell them from stale ones).
    """
    from belt_bag.record_node import message_class
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    reads = reads or {}
    p.spin_until(lambda: all(_graph_shows(p, n, reads.get(n, ())) for n in targets), 30.0,
                 'the fuzzed nodes in the graph')
    subs, services = {}, []
    for node in targets:
        for topic, types in p.node.get_subscriber_names_and_types_by_node(node, '/'):
            try:
                subs.setdefault(topic, [message_class(types[0]), set()])[1].add(node)
            except (ImportError, AttributeError, ValueError):
                continue
        for name, types in p.node.get_service_names_and_types_by_node(node, '/'):
            try:
                services.append((node, name, message_class(types[0])))
            except (ImportError, AttributeError, ValueError):
                continue
    names = sorted({n for node in targets for n in _params_of(p, node)})
    for node, name, srv in services:
        p.request(srv, name, srv.Request())  # create the clients now: discovery takes a while
    p.spin_until(lambda: all(p.request(srv, name, srv.Request()) is not None
                             for _, name, srv in services), 10.0, 'the services')
    for topic, (cls, _) in subs.items():
        p.raw_publisher(topic, cls)
    sent = {t: 0 for t in subs}
    kinds = {k: 0 for k in MUTATIONS}
    futures = []
    injected = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for topic, (cls, _) in subs.items():
            kind, data = mutate(cdr_of(_template(cls, p)), rng)
            if cls is WrenchStamped:
                try:
                    m = deserialize_message(data, cls)
                    injected.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                     m.wrench.torque.z, topic.split('/')[-2]))
                except Exception:  # noqa: B902 - does not decode: the plant rejects it
                    pass
            p.publish_raw(topic, cls, data)
            sent[topic] += 1
            kinds[kind] += 1
        if services and rng.random() < request_share:
            node, name, srv = rng.choice(services)
            try:
                fut = p.request(srv, name, random_message(srv.Request, rng, names))
            except Exception:  # noqa: B902 - refused by rclpy's conversion in this process
                fut = None
            if fut is not None:
                futures.append((node, name, fut))
        p.spin_for(1.0 / rate_hz)
    p.spin_for(1.0)
    p.drop_raw_publishers()
    out = {}
    for node in targets:
        mine = [t for t, (_, nodes) in subs.items() if node in nodes]
        reqs = [f for f in futures if f[0] == node]
        out[node] = {'topics': mine, 'sent': sum(sent[t] for t in mine),
                     'requests': len(reqs), 'answered': sum(1 for f in reqs if f[2].done())}
    return out, kinds, injected


def _fuzz_rows(p, children, seconds, rng, arrangement, recorder, reads=READS):
    """Fuzz ``children`` (node name -> process); ``recorder``: (process, bag) watching it;
    ``reads``: node -> the topics it is known to read (none for belt_control's nodes)."""
    nodes = list(children)
    loop_nodes = [n for n in nodes if n != 'belt_record']
    reads = {n: tps for n, tps in reads.items() if n in children}
    before_params = {n: _params_of(p, n) for n in nodes}
    before = {n: next_diag(p, n)[2] for n in loop_nodes}
    t0 = time.time()
    per_node, mutations, injected = fuzz_graph(p, nodes, seconds, rng, reads=reads)
    t1 = time.time()
    # A random request may legitimately have raised command_timeout: judge by the largest the
    # plant reported over the window.
    timeout_s = max([float(d[4].get('command_timeout_s', 0.05)) for d in p.diag_log
                     if d[1] == PLANT_LOOP and t0 <= d[0] <= t1 + 1.5] + [0.05])
    # Restore what a random request legitimately changed, reset, and watch control come back.
    # One atomic set per node: values valid only together (SMC eta with phi) come back too.
    restored, unrestored = 0, []
    for n in nodes:
        now = _params_of(p, n)
        changed = {k: v for k, v in before_params[n].items()
                   if v is not None and now.get(k) != v}
        if changed:
            res = p.set_params(n, atomically=True, **changed)
            if res.successful:
                restored += len(changed)
            else:
                unrestored.append(f'{n}: {res.reason}')
    p.reset_plant()
    t_back = time.time()
    try:
        resumed = p.spin_until(lambda: controlled_after(p, 'smc', t_back), 10.0,
                               'control after the fuzz')
    except TimeoutError:
        resumed = False
    # Settled again: |alpha| below 0.05 rad within 8 s of the reset (the tuned SMC needs about
    # 1 s; judged on the stream, not on one sample that a late command may have just disturbed).
    try:
        settled = p.spin_until(lambda: p.states and p.states[-1][4] > t_back
                               and abs(p.states[-1][1]) < 0.05,
                               max(0.5, t_back + 8.0 - time.time()), 'alpha settled again')
    except TimeoutError:
        settled = False
    settle_s = time.time() - t_back
    after = {n: next_diag(p, n)[2] for n in loop_nodes}
    # No random request may move a lifecycle node out of active: those that would (deactivate,
    # cleanup, shutdown) are not sent, every other one is not available from active.
    states = {n: lifecycle_state(p, n) for n in nodes
              if f'/{n}/change_state' in {s for s, _ in
                                          p.node.get_service_names_and_types_by_node(n, '/')}}
    # Every command the recorder (a separate, lightly loaded process) got: the probe, busy
    # fuzzing, can miss samples of the controllers' depth-1 writers.
    rec_alive = recorder[0].alive()
    rec_rc = recorder[0].stop(grace=15.0)
    seen = bag_command_stamps(recorder[1], t0, t1)
    nonfinite, stale = applied_violations(p, t0, t1, list(injected) + seen, timeout_s)
    rows = []
    for n in nodes:
        info = per_node[n]
        r = Result(f'fuzz {seconds:g} s ({arrangement}): {n}',
                   'no death; malformed input rejected and counted; no non-finite or stale '
                   'torque applied; control resumes')
        alive = rec_alive and rec_rc == 0 if n == 'belt_record' else children[n].alive()
        r.check('alive (node deaths: 0)', alive)
        if n in states:
            r.check('lifecycle state still active', states[n] == 'active')
        if n in after:
            rej = int(after[n].get('rejected_total', 0)) - int(before[n].get('rejected_total', 0))
            errs = (int(after[n].get('callback_errors_total', 0))
                    - int(before[n].get('callback_errors_total', 0)))
            r.details.update(rejected=rej, errors=errs)
            if n in reads:  # bytes it reads: each one that did not decode is counted
                r.check('rejections counted on /diagnostics', rej > 0)
                rejected = f'rejected +{rej}, caught callback errors +{errs}'
            else:  # belt_control's nodes read no topic: only the requests reach them
                rejected = (f'reads no topic; rejected +{rej}'
                            + ('' if 'rejected_total' in after[n] else
                               ' (no rejected_* values on its /diagnostics)'))
        else:
            rejected = 'rejected n/a (records the bytes as received)'
        if n == 'belt_plant':
            r.check('non-finite (or beyond u_max) torques applied: 0', nonfinite == 0)
            r.check('stale torques applied: 0', stale == 0)
            r.check('control resumed (SMC commands applied again)', resumed)
            r.check('alpha settled again (< 0.05 rad within 8 s of a reset)', settled)
            extra = (f'; applied non-finite {nonfinite}, stale {stale} (command_timeout up '
                     f'to {timeout_s:g} s); {restored} parameters a random request had changed '
                     f'restored{"; NOT restored: " + "; ".join(unrestored) if unrestored else ""}'
                     f'; control resumed {"yes" if resumed else "NO"}, |alpha| < 0.05 rad '
                     + (f'{settle_s:.1f} s after a reset' if settled else 'NOT reached in 8 s'))
        elif n in {kinds.node_of(c) for c in topics.CONTROLLERS}:
            c = next(c for c in topics.CONTROLLERS if kinds.node_of(c) == n)
            bad = [x for x in p.commands[c] if not math.isfinite(x[1]) or abs(x[1]) > U_MAX]
            r.check('no non-finite or unsaturated command published', not bad)
            extra = f'; commands non-finite/unsaturated {len(bad)}'
        else:
            extra = ''
        if n == 'belt_record':
            extra = f'; exit {rec_rc} after SIGINT'
        r.happened = (f'{info["sent"]} messages on {len(info["topics"])} topic(s), '
                      f'{info["requests"]} random requests ({info["answered"]} answered); '
                      f'{rejected}; {"alive" if alive else "DEAD"}' + extra)
        r.lost = 'n/a (input fault)'
        r.details['kinds'] = mutations
        r.details['restored_params'] = restored
        rows.append(r)
    return rows


def case_fuzz(env, seconds=10.0, seed=None):
    """Random and mutated bytes on every subscribed topic, random requests to every service."""
    p = env.probe
    rng = random.Random(seed)
    out = os.path.join(env.tmp, 'fuzz_bag')
    plant, smc = start_loop(env.procs)
    mpc = start_controller(env.procs, 'mpc')
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}'])
    p.wait_commands(topics.CONTROLLERS)
    p.spin_until(lambda: log_lines(rec, 'recording /belt/joint_state'), 30.0, 'the recorder')
    children = {'belt_plant': plant, 'belt_smc': smc, 'belt_mpc': mpc, 'belt_record': rec}
    rows = _fuzz_rows(p, children, seconds, rng, 'separate processes', (rec, out))
    env.procs.stop_all()
    p.clear()
    p.diag.clear()
    comp = env.procs.start(['belt_composed', '--ros-args', '--params-file',
                            composed_yaml(env.tmp)])
    out = os.path.join(env.tmp, 'fuzz_bag_composed')
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}'])
    p.wait_commands(topics.CONTROLLERS)
    p.spin_until(lambda: log_lines(rec, 'recording /belt/joint_state'), 30.0, 'the recorder')
    children = {n: comp for n in ('belt_plant', 'belt_smc', 'belt_mpc')}
    rows += _fuzz_rows(p, children, seconds, rng, 'belt_composed, one process', (rec, out))
    env.procs.stop_all()
    p.clear()
    p.diag.clear()
    ctl = env.procs.start(['belt_control', '--ros-args', '--params-file',
                           composed_yaml(env.tmp)])
    out = os.path.join(env.tmp, 'fuzz_bag_control')
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}'])
    p.wait_commands(topics.CONTROLLERS)
    p.spin_until(lambda: log_lines(rec, 'recording /belt/joint_state'), 30.0, 'the recorder')
    children = {n: ctl for n in ('belt_plant', 'belt_smc', 'belt_mpc', 'belt_control')}
    rows += _fuzz_rows(p, children, seconds, rng, 'belt_control, one process', (rec, out),
                       reads={})
    return rows
