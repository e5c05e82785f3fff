"""Fault cases, recorder and bags: the recorder killed, out of disk, unwritable, beside a
stray type; malformed, truncated and foreign bags to belt_replay and belt_report."""

import json
import math
import os
import random
import signal
import struct
import subprocess
import time

from belt_verify.probe import Probe
from belt_core import topics
from belt_verify.common import log_lines
from belt_verify.common import exit_times
from belt_verify.common import PLANT_DT_NS
from belt_verify.common import plant_kept_publishing
from belt_verify.common import Result
from belt_verify.common import state_rate


# ---------------------------------------------------------------------------------------------
# Cases: recorder


def try_mount_tmpfs(path, size='64k', readonly=False):
    """Mount a small tmpfs at ``path`` (root only); True on success."""
    os.makedirs(path, exist_ok=True)
    opts = f'size={size}' + (',ro' if readonly else '')
    try:
        rc = subprocess.run(['mount', '-t', 'tmpfs', '-o', opts, 'tmpfs', path],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            timeout=10).returncode
    except (OSError, subprocess.TimeoutExpired):
        return False
    return rc == 0


def umount(path):
    subprocess.run(['umount', path], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   timeout=10)


def _bag_stamps(path):
    from belt_mcap import bagio
    with bagio.BagReader(path) as r:
        stamps = [m.publish_time for m in r.messages(topics=['/belt/joint_state'])]
        return stamps, list(r.problems)


def _bag_states(path):
    """States a reader finds in a bag being written (0 while it has none or no file yet)."""
    from belt_mcap import bagio
    try:
        return len(_bag_stamps(path)[0])
    except (bagio.BagError, OSError):
        return 0


def _bag_count(path):
    """Messages of every topic a reader finds in the bag (None when it cannot be read)."""
    from belt_mcap import bagio
    try:
        with bagio.BagReader(path) as r:
            return sum(1 for _ in r.messages())
    except (bagio.BagError, OSError):
        return None


