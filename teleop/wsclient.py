"""A minimal WebSocket client (RFC 6455) that talks to a Meshcat server the way its
browser page does: it connects (counted by ``Meshcat.GetNumActiveConnections``), sends
the page's user-interface events and disconnects, so Meshcat controls can be operated
without a browser (tests, scripted demos). Loopback only; standard library only.

The page's events, as the callbacks Drake installs on its controls send them
(msgpack maps): ``{"type": "button", "name": <name>}`` for a click and
``{"type": "slider", "name": <name>, "value": <float>}`` for a slider move. Frames from
the server (scene commands) are read and discarded by a background thread, which also
answers pings.
"""
from __future__ import annotations

import base64
import hashlib
import os
import socket
import struct
import threading
import time
from urllib.parse import urlparse

__all__ = ["MeshcatPeer", "msgpack_map", "wait_until"]

_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


def _pack(v) -> bytes:
    if isinstance(v, str):
        b = v.encode("utf-8")
        if len(b) < 32:
            return bytes([0xA0 | len(b)]) + b
        if len(b) < 256:
            return b"\xd9" + bytes([len(b)]) + b
        return b"\xda" + struct.pack(">H", len(b)) + b
    if isinstance(v, bool):
        return b"\xc3" if v else b"\xc2"
    if isinstance(v, (int, float)):
        return b"\xcb" + struct.pack(">d", float(v))
    raise TypeError(f"cannot pack {type(v).__name__}")


def msgpack_map(d: dict) -> bytes:
    """msgpack encoding of a small map of str -> str | float | bool (fixmap)."""
    if len(d) > 15:
        raise ValueError("fixmap holds at most 15 entries")
    return bytes([0x80 | len(d)]) + b"".join(_pack(k) + _pack(v) for k, v in d.items())


class MeshcatPeer:
    """Connect to ``ws_url`` (``Meshcat.ws_url()``, loopback)."""

    def __init__(self, ws_url: str, timeout: float = 10.0):
        u = urlparse(ws_url)
        if u.hostname not in ("localhost", "127.0.0.1", "::1"):
            raise ValueError(f"MeshcatPeer: {ws_url!r} is not a loopback address")
        self.sock = socket.create_connection((u.hostname, u.port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        path = u.path or "/"
        self.sock.sendall((f"GET {path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
                          .encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("MeshcatPeer: server closed during the handshake")
            head += chunk
        head, self._rest = head.split(b"\r\n\r\n", 1)
        lines = head.decode("latin-1").split("\r\n")
        if " 101 " not in lines[0] + " ":
            raise ConnectionError(f"MeshcatPeer: handshake refused: {lines[0]}")
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        hdr = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:] if ":" in ln)}
        if hdr.get("sec-websocket-accept") != accept:
            raise ConnectionError("MeshcatPeer: bad Sec-WebSocket-Accept")
        self._lock = threading.Lock()
        self.frames_received = 0
        self.closed = False
        self.sock.settimeout(None)
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ framing
    def _send_frame(self, opcode: int, payload: bytes) -> None:
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        with self._lock:
            self.sock.sendall(head + mask + body)

    def _recv_exact(self, n: int) -> bytes:
        while len(self._rest) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self._rest += chunk
        out, self._rest = self._rest[:n], self._rest[n:]
        return out

    def _drain(self) -> None:
        try:
            while True:
                b0, b1 = self._recv_exact(2)
                n = b1 & 0x7F
                if n == 126:
                    n = struct.unpack(">H", self._recv_exact(2))[0]
                elif n == 127:
                    n = struct.unpack(">Q", self._recv_exact(8))[0]
                if b1 & 0x80:
                    self._recv_exact(4)
                payload = self._recv_exact(n)
                op = b0 & 0x0F
                if op == 0x9:
                    self._send_frame(0xA, payload)
                elif op == 0x8:
                    break
                self.frames_received += 1
        except (ConnectionError, OSError):
            pass

    # ------------------------------------------------------------------ page events
    def click(self, name: str) -> None:
        """What the page sends when button ``name`` is clicked."""
        self._send_frame(0x2, msgpack_map({"type": "button", "name": name}))

    def slide(self, name: str, value: float) -> None:
        """What the page sends when slider ``name`` is moved to ``value``."""
        self._send_frame(0x2, msgpack_map({"type": "slider", "name": name, "value": float(value)}))

    def close(self, clean: bool = True) -> None:
        """Close like a browser tab (``clean``: a close frame first) or like a crash."""
        if self.closed:
            return
        self.closed = True
        try:
            if clean:
                self._send_frame(0x8, struct.pack(">H", 1001))
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def wait_until(cond, timeout: float = 10.0, poll: float = 0.005) -> bool:
    """Poll ``cond()`` until true or ``timeout`` s (wall) pass; returns its last value.
    Meshcat applies a peer's messages in its own thread, so a click is visible through
    the Meshcat API a moment after :meth:`MeshcatPeer.click` returns."""
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            return bool(cond())
        time.sleep(poll)
    return True
