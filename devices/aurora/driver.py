"""pyserial driver for an NDI Aurora: bring-up, a reader thread streaming poses, fault recovery.

Usage::

    with AuroraDriver("/dev/ttyUSB0") as drv:      # or any pyserial URL, or an open port object
        pose = drv.latest()                        # newest Pose of the first enabled tool

Bring-up (``open``): reset the device (serial break; since a break does not
cross a pty, fall back to the RESET command, trying the likely baud rates),
``INIT``, ``COMM`` to raise the baud rate (host follows after OKAY), ``VER``,
bring up every tool (``PHSR:01`` -> ``PHF``, ``PHSR:02`` -> ``PINIT`` until none
are left, ``PHSR:03`` -> ``PENA``), ``TSTART``; then a reader thread polls
``TX`` (or ``BX``) and publishes one :class:`Pose` per tool and new frame.

Faults: a reply with a bad CRC, garbage or a dropped byte is discarded and the
stream resynchronised at the next reply boundary; a reply time-out is counted
and the poll repeated; after ``max_consecutive_failures`` failed polls, or a
``RESET`` seen from the device, the driver re-runs the bring-up (up to
``max_recoveries`` times in a row), then gives up: ``state == "failed"``, no
new poses, ``last_error`` says why. A serial I/O error (the USB adapter was
unplugged) closes the port and reopens it by its path (``state ==
"reconnecting"``, retried every 0.25 s for up to ``reconnect_timeout_s``),
then re-runs the bring-up; a ``/dev/ttyUSBn`` path is reopened through its
stable ``/dev/serial/by-id/`` alias when there is one, since the adapter may
come back under another number. Ports are opened with ``exclusive=True``. ``close`` (also from ``__exit__`` on an
exception) stops the thread, sends ``TSTOP`` and ``COMM:00000`` (back to 9600
baud, so the next session can talk without a reset) and closes the port.

Units: positions in metres (the device's millimetres / 1000), RMS error in
metres, times in seconds on ``time.monotonic``; frame: the tracker's (field
generator) frame.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from . import protocol as P

log = logging.getLogger(__name__)

try:
    import termios
    #: what a vanished serial device raises: OSError, or termios.error from pyserial's tcflush/tcsetattr
    SERIAL_IO_ERRORS: tuple = (OSError, termios.error)
except ImportError:                      # not POSIX
    SERIAL_IO_ERRORS = (OSError,)

RESET_BAUD_CANDIDATES = (9600, 115200, 921600, 230400, 57600, 38400, 19200)

#: Reply time-outs (s) by command name; ``default`` for commands not listed. Special keys:
#: ``break``: wait for the RESET after a serial break (ndicapi allows 5-7 s); ``probe``: the
#: RESET command tried at each further likely baud rate when neither the break nor RESET at
#: 9600 / the configured rate answered; ``comm_settle``: pause after COMM's OKAY before the
#: host changes its own rate (the device switches 100-200 ms later, as ndicapi waits).
#: INIT and PINIT take seconds on a real Aurora (its own PINIT time-out is 5 s).
DEFAULT_TIMEOUTS: dict[str, float] = {
    "default": 0.5, "break": 7.0, "probe": 0.5, "comm_settle": 0.2,
    "RESET": 7.0, "INIT": 5.0, "PINIT": 5.0, "PENA": 2.0, "PHF": 2.0, "PHSR": 1.0, "VER": 1.0,
    "TSTART": 2.0, "TSTOP": 2.0, "COMM": 1.0,
}


def timeout_table(overrides=None) -> dict[str, float]:
    """DEFAULT_TIMEOUTS with ``overrides`` (name -> s) applied; unknown command names are
    allowed (any command may be listed), values must be finite and > 0."""
    table = dict(DEFAULT_TIMEOUTS)
    for k, v in (overrides or {}).items():
        if not isinstance(k, str) or not (k in DEFAULT_TIMEOUTS or k.isalnum() and k.isupper()):
            raise ValueError(f"Aurora time-out key {k!r}: use a command name (upper case) or one of "
                             f"{sorted(x for x in DEFAULT_TIMEOUTS if not x.isupper())}")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"Aurora time-out {k}: {v!r} is not a number of seconds") from None
        if not (v > 0 and v < float("inf")):
            raise ValueError(f"Aurora time-out {k}: {v!r} must be a finite number of seconds > 0")
        table[k] = v
    return table


class AuroraTimeout(TimeoutError):
    """No complete, valid reply within the time-out."""


class AuroraBringUpError(RuntimeError):
    """The device could not be reset, initialised or brought to tracking."""


class AuroraPortError(AuroraBringUpError):
    """The serial port could not be opened; the message says what to do."""


BY_ID_DIR = "/dev/serial/by-id"


def stable_port_path(path: str) -> str:
    """The ``/dev/serial/by-id/`` alias of device ``path`` (it survives a replug that
    renumbers ttyUSBn), or ``path`` itself when it has none or is already stable."""
    import os
    try:
        real = os.path.realpath(path)
        names = sorted(os.listdir(BY_ID_DIR))
    except OSError:
        return path
    if os.path.dirname(os.path.abspath(path)) == os.path.abspath(BY_ID_DIR):
        return path
    for name in names:
        link = os.path.join(BY_ID_DIR, name)
        if os.path.realpath(link) == real:
            return link
    return path


def open_serial_port(path: str, baudrate: int = 9600):
    """Open ``path`` (device or pyserial URL) exclusively; failures become AuroraPortError
    naming the port and the remedy."""
    import errno
    import serial
    try:
        return serial.serial_for_url(path, baudrate=baudrate, timeout=0.01, write_timeout=1.0, exclusive=True)
    except (OSError, ValueError) as e:
        code = getattr(e, "errno", None)
        text = str(e)
        if code == errno.ENOENT or "No such file" in text or "could not open port" in text and "[Errno 2]" in text:
            hint = (f"no such port; is the Aurora's USB cable plugged in and its system control unit on? "
                    f"List the ports with: ls -l {BY_ID_DIR}/")
        elif code == errno.EACCES or "Permission denied" in text or "[Errno 13]" in text:
            hint = ("permission denied; add yourself to the dialout group (sudo usermod -aG dialout $USER) "
                    "and log in again")
        elif code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text:
            hint = "the port is in use by another program (close it: only one client may talk to the Aurora)"
        else:
            hint = text
        raise AuroraPortError(f"cannot open the Aurora port {path}: {hint}") from e


@dataclass(frozen=True)
class Pose:
    """One tool's measurement. SI units, tracker frame.

    ``status``: 'valid', 'missing', 'disabled' or 'unoccupied'. ``position_m``
    and ``quaternion`` (q0, qx, qy, qz) are None unless a transform was
    reported. ``host_time_s``: ``time.monotonic()`` when the reply had been
    read. ``frame_number``: the device's measurement counter. ``system_status``:
    the reply's system status bits (``protocol.SYS_*``), shared by all tools of
    the frame.
    """

    handle: int
    host_time_s: float
    frame_number: int | None
    status: str
    position_m: np.ndarray | None
    quaternion: tuple | None
    rms_error_m: float | None
    port_status: int
    system_status: int = 0

    @property
    def out_of_volume(self) -> bool:
        return bool(self.port_status & P.PORT_OUT_OF_VOLUME)

    @property
    def partially_out_of_volume(self) -> bool:
        return bool(self.port_status & P.PORT_PARTIALLY_OUT_OF_VOLUME)

    @property
    def invalid_reason(self) -> str | None:
        """Why this pose must not be used, or None when it is usable."""
        if self.status != P.VALID or self.position_m is None:
            return f"tool {self.status} (port status {P.describe_bits(self.port_status, P.PORT_STATUS_TEXT)})"
        if not (np.all(np.isfinite(self.position_m)) and self.quaternion is not None
                and all(np.isfinite(self.quaternion))):
            return "non-finite transform"
        if self.system_status & P.SYSTEM_FAULT_BITS:
            return ("system status 0x%04X: " % self.system_status
                    + P.describe_bits(self.system_status & P.SYSTEM_FAULT_BITS, P.SYSTEM_STATUS_TEXT))
        if not self.port_status & P.PORT_OCCUPIED:
            return "port status 0x%02X: no tool in the port" % self.port_status
        if self.out_of_volume:
            return "out of the characterised volume"
        return None

    @property
    def usable(self) -> bool:
        """A finite transform was reported, no system fault is flagged and the sensor is
        inside the characterised volume."""
        return self.invalid_reason is None

    @classmethod
    def from_sample(cls, s: P.ToolSample, host_time_s: float, system_status: int = 0) -> "Pose":
        pos = None if s.position_mm is None else np.asarray(s.position_mm, float) / 1000.0
        err = None if s.rms_error_mm is None else s.rms_error_mm / 1000.0
        return cls(s.handle, host_time_s, s.frame_number, s.status, pos, s.quaternion, err, s.port_status,
                   system_status)


class AuroraDriver:
    """Driver for one Aurora on ``port``: a device path, a pyserial URL, or an open serial-like object.

    ``baudrate``: rate requested with COMM after INIT. ``binary``: poll with BX
    instead of TX. ``reply_option``: TX/BX reply option (0x0801 = transforms,
    and transforms of out-of-volume sensors flagged in the port status).
    ``poll_period_s``: interval between polls (the Aurora measures at ~40 Hz;
    poll faster so a new frame is seen soon after it exists). ``timeouts``:
    overrides of :data:`DEFAULT_TIMEOUTS` (s, by command name). ``tool_roms``: port
    number ("01", "02", ...) -> tool definition (.rom) file, written with PVWR before
    PINIT for a tool that carries no SROM of its own.
    """

    def __init__(self, port, *, baudrate: int = 115200, binary: bool = False, reply_option: int = 0x0801,
                 poll_period_s: float = 0.005, timeouts: dict | None = None,
                 max_consecutive_failures: int = 5, max_recoveries: int = 3,
                 history: int = 256, bring_up_attempts: int = 3, reconnect_timeout_s: float = 30.0,
                 tool_roms: dict | None = None):
        if baudrate not in P.BAUD_TO_CODE:
            raise ValueError(f"baudrate {baudrate} has no NDI COMM code; use one of {sorted(P.BAUD_TO_CODE)}")
        if not reply_option & P.REPLY_TRANSFORMS:
            raise ValueError(f"reply_option 0x{reply_option:04X} must include 0x0001 (transforms)")
        self._port_spec = port
        self.baudrate = baudrate
        self.binary = binary
        self.reply_option = reply_option
        self.poll_period_s = poll_period_s
        self.timeouts = timeout_table(timeouts)
        self.tool_roms = {}
        for port, path in (tool_roms or {}).items():
            key = str(port).zfill(2)
            try:
                data = open(path, "rb").read()
            except OSError as e:
                raise ValueError(f"tool ROM for port {key}: cannot read {path}: {e.strerror}") from None
            if not data or len(data) > 1024:
                raise ValueError(f"tool ROM for port {key}: {path} has {len(data)} bytes (a tool definition has "
                                 f"1..1024)")
            self.tool_roms[key] = data
        self.reconnect_timeout_s = float(reconnect_timeout_s)
        self.reopen_path: str | None = None     # where a lost port is reopened (None: not ours to reopen)
        self.max_consecutive_failures = max_consecutive_failures
        self.max_recoveries = max_recoveries
        self.bring_up_attempts = bring_up_attempts
        self.ser = None
        self._owns_port = False
        self._io = threading.RLock()
        self._data = threading.Lock()
        self._new = threading.Condition(self._data)
        self._scanner = P.ReplyScanner()
        self._pending_events: deque = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.handles: list[int] = []
        self.version = ""
        self.system_status = 0          # newest TX/BX system status bits (protocol.SYS_*)
        self.state = "closed"
        self.last_error: str = ""
        self._latest: dict[int, Pose] = {}
        self.history: deque = deque(maxlen=history)
        self._listeners = []
        self.stats = dict(polls=0, frames=0, crc_errors=0, protocol_errors=0, timeouts=0, device_errors=0,
                          resets_seen=0, recoveries=0, failed_polls=0, discarded_bytes=0, reconnects=0)

    # ------------------------------------------------------------ lifecycle
    def __enter__(self):
        if self.state == "closed":
            self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def open(self) -> "AuroraDriver":
        """Open the port, bring the device up and start streaming."""
        if isinstance(self._port_spec, str):
            self.ser = open_serial_port(self._port_spec)
            self._owns_port = True
            self.reopen_path = stable_port_path(self._port_spec)
        else:
            self.ser = self._port_spec
            self.ser.baudrate = 9600
        try:
            for attempt in range(self.bring_up_attempts):
                try:
                    self.bring_up()
                    break
                except (AuroraTimeout, P.AuroraProtocolError, P.AuroraDeviceError) as e:
                    # a reply lost to line noise: start again from the reset
                    self.last_error = f"bring-up attempt {attempt + 1}: {e}"
                    log.warning("aurora: %s", self.last_error)
            else:
                raise AuroraBringUpError(f"bring-up failed {self.bring_up_attempts} times; last: {self.last_error}")
        except BaseException:
            self.close()
            raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="aurora-reader", daemon=True)
        self._thread.start()
        return self

    def close(self):
        """Stop streaming, stop tracking, restore 9600 baud, close the port. Safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=max(2.0, 3 * self.timeout_for("TX")))
        self._thread = None
        if self.ser is not None:
            with self._io:
                if self.state in ("tracking", "setup", "recovering", "reconnecting", "failed"):
                    for name, params in (("TSTOP", ""), ("COMM", "00000")):
                        try:
                            self.command(name, params, timeout=min(self.timeout_for(name), 1.0))
                            if name == "COMM":
                                time.sleep(self.timeouts["comm_settle"])
                                self.ser.baudrate = 9600
                        except (P.AuroraDeviceError, P.AuroraProtocolError, AuroraTimeout, *SERIAL_IO_ERRORS) as e:
                            log.debug("close: %s failed: %s", name, e)
                if self._owns_port:
                    try:
                        self.ser.close()
                    except SERIAL_IO_ERRORS:
                        pass
        self.state = "closed"

    # ------------------------------------------------------------ commands
    def timeout_for(self, name: str) -> float:
        """Reply time-out (s) of command ``name`` from the table."""
        return self.timeouts.get(name, self.timeouts["default"])

    def _read_frame(self, timeout: float) -> P.Frame:
        """Next valid reply from the stream; corrupted spans are counted and skipped."""
        deadline = time.monotonic() + timeout
        corrupted = None
        while True:
            events = self._pending_events
            while events:
                ev = events.popleft()
                if isinstance(ev, P.Frame):
                    return ev
                if isinstance(ev, P.AuroraCrcError):
                    self.stats["crc_errors"] += 1
                else:
                    self.stats["protocol_errors"] += 1
                self.last_error = str(ev)
                # the awaited reply was probably this corrupted one: wait only as long as
                # a further reply could take to arrive, then let the caller retry
                grace = 0.01 + 2000.0 / max(self.ser.baudrate, 1)
                if time.monotonic() + grace < deadline:
                    deadline = time.monotonic() + grace
                    corrupted = ev
            if self._stop.is_set() and threading.current_thread() is self._thread:
                raise AuroraTimeout("driver closing")      # close() waits for this thread: do not block it
            if time.monotonic() >= deadline:
                if corrupted is not None:
                    raise corrupted
                raise AuroraTimeout(f"no valid reply within {timeout:.3f} s")
            n = self.ser.in_waiting
            data = self.ser.read(n if n > 0 else 1)
            if data:
                before = self._scanner.discarded_bytes
                events.extend(self._scanner.feed(data))
                self.stats["discarded_bytes"] += self._scanner.discarded_bytes - before


    def _flush_input(self):
        self.ser.reset_input_buffer()
        self._scanner.reset()
        self._pending_events = deque()

    def command(self, name: str, params: str = "", timeout: float | None = None, expect_binary: bool = False):
        """Send one command, return the reply text (or BX body). Raises AuroraDeviceError on ERRORxx.

        A ``RESET`` reply to any other command means the device reset itself: it raises
        AuroraBringUpError after counting it.
        """
        timeout = self.timeout_for(name) if timeout is None else timeout
        with self._io:
            self._flush_input()
            self.ser.write(P.encode_command(name, params))
            while True:
                frame = self._read_frame(timeout)
                if frame.binary:
                    if expect_binary:
                        return frame.payload
                    self.stats["protocol_errors"] += 1
                    continue
                st = P.classify_reply(frame.payload)
                if st.kind == "ERROR":
                    self.stats["device_errors"] += 1
                    raise P.AuroraDeviceError(st.code, f"{name}:{params}")
                if st.kind == "RESET" and name != "RESET":
                    self.stats["resets_seen"] += 1
                    raise AuroraBringUpError(f"device reset while answering {name}")
                if st.kind == "WARNING":
                    log.warning("%s:%s -> WARNING%02X %s", name, params, st.code, P.WARNING_CODES.get(st.code, ""))
                return frame.payload

    # ------------------------------------------------------------- bring-up
    def _reset(self):
        """Reset the device to 9600 baud: a break first, then the RESET command at likely rates."""
        with self._io:
            self.ser.baudrate = 9600
            self._flush_input()
            try:
                # drop unsent bytes first; on the emulator's pty (which carries no break)
                # this flush stands for the break
                self.ser.reset_output_buffer()
                self.ser.send_break(0.25)
                frame = self._read_frame(self.timeouts["break"])
                if not frame.binary and P.classify_reply(frame.payload).kind == "RESET":
                    return "break"
            except (AuroraTimeout, OSError, P.AuroraProtocolError):
                pass
            likely = (9600, self.baudrate)
            for baud in dict.fromkeys(likely + RESET_BAUD_CANDIDATES):
                self.ser.baudrate = baud
                try:
                    self.ser.write(b"\r")  # terminate whatever half line the device holds
                    time.sleep(0.01)
                    self.command("RESET", "0", timeout=self.timeout_for("RESET") if baud in likely
                                 else self.timeouts["probe"])
                    self.ser.baudrate = 9600
                    return f"RESET command at {baud}"
                except (AuroraTimeout, P.AuroraDeviceError, P.AuroraProtocolError):
                    continue
            self.ser.baudrate = 9600
            raise AuroraBringUpError("device answered neither a serial break nor a RESET command at any baud rate")

    def bring_up(self):
        """Reset, INIT, COMM, VER, enable every tool, TSTART."""
        with self._io:
            self.state = "setup"
            how = self._reset()
            log.info("aurora reset by %s", how)
            time.sleep(0.01)
            c = self._retrying
            c("INIT")
            if self.baudrate != 9600:
                self._comm(self.baudrate)
            self.version = c("VER", "4").decode("ascii", "replace")
            for h, _ in P.decode_phsr(c("PHSR", "01")):
                c("PHF", "%02X" % h)
            for _ in range(8):
                pending = P.decode_phsr(c("PHSR", "02"))
                if not pending:
                    break
                for h, _ in pending:
                    self._write_rom(h)
                    c("PINIT", "%02X" % h)
            for h, _ in P.decode_phsr(c("PHSR", "03")):
                c("PENA", "%02XD" % h)
            self.handles = sorted(h for h, _ in P.decode_phsr(c("PHSR", "04")))
            if not self.handles:
                raise AuroraBringUpError("no tool could be enabled (PHSR:04 lists none)")
            c("TSTART")
            self.state = "tracking"

    def _write_rom(self, handle: int):
        """PVWR the configured tool definition of this handle's port, in 64-byte blocks."""
        if not self.tool_roms:
            return
        loc = self._retrying("PHINF", "%02X0020" % handle).decode("ascii", "replace")
        port = loc[10:12]
        data = self.tool_roms.get(port)
        if data is None:
            return
        data = data + bytes(-len(data) % 64)
        for addr in range(0, len(data), 64):
            self._retrying("PVWR", "%02X%04X%s" % (handle, addr, data[addr:addr + 64].hex().upper()))
        log.info("aurora: tool definition (%d bytes) written to port %s (handle 0x%02X)", len(data), port, handle)

    # device errors that mean "your command arrived damaged": safe to resend
    _GARBLED = (P.ERR_INVALID_COMMAND, P.ERR_TOO_LONG, P.ERR_TOO_SHORT, P.ERR_BAD_CRC)

    def _retrying(self, name: str, params: str = "", tries: int = 4):
        """``command`` for idempotent setup commands, resent when the line damaged it or its reply."""
        for k in range(tries):
            try:
                return self.command(name, params)
            except (AuroraTimeout, P.AuroraProtocolError) as e:
                err = e
            except P.AuroraDeviceError as e:
                if e.code not in self._GARBLED:
                    raise
                err = e
            log.info("aurora: %s:%s retry %d (%s)", name, params, k + 1, err)
        raise err

    def _comm(self, baud: int):
        """COMM to ``baud`` on both ends. If the OKAY is lost, find out which rate the device is at."""
        old = self.ser.baudrate
        for _ in range(4):
            try:
                self.command("COMM", "%X0000" % P.BAUD_TO_CODE[baud])
                time.sleep(self.timeouts["comm_settle"])
                self.ser.baudrate = baud
                return
            except (AuroraTimeout, P.AuroraProtocolError, P.AuroraDeviceError) as e:
                log.info("aurora: COMM reply lost (%s); probing", e)
            for rate in (baud, old):
                self.ser.baudrate = rate
                try:
                    self.ser.write(b"\r")
                    time.sleep(0.005)
                    self._retrying("VER", "4", tries=2)
                    if rate == baud:
                        return
                    break
                except (AuroraTimeout, P.AuroraProtocolError, P.AuroraDeviceError):
                    continue
        raise AuroraBringUpError(f"could not change the baud rate to {baud}")

    # ------------------------------------------------------------ streaming
    def poll(self) -> list[Pose]:
        """One TX/BX exchange; returns the poses of that reply (all tools)."""
        opt = "%04X" % self.reply_option
        reply = self.command("BX" if self.binary else "TX", opt, expect_binary=self.binary)
        try:
            frame = (P.decode_bx_body if self.binary else P.decode_tx)(reply, self.reply_option)
        except P.AuroraProtocolError:
            self.stats["protocol_errors"] += 1
            raise
        t = time.monotonic()
        self.stats["polls"] += 1
        if frame.system_status != self.system_status:
            if frame.system_status & ~(P.SYS_PORT_OCCUPIED | P.SYS_PORT_UNOCCUPIED):
                log.warning("aurora: system status 0x%04X (%s)", frame.system_status,
                            P.describe_bits(frame.system_status, P.SYSTEM_STATUS_TEXT))
            self.system_status = frame.system_status
        return [Pose.from_sample(s, t, frame.system_status) for s in frame.samples]

    def _publish(self, poses: list[Pose]):
        fresh = []
        with self._new:
            for p in poses:
                old = self._latest.get(p.handle)
                if old is not None and p.frame_number is not None and old.frame_number == p.frame_number:
                    continue
                self._latest[p.handle] = p
                self.history.append(p)
                fresh.append(p)
            if fresh:
                self.stats["frames"] += 1
                self._new.notify_all()
        for p in fresh:
            for fn in self._listeners:
                fn(p)

    def add_listener(self, fn):
        """Call ``fn(pose)`` from the reader thread for every new pose."""
        self._listeners.append(fn)

    def latest(self, handle: int | None = None) -> Pose | None:
        """Newest pose of ``handle`` (default: the first enabled tool), or None."""
        with self._data:
            if handle is None:
                if not self.handles:
                    return None
                handle = self.handles[0]
            return self._latest.get(handle)

    def wait_for_pose(self, timeout: float = 1.0, after_frame: int | None = None, handle: int | None = None):
        """Block until a pose newer than ``after_frame`` exists for ``handle``; return it or None."""
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                h = handle if handle is not None else (self.handles[0] if self.handles else None)
                p = self._latest.get(h)
                if p is not None and (after_frame is None or (p.frame_number or 0) > after_frame):
                    return p
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._new.wait(left)

    def _reconnect(self):
        """Close the lost port and reopen it by path until it is back or the time is up."""
        self.state = "reconnecting"
        log.warning("aurora: serial port lost (%s); reopening %s", self.last_error, self.reopen_path)
        with self._io:
            try:
                self.ser.close()
            except SERIAL_IO_ERRORS:
                pass
            deadline = time.monotonic() + self.reconnect_timeout_s
            while not self._stop.is_set():
                try:
                    self.ser = open_serial_port(self.reopen_path)
                    self._flush_input()
                    self.stats["reconnects"] += 1
                    log.warning("aurora: port %s reopened", self.reopen_path)
                    return
                except AuroraPortError as e:
                    if time.monotonic() > deadline:
                        raise AuroraBringUpError(f"port did not come back within {self.reconnect_timeout_s:.0f} s: "
                                                 f"{e}") from None
                self._stop.wait(0.25)
            raise AuroraBringUpError("closed while reconnecting")

    def _run(self):
        failures = 0
        recoveries = 0
        port_lost = False
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                self._publish(self.poll())
                failures = 0
                recoveries = 0
            except AuroraTimeout as e:
                self.stats["timeouts"] += 1
                self.last_error = str(e)
                failures += 1
            except AuroraBringUpError as e:
                self.last_error = str(e)
                failures = self.max_consecutive_failures
            except (P.AuroraProtocolError, P.AuroraDeviceError) as e:
                self.stats["failed_polls"] += 1
                self.last_error = str(e)
                failures += 1
            except SERIAL_IO_ERRORS as e:
                self.last_error = f"serial I/O error: {e}"
                failures = self.max_consecutive_failures
                port_lost = True
            if failures >= self.max_consecutive_failures and not self._stop.is_set():
                if recoveries >= self.max_recoveries:
                    self.state = "failed"
                    log.error("aurora: giving up after %d recoveries: %s", recoveries, self.last_error)
                    return
                recoveries += 1
                self.stats["recoveries"] += 1
                self.state = "recovering"
                log.warning("aurora: recovering (%s)", self.last_error)
                try:
                    if port_lost and self.reopen_path is not None:
                        self._reconnect()
                    port_lost = False
                    self.bring_up()
                    failures = 0
                    log.warning("aurora: tracking again after %s", self.last_error)
                except SERIAL_IO_ERRORS as e:
                    self.last_error = f"recovery failed: serial I/O error: {e}"
                    self.state = "recovering"
                    port_lost = True
                except (AuroraBringUpError, AuroraTimeout, P.AuroraProtocolError, P.AuroraDeviceError) as e:
                    self.last_error = f"recovery failed: {e}"
                    self.state = "recovering"
                continue
            left = self.poll_period_s - (time.monotonic() - t0)
            if left > 0:
                self._stop.wait(left)