def case_recorder_faults(env, run_s=3.0):
    """The recorder killed, out of disk, given an unwritable path, beside a running plant."""
    p = env.probe
    procs = env.procs
    procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=none'])
    p.spin_until(lambda: len(p.states) > 200, 30.0, 'plant states')
    rec_args = ['-p', "topics:=['/belt/joint_state']", '-p', 'chunk_duration:=0.2',
                '-p', 'discovery_period:=0.2']
    results = []

    # 1. SIGKILL
    r = Result('recorder killed (SIGKILL), chunk_duration 0.2 s',
               'bag readable up to the last complete chunk (loss <= the open chunk); the '
               'plant keeps publishing at rate')
    out = os.path.join(env.tmp, 'killed')
    rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={out}', *rec_args])
    p.spin_until(lambda: 'recording /belt/joint_state' in rec.output()[1], 30.0,
                 'the recorder subscribed')
    # Subscribed is not yet receiving: on a loaded machine discovery matched the plant's
    # writer more than 2 s after the 'recording' line (a run with the two platforms' suites
    # side by side: 0 states in the bag). The run starts when a first chunk is on disk.
    end = time.monotonic() + 30.0
    while _bag_states(out) == 0:
        if time.monotonic() > end:
            raise TimeoutError("timed out after 30.0 s waiting for the recorder's first chunk")
        p.spin_for(0.2)
    p.spin_for(run_s)
    t_kill = time.time()
    rate_before = state_rate(p, t_kill - 1.0, t_kill)
    rec.signal(signal.SIGKILL)
    rec.popen.wait(timeout=10.0)
    p.spin_for(1.0)
    t_after = time.time()
    rate_after = state_rate(p, t_kill, t_after)
    stamps, problems = _bag_stamps(out)
    sent = [s[0] for s in p.states if s[4] < t_kill]
    first = stamps[0] if stamps else 0
    expected = [s for s in sent if s >= first]
    got = set(stamps)
    missing_inside = [s for s in expected if s <= (stamps[-1] if stamps else 0) and s not in got]
    lost = len(expected) - len(stamps)
    lost_s = (t_kill - stamps[-1] * 1e-9) if stamps else math.nan
    r.check('bag readable, says it has no summary', stamps and problems
            and 'without summary' in problems[0])
    r.check('no message missing before the last chunk', not missing_inside)
    r.check('lost <= open chunk (0.2 s) + writer latency (1 s margin)', lost_s < 1.0)
    r.check('plant kept publishing after the kill', plant_kept_publishing(p, t_kill, t_after))
    r.detect_s = math.nan
    r.happened = (f'{len(stamps)} states in the bag, last one {lost_s * 1e3:.0f} ms before '
                  f'the kill; plant {rate_before:.0f} Hz before, {rate_after:.0f} Hz after')
    r.lost = f'{lost} states (the open chunk), none inside'
    results.append(r)

    # 2. disk full
    full = os.path.join(env.tmp, 'full')
    mounted = try_mount_tmpfs(full, size='64k')
    target = os.path.join(full, 'bag') if mounted else '/dev/full'
    r = Result(f'disk full while recording ({"64 KiB tmpfs" if mounted else "/dev/full"})',
               'a clear error when the write fails (not only at exit), the failure counted '
               'as loss, the bag readable up to the last written chunk; plant unaffected')
    try:
        rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={target}', *rec_args],
                          name='belt_record_full')
        t0 = time.time()
        p.spin_for(run_s + 3.0)
        # The 64 KiB fill up after a second or two of the demo's traffic (later on a loaded
        # machine, which publishes less); the recorder must then stop by itself.
        end = time.monotonic() + 15.0
        while rec.alive() and time.monotonic() < end:
            p.spin_for(0.1)
        out_, err = rec.output()
        during = [ln for ln in err.splitlines() if 'No space' in ln or 'ENOSPC' in ln]
        exited = not rec.alive()
        t_stop = time.time()
        rc = rec.stop(grace=15.0)
        out_, err = rec.output()
        text = out_ + err
        r.check('error reported while running', bool(during) or exited)
        r.check('error names ENOSPC', 'No space left' in text)
        r.check('non-zero exit', rc not in (0, None))
        r.check('no traceback', 'Traceback' not in text)
        summary = [ln for ln in out_.splitlines() if 'recorded' in ln]
        stamps, problems = _bag_stamps(target if mounted else out) if mounted else ([], [])
        n_seen = sum(1 for s in p.states if t0 <= s[4] <= t_stop)
        kept, dropped = None, 0
        for ln in summary:
            if 'dropped' in ln and ln.strip().startswith('/belt/joint_state'):
                try:
                    kept = int(ln.split(':')[1].split('recorded')[0])
                    dropped = int(ln.split('recorded,')[1].split('dropped')[0])
                except (IndexError, ValueError):
                    pass
        # The recorder stops at the failed write; what it received but could not write is
        # its loss, and what it reports is what a reader finds in the file: per topic and in
        # its head line.
        head = [ln for ln in out_.splitlines() if ln.startswith('bag ') and 'messages in' in ln]
        try:
            head_n = int(head[0].split(': ')[1].split()[0]) if head else None
        except (IndexError, ValueError):
            head_n = None
        readable = _bag_count(target) if mounted else None
        r.check('the recorder stops by itself at the failed write', exited)
        r.check('recorded count of the states is what the file holds',
                kept is not None and kept == len(stamps))
        r.check('the head line counts what the file holds',
                head_n is not None and (readable is None or head_n == readable))
        r.check('messages received but not written are counted as dropped', dropped > 0)
        r.check('plant kept publishing', plant_kept_publishing(p, t0, t_stop))
        r.happened = (f'during the run: {during[0][:100] if during else "nothing reported"}; '
                      f'exit {rc}; summary "{summary[0].strip() if summary else ""}"; '
                      f'{len(stamps)} states readable of {n_seen} published')
        r.lost = f'{n_seen - len(stamps)} states not written, {dropped} reported dropped'
        r.detect_s = math.nan
    finally:
        if mounted:
            umount(full)
    results.append(r)

    # 3. unwritable output: read-only file system, and a path under a regular file
    targets = []
    ro = os.path.join(env.tmp, 'ro')
    if try_mount_tmpfs(ro, size='64k', readonly=True):
        targets.append(('read-only file system', os.path.join(ro, 'bag'), ro))
    blocker = os.path.join(env.tmp, 'a_file')
    with open(blocker, 'w') as f:
        f.write('x')
    targets.append(('path under a regular file', os.path.join(blocker, 'bag'), None))
    try:
        for label, target, _ in targets:
            r = Result(f'unwritable output path ({label})',
                       'one-line error naming the path and the reason, exit 2, no traceback; '
                       'plant unaffected')
            t0 = time.time()
            rec = procs.start(['belt_record', '--ros-args', '-p', f'output:={target}'],
                              name='belt_record_bad')
            deadline = time.monotonic() + 30.0
            while rec.alive() and time.monotonic() < deadline:
                p.spin_for(0.05)
            r.detect_s = time.time() - t0
            rc = rec.stop()
            _, err = rec.output()
            lines = [ln for ln in err.splitlines() if 'belt_record' in ln and 'error' in ln]
            r.check('exit 2', rc == 2)
            r.check('one line naming the path', len(lines) == 1 and target in lines[0])
            r.check('no traceback', 'Traceback' not in err)
            r.check('plant kept publishing', plant_kept_publishing(p, t0, time.time()))
            r.happened = f'exit {rc}: {lines[0] if lines else err[-200:]}'
            r.lost = 'n/a (nothing recorded)'
            results.append(r)
    finally:
        if len(targets) > 1:
            umount(ro)
    return results


