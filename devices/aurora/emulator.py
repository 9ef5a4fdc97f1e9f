"""An NDI Aurora emulator: the device's command set and bring-up state machine.

Two transports carry it:

* :class:`PtyServer` serves a Linux pseudo-terminal (``os.openpty``); clients
  open the slave path (``server.port``) like a serial port. A baud change on a
  pty carries no signal, but both ends' termios speeds are visible to the
  server, so the emulator garbles bytes in either direction while the host's
  speed differs from the device's, as a real UART does. A serial break does not
  cross a pty; the server stands for it with what does: the pty runs in packet
  mode (``TIOCPKT``) and a flush of the host's output queue
  (``reset_output_buffer``, which the driver and ndicapi do right before a break)
  resets the device, which answers RESET if the host then stays quiet for 50 ms (a
  break follows) and stays silent if the host sends a command at once (a flush
  before a plain command). Clients may also use the RESET command.
* :class:`EmulatorSerial`, an in-process object with the pyserial ``Serial``
  interface (``read``, ``write``, ``in_waiting``, ``baudrate``,
  ``send_break``...). A break resets the emulator, as on a real line.

Device behaviour (see ``protocol.py`` for the wire format):

* After power-up or reset: 9600 baud, not initialised. ``INIT`` initialises;
  before it, everything but INIT, RESET, COMM, VER, BEEP and GETINFO answers
  ``ERROR10`` (system not initialised).
* Setup mode: PHSR, PHF, PINIT, PENA, PDIS, PHINF, TSTART. Tracking mode: TX, BX,
  BEEP, TSTOP; setup commands there answer ``ERROR0C`` (invalid in current
  mode), as do TX/BX outside tracking.
* ``INIT`` (re)initialises the system and clears every port handle's
  initialised/enabled state, as the device does.
* ``COMM`` answers OKAY at the old rate, then switches (``comm_switch_delay_s``
  later in the slow-device mode); the baud code may be upper or lower case.
* ``RESET`` (command) answers ``RESET`` at the current rate, then returns to
  9600 baud; a break (in-process transport) answers ``RESET`` at 9600.
* Measurements are made at ``rate_hz`` (Aurora: 40 Hz) and numbered; TX/BX
  report the newest one.

Slow device (``AuroraEmulator(slow=True)``): replies take the time a real
Aurora's do (:data:`SLOW_DEVICE_LATENCY_S`: seconds for the RESET after a
break, INIT and PINIT), and the rate changes 0.1 s after COMM's OKAY.

Pose source: ``pose_source(t_s)`` with ``t_s`` seconds on the emulator clock
(since its creation) returns one entry per tool, each ``(position_m,
quaternion, status)``: position in METRES in the tracker frame (the emulator
converts to mm on the wire), quaternion (q0, qx, qy, qz), and status one of
``"ok"``, ``"missing"``, ``"out_of_volume"``, ``"partially_out_of_volume"``,
``"unplugged"``. A plain position (3 numbers) is also accepted.
"""
from __future__ import annotations

import fcntl
import os
import random
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from . import protocol as P

#: reply latencies (s) of a real Aurora by command ("break": the RESET after a serial break);
#: INIT and PINIT take seconds (public clients allow ~5 s; the device's own PINIT time-out is 5 s)
SLOW_DEVICE_LATENCY_S = {"break": 3.0, "RESET": 3.0, "INIT": 2.0, "PINIT": 1.5, "PENA": 0.1, "PHF": 0.1,
                         "TSTART": 0.3, "TSTOP": 0.1, "VER": 0.05, "PHSR": 0.05}
SLOW_DEVICE_COMM_SWITCH_S = 0.1

TOOL_STATUSES = ("ok", "missing", "out_of_volume", "partially_out_of_volume", "unplugged")

_TERMIOS_SPEEDS = {getattr(termios, f"B{b}"): b for b in
                   (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600) if hasattr(termios, f"B{b}")}


