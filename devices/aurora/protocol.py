"""NDI Combined API, as spoken by an NDI Aurora over a serial line.

Pure functions and small value types; no I/O. Used by both the driver
(``driver.py``) and the device emulator (``emulator.py``).

Wire facts implemented here (sources: NDI Combined API as implemented by the
public ``ndicapi`` client library, PlusToolkit/ndicapi, and DESIGN.md section 6):

* Commands: ``NAME:params<CRC16>\\r`` (CRC over ``NAME:params``) or
  ``NAME params\\r`` (space form, no CRC).
* Every ASCII reply is ``text<CRC16>\\r`` with the CRC as 4 upper-case hex
  digits over ``text``.  CRC-16/ARC: reflected polynomial 0xA001, init 0.
* ``OKAY``, ``ERRORxx`` and ``WARNINGxx`` (xx = two hex digits).
* ``TX`` replies (text): number of handles (2 hex), then per handle: handle
  (2 hex) and ``UNOCCUPIED``, ``MISSING``, ``DISABLED`` or a 51-character
  transform, then port status (8 hex) and frame number (8 hex), then ``\\n``;
  finally the system status (4 hex).  ``UNOCCUPIED`` is also accepted with
  the port status alone or with nothing after it (older firmware and
  emulators), so one unplugged sensor never makes a whole reply unreadable.  A transform is q0 qx qy qz (sign + 5
  digits, 4 implied decimals), tx ty tz in mm (sign + 6 digits, 2 implied
  decimals) and the RMS error in mm (sign + 5 digits, 4 implied decimals).
* ``BX`` replies (binary, little-endian): start sequence 0xA5C4, reply length
  (uint16, body bytes), header CRC (uint16, over the first 4 bytes); body:
  handle count (uint8), per handle: handle (uint8), handle status (uint8:
  0x01 valid, 0x02 missing, 0x04 disabled); valid: 8 float32 (q0 qx qy qz, tx
  ty tz in mm, RMS error in mm); valid or missing: port status (uint32) and
  frame number (uint32); finally the system status (uint16); then the body CRC
  (uint16, over the body).
* Reply option bits for TX/BX: 0x0001 transforms, 0x0800 "transformations not
  normally reported" (an Aurora then reports the transform of a sensor that is
  out of the characterised volume instead of ``MISSING``; the port status still
  carries the out-of-volume bit).  0x0801 = both.

Units on the wire are millimetres; conversion to metres happens in the driver.

The only exception any decoder in this module raises is
:class:`AuroraProtocolError` (a ``ValueError``), whatever the input bytes.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

# ---------------------------------------------------------------------------
# Errors


class AuroraProtocolError(ValueError):
    """Malformed, truncated or corrupted data on the wire.

    The one exception type raised by the decoders of this module.
    ``where`` names the part of the message that was wrong.
    """

    def __init__(self, message: str, where: str = "", data: bytes = b""):
        self.where = where
        self.data = bytes(data[:80])
        text = f"{where}: {message}" if where else message
        if data:
            text += f" (data {self.data!r})"
        super().__init__(text)


class AuroraCrcError(AuroraProtocolError):
    """A reply (or command) whose CRC16 does not match its contents."""


class AuroraDeviceError(RuntimeError):
    """The device answered ``ERRORxx``; ``code`` is the integer xx."""

    def __init__(self, code: int, command: str = ""):
        self.code = code
        self.command = command
        super().__init__(f"{command or 'command'} -> ERROR{code:02X}: {error_text(code)}")


# Device error codes (``ERRORxx``), meanings as in the NDI Combined API guide
# (text as carried by the public ndicapi client, ndiErrorString()).
ERROR_CODES: dict[int, str] = {
    0x01: "Invalid command",
    0x02: "Command too long",
    0x03: "Command too short",
    0x04: "Invalid CRC calculated for command",
    0x05: "Time-out on command execution",
    0x06: "Unable to set up new communication parameters",
    0x07: "Incorrect number of command parameters",
    0x08: "Invalid port handle selected",
    0x09: "Invalid tracking priority selected (must be S, D or B)",
    0x0A: "Invalid LED selected",
    0x0B: "Invalid LED state selected (must be B, F or S)",
    0x0C: "Command is invalid while in the current mode",
    0x0D: "No tool assigned to the selected port handle",
    0x0E: "Selected port handle not initialized",
    0x0F: "Selected port handle not enabled",
    0x10: "System not initialized",
    0x11: "Unable to stop tracking",
    0x12: "Unable to start tracking",
    0x13: "Unable to initialize Tool-in-Port",
    0x14: "Invalid Position Sensor or Field Generator characterization parameters",
    0x15: "Unable to initialize the Measurement System",
    0x16: "Unable to start diagnostic mode",
    0x17: "Unable to stop diagnostic mode",
    0x18: "Unable to determine environmental infrared or magnetic interference",
    0x19: "Unable to read device's firmware version information",
    0x1A: "Internal Measurement System error",
    0x1B: "Unable to initialize for environmental infrared diagnostics",
    0x1C: "Unable to set marker firing signature",
    0x1D: "Unable to search for SROM IDs",
    0x1E: "Unable to read SROM data",
    0x1F: "Unable to write SROM data",
    0x20: "Unable to select SROM",
    0x21: "Unable to perform tool current test",
    0x22: "Unable to find camera parameters for the wavelength of a tool enabled for tracking",
    0x23: "Command parameter out of range",
    0x24: "Unable to select parameters by volume",
    0x25: "Unable to determine Measurement System supported features list",
    0x28: "SCU hardware has changed state; a card has been removed or added",
    0x29: "Main processor firmware corrupt",
    0x2A: "No memory available for dynamic allocation (heap is full)",
    0x2B: "Requested handle has not been allocated",
    0x2C: "Requested handle has become unoccupied",
    0x2D: "All handles have been allocated",
    0x2E: "Invalid port description",
    0x2F: "Requested port already assigned to a port handle",
    0x30: "Invalid input or output state",
    0xF1: "Too much environmental infrared",
    0xF4: "Unable to erase Flash EPROM",
    0xF5: "Unable to write Flash EPROM",
    0xF6: "Unable to read Flash EPROM",
}

# Symbolic names for the codes used by the driver and the emulator.
ERR_INVALID_COMMAND = 0x01
ERR_TOO_LONG = 0x02
ERR_TOO_SHORT = 0x03
ERR_BAD_CRC = 0x04
ERR_COMM_FAIL = 0x06
ERR_PARAM_COUNT = 0x07
ERR_INVALID_PORT = 0x08
ERR_INVALID_MODE = 0x09
ERR_BAD_MODE = 0x0C
ERR_NO_TOOL = 0x0D
ERR_PORT_NOT_INIT = 0x0E
ERR_NOT_INITIALIZED = 0x10
ERR_PARAM_RANGE = 0x23

WARNING_CODES: dict[int, str] = {
    0x01: "Possible hardware fault",
    0x02: "The tool violates unique geometry rules",
    0x03: "The tool conflicts with a unique geometry tool already enabled",
}


def error_text(code: int) -> str:
    """Meaning of a device ``ERRORxx`` code (``'Unrecognized error code'`` if unknown)."""
    return ERROR_CODES.get(code, "Unrecognized error code")


# ---------------------------------------------------------------------------
# Constants

BAUD_CODES: dict[int, int] = {0: 9600, 1: 14400, 2: 19200, 3: 38400, 4: 57600,
                              5: 115200, 6: 921600, 7: 1228739, 0xA: 230400}
BAUD_TO_CODE: dict[int, int] = {v: k for k, v in BAUD_CODES.items()}

# TX/BX reply option bits
REPLY_TRANSFORMS = 0x0001
REPLY_NOT_NORMALLY_REPORTED = 0x0800

# Port status bits (TX/BX port status, 32 bits)
PORT_OCCUPIED = 0x01
PORT_SWITCH1 = 0x02
PORT_SWITCH2 = 0x04
PORT_SWITCH3 = 0x08
PORT_INITIALIZED = 0x10
PORT_ENABLED = 0x20
PORT_OUT_OF_VOLUME = 0x40
PORT_PARTIALLY_OUT_OF_VOLUME = 0x80

# System status bits (TX/BX, 16 bits; names as in the public ndicapi client)
SYS_COMM_SYNC_ERROR = 0x0001
SYS_TOO_MUCH_EXTERNAL_INFRARED = 0x0002
SYS_COMM_CRC_ERROR = 0x0004
SYS_PROCESSING_EXCEPTION = 0x0008    # "recoverable system processing exception"
SYS_HARDWARE_FAILURE = 0x0010        # e.g. a field generator fault
SYS_HARDWARE_CHANGE = 0x0020
SYS_PORT_OCCUPIED = 0x0040
SYS_PORT_UNOCCUPIED = 0x0080

SYSTEM_STATUS_TEXT = {
    SYS_COMM_SYNC_ERROR: "communication synchronisation error",
    SYS_TOO_MUCH_EXTERNAL_INFRARED: "too much external infrared",
    SYS_COMM_CRC_ERROR: "system CRC error",
    SYS_PROCESSING_EXCEPTION: "recoverable system processing exception",
    SYS_HARDWARE_FAILURE: "hardware failure (field generator or system control unit)",
    SYS_HARDWARE_CHANGE: "hardware configuration changed",
    SYS_PORT_OCCUPIED: "a port became occupied",
    SYS_PORT_UNOCCUPIED: "a port became unoccupied",
}
#: system status bits that make every measurement of the frame untrustworthy
SYSTEM_FAULT_BITS = SYS_PROCESSING_EXCEPTION | SYS_HARDWARE_FAILURE

PORT_STATUS_TEXT = {
    PORT_OCCUPIED: "occupied", PORT_SWITCH1: "switch 1", PORT_SWITCH2: "switch 2", PORT_SWITCH3: "switch 3",
    PORT_INITIALIZED: "initialised", PORT_ENABLED: "enabled", PORT_OUT_OF_VOLUME: "out of volume",
    PORT_PARTIALLY_OUT_OF_VOLUME: "partially out of volume",
}


def describe_bits(bits: int, names: dict) -> str:
    """Comma-separated names of the set ``bits`` (unknown bits as hex); ``"none"`` if none."""
    out = [text for bit, text in names.items() if bits & bit]
    rest = bits & ~sum(names)
    if rest:
        out.append(f"0x{rest:X}")
    return ", ".join(out) or "none"


# BX handle status
HANDLE_VALID = 0x01
HANDLE_MISSING = 0x02
HANDLE_DISABLED = 0x04

# Sample status names used in decoded frames
VALID = "valid"
MISSING = "missing"
DISABLED = "disabled"
UNOCCUPIED = "unoccupied"

BX_START = 0xA5C4
BX_START_BYTES = struct.pack("<H", BX_START)  # b"\xc4\xa5"

MAX_COMMAND_LENGTH = 2048  # longest command line accepted by the emulator

# ---------------------------------------------------------------------------
# CRC


def _make_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_CRC_TABLE = _make_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/ARC (reflected poly 0xA001, init 0, no final xor) of ``data``."""
    for b in data:
        crc = (crc >> 8) ^ _CRC_TABLE[(crc ^ b) & 0xFF]
    return crc