def case_recorder_two_types(env, run_s=2.0):
    """A stray publisher of another type on the state topic before the recorder (item 5)."""
    from std_msgs.msg import String
    p = env.probe
    r = Result('recorder: belt/joint_state also published as std_msgs/String by a stray node',
               'the recorder warns and records the JointState the plant publishes; it keeps '
               'recording after the stray publisher leaves')
    # A participant of its own: DDS refuses one topic with two types in one participant.
    stray = Probe(domain_id=int(env.procs.env['ROS_DOMAIN_ID']), watch_states=False,
                  name='stray_string_publisher')
    stray_pub = stray.node.create_publisher(String, topics.JOINT_STATE, 10)
    stray_pub.publish(String(data='stray'))
    out = os.path.join(env.tmp, 'two_types')
    rec = env.procs.start(['belt_record', '--ros-args', '-p', f'output:={out}',
                           '-p', "topics:=['/belt/joint_state']", '-p',
                           'discovery_period:=0.2'])
    p.spin_until(lambda: log_lines(rec, 'belt/joint_state', 'std_msgs/msg/String'), 30.0,
                 'the recorder noticing the stray type')
    env.procs.start(['belt_plant', '--ros-args', '-p', 'active_controller:=none'])
    p.spin_until(lambda: log_lines(rec, 'recording /belt/joint_state'), 30.0, 'recording')
    p.spin_until(lambda: len(p.states) > 100, 30.0, 'plant states')
    # DDS matches the recorder's new subscription with the plant's publisher pair by pair: on a
    # loaded machine seconds after the probe's (the whole run once passed before it: 0 states
    # recorded, 2026-12-20). The run starts once the file holds the plant's states (the open
    # chunk reaches it within chunk_duration, 1 s; 30 s is over 10x that); recording that never
    # starts fails below.
    polled = [0.0]

    def recording():
        if time.monotonic() - polled[0] < 0.2:
            return False
        polled[0] = time.monotonic()
        return bool(_bag_count(out))
    try:
        p.spin_until(recording, 30.0, 'states in the bag')
    except TimeoutError:
        pass
    p.spin_for(run_s / 2)
    stray.close()
    left = p.states[-1][0] if p.states else 0  # the newest state stamp when the stray left
    p.spin_for(run_s / 2)
    rc = rec.stop()
    stamps, problems = _bag_stamps(out)
    after = sum(1 for s in stamps if s > left)
    from belt_mcap import bagio
    with bagio.BagReader(out) as reader:
        types = {t.name: t.msgtype for t in reader.topics.values()}
    warned = log_lines(rec, 'belt/joint_state', 'std_msgs/msg/String')
    r.check('warned about the two types', bool(warned))
    r.check('recorded as sensor_msgs/msg/JointState',
            types.get('/belt/joint_state') == 'sensor_msgs/msg/JointState')
    # 10x below the plant's 1 kHz over run_s (recorded: 1124 in 2 s beside other jobs,
    # docs/reliability.md); none at all is the failure this row is about.
    r.check(f'states recorded (> {int(run_s * 100)})', len(stamps) > run_s * 100)
    r.check(f'states recorded after the stray publisher left (> {int(run_s * 50)})',
            after > run_s * 50)
    r.check('exit 0', rc == 0)
    r.happened = (f'{len(stamps)} states recorded as {types.get("/belt/joint_state")} '
                  f'({after} after the stray publisher left); '
                  f'warning: {warned[0].split("]: ", 1)[-1][:110] if warned else "none"}')
    r.lost = 'n/a'
    return [r]