@dataclass
class EmulatedTool:
    """One wired sensor port. ``handle`` is the port handle the device assigns."""

    handle: int
    port: str
    serial_number: str = "3A1B2C3D"
    part_number: str = "610029"
    occupied: bool = True
    initialized: bool = False
    enabled: bool = False
    priority: str = ""
    has_srom: bool = True          # False: a tool without SROM; PINIT fails until a ROM is written (PVWR)
    rom: bytearray = field(default_factory=bytearray)   # virtual SROM written by PVWR

    def phsr_status(self) -> int:
        return ((P.PORT_OCCUPIED if self.occupied else 0) | (P.PORT_INITIALIZED if self.initialized else 0)
                | (P.PORT_ENABLED if self.enabled else 0))


@dataclass
class Faults:
    """Fault injection. Rates are per-reply probabilities; ``*_next`` are one-shot counters.

    ``reply_delay_s`` delays every reply (slow device); ``mute`` makes the device
    answer nothing; ``tool_status`` overrides the pose source's status per tool
    index (e.g. ``{0: "missing"}``); ``reset_after_s`` makes the device reset
    spontaneously that long after the next TSTART. ``system_status``: bits
    (``protocol.SYS_*``, e.g. 0x0010 hardware failure) reported in every TX/BX
    system status field. ``latency_s``: extra reply delay by command name
    ("break" for the reply to a serial break); ``comm_switch_delay_s``: the
    device changes its rate that long after COMM's OKAY has gone out.
    """

    crc_error_rate: float = 0.0
    drop_byte_rate: float = 0.0
    garbage_rate: float = 0.0
    crc_error_next: int = 0
    drop_byte_next: int = 0
    garbage_next: int = 0
    reply_delay_s: float = 0.0
    mute: bool = False
    tool_status: dict = field(default_factory=dict)
    reset_after_s: float | None = None
    system_status: int = 0
    latency_s: dict = field(default_factory=dict)
    comm_switch_delay_s: float = 0.0


def _static_pose(n_tools: int):
    def source(t):
        return [((0.01 * (i + 1), 0.02, -0.15), (1.0, 0.0, 0.0, 0.0), "ok") for i in range(n_tools)]
    return source