def crc_hex(data: bytes) -> bytes:
    """CRC16 of ``data`` as 4 upper-case ASCII hex digits."""
    return b"%04X" % crc16(data)


_HEX_DIGITS = frozenset(b"0123456789ABCDEFabcdef")


def parse_crc_field(field: bytes) -> int | None:
    """The CRC of a 4-character field, or None unless it is exactly four hex digits
    (``int(..., 16)`` alone would take " 0A5", "+0A5" or "0_A5")."""
    if len(field) != 4 or not all(b in _HEX_DIGITS for b in field):
        return None
    return int(field, 16)


# ---------------------------------------------------------------------------
# Commands


def encode_command(name: str, params: str = "", use_crc: bool = True) -> bytes:
    """Encode a command line.

    ``use_crc=True`` gives ``NAME:params<CRC>\\r``; otherwise ``NAME params\\r``
    (``NAME\\r`` if there are no params).
    """
    if not name or not name.isalnum() or not name.isupper() and not name.isdigit():
        raise ValueError(f"command name must be upper-case alphanumeric, got {name!r}")
    if any(c in params for c in "\r\n"):
        raise ValueError(f"command parameters must not contain CR/LF: {params!r}")
    if use_crc:
        body = f"{name}:{params}".encode("ascii")
        return body + crc_hex(body) + b"\r"
    if params:
        return f"{name} {params}\r".encode("ascii")
    return f"{name}\r".encode("ascii")


