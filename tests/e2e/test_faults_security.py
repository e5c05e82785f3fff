"""Security basics: no shell strings in the code, nothing listening beyond the DDS graph."""

import os
import re
import socket

import harness
from harness import wait_for
import pytest

SRC = os.path.join(harness.REPO, 'src')
SHELL = re.compile(r'shell\s*=\s*True|os\.system\s*\(|os\.popen\s*\(|commands\.getoutput|'
                   r'subprocess\.getoutput|subprocess\.getstatusoutput')


def test_no_shell_strings_in_src():
    hits = []
    for root, dirs, files in os.walk(SRC):
        dirs[:] = [d for d in dirs if not d.endswith('.egg-info') and d != '__pycache__']
        for name in files:
            if not name.endswith('.py'):
                continue
            path = os.path.join(root, name)
            with open(path, errors='replace') as f:
                for i, line in enumerate(f, 1):
                    if SHELL.search(line.split('#', 1)[0]):
                        hits.append(f'{os.path.relpath(path, harness.REPO)}:{i}: {line.strip()}')
    assert not hits, 'shell strings built in src/:\n' + '\n'.join(hits)


def _sockets_of(pid):
    inodes = set()
    for fd in os.listdir(f'/proc/{pid}/fd'):
        try:
            link = os.readlink(f'/proc/{pid}/fd/{fd}')
        except OSError:
            continue
        if link.startswith('socket:['):
            inodes.add(link[8:-1])
    found = []
    for proto in ('tcp', 'tcp6', 'udp', 'udp6'):
        try:
            with open(f'/proc/{pid}/net/{proto}') as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if cols[9] in inodes:
                addr, port = cols[1].split(':')
                found.append((proto, addr, int(port, 16), cols[3]))
    return found


def dds_ports(domain_id, participants=120):
    """Fast DDS well-known ports of a domain (RTPS: PB 7400, DG 250, PG 2, d0..d3)."""
    base = 7400 + 250 * domain_id
    ports = {base, base + 1}
    for p in range(participants):
        ports |= {base + 10 + 2 * p, base + 11 + 2 * p}
    return ports


@pytest.mark.ros
@pytest.mark.e2e
@pytest.mark.parametrize('exe', ['belt_plant', 'belt_smc'])
def test_a_running_node_listens_only_on_dds_ports(procs, domain_id, exe):
    proc = procs.start([exe])
    wait_for(lambda: len(_sockets_of(proc.pid)) >= 3, 30.0, what=f'{exe} sockets')
    socks = _sockets_of(proc.pid)
    listening_tcp = [s for s in socks if s[0].startswith('tcp') and s[3] == '0A']
    assert not listening_tcp, f'{exe} listens on TCP: {listening_tcp}'
    lo, hi = map(int, open('/proc/sys/net/ipv4/ip_local_port_range').read().split())
    allowed = dds_ports(domain_id)
    odd = []
    for proto, addr, port, _ in socks:
        if port in allowed or lo <= port <= hi:
            continue  # well-known DDS port of this domain, or an ephemeral (send) port
        if 7000 <= port < 7400:
            continue  # Fast DDS per-process port (observed: 7000 + k, one per participant)
        odd.append((proto, addr, port))
    assert not odd, f'{exe} has sockets outside the DDS ports of domain {domain_id}: {odd}'
    udp = [s for s in socks if s[0].startswith('udp')]
    print(f'{exe} (domain {domain_id}, host {socket.gethostname()}): '
          f'{sorted(s[2] for s in udp)}')
