"""A serial insertion handle or encoder (pyserial) and its line protocol.

Line protocol (device -> host; ASCII, one record per line ending in ``\\n``, an optional
``\\r`` before it ignored; any baud rate of ``SerialSpec.baudrate``, 8N1)::

    $INS,<seq>,<count>,<buttons>*<CS>

* ``seq``: decimal 0-65535, +1 per record, wrapping (gaps are counted as lost records);
* ``count``: signed decimal encoder counts. Position mode: the handle's position since
  power-up (insertion = counts x ``SerialSpec.metres_per_count``, through the clutch of
  :mod:`catheter_drake.teleop.input_system`); rate mode: a spring-centred handle's deflection
  (``SerialSpec.full_scale`` counts = full speed);
* ``buttons``: hexadecimal bit mask: bit 0 enable (dead-man / clutch held), bit 1 stop,
  bit 2 step forward, bit 3 step back (a step is the button's press: a 0 -> 1 edge
  between consecutive records);
* ``CS``: two upper-case hex digits, the XOR of every character between ``$`` and ``*``
  (NMEA 0183 style). Example: ``$INS,7,-120,1*`` + checksum of ``INS,7,-120,1``.

The handle must send a record at least every 50 ms even when nothing changes: that
stream is its sign of life. A record with a bad checksum or format, or a line longer
than 80 characters, is dropped and counted (:attr:`SerialHandle.errors`); it is not a
sign of life. Silence longer than ``TeleopSpec.timeout``, or a closed or vanished port
(read error), means no motion.

:func:`format_record` builds a record (for handle firmware authors and the emulator
:class:`HandleEmulator`, which plays a handle on a file descriptor, e.g. a pty master).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

from .device import DeviceError, InsertionDevice, Reading
from .spec import SerialSpec

__all__ = ["SerialHandle", "HandleRecord", "parse_record", "format_record", "checksum", "HandleEmulator",
           "BTN_ENABLE", "BTN_STOP", "BTN_STEP_FORWARD", "BTN_STEP_BACK", "MAX_LINE"]

BTN_ENABLE, BTN_STOP, BTN_STEP_FORWARD, BTN_STEP_BACK = 0x1, 0x2, 0x4, 0x8
MAX_LINE = 80


def checksum(body: str) -> str:
    """XOR of the characters of ``body`` as two upper-case hex digits."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


@dataclass
class HandleRecord:
    seq: int
    count: int
    buttons: int


def parse_record(line: str) -> HandleRecord:
    """Parse one line (without its newline); ValueError naming what is wrong."""
    s = line.rstrip("\r")
    if not s.startswith("$") or "*" not in s:
        raise ValueError(f"{s!r}: not a '$...*CS' record")
    body, cs = s[1:].rsplit("*", 1)
    if cs != checksum(body):
        raise ValueError(f"{s!r}: checksum {cs!r}, expected {checksum(body)!r}")
    f = body.split(",")
    if len(f) != 4 or f[0] != "INS":
        raise ValueError(f"{s!r}: expected INS,<seq>,<count>,<buttons>")
    try:
        seq, count, buttons = int(f[1], 10), int(f[2], 10), int(f[3], 16)
    except ValueError:
        raise ValueError(f"{s!r}: seq and count must be decimal integers, buttons hexadecimal") from None
    if not 0 <= seq <= 65535 or not 0 <= buttons <= 0xFF:
        raise ValueError(f"{s!r}: seq must be in 0..65535 and buttons in 0..FF")
    return HandleRecord(seq, count, buttons)


def format_record(seq: int, count: int, buttons: int) -> bytes:
    body = f"INS,{seq % 65536},{int(count)},{buttons:X}"
    return f"${body}*{checksum(body)}\r\n".encode("ascii")


class SerialHandle(InsertionDevice):
    """Args: the serial port (device path or pyserial URL), the serial settings of the
    teleop spec, and ``mode`` (``rate`` or ``position``: how counts are read)."""

    modes = ("rate", "position")

    def __init__(self, port: str, spec: SerialSpec | None = None, mode: str = "position"):
        import serial   # pyserial
        self.spec = spec or SerialSpec()
        self.mode = mode
        try:
            self.ser = serial.serial_for_url(port, baudrate=self.spec.baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as e:
            raise DeviceError(f"serial handle: cannot open {port!r}: {e}") from e
        self._serial_exc = serial.SerialException
        self.channel_info = f"serial handle on {port} at {self.spec.baudrate} baud"
        self._buf = b""
        self._last: HandleRecord | None = None
        self._stamp: float | None = None
        self._connected = True
        self.errors = 0
        self.lost = 0
        self.records = 0

    def _read(self) -> bytes:
        try:
            n = self.ser.in_waiting
            return self.ser.read(n) if n else b""
        except (self._serial_exc, OSError):
            self._connected = False
            return b""

    def poll(self, sim_time: float) -> Reading:
        steps, stop = 0, False
        if self._connected:
            self._buf += self._read()
            *lines, self._buf = self._buf.split(b"\n")
            if len(self._buf) > MAX_LINE:
                self._buf, self.errors = b"", self.errors + 1
            for raw in lines:
                try:
                    rec = parse_record(raw.decode("ascii"))
                except (ValueError, UnicodeDecodeError):
                    self.errors += 1
                    continue
                prev = self._last
                if prev is not None:
                    self.lost += (rec.seq - prev.seq - 1) % 65536
                    rising = rec.buttons & ~prev.buttons
                else:
                    rising = 0
                steps += bool(rising & BTN_STEP_FORWARD) - bool(rising & BTN_STEP_BACK)
                stop |= bool(rec.buttons & BTN_STOP)
                self._last, self._stamp = rec, time.monotonic()
                self.records += 1
        rec = self._last
        if rec is None:
            return Reading(stamp=None, connected=self._connected)
        rate = pos = None
        if self.mode == "rate":
            rate = max(-1.0, min(1.0, rec.count / self.spec.full_scale))
        else:
            pos = rec.count * self.spec.metres_per_count
        return Reading(rate=rate, position=pos, steps=steps, enable=bool(rec.buttons & BTN_ENABLE), stop=stop,
                       stamp=self._stamp, connected=self._connected)

    def shutdown(self) -> None:
        if self.ser.is_open:
            self.ser.close()


class HandleEmulator:
    """Plays a handle on a writable file descriptor (a pty master, a socket): call
    :meth:`send` with the current count and buttons; ``seq`` advances by itself."""

    def __init__(self, fd: int):
        self.fd = fd
        self.seq = 0

    def send(self, count: int, buttons: int = BTN_ENABLE) -> None:
        os.write(self.fd, format_record(self.seq, count, buttons))
        self.seq = (self.seq + 1) % 65536
