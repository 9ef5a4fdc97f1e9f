"""The keyboard in a terminal: hold-to-move and step keys.

Keys (case-insensitive letters):

=========================  =============================================
Up arrow, ``w``, ``k``     insert while held (rate ``speed_fraction``)
Down arrow, ``s``, ``j``   retract while held
``+``, ``=``, ``]``        one step forward (``TeleopSpec.step_size`` m)
``-``, ``[``               one step back
space                      halt the current motion now
``q``                      stop (latched: ends the teleop run)
Ctrl-C                     SIGINT as usual (the terminal keeps ISIG)
=========================  =============================================

A terminal reports no key release, only the key's characters and, while it is held,
auto-repeated copies of them (after a delay of typically 0.25-0.6 s, then every
0.03-0.05 s). Hold-to-move is therefore timed (:class:`catheter_drake.teleop.spec.KeyboardSpec`): a
press moves for ``first_hold`` s; once a repeat arrives within that window each
repeat extends the motion by ``repeat_hold`` s, so releasing a held key stops motion
within ``repeat_hold`` s and a single tap moves for at most ``first_hold`` s.

The terminal (``fd``, default standard input) is put in non-canonical, no-echo mode
(``termios``: ICANON and ECHO off, VMIN = VTIME = 0; ISIG left on) for the device's
life and restored by :meth:`KeyboardDevice.shutdown`. A terminal that hangs up (read
error or end of file) is a disconnect: no motion.
"""
from __future__ import annotations

import os
import select
import sys
import termios
import time

from .device import DeviceError, InsertionDevice, Reading
from .spec import KeyboardSpec

__all__ = ["KeyboardDevice", "decode_keys", "KEYMAP"]

KEYMAP = {"up": "insert", "w": "insert", "k": "insert", "down": "retract", "s": "retract", "j": "retract",
          "+": "step+", "=": "step+", "]": "step+", "-": "step-", "[": "step-", " ": "halt", "q": "stop"}
_ESC = {b"[A": "up", b"[B": "down", b"OA": "up", b"OB": "down", b"[C": "right", b"[D": "left"}


def decode_keys(buf: bytes) -> tuple[list[str], bytes]:
    """Split terminal input into key names (arrow keys ``up``/``down``/``left``/``right``,
    other characters lower-cased) and an unfinished escape sequence left over."""
    keys, i = [], 0
    while i < len(buf):
        b = buf[i:i + 1]
        if b == b"\x1b":
            seq = buf[i + 1:i + 3]
            if len(seq) < 2 and (seq in (b"", b"[", b"O")):
                return keys, buf[i:]          # wait for the rest of the sequence
            if seq in _ESC:
                keys.append(_ESC[seq])
                i += 3
                continue
            if seq[:1] == b"[":               # other CSI sequence: skip to its final byte
                j = i + 2
                while j < len(buf) and not (0x40 <= buf[j] <= 0x7E):
                    j += 1
                i = j + 1
                continue
            keys.append("escape")
            i += 1
            continue
        keys.append(b.decode("latin-1").lower())
        i += 1
    return keys, b""


class KeyboardDevice(InsertionDevice):
    modes = ("rate", "position")

    def __init__(self, spec: KeyboardSpec | None = None, fd: int | None = None):
        self.spec = spec or KeyboardSpec()
        self.fd = sys.stdin.fileno() if fd is None else int(fd)
        if not os.isatty(self.fd):
            raise DeviceError(f"keyboard: file descriptor {self.fd} is not a terminal (run in a terminal, "
                              "or choose another input)")
        self.channel_info = f"keyboard on {os.ttyname(self.fd)}"
        self._saved = termios.tcgetattr(self.fd)
        mode = termios.tcgetattr(self.fd)
        mode[3] &= ~(termios.ICANON | termios.ECHO)     # lflag; ISIG kept: Ctrl-C is SIGINT
        mode[6][termios.VMIN], mode[6][termios.VTIME] = 0, 0
        termios.tcsetattr(self.fd, termios.TCSANOW, mode)
        self._buf = b""
        self._dir, self._until, self._connected = 0, 0.0, True
        self._closed = False

    def _read(self) -> bytes:
        out = b""
        try:
            while select.select([self.fd], [], [], 0)[0]:
                chunk = os.read(self.fd, 256)
                if not chunk:
                    self._connected = False
                    break
                out += chunk
        except OSError:
            self._connected = False
        return out

    def poll(self, sim_time: float) -> Reading:
        now = time.monotonic()
        steps, stop = 0, False
        if self._connected and not self._closed:
            keys, self._buf = decode_keys(self._buf + self._read())
            for k in keys:
                act = KEYMAP.get(k)
                if act in ("insert", "retract"):
                    d = 1 if act == "insert" else -1
                    if d == self._dir and now < self._until:
                        self._until = now + self.spec.repeat_hold        # auto-repeat of a held key
                    else:
                        self._dir, self._until = d, now + self.spec.first_hold
                elif act == "step+":
                    steps += 1
                elif act == "step-":
                    steps -= 1
                elif act == "halt":
                    self._dir, self._until = 0, 0.0
                elif act == "stop":
                    stop = True
        moving = self._connected and now < self._until
        return Reading(rate=self._dir * self.spec.speed_fraction if moving else 0.0, steps=steps, stop=stop,
                       stamp=now if self._connected else None, connected=self._connected)

    def shutdown(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass
