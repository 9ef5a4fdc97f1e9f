"""A CAN bus shared by the processes of one host: classic CAN frames in UDP datagrams to an
IPv6 interface-local multicast group (scope ff11, which never leaves the host).

Registered as python-can interface ``udp_host`` (entry point ``can.interface``). It behaves
as SocketCAN does towards the processes of one machine: every other bus opened on the same
channel (in this or another process) receives each frame, the sending bus does not receive
its own (python-can's ``udp_multicast`` delivers a socket's own frames back to it, which a
CANopen host would mistake for traffic from its drives), and, as with
:class:`~.emulator.RatedVirtualBus`, a bus hears only frames sent at its own bit rate.

The channel is any name; group address and UDP port are derived from it, and each datagram
carries a hash of the name, so buses of different channels do not hear each other. A
received frame's ``timestamp`` is its arrival at the socket (kernel clock, ``time.time()``
scale), as SocketCAN stamps frames, not the moment the receiver got round to reading it.
Datagram: sender token (8 bytes), channel hash, bit rate, arbitration id (u32 each), flags
(extended, remote, error frame), DLC (u8 each), data (0..8 bytes).
"""
from __future__ import annotations

import hashlib
import os
import select
import socket
import struct
import time
from typing import Optional

import can

__all__ = ["HostUdpBus", "enlarge_receive_buffer"]

_HEAD = struct.Struct("<8sIIIBB")
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)       # linux/asm-generic/socket.h
_TIMESPEC = struct.Struct("@ll")
_EXT, _RTR, _ERR = 1, 2, 4


RECEIVE_BUFFER = 4 << 20       # bytes: ~1 s of a busy 1 Mbit/s bus (a datagram or CAN skb takes ~1 kB)


def enlarge_receive_buffer(sock: socket.socket, size: int = RECEIVE_BUFFER) -> int:
    """Ask for a ``size``-byte receive buffer (SO_RCVBUFFORCE where permitted, else
    SO_RCVBUF, which the kernel caps at net.core.rmem_max), so that frames survive a
    stall of the receiving process instead of being dropped; returns the size granted."""
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _address(channel: str) -> tuple[str, int, int]:
    """(multicast group, UDP port, channel hash) of a channel name."""
    h = hashlib.sha256(channel.encode()).digest()
    group = "ff11::" + ":".join(f"{int.from_bytes(h[i:i + 2], 'big'):x}" for i in (0, 2, 4, 6))
    port = 20000 + int.from_bytes(h[8:10], "big") % 30000
    return group, port, int.from_bytes(h[10:14], "little")


class HostUdpBus(can.BusABC):
    """Classic CAN between the processes of this host (see module doc). ``bitrate`` None:
    500 kbit/s, the default of pcan and kvaser."""

    DEFAULT_BITRATE = 500_000

    def __init__(self, channel: str = "can-host", bitrate: Optional[int] = None, **kwargs):
        self.channel = str(channel)
        self.bitrate = int(bitrate) if bitrate else self.DEFAULT_BITRATE
        self._group, self._port, self._chash = _address(self.channel)
        self._token = os.urandom(8)
        sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)     # arrival time stamped by the kernel
            enlarge_receive_buffer(sock)
            sock.bind(("", self._port))
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP,
                            socket.inet_pton(socket.AF_INET6, self._group) + struct.pack("@I", 0))
        except OSError as e:
            sock.close()
            raise can.CanInitializationError(f"udp_host channel {self.channel!r}: cannot join the multicast "
                                             f"group {self._group} port {self._port}: {e}") from e
        self._sock = sock
        self.channel_info = f"udp_host {self.channel} ({self._group} port {self._port}) at {self.bitrate} bit/s"
        super().__init__(channel=self.channel, **kwargs)

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        if msg.is_fd or len(msg.data) > 8:
            raise can.CanOperationError("udp_host carries classic CAN frames only (<= 8 data bytes)")
        flags = (_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0) | \
            (_ERR if msg.is_error_frame else 0)
        dgram = _HEAD.pack(self._token, self._chash, self.bitrate, msg.arbitration_id, flags, msg.dlc) + \
            bytes(msg.data)
        try:
            self._sock.sendto(dgram, (self._group, self._port))
        except OSError as e:
            raise can.CanOperationError(f"udp_host send failed: {e}") from e

    def _recv_internal(self, timeout: Optional[float]):
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            try:
                ready, _, _ = select.select([self._sock], [], [], left)
            except (OSError, ValueError) as e:       # closed under us by shutdown()
                raise can.CanOperationError(f"udp_host receive failed: {e}") from e
            if not ready:
                return None, False
            dgram, anc, _, _ = self._sock.recvmsg(64, socket.CMSG_SPACE(_TIMESPEC.size))
            stamp = time.time()
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    stamp = sec + 1e-9 * nsec
            if len(dgram) < _HEAD.size:
                continue
            token, chash, rate, can_id, flags, dlc = _HEAD.unpack_from(dgram)
            if token == self._token or chash != self._chash or rate != self.bitrate:
                continue
            return can.Message(timestamp=stamp, arbitration_id=can_id, is_extended_id=bool(flags & _EXT),
                               is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR), dlc=dlc,
                               data=dgram[_HEAD.size:_HEAD.size + (0 if flags & _RTR else dlc)],
                               channel=self.channel, is_rx=True), False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