@dataclass(frozen=True)
class Command:
    """A parsed command line: name, parameter text, and whether it carried a CRC."""

    name: str
    params: str
    had_crc: bool


def parse_command(line: bytes) -> Command:
    """Parse one command line (without or with its trailing CR), as a device does.

    Raises :class:`AuroraProtocolError` whose ``where`` is the device error code
    to answer with: ``'01'`` invalid command, ``'04'`` bad CRC.
    """
    if line.endswith(b"\r"):
        line = line[:-1]
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise AuroraProtocolError("non-ASCII command", "01", line) from None
    if not text:
        raise AuroraProtocolError("empty command", "01", line)
    i = 0
    while i < len(text) and (text[i].isupper() or text[i].isdigit()) and text[i].isascii():
        i += 1
    name = text[:i]
    if not name:
        raise AuroraProtocolError("no command name", "01", line)
    rest = text[i:]
    if rest.startswith(":"):
        if len(rest) < 5:
            raise AuroraProtocolError("':' form without CRC", "04", line)
        body, crc_text = text[:-4], text[-4:]
        crc = parse_crc_field(crc_text.encode("ascii"))
        if crc is None:
            raise AuroraProtocolError("CRC is not four hex digits", "04", line)
        if crc != crc16(body.encode("ascii")):
            raise AuroraProtocolError("CRC mismatch", "04", line)
        return Command(name, body[i + 1:], True)
    if rest.startswith(" "):
        return Command(name, rest[1:], False)
    if rest == "":
        return Command(name, "", False)
    raise AuroraProtocolError("bad separator after command name", "01", line)


