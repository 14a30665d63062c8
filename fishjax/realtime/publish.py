"""UDP JSON datagrams: `udp://HOST:PORT` addresses, a fire-and-forget sender, a receiver for tests and tools.

UDP because a controller wants the newest pose, not every pose in order: nothing is queued or resent,
and a receiver that is gone (or never came) costs one failed `sendto`, counted, never a wait.
"""

from __future__ import annotations

import json
import socket
import time


def parse_udp(url: str) -> tuple[str, int]:
    """'udp://HOST:PORT' (or 'HOST:PORT') -> (host, port)."""
    rest = url.removeprefix("udp://")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(f"{url!r}: expected udp://HOST:PORT")
    return host.strip("[]"), int(port)


def encode(obj) -> bytes:
    """One datagram: compact JSON, NaN written as null (JSON has no NaN)."""
    return json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False).encode()


def _finite(x):
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


class UdpPublisher:
    """Sends each message to every target; `stats`: sent, send_errors, receiver_gone (events), bytes,
    largest datagram.

    One connected socket per target, so the OS tells of a receiver that is gone (an ICMP "port
    unreachable" comes back as ECONNREFUSED on a later send): a target is counted gone at its first
    refusal and back after `back_after` sends in a row without one.  A remote receiver behind a firewall
    that drops the ICMP is not seen to go; either way nothing waits."""

    def __init__(self, targets=(), back_after: int = 25):
        self.targets = [parse_udp(t) if isinstance(t, str) else tuple(t) for t in targets]
        self.socks = []
        for addr in self.targets:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect(addr)  # resolves the host once: a bad name fails here, not in the loop
            sock.setblocking(False)  # a full buffer drops the datagram instead of stalling the loop
            self.socks.append(sock)
        self.back_after = back_after
        self._ok_run = [back_after] * len(self.targets)  # sends since the target's last refusal
        self.stats = dict(sent=0, send_errors=0, receiver_gone=0, bytes=0, largest=0)

    def send(self, msg) -> bytes:
        data = msg if isinstance(msg, bytes) else encode(msg)
        for i, sock in enumerate(self.socks):
            try:
                sock.send(data)
                self.stats["sent"] += 1
                self.stats["bytes"] += len(data)
                self.stats["largest"] = max(self.stats["largest"], len(data))
                self._ok_run[i] += 1
            except OSError as e:  # refused (nobody listens), unreachable, buffer full: the loop goes on
                self.stats["send_errors"] += 1
                if isinstance(e, ConnectionRefusedError):
                    if self._ok_run[i] >= self.back_after:
                        self.stats["receiver_gone"] += 1
                    self._ok_run[i] = 0
        return data

    def close(self):
        for sock in self.socks:
            sock.close()


class UdpReceiver:
    """Binds HOST:PORT (port 0: any free one, see `.port`) and returns decoded JSON datagrams."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.host, self.port = self.sock.getsockname()[:2]
        self.bad = 0  # datagrams that were not JSON

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"

    def recv(self, timeout_s: float | None = None):
        """(message dict, arrival unix s), or None on a timeout."""
        self.sock.settimeout(timeout_s)
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, BlockingIOError):
                return None
            t = time.time()
            try:
                return json.loads(data), t
            except ValueError:
                self.bad += 1

    def drain(self) -> list:
        """Every datagram waiting now, oldest first: [(message, arrival unix s)]."""
        out = []
        while (m := self.recv(0.0)) is not None:
            out.append(m)
        return out

    def close(self):
        self.sock.close()