class AuroraEmulator:
    """The device: feed it host bytes with :meth:`receive`, collect replies with :meth:`pop_due`.

    ``tools``: number of wired sensors (handles 0x0A, 0x0B, ...) or a list of
    :class:`EmulatedTool`. ``noise_mm``: standard deviation of Gaussian noise
    added to each position coordinate (mm). ``rms_error_mm``: reported RMS
    error. ``clock``: monotonic time source (s). ``slow``: reply latencies of
    a real device (see the module doc).
    """

    FIRMWARE = "AURORA Rev 009"

    def __init__(self, tools=1, pose_source=None, rate_hz: float = 40.0, noise_mm: float = 0.0,
                 rms_error_mm: float = 0.05, seed: int = 0, clock=time.monotonic, faults: Faults | None = None,
                 slow: bool = False):
        if isinstance(tools, int):
            if not 1 <= tools <= 16:
                raise ValueError(f"tools must be 1..16, got {tools}")
            tools = [EmulatedTool(0x0A + i, "%02d" % (i + 1)) for i in range(tools)]
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.tools: list[EmulatedTool] = list(tools)
        self.pose_source = pose_source or _static_pose(len(self.tools))
        self.rate_hz = float(rate_hz)
        self.noise_mm = float(noise_mm)
        self.rms_error_mm = float(rms_error_mm)
        self.clock = clock
        self.faults = faults or Faults()
        if slow:
            self.faults.latency_s = {**SLOW_DEVICE_LATENCY_S, **self.faults.latency_s}
            self.faults.comm_switch_delay_s = self.faults.comm_switch_delay_s or SLOW_DEVICE_COMM_SWITCH_S
        self._rng = random.Random(seed)
        self._np_rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self.t0 = clock()
        self._line = bytearray()
        self._out: deque = deque()  # (due_time, bytes, baud, frame_number)
        self.log: deque = deque(maxlen=1000)  # (time, command line) received
        self.write_times: dict[int, float] = {}  # frame number -> time its first reply became readable
        self.resets = 0
        self._latency = 0.0                # extra delay of the reply being composed (s)
        self._break_reply_at = None        # RESET due after a flush taken as a break
        self._power_on()

    # ----------------------------------------------------------------- state
    def _power_on(self):
        self.baud = 9600
        self.initialized = False
        self.tracking = False
        self._frame_origin = self.t0
        self._reset_at = None
        self._baud_switch = None           # (time, baud) of a pending COMM rate change
        self._frame_cache = (None, None)
        for t in self.tools:
            t.initialized = t.enabled = False
            t.priority = ""

    @property
    def mode(self) -> str:
        return "tracking" if self.tracking else ("setup" if self.initialized else "reset")

    def now_s(self) -> float:
        """Seconds since the emulator was created, on its clock."""
        return self.clock() - self.t0

    def frame_number(self, now: float | None = None) -> int:
        now = self.clock() if now is None else now
        return max(0, int((now - self._frame_origin) * self.rate_hz))

    # ------------------------------------------------------------- transport
    def receive(self, data: bytes):
        """Bytes arriving from the host (at the device's baud)."""
        with self._lock:
            if data:
                self._break_reply_at = None    # the host talks right after its flush: no break came
            self.tick()
            for b in data:
                if b == 0x0D:
                    line = bytes(self._line)
                    self._line.clear()
                    if line:
                        self._handle_line(line)
                else:
                    self._line.append(b)
                    if len(self._line) > P.MAX_COMMAND_LENGTH:
                        self._line.clear()
                        self._reply(b"ERROR02")

    def line_break(self):
        """A serial break from the host: reset, reply RESET at 9600."""
        with self._lock:
            self._latency = self.faults.latency_s.get("break", 0.0)
            try:
                self._reset(reply_before=False)
            finally:
                self._latency = 0.0

    #: after a flush taken as a break, the RESET reply waits this long for the host to stay quiet
    FLUSH_BREAK_QUIET_S = 0.05

    def flush_break(self):
        """The stand-in for a break on a pty: the host flushed its output queue. Reset at
        once; answer RESET only if the host then stays quiet for FLUSH_BREAK_QUIET_S (a
        break follows), so that a flush before a plain command (ndicapi's probe flushes
        after opening, then sends INIT) is not answered by a stray RESET."""
        with self._lock:
            self.resets += 1
            self._line.clear()
            self._power_on()
            self._break_reply_at = self.clock() + self.FLUSH_BREAK_QUIET_S

    def tick(self):
        """Advance time-driven behaviour (spontaneous reset fault, pending break reply)."""
        with self._lock:
            if self._break_reply_at is not None and self.clock() >= self._break_reply_at:
                self._break_reply_at = None
                self._latency = self.faults.latency_s.get("break", 0.0)
                try:
                    self._reply(b"RESET")
                finally:
                    self._latency = 0.0
            if self._reset_at is not None and self.clock() >= self._reset_at:
                self._reset_at = None
                self._reset(reply_before=False)
            if self._baud_switch is not None and self.clock() >= self._baud_switch[0]:
                self.baud = self._baud_switch[1]
                self._baud_switch = None

    def pop_due(self, now: float | None = None) -> list[tuple[bytes, int, int | None]]:
        """Replies whose time has come: list of (bytes, baud they were sent at, frame number)."""
        with self._lock:
            self.tick()
            now = self.clock() if now is None else now
            out = []
            while self._out and self._out[0][0] <= now:
                _, data, baud, fn = self._out.popleft()
                out.append((data, baud, fn))
                if fn is not None and fn not in self.write_times:
                    self.write_times[fn] = now
                    if len(self.write_times) > 4096:
                        self.write_times.pop(next(iter(self.write_times)))
            return out

    def next_due(self) -> float | None:
        with self._lock:
            return self._out[0][0] if self._out else None

    # -------------------------------------------------------------- replies
    def _queue(self, data: bytes, frame_number=None, baud=None):
        f = self.faults
        if f.mute:
            return
        data = bytearray(data)
        if f.crc_error_next > 0 or self._rng.random() < f.crc_error_rate:
            f.crc_error_next = max(0, f.crc_error_next - 1)
            if data[:2] == P.BX_START_BYTES:
                data[-1] ^= 0x5A
            else:
                i = len(data) - 2
                data[i] = ord("0") if data[i] != ord("0") else ord("1")
        if f.drop_byte_next > 0 or self._rng.random() < f.drop_byte_rate:
            f.drop_byte_next = max(0, f.drop_byte_next - 1)
            del data[self._rng.randrange(len(data) - 1)]
        if f.garbage_next > 0 or self._rng.random() < f.garbage_rate:
            f.garbage_next = max(0, f.garbage_next - 1)
            data[0:0] = bytes(self._rng.choice(b"#@!?xyz\x00\xff\xc4\xa5") for _ in range(7))
        due = self.clock() + f.reply_delay_s + self._latency
        if self._out:
            due = max(due, self._out[-1][0])
        self._out.append((due, bytes(data), self.baud if baud is None else baud, frame_number))

    def _reply(self, text: bytes | str, frame_number=None):
        self._queue(P.encode_reply(text), frame_number)

    def _error(self, code: int):
        self._reply(b"ERROR%02X" % code)

    # ------------------------------------------------------------- commands
    def _handle_line(self, line: bytes):
        self.log.append((self.clock(), line))
        try:
            cmd = P.parse_command(line)
        except P.AuroraProtocolError as e:
            self._error(int(e.where, 16))
            return
        handler = getattr(self, "_cmd_" + cmd.name, None)
        if handler is None:
            self._error(P.ERR_INVALID_COMMAND)
            return
        if not self.initialized and cmd.name not in ("INIT", "RESET", "COMM", "VER", "BEEP", "GETINFO"):
            self._error(P.ERR_NOT_INITIALIZED)
            return
        self._latency = self.faults.latency_s.get(cmd.name, 0.0)
        try:
            handler(cmd.params)
        finally:
            self._latency = 0.0

    def _reset(self, reply_before: bool):
        self.resets += 1
        if reply_before:
            self._reply(b"RESET")
        self._line.clear()
        self._power_on()
        if not reply_before:
            self._reply(b"RESET")

    def _cmd_RESET(self, params):
        if params not in ("", "0", "1"):
            self._error(P.ERR_PARAM_RANGE)
            return
        self._reset(reply_before=True)

    def _cmd_INIT(self, params):
        if self.tracking:
            self._error(P.ERR_BAD_MODE)
            return
        self.initialized = True
        for t in self.tools:            # INIT clears the port handles' state, as the device does
            t.initialized = t.enabled = False
            t.priority = ""
        self._reply(b"OKAY")

    def _cmd_COMM(self, params):
        if len(params) != 5:
            self._error(P.ERR_PARAM_COUNT)
            return
        code = int(params[0], 16) if params[0] in "0123456789ABCDEFabcdef" else -1
        if code not in P.BAUD_CODES or params[1:] not in ("0000", "0001"):
            self._error(P.ERR_PARAM_RANGE)
            return
        self._reply(b"OKAY")
        if self.faults.comm_switch_delay_s > 0:
            self._baud_switch = (self._out[-1][0] + self.faults.comm_switch_delay_s if self._out
                                 else self.clock(), P.BAUD_CODES[code])
        else:
            self.baud = P.BAUD_CODES[code]

    def _cmd_VER(self, params):
        if params not in ("0", "1", "2", "3", "4", "5"):
            self._error(P.ERR_PARAM_RANGE)
            return
        text = ("AURORA Control Firmware\nNDI S/N: P6-EMU01\nCharacterization Date: 01/01/20\n"
                f"Freeze Tag: {self.FIRMWARE}\nFreeze Date: 01/01/20\n(C) Northern Digital Inc.\n")
        self._reply(text)

    def _cmd_GETINFO(self, params):
        if params.startswith("Features.Firmware.Version"):
            self._reply("Features.Firmware.Version=009.000.000;3;1;0;12;;Current firmware revision number")
        else:
            self._error(P.ERR_PARAM_RANGE)

    def _cmd_BEEP(self, params):
        if params not in tuple("123456789"):
            self._error(P.ERR_PARAM_RANGE)
            return
        self._reply(b"1")

    def _setup_only(self) -> bool:
        if self.tracking:
            self._error(P.ERR_BAD_MODE)
            return False
        return True

    def _tool(self, text: str) -> EmulatedTool | None:
        if len(text) < 2:
            self._error(P.ERR_PARAM_COUNT)
            return None
        try:
            h = int(text[:2], 16)
        except ValueError:
            self._error(P.ERR_INVALID_PORT)
            return None
        for t in self.tools:
            if t.handle == h and t.occupied:
                return t
        self._error(P.ERR_INVALID_PORT)
        return None

    def _cmd_PHSR(self, params):
        if not self._setup_only():
            return
        kind = params or "00"
        if kind not in ("00", "01", "02", "03", "04"):
            self._error(P.ERR_PARAM_RANGE)
            return
        sel = {"00": lambda t: True, "01": lambda t: False,
               "02": lambda t: not t.initialized, "03": lambda t: t.initialized and not t.enabled,
               "04": lambda t: t.enabled}[kind]
        self._reply(P.encode_phsr([(t.handle, t.phsr_status()) for t in self.tools if t.occupied and sel(t)]))

    def _cmd_PHF(self, params):
        if not self._setup_only():
            return
        t = self._tool(params)
        if t:
            self._reply(b"OKAY")

    def _cmd_PINIT(self, params):
        if not self._setup_only():
            return
        t = self._tool(params)
        if t:
            if not t.has_srom and not t.rom:
                self._error(0x13)           # unable to initialise Tool-in-Port: no tool definition
                return
            t.initialized = True
            self._reply(b"OKAY")

    def _cmd_PVWR(self, params):
        """PVWR:hhaaaa<128 hex>: 64 bytes of tool definition at address aaaa (ndicapi's ndiPVWR)."""
        if not self._setup_only():
            return
        if len(params) != 2 + 4 + 128:
            self._error(P.ERR_PARAM_COUNT)
            return
        t = self._tool(params[:2])
        if not t:
            return
        try:
            addr, data = int(params[2:6], 16), bytes.fromhex(params[6:])
        except ValueError:
            self._error(P.ERR_PARAM_RANGE)
            return
        if addr % 64 or addr >= 1024:
            self._error(P.ERR_PARAM_RANGE)
            return
        if len(t.rom) < addr + 64:
            t.rom.extend(bytes(addr + 64 - len(t.rom)))
        t.rom[addr:addr + 64] = data
        self._reply(b"OKAY")

    def _cmd_PENA(self, params):
        if not self._setup_only():
            return
        if len(params) != 3:
            self._error(P.ERR_PARAM_COUNT)
            return
        t = self._tool(params)
        if not t:
            return
        if params[2] not in "SDB":
            self._error(P.ERR_INVALID_MODE)
            return
        if not t.initialized:
            self._error(P.ERR_PORT_NOT_INIT)
            return
        t.enabled, t.priority = True, params[2]
        self._reply(b"OKAY")

    def _cmd_PDIS(self, params):
        if not self._setup_only():
            return
        t = self._tool(params)
        if t:
            t.enabled = False
            self._reply(b"OKAY")

    def _cmd_PHINF(self, params):
        if not self._setup_only():
            return
        t = self._tool(params)
        if t:
            if params[2:] == "0020":      # port location: device number (8), 1 = Aurora, 0 = wired, port, channel
                self._reply("00000000" + "1" + "0" + t.port[-2:].rjust(2, "0") + "00")
                return
            self._reply("0A000000" + "NDI".ljust(12) + "001" + t.serial_number[:8].rjust(8, "0")
                        + "%02X" % t.phsr_status())

    def _cmd_TSTART(self, params):
        if self.tracking:
            self._error(P.ERR_BAD_MODE)
            return
        if params not in ("", "80"):
            self._error(P.ERR_PARAM_RANGE)
            return
        self.tracking = True
        now = self.clock()
        if params == "80":
            self._frame_origin = now
        if self.faults.reset_after_s is not None:
            self._reset_at = now + self.faults.reset_after_s
            self.faults.reset_after_s = None
        self._reply(b"OKAY")

    def _cmd_TSTOP(self, params):
        if not self.tracking:
            self._error(P.ERR_BAD_MODE)
            return
        self.tracking = False
        self._reply(b"OKAY")

    def _parse_reply_option(self, params) -> int | None:
        if not self.tracking:
            self._error(P.ERR_BAD_MODE)
            return None
        text = params or "0001"
        if len(text) != 4 or not all(c in "0123456789ABCDEFabcdef" for c in text):
            self._error(P.ERR_PARAM_RANGE)
            return None
        return int(text, 16)

    def _cmd_TX(self, params):
        mode = self._parse_reply_option(params)
        if mode is not None:
            fn, samples = self._measure(mode)
            self._reply(P.encode_tx(samples, self.faults.system_status, mode), frame_number=fn)

    def _cmd_BX(self, params):
        mode = self._parse_reply_option(params)
        if mode is not None:
            fn, samples = self._measure(mode)
            self._queue(P.encode_bx(samples, self.faults.system_status, mode), frame_number=fn)

    # ---------------------------------------------------------- measurement
    def _poses_at(self, fn: int):
        if self._frame_cache[0] == fn:
            return self._frame_cache[1]
        t = (self._frame_origin - self.t0) + fn / self.rate_hz
        raw = list(self.pose_source(t))
        if len(raw) != len(self.tools):
            raise ValueError(f"pose_source returned {len(raw)} entries for {len(self.tools)} tools")
        poses = []
        for entry in raw:
            if len(entry) == 3 and not hasattr(entry[0], "__len__"):
                entry = (entry, (1.0, 0.0, 0.0, 0.0), "ok")
            pos_m, quat, status = entry
            if status not in TOOL_STATUSES:
                raise ValueError(f"pose_source status must be one of {TOOL_STATUSES}, got {status!r}")
            pos_mm = np.asarray(pos_m, float) * 1000.0
            if self.noise_mm > 0:
                pos_mm = pos_mm + self._np_rng.normal(0.0, self.noise_mm, 3)
            q = np.asarray(quat, float)
            q = q / np.linalg.norm(q)
            poses.append((tuple(pos_mm), tuple(q), status))
        self._frame_cache = (fn, poses)
        return poses

    def _measure(self, mode: int):
        fn = self.frame_number()
        poses = self._poses_at(fn)
        samples = []
        for i, t in enumerate(self.tools):
            if not t.enabled:
                continue
            pos, q, status = poses[i]
            status = self.faults.tool_status.get(i, status)
            if status == "unplugged":
                samples.append(P.ToolSample(t.handle, P.UNOCCUPIED, port_status=0, frame_number=fn))
                continue
            ps = P.PORT_OCCUPIED | P.PORT_INITIALIZED | P.PORT_ENABLED
            if status == "out_of_volume":
                ps |= P.PORT_OUT_OF_VOLUME
            elif status == "partially_out_of_volume":
                ps |= P.PORT_PARTIALLY_OUT_OF_VOLUME
            report = status in ("ok", "partially_out_of_volume") or (
                status == "out_of_volume" and mode & P.REPLY_NOT_NORMALLY_REPORTED)
            if report:
                samples.append(P.ToolSample(t.handle, P.VALID, q, pos, self.rms_error_mm, ps, fn))
            else:
                samples.append(P.ToolSample(t.handle, P.MISSING, port_status=ps, frame_number=fn))
        return fn, samples