# ---------------------------------------------------------------------------
# ASCII replies


def encode_reply(text: bytes | str) -> bytes:
    """``text<CRC>\\r`` as the device sends it."""
    if isinstance(text, str):
        text = text.encode("ascii")
    return text + crc_hex(text) + b"\r"


def check_reply(frame: bytes) -> bytes:
    """Verify the CRC of an ASCII reply frame; return its text without CRC/CR."""
    if frame.endswith(b"\r"):
        frame = frame[:-1]
    if len(frame) < 4:
        raise AuroraProtocolError("reply shorter than its CRC", "reply", frame)
    text, crc_text = frame[:-4], frame[-4:]
    crc = parse_crc_field(crc_text)
    if crc is None:
        raise AuroraCrcError("CRC field is not four hex digits", "reply", frame)
    if crc != crc16(text):
        raise AuroraCrcError("CRC mismatch", "reply", frame)
    return text


@dataclass(frozen=True)
class StatusReply:
    """Classification of a reply text: kind is 'OKAY', 'ERROR', 'WARNING', 'RESET' or 'DATA'."""

    kind: str
    code: int = 0
    text: bytes = b""


def classify_reply(text: bytes) -> StatusReply:
    """Classify a CRC-checked reply text."""
    for kind in (b"ERROR", b"WARNING"):
        if text.startswith(kind):
            digits = text[len(kind):len(kind) + 2]
            try:
                code = int(digits.decode("ascii"), 16)
            except (UnicodeDecodeError, ValueError):
                raise AuroraProtocolError("error code is not 2 hex digits", kind.decode(), text) from None
            if len(digits) != 2:
                raise AuroraProtocolError("error code is not 2 hex digits", kind.decode(), text)
            return StatusReply(kind.decode(), code, text)
    if text == b"OKAY":
        return StatusReply("OKAY", 0, text)
    if text == b"RESET":
        return StatusReply("RESET", 0, text)
    return StatusReply("DATA", 0, text)


