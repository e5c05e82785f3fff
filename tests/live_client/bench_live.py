"""What belt_live costs: its CPU at the demo's rates, and belt_control's 1 kHz loop with and
without it, in one run (the baseline windows beside the measured one).

    python tests/live_client/bench_live.py [--seconds 20] [--skip-demo] [--skip-control]

demo: belt_plant (1 kHz), belt_mpc and belt_smc (100 Hz) on config/paper.yaml as separate
processes, belt_live, and a client here that subscribes to every channel it advertises (each
topic and each decimated copy) and reads all the time. CPU per process over the window:
utime + stime from /proc/<pid>/stat, in % of one core.

control: belt_control on the wrist_belt 1 kHz set (as belt_wrist.launch.py); windows of
``--seconds`` each, alternating without belt_live and with belt_live and the same client
(``--rounds`` pairs, then one more without), so a change of the machine's load shows.
Missed deadlines per window = overruns + skipped ticks from belt_control's /diagnostics, in %
of its deadlines, with the machine's steal time over the same window (/proc/stat), since on
this shared VM the steal is what the misses follow (docs/reliability.md).

Run it on a quiet machine only (PROTOCOL: under the heavy lock, outside QUIET windows).
"""

import argparse
import os
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(1, os.path.dirname(HERE))  # tests/: harness

from belt_core import procstat  # noqa: E402
from belt_verify.launcher import ros_environ  # noqa: E402
from belt_verify.launcher import Supervisor  # noqa: E402
from belt_verify.probe import Probe  # noqa: E402
from harness import GRAPH_EXES  # noqa: E402
from rawws import OP_MESSAGE_DATA  # noqa: E402
from rawws import RawWS  # noqa: E402

CONFIG = os.path.join(REPO, 'config')


class Viewer:
    """A client subscribed to every channel, reading in a thread; counts what it gets."""

    def __init__(self, port):
        self.ws = RawWS('127.0.0.1', port)
        assert self.ws.accepted, self.ws.status_line
        self.ws.recv_json('serverInfo')
        chans = self.ws.recv_json('advertise')['channels']
        self.ws.send_json({'op': 'subscribe', 'subscriptions': [
            {'id': i + 1, 'channelId': ch['id']} for i, ch in enumerate(chans)]})
        self.channels = len(chans)
        self.messages = 0
        self.bytes = 0
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        try:
            while True:
                code, data = self.ws.recv_frame()
                if code == 0x2 and data and data[0] == OP_MESSAGE_DATA:
                    self.messages += 1
                    self.bytes += len(data)
        except (EOFError, OSError):
            pass

    def close(self):
        self.ws.close()


def wait_port(child, timeout=30.0):
    import re
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = re.search(r'serving \d+ topics on ws://[\d.]+:(\d+)', child.tail(50))
        if m:
            return int(m.group(1))
        if not child.alive():
            raise RuntimeError(f'belt_live exited:\n{child.tail(20)}')
        time.sleep(0.1)
    raise TimeoutError('belt_live did not log its url')


def window(seconds, pids):
    """{name: % of one core} of ``pids`` ({name: pid}) and the steal, over ``seconds``."""
    c0 = {n: procstat.cpu_seconds(p) for n, p in pids.items()}
    s0, t0 = procstat.steal_seconds(), time.monotonic()
    time.sleep(seconds)
    dt = time.monotonic() - t0
    out = {n: 100.0 * (procstat.cpu_seconds(p) - c0[n]) / dt for n, p in pids.items()}
    out['steal'] = 100.0 * (procstat.steal_seconds() - s0) / dt
    return out, dt


def demo(seconds, tmp, domain):
    group = Supervisor(ros_environ(domain, os.path.join(tmp, 'roslog')), os.path.join(tmp, 'p'))
    try:
        nodes = {exe: group.start([exe, '--ros-args', '--params-file',
                                   os.path.join(CONFIG, 'paper.yaml')])
                 for exe in GRAPH_EXES}
        live = group.start(['belt_live', '--ros-args', '-p', 'port:=0'])
        port = wait_port(live)
        time.sleep(5.0)  # discovery, warm-up
        pids = {n: c.pid for n, c in nodes.items()}
        pids['belt_live'] = live.pid
        idle, _ = window(seconds, pids)
        viewer = Viewer(port)
        time.sleep(2.0)
        m0 = viewer.messages
        busy, dt = window(seconds, pids)
        rate = (viewer.messages - m0) / dt
        viewer.close()
    finally:
        group.stop_all(together=True)
    print(f'\n### demo rates (config/paper.yaml, separate processes), {seconds:g} s windows\n')
    print('| process | % of one core, no client | % of one core, client on all '
          f'{viewer.channels} channels |')
    print('|---|---|---|')
    for n in list(pids) + ['steal']:
        print(f'| {n} | {idle[n]:.1f} | {busy[n]:.1f} |')
    print(f'\nclient received {rate:.0f} messages/s ({viewer.bytes / 1e6:.1f} MB in all)')


