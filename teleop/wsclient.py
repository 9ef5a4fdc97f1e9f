"""A WebSocket peer that talks to a Meshcat server the way its browser page does: it
connects (counted by ``Meshcat.GetNumActiveConnections``), sends the page's
user-interface events and disconnects, so Meshcat controls can be operated without a
browser (tests, scripted demos). Loopback only.

The page's events, as the callbacks Drake installs on its controls send them
(msgpack maps): ``{"type": "button", "name": <name>}`` for a click and
``{"type": "slider", "name": <name>, "value": <float>}`` for a slider move. Frames from
the server (scene commands) are read and discarded by a background thread (pings are
answered by the library). The WebSocket protocol is ``websocket-client``'s, the encoding
``msgpack``'s.
"""
from __future__ import annotations

import socket
import threading
import time
from urllib.parse import urlparse

import msgpack
import websocket

__all__ = ["MeshcatPeer", "msgpack_map", "wait_until"]


def msgpack_map(d: dict) -> bytes:
    """msgpack encoding of a map (floats as float 64, as the page's JavaScript sends them)."""
    return msgpack.packb(d, use_single_float=False)


class MeshcatPeer:
    """Connect to ``ws_url`` (``Meshcat.ws_url()``, loopback)."""

    def __init__(self, ws_url: str, timeout: float = 10.0):
        u = urlparse(ws_url)
        if u.hostname not in ("localhost", "127.0.0.1", "::1"):
            raise ValueError(f"MeshcatPeer: {ws_url!r} is not a loopback address")
        try:
            self.ws = websocket.create_connection(ws_url, timeout=timeout)
        except websocket.WebSocketException as e:
            raise ConnectionError(f"MeshcatPeer: handshake with {ws_url} failed: {e}") from e
        self.ws.settimeout(None)
        self.frames_received = 0
        self.closed = False
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        try:
            while True:
                opcode, _ = self.ws.recv_data()   # answers pings itself
                if opcode == websocket.ABNF.OPCODE_CLOSE:
                    break
                self.frames_received += 1
        except (websocket.WebSocketException, OSError):
            pass

    # ------------------------------------------------------------------ page events
    def _send(self, event: dict) -> None:
        self.ws.send_bytes(msgpack_map(event))

    def click(self, name: str) -> None:
        """What the page sends when button ``name`` is clicked."""
        self._send({"type": "button", "name": name})

    def slide(self, name: str, value: float) -> None:
        """What the page sends when slider ``name`` is moved to ``value``."""
        self._send({"type": "slider", "name": name, "value": float(value)})

    def close(self, clean: bool = True) -> None:
        """Close like a browser tab (``clean``: a close frame first, status 1001 'going
        away') or like a crash (the connection just drops)."""
        if self.closed:
            return
        self.closed = True
        try:
            if clean:
                self.ws.send_close(websocket.STATUS_GOING_AWAY)
            self.ws.sock.shutdown(socket.SHUT_RDWR)
        except (websocket.WebSocketException, OSError, AttributeError):
            pass
        self.ws.shutdown()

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