# ---------------------------------------------------------------------------
# Tool samples and frames


@dataclass(frozen=True)
class ToolSample:
    """One port handle's entry in a TX/BX reply (device units: mm).

    ``status`` is one of VALID, MISSING, DISABLED, UNOCCUPIED. ``quaternion``
    (q0, qx, qy, qz) and ``position_mm`` and ``rms_error_mm`` are None unless a
    transform was reported.
    """

    handle: int
    status: str
    quaternion: tuple[float, float, float, float] | None = None
    position_mm: tuple[float, float, float] | None = None
    rms_error_mm: float | None = None
    port_status: int = 0
    frame_number: int | None = None

    @property
    def out_of_volume(self) -> bool:
        return bool(self.port_status & PORT_OUT_OF_VOLUME)

    @property
    def partially_out_of_volume(self) -> bool:
        return bool(self.port_status & PORT_PARTIALLY_OUT_OF_VOLUME)


@dataclass(frozen=True)
class TrackingFrame:
    """A decoded TX or BX reply."""

    samples: tuple[ToolSample, ...]
    system_status: int = 0
    tools: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        self.tools.update({s.handle: s for s in self.samples})


def _fmt_signed(value: float, digits: int, decimals: int, where: str) -> str:
    scaled = round(value * 10 ** decimals)
    limit = 10 ** digits - 1
    if abs(scaled) > limit:
        raise ValueError(f"{where}={value} does not fit the TX field ({digits} digits)")
    return ("+" if scaled >= 0 else "-") + str(abs(scaled)).zfill(digits)


def _parse_signed(text: str, digits: int, decimals: int, where: str) -> float:
    if len(text) != digits + 1 or text[0] not in "+-" or not text[1:].isdigit() or not text[1:].isascii():
        raise AuroraProtocolError(f"expected sign and {digits} digits", where, text.encode("latin-1"))
    value = int(text[1:]) / 10 ** decimals
    return -value if text[0] == "-" else value


def _parse_hex(text: str, n: int, where: str) -> int:
    if len(text) != n:
        raise AuroraProtocolError(f"expected {n} hex digits", where, text.encode("latin-1"))
    try:
        if not all(c in "0123456789ABCDEFabcdef" for c in text):
            raise ValueError
        return int(text, 16)
    except ValueError:
        raise AuroraProtocolError(f"expected {n} hex digits", where, text.encode("latin-1")) from None


TRANSFORM_CHARS = 51


def encode_transform_text(q, p_mm, err_mm) -> str:
    """The 51-character TX transform field."""
    return ("".join(_fmt_signed(v, 5, 4, "quaternion") for v in q)
            + "".join(_fmt_signed(v, 6, 2, "position_mm") for v in p_mm)
            + _fmt_signed(err_mm, 5, 4, "rms_error_mm"))