def control(seconds, tmp, domain, rounds):
    group = Supervisor(ros_environ(domain, os.path.join(tmp, 'roslog')),
                       os.path.join(tmp, 'c'))
    probe = None
    rows = []
    try:
        ctl = group.start(['belt_control', '--ros-args', '--params-file',
                           os.path.join(CONFIG, 'wrist_belt.yaml'), '--params-file',
                           os.path.join(CONFIG, 'wrist_belt_1khz.yaml')])
        probe = Probe(domain_id=domain, watch_states=False, watch_status=False)
        probe.wait_graph([ctl], timeout=60.0)
        probe.spin_for(5.0)

        def measure(label, live=None):
            def snap():
                probe.spin_for(1.2)
                v = probe.diag.get('belt_control: loop', (None, '', {}))[2]
                return {k: float(v.get(k, 'nan')) for k in (
                    'cycles_total', 'overruns_total', 'skipped_ticks_total')}
            a = snap()
            pids = {'belt_control': ctl.pid}
            if live is not None:
                pids['belt_live'] = live.pid
            c0 = {n: procstat.cpu_seconds(p) for n, p in pids.items()}
            s0, t0 = procstat.steal_seconds(), time.monotonic()
            probe.spin_for(seconds)
            dt = time.monotonic() - t0
            cpu = {n: 100.0 * (procstat.cpu_seconds(p) - c0[n]) / dt for n, p in pids.items()}
            steal = 100.0 * (procstat.steal_seconds() - s0) / dt
            b = snap()
            d = {k: b[k] - a[k] for k in a}
            deadlines = d['cycles_total'] + d['skipped_ticks_total']
            missed = d['overruns_total'] + d['skipped_ticks_total']
            rows.append((label, int(deadlines), int(d['overruns_total']),
                         int(d['skipped_ticks_total']),
                         100.0 * missed / deadlines if deadlines else float('nan'),
                         cpu['belt_control'], cpu.get('belt_live'), steal))

        for i in range(rounds):
            measure(f'{i + 1}: without belt_live')
            live = group.start(['belt_live', '--ros-args', '-p', 'port:=0'])
            port = wait_port(live)
            probe.spin_for(3.0)
            viewer = Viewer(port)
            probe.spin_for(2.0)
            measure(f'{i + 1}: with belt_live + a client on all {viewer.channels} channels',
                    live)
            viewer.close()
            live.stop()
            probe.spin_for(2.0)
        measure(f'{rounds + 1}: without belt_live')
    finally:
        if probe is not None:
            probe.close()
        group.stop_all(together=True)
    print(f'\n### belt_control at 1 kHz (wrist_belt), {seconds:g} s windows in one run\n')
    print('| window | deadlines | overruns | skipped | missed % | belt_control % core | '
          'belt_live % core | steal % |')
    print('|---|---|---|---|---|---|---|---|')
    for label, dl, ov, sk, miss, cc, cl, st in rows:
        live_cpu = '-' if cl is None else f'{cl:.1f}'
        print(f'| {label} | {dl} | {ov} | {sk} | {miss:.2f} | {cc:.1f} | {live_cpu} | '
              f'{st:.1f} |')


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=20.0, help='length of each window (s)')
    ap.add_argument('--rounds', type=int, default=2,
                    help='control: (without, with) window pairs before the last without')
    ap.add_argument('--skip-demo', action='store_true')
    ap.add_argument('--skip-control', action='store_true')
    ap.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 77)))
    args = ap.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_demo:
            demo(args.seconds, tmp, args.domain)
        if not args.skip_control:
            control(args.seconds, tmp, args.domain, args.rounds)
    return 0


if __name__ == '__main__':
    sys.exit(main())