# ---------------------------------------------------------------------------------------------
# Cases: bad bags


def write_state_bag(path, n=3000, chunk_size=4096):
    """A valid bag of ``n`` JointState samples at 1 kHz (CDR written by hand, no rclpy)."""
    from belt_mcap import bagio
    w = bagio.BagWriter(path, chunk_size=chunk_size)
    w.add_topic('/belt/joint_state', 'sensor_msgs/msg/JointState')
    # JointState CDR: header(stamp, frame_id '') name[1] position[1] velocity[1] effort[1]
    for i in range(n):
        sec, nsec = divmod(i * PLANT_DT_NS, 10**9)
        cdr = (b'\x00\x01\x00\x00' + struct.pack('<iI', sec, nsec) + struct.pack('<I', 1)
               + b'\x00' + b'\x00' * 3 + struct.pack('<I', 1) + struct.pack('<I', 13)
               + b'belt_torsion\x00' + b'\x00' * 3 + struct.pack('<I', 1)
               + struct.pack('<d', 0.1) + struct.pack('<I', 1) + b'\x00' * 4
               + struct.pack('<d', 0.0) + struct.pack('<I', 1) + b'\x00' * 4
               + struct.pack('<d', 0.0))
        w.write('/belt/joint_state', cdr, i * PLANT_DT_NS + 10**9)
    w.close()
    return path