def encode_tx(samples, system_status: int = 0, mode: int = 0x0001) -> bytes:
    """TX reply text (without CRC) for ``samples`` (ToolSample, device units)."""
    out = ["%02X" % len(samples)]
    for s in samples:
        out.append("%02X" % s.handle)
        if s.status == UNOCCUPIED:
            out.append("UNOCCUPIED")
        elif s.status == DISABLED:
            out.append("DISABLED")
        elif s.status == MISSING or s.quaternion is None:
            out.append("MISSING")
        else:
            out.append(encode_transform_text(s.quaternion, s.position_mm, s.rms_error_mm or 0.0))
        out.append("%08X%08X\n" % (s.port_status, s.frame_number or 0))
    out.append("%04X" % system_status)
    return "".join(out).encode("ascii")


def decode_tx(text: bytes, mode: int = 0x0001) -> TrackingFrame:
    """Decode a CRC-checked TX reply text (reply option ``mode``, transforms bit required)."""
    if not mode & REPLY_TRANSFORMS:
        raise AuroraProtocolError("only reply options with 0x0001 are decoded", "TX mode")
    try:
        s = text.decode("ascii")
    except UnicodeDecodeError:
        raise AuroraProtocolError("non-ASCII TX reply", "TX", text) from None
    n = _parse_hex(s[0:2], 2, "TX handle count")
    lines = s[2:].split("\n")
    if len(lines) != n + 1:
        raise AuroraProtocolError(f"expected {n} handle records and the system status, got {len(lines)} lines",
                                  "TX", text)
    samples = []
    for k, line in enumerate(lines[:-1]):
        where = f"TX handle record {k}"
        handle = _parse_hex(line[0:2], 2, where + " handle")
        body = line[2:]
        if body.startswith("UNOCCUPIED"):
            tail = body[10:]
            if len(tail) not in (0, 8, 16):
                raise AuroraProtocolError("bad UNOCCUPIED record", where, line.encode())
            ps = _parse_hex(tail[:8], 8, where + " port status") if tail else 0
            fn = _parse_hex(tail[8:], 8, where + " frame") if len(tail) == 16 else None
            samples.append(ToolSample(handle, UNOCCUPIED, port_status=ps, frame_number=fn))
            continue
        if body.startswith("DISABLED"):
            tail = body[8:]
            if tail == "":
                samples.append(ToolSample(handle, DISABLED))
                continue
            if len(tail) != 16:
                raise AuroraProtocolError("bad DISABLED record", where, line.encode())
            samples.append(ToolSample(handle, DISABLED, port_status=_parse_hex(tail[:8], 8, where + " port status"),
                                      frame_number=_parse_hex(tail[8:], 8, where + " frame")))
            continue
        if body.startswith("MISSING"):
            tail = body[7:]
            if len(tail) != 16:
                raise AuroraProtocolError("bad MISSING record length", where, line.encode())
            samples.append(ToolSample(handle, MISSING, port_status=_parse_hex(tail[:8], 8, where + " port status"),
                                      frame_number=_parse_hex(tail[8:], 8, where + " frame")))
            continue
        if len(body) != TRANSFORM_CHARS + 16:
            raise AuroraProtocolError(f"transform record must be {TRANSFORM_CHARS + 16} characters, got {len(body)}",
                                      where, line.encode())
        q = tuple(_parse_signed(body[6 * i:6 * i + 6], 5, 4, where + " quaternion") for i in range(4))
        p = tuple(_parse_signed(body[24 + 7 * i:31 + 7 * i], 6, 2, where + " position") for i in range(3))
        err = _parse_signed(body[45:51], 5, 4, where + " rms error")
        samples.append(ToolSample(handle, VALID, q, p, err,
                                  port_status=_parse_hex(body[51:59], 8, where + " port status"),
                                  frame_number=_parse_hex(body[59:67], 8, where + " frame")))
    system_status = _parse_hex(lines[-1], 4, "TX system status")
    return TrackingFrame(tuple(samples), system_status)


# ---------------------------------------------------------------------------
# BX (binary)

BX_HEADER_SIZE = 6


