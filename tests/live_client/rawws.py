"""A WebSocket client on a bare socket (RFC 6455), for the hostile-client tests of belt_live.

A library client refuses to send what these tests need (unmasked or truncated frames, garbage
after a valid handshake, a subscription it then never reads), so this one builds the frames
itself. It speaks only what the tests use: the handshake with a chosen subprotocol list, frames
of any opcode (masked or not), and reading frames back. Every socket operation has a timeout.
"""

import base64
import json
import os
import socket
import struct

OP_MESSAGE_DATA = 1  # server binary opcode of a message (ws-protocol spec)


class RawWS:
    """One connection; ``status_line`` and ``protocol`` tell how the handshake went."""

    def __init__(self, host, port, protocols=('foxglove.sdk.v1',), timeout=30.0, rcvbuf=None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf:  # before connect: the window a stalled reader offers
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(timeout)
        self.sock.connect((host, port))
        key = base64.b64encode(os.urandom(16)).decode()
        lines = ['GET / HTTP/1.1', f'Host: {host}:{port}', 'Upgrade: websocket',
                 'Connection: Upgrade', f'Sec-WebSocket-Key: {key}',
                 'Sec-WebSocket-Version: 13']
        if protocols:
            lines.append('Sec-WebSocket-Protocol: ' + ', '.join(protocols))
        self.sock.sendall(('\r\n'.join(lines) + '\r\n\r\n').encode())
        buf = b''
        while b'\r\n\r\n' not in buf and len(buf) < 65536:
            chunk = self.sock.recv(4096)
            if not chunk:
                break
            buf += chunk
        head, _, self._rest = buf.partition(b'\r\n\r\n')
        text = head.decode(errors='replace').split('\r\n')
        self.status_line = text[0]
        self.protocol = next((h.split(':', 1)[1].strip() for h in text[1:]
                              if h.lower().startswith('sec-websocket-protocol:')), None)

    @property
    def accepted(self):
        return self.status_line.split()[1:2] == ['101']

    def send_frame(self, opcode, payload, fin=True, mask=True, declared_length=None):
        """One frame; ``declared_length`` lies about the payload length (truncated frame)."""
        n = len(payload) if declared_length is None else declared_length
        b0 = (0x80 if fin else 0) | opcode
        m = 0x80 if mask else 0
        if n < 126:
            head = struct.pack('!BB', b0, m | n)
        elif n < 65536:
            head = struct.pack('!BBH', b0, m | 126, n)
        else:
            head = struct.pack('!BBQ', b0, m | 127, n)
        if mask:
            key = os.urandom(4)
            payload = bytes(b ^ key[i % 4] for i, b in enumerate(payload))
            head += key
        self.sock.sendall(head + payload)

    def send_json(self, obj):
        self.send_frame(0x1, json.dumps(obj).encode())

    def send_raw(self, data):
        self.sock.sendall(data)

    def _exact(self, n):
        out = self._rest[:n]
        self._rest = self._rest[n:]
        while len(out) < n:
            chunk = self.sock.recv(max(65536, n - len(out)))
            if not chunk:
                raise EOFError('connection closed')
            out += chunk
        if len(out) > n:
            self._rest = out[n:] + self._rest
            out = out[:n]
        return out

    def recv_frame(self):
        """(opcode, payload) of the next frame (server frames are not masked)."""
        b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            n, = struct.unpack('!H', self._exact(2))
        elif n == 127:
            n, = struct.unpack('!Q', self._exact(8))
        return b0 & 0x0F, self._exact(n)

    def recv_json(self, op, limit=1000):
        """The next text frame whose ``op`` is ``op`` (skipping up to ``limit`` others)."""
        for _ in range(limit):
            code, data = self.recv_frame()
            if code == 0x1:
                msg = json.loads(data)
                if msg.get('op') == op:
                    return msg
            elif code == 0x8:
                raise EOFError('server closed the connection')
        raise AssertionError(f'no {op!r} message in {limit} frames')

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass


def channels_of(c):
    """{topic: channel} from the handshake's advertise."""
    c.recv_json('serverInfo')
    return {ch['topic']: ch for ch in c.recv_json('advertise')['channels']}


def subscribe(c, chans, names, first_id=1):
    """Subscribe to the channels of topics ``names``; {subscription id: topic}."""
    subs = {first_id + i: t for i, t in enumerate(names)}
    c.send_json({'op': 'subscribe', 'subscriptions': [
        {'id': sid, 'channelId': chans[t]['id']} for sid, t in subs.items()]})
    return subs


def messages(c, n, limit=100000):
    """n message-data frames: [(subscription id, log time ns, payload)]."""
    out = []
    for _ in range(limit):
        code, data = c.recv_frame()
        if code == 0x2 and data[0] == OP_MESSAGE_DATA:
            sid, t_ns = struct.unpack_from('<IQ', data, 1)
            out.append((sid, t_ns, bytes(data[13:])))
            if len(out) == n:
                return out
    raise AssertionError(f'{len(out)} of {n} messages in {limit} frames')