def _garble(data: bytes) -> bytes:
    """What a UART at the wrong baud rate makes of ``data``: bytes, but not these."""
    return bytes(((b * 37) ^ 0xA3) & 0xFF | 0x80 for b in data[: max(1, len(data) // 2)])


class EmulatorSerial:
    """In-process transport with the pyserial ``Serial`` interface, wired to an emulator.

    ``baudrate`` is the host side's rate; bytes pass intact only while it equals
    the emulator's rate. ``send_break`` resets the emulator.
    """

    def __init__(self, emulator: AuroraEmulator, baudrate: int = 9600, timeout: float | None = 1.0):
        self.emulator = emulator
        self.baudrate = baudrate
        self.timeout = timeout
        self.write_timeout = None
        self.is_open = True
        self._rx = bytearray()
        self.port = "emulator://in-process"

    def _pull(self):
        for data, baud, _fn in self.emulator.pop_due():
            self._rx += data if baud == self.baudrate else _garble(data)

    def write(self, data) -> int:
        if not self.is_open:
            raise OSError("port is closed")
        data = bytes(data)
        self.emulator.tick()
        if self.baudrate == self.emulator.baud:
            self.emulator.receive(data)
        else:
            self.emulator.receive(_garble(data))
        return len(data)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise OSError("port is closed")
        deadline = None if self.timeout is None else time.monotonic() + self.timeout
        while True:
            self._pull()
            if len(self._rx) >= size or (deadline is not None and time.monotonic() >= deadline):
                out = bytes(self._rx[:size])
                del self._rx[:size]
                return out
            nd = self.emulator.next_due()
            wait = 0.0005 if nd is None else max(0.0, min(0.005, nd - time.monotonic()))
            if deadline is not None:
                wait = min(wait, max(0.0, deadline - time.monotonic()))
            time.sleep(wait)

    @property
    def in_waiting(self) -> int:
        self._pull()
        return len(self._rx)

    def reset_input_buffer(self):
        self._pull()
        self._rx.clear()

    def reset_output_buffer(self):
        pass

    def flush(self):
        pass

    def send_break(self, duration: float = 0.25):
        self.emulator.line_break()

    def close(self):
        self.is_open = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class PtyServer:
    """Serve an emulator on a pseudo-terminal; ``port`` is the path clients open.

    Use as a context manager or call :meth:`start` / :meth:`stop`.
    """

    def __init__(self, emulator: AuroraEmulator):
        self.emulator = emulator
        self._master, self._slave = os.openpty()
        fcntl.ioctl(self._master, termios.TIOCPKT, struct.pack("i", 1))   # see flushes (module doc)
        tty.setraw(self._slave)
        attrs = termios.tcgetattr(self._slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="aurora-emulator-pty", daemon=True)
        self.bytes_in = self.bytes_out = 0
        self.breaks = 0                  # host output flushes taken as a serial break

    def host_baud(self) -> int | None:
        """The baud rate the host set on its end (None if unknown)."""
        try:
            return _TERMIOS_SPEEDS.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    def start(self) -> "PtyServer":
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _run(self):
        emu = self.emulator
        while not self._stop.is_set():
            nd = emu.next_due()
            timeout = 0.002 if nd is None else max(0.0, min(0.002, nd - time.monotonic()))
            try:
                r, _, _ = select.select([self._master], [], [], timeout)
            except (OSError, ValueError):
                return
            emu.tick()
            if r:
                try:
                    packet = os.read(self._master, 4096)
                except OSError:
                    packet = b""
                data = packet[1:] if packet[:1] == b"\x00" else b""
                if packet[:1] not in (b"", b"\x00") and packet[0] & termios.TIOCPKT_FLUSHWRITE:
                    self.breaks += 1
                    emu.flush_break()
                if data:
                    self.bytes_in += len(data)
                    host = self.host_baud()
                    emu.receive(data if host in (None, emu.baud) else _garble(data))
            for data, baud, _fn in emu.pop_due():
                host = self.host_baud()
                if host not in (None, baud):
                    data = _garble(data)
                try:
                    os.write(self._master, data)
                    self.bytes_out += len(data)
                except OSError:
                    pass