def encode_bx(samples, system_status: int = 0, mode: int = 0x0001) -> bytes:
    """Complete BX reply (header, body, body CRC) for ``samples``."""
    body = bytearray([len(samples)])
    for s in samples:
        if s.status == DISABLED:
            body += bytes([s.handle, HANDLE_DISABLED])
            continue
        if s.status == VALID and s.quaternion is not None:
            body += bytes([s.handle, HANDLE_VALID])
            body += struct.pack("<8f", *s.quaternion, *s.position_mm, s.rms_error_mm or 0.0)
        else:
            body += bytes([s.handle, HANDLE_MISSING])
        body += struct.pack("<II", s.port_status, s.frame_number or 0)
    body += struct.pack("<H", system_status)
    head = BX_START_BYTES + struct.pack("<H", len(body))
    head += struct.pack("<H", crc16(head))
    return bytes(head) + bytes(body) + struct.pack("<H", crc16(bytes(body)))


def bx_header_length(header: bytes) -> int:
    """Check a 6-byte BX header (start sequence, header CRC); return the body length."""
    if len(header) < BX_HEADER_SIZE:
        raise AuroraProtocolError("BX header truncated", "BX header", header)
    start, length, hcrc = struct.unpack("<HHH", header[:6])
    if start != BX_START:
        raise AuroraProtocolError("BX start sequence is not 0xA5C4", "BX header", header)
    if hcrc != crc16(header[:4]):
        raise AuroraCrcError("BX header CRC mismatch", "BX header", header)
    return length


def check_bx(frame: bytes) -> bytes:
    """Verify a complete BX reply (header and body CRCs); return the body."""
    length = bx_header_length(frame)
    if len(frame) != BX_HEADER_SIZE + length + 2:
        raise AuroraProtocolError(f"BX reply length {len(frame)} != header-declared {BX_HEADER_SIZE + length + 2}",
                                  "BX", frame)
    body = frame[BX_HEADER_SIZE:BX_HEADER_SIZE + length]
    (bcrc,) = struct.unpack("<H", frame[-2:])
    if bcrc != crc16(body):
        raise AuroraCrcError("BX body CRC mismatch", "BX body", frame)
    return body


def decode_bx_body(body: bytes, mode: int = 0x0001) -> TrackingFrame:
    """Decode a CRC-checked BX body (reply option ``mode``, transforms bit required)."""
    if not mode & REPLY_TRANSFORMS:
        raise AuroraProtocolError("only reply options with 0x0001 are decoded", "BX mode")
    if len(body) < 3:
        raise AuroraProtocolError("BX body truncated", "BX body", body)
    n = body[0]
    pos = 1
    samples = []
    for k in range(n):
        where = f"BX handle record {k}"
        if pos + 2 > len(body):
            raise AuroraProtocolError("truncated", where, body)
        handle, hstat = body[pos], body[pos + 1]
        pos += 2
        if hstat == HANDLE_DISABLED:
            samples.append(ToolSample(handle, DISABLED))
            continue
        if hstat == HANDLE_VALID:
            if pos + 32 + 8 > len(body):
                raise AuroraProtocolError("truncated transform", where, body)
            v = struct.unpack_from("<8f", body, pos)
            pos += 32
            ps, fn = struct.unpack_from("<II", body, pos)
            pos += 8
            samples.append(ToolSample(handle, VALID, tuple(v[0:4]), tuple(v[4:7]), v[7], ps, fn))
        elif hstat == HANDLE_MISSING:
            if pos + 8 > len(body):
                raise AuroraProtocolError("truncated status", where, body)
            ps, fn = struct.unpack_from("<II", body, pos)
            pos += 8
            samples.append(ToolSample(handle, MISSING, port_status=ps, frame_number=fn))
        else:
            raise AuroraProtocolError(f"unknown handle status 0x{hstat:02X}", where, body)
    if pos + 2 != len(body):
        raise AuroraProtocolError(f"{len(body) - pos} bytes where the 2-byte system status should end the body",
                                  "BX body", body)
    (system_status,) = struct.unpack_from("<H", body, pos)
    return TrackingFrame(tuple(samples), system_status)