def make_bad_bags(tmp):
    """{name: (path, description)} of malformed, truncated and foreign bags."""
    os.makedirs(tmp, exist_ok=True)
    bags = {}

    def put(name, desc, data, suffix='.mcap'):
        path = os.path.join(tmp, name + suffix)
        with open(path, 'wb') as f:
            f.write(data)
        bags[name] = (path, desc)

    # A good bag with several chunks, the base of the corrupt variants.
    good = write_state_bag(os.path.join(tmp, 'good.mcap'))
    data = open(good, 'rb').read()
    put('empty', 'zero-length file', b'')
    put('header_only', 'MCAP magic and a cut header', data[:20])
    put('truncated', 'cut in the middle of a chunk, no summary', data[:len(data) // 2])
    flipped = bytearray(data)
    mid = len(data) // 3
    for k in range(mid, mid + 64):
        flipped[k] ^= 0xFF
    put('corrupt_chunk', '64 bytes flipped inside a chunk (CRC mismatch)', bytes(flipped))
    put('garbage', 'random bytes with an .mcap name', random.Random(7).randbytes(5000))
    put('ros1', 'a ROS 1 bag (#ROSBAG V2.0)', b'#ROSBAG V2.0\n' + b'\x00' * 200, '.bag')
    put('sqlite', 'a rosbag2 sqlite3 (.db3) file', b'SQLite format 3\x00' + b'\x00' * 200,
        '.db3')
    # Foreign MCAP: a valid file with JSON messages and no ros2 profile.
    from mcap.writer import Writer
    path = os.path.join(tmp, 'foreign_json.mcap')
    with open(path, 'wb') as f:
        mw = Writer(f)
        mw.start(profile='', library='fault-suite')
        sid = mw.register_schema(name='Point', encoding='jsonschema', data=b'{}')
        cid = mw.register_channel(topic='/points', message_encoding='json', schema_id=sid)
        for i in range(50):
            mw.add_message(cid, log_time=i * 10**7, publish_time=i * 10**7,
                           data=json.dumps({'x': i}).encode())
        mw.finish()
    bags['foreign_json'] = (path, 'valid MCAP from another tool (JSON, no ros2 profile)')
    d = os.path.join(tmp, 'dir_no_files')
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, 'metadata.yaml'), 'w') as f:
        f.write('rosbag2_bagfile_information:\n  version: 9\n  relative_file_paths: '
                '[missing_0.mcap]\n')
    bags['metadata_only'] = (d, 'bag directory whose metadata.yaml names a missing file')
    bags['missing'] = (os.path.join(tmp, 'does_not_exist.mcap'), 'path that does not exist')
    return bags


def case_bad_bags(env, tools=('belt_replay', 'belt_report')):
    """Every bad bag to belt_replay and belt_report: a clear one-line error, no traceback."""
    bags = make_bad_bags(os.path.join(env.tmp, 'bad_bags'))
    runs = []
    for tool in tools:
        for name, (path, desc) in bags.items():
            if tool == 'belt_replay':
                argv = ['belt_replay', '--ros-args', '-p', f'bag:={path}', '-p', 'rate:=50.0']
            else:
                argv = ['belt_report', path, '--out', os.path.join(env.tmp, f'rep_{name}'),
                        '--no-headless']
            runs.append((tool, name, path, desc, time.time(),
                         env.procs.start(argv, name=f'{tool}_{name}')))
            if sum(1 for *_, pr in runs if pr.alive()) >= 4:  # 2 cores: a few at a time
                _wait_any(runs)
    results = []
    ends = exit_times([run[-1] for run in runs], 90.0)
    for tool, name, path, desc, t0, proc in runs:
        r = Result(f'{tool}: {desc}',
                   'clear error naming the file (exit 2, or 3 after replaying the readable '
                   'part), no traceback')
        end = ends[id(proc)]
        r.detect_s = end - t0 if end is not None else math.nan
        rc = proc.stop()
        out, err = proc.output()
        lines = [ln for ln in err.splitlines() if f'{tool}: error' in ln]
        r.check('exited by itself', math.isfinite(r.detect_s))
        r.check('exit code 2 or 3', rc in (2, 3))
        r.check('one error line', len(lines) == 1)
        r.check('error names the file', lines and os.path.basename(path.rstrip('/'))
                in lines[0])
        r.check('no traceback', 'Traceback' not in out + err)
        tail = err.strip().splitlines() or ['(nothing on stderr)']
        msg = lines[0].split('error: ', 1)[-1] if lines else tail[-1]
        r.happened = f'exit {rc}: {msg.replace(env.tmp, "...")[:150]}'
        r.lost = 'n/a'
        results.append(r)
    return results


def _wait_any(runs, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if sum(1 for *_, pr in runs if pr.alive()) < 4:
            return
        time.sleep(0.05)