# ---------------------------------------------------------------------------
# PHSR


def encode_phsr(entries) -> bytes:
    """PHSR reply text for (handle, status) pairs: count (2 hex) + handle (2 hex) + status (3 hex) each."""
    return ("%02X" % len(entries) + "".join("%02X%03X" % (h, st) for h, st in entries)).encode("ascii")


def decode_phsr(text: bytes) -> list[tuple[int, int]]:
    """Decode a PHSR reply text into (handle, port status) pairs."""
    try:
        s = text.decode("ascii")
    except UnicodeDecodeError:
        raise AuroraProtocolError("non-ASCII PHSR reply", "PHSR", text) from None
    n = _parse_hex(s[0:2], 2, "PHSR count")
    if len(s) != 2 + 5 * n:
        raise AuroraProtocolError(f"expected {2 + 5 * n} characters for {n} handles", "PHSR", text)
    return [(_parse_hex(s[2 + 5 * i:4 + 5 * i], 2, "PHSR handle"),
             _parse_hex(s[4 + 5 * i:7 + 5 * i], 3, "PHSR status")) for i in range(n)]


# ---------------------------------------------------------------------------
# Stream scanner (resynchronising)


@dataclass(frozen=True)
class Frame:
    """A complete, CRC-checked reply from the stream: ``binary`` BX body or ASCII text."""

    payload: bytes
    binary: bool


class ReplyScanner:
    """Split a byte stream into replies, verifying CRCs and resynchronising after garbage.

    ``feed(data)`` returns a list whose items are :class:`Frame` or
    :class:`AuroraProtocolError` (an item for each corrupted or garbage span);
    it never raises. ASCII replies end at CR; a BX reply begins with 0xC4 0xA5
    and its length comes from its (CRC-checked) header.
    """

    MAX_ASCII = 4096

    def __init__(self):
        self._buf = bytearray()
        self.discarded_bytes = 0

    def reset(self):
        self.discarded_bytes += len(self._buf)
        self._buf.clear()

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list:
        self._buf += data
        out: list = []
        buf = self._buf
        while buf:
            if buf[0] == 0xC4:
                if len(buf) < 2:
                    break
                if buf[1] == 0xA5:
                    if len(buf) < BX_HEADER_SIZE:
                        break
                    try:
                        length = bx_header_length(bytes(buf[:BX_HEADER_SIZE]))
                    except AuroraProtocolError as e:
                        out.append(e)
                        self._drop(1)
                        continue
                    total = BX_HEADER_SIZE + length + 2
                    if len(buf) < total:
                        break
                    frame = bytes(buf[:total])
                    try:
                        out.append(Frame(check_bx(frame), True))
                        del buf[:total]
                    except AuroraProtocolError as e:
                        out.append(e)
                        self._drop(1)
                    continue
            # ASCII: up to CR; a BX start inside means what came before is garbage
            cr = buf.find(b"\r")
            bx = buf.find(BX_START_BYTES, 1)
            if bx != -1 and (cr == -1 or bx < cr):
                out.append(AuroraProtocolError("garbage before a BX reply", "stream", bytes(buf[:bx])))
                self._drop(bx)
                continue
            if cr == -1:
                if len(buf) > self.MAX_ASCII:
                    out.append(AuroraProtocolError("no CR within the longest reply", "stream", bytes(buf[:80])))
                    self._drop(len(buf))
                break
            frame = bytes(buf[:cr + 1])
            del buf[:cr + 1]
            try:
                out.append(Frame(check_reply(frame), False))
            except AuroraProtocolError as e:
                self.discarded_bytes += len(frame)
                out.append(e)
        return out

    def _drop(self, n: int):
        del self._buf[:n]
        self.discarded_bytes += n
