"""NDI Combined API codec against independent references.

References: CRC vectors of DESIGN.md section 6; command/reply strings that the public
ndicapi client (PlusToolkit/ndicapi, ndicapi.cxx) sends and expects verbatim; the TX
field layout and scaling ndicapi uses to parse (ndiGetTXTransform: 6/6/6/6/7/7/7/6
characters, x1e-4 for quaternion and error, x1e-2 for mm); the BX layout of
ndiBXHelper, written here by hand with struct.
"""
import struct

import pytest
from hypothesis import given, settings, strategies as st

from catheter_drake.devices.aurora import protocol as P


@pytest.mark.parametrize("text,crc", [(b"OKAY", 0xA896), (b"RESET", 0xBE6F), (b"INIT:", 0xE3A5),
                                      (b"123456789", 0xBB3D)])
def test_crc16_design_vectors(text, crc):
    assert P.crc16(text) == crc


def test_command_and_reply_strings_used_by_ndicapi():
    # ndiSerialProbe writes "INIT:E3A5\r" and expects "OKAYA896\r"; a break gives "RESETBE6F\r"
    assert P.encode_command("INIT") == b"INIT:E3A5\r"
    assert P.encode_reply("OKAY") == b"OKAYA896\r"
    assert P.encode_reply("RESET") == b"RESETBE6F\r"
    # ndicapi's example exchange with a Polaris Vicra
    assert P.encode_command("GETINFO", "Features.Firmware.Version") == b"GETINFO:Features.Firmware.Version0492\r"
    reply = b"Features.Firmware.Version=007.000.012;3;1;0;12;;Current firmware revision number99A8\r"
    assert P.check_reply(reply).endswith(b"revision number")


def test_command_forms_and_parse():
    assert P.encode_command("TX", "0801", use_crc=False) == b"TX 0801\r"
    assert P.encode_command("TSTART", use_crc=False) == b"TSTART\r"
    c = P.parse_command(P.encode_command("PENA", "0AD"))
    assert (c.name, c.params, c.had_crc) == ("PENA", "0AD", True)
    c = P.parse_command(b"PENA 0AD\r")
    assert (c.name, c.params, c.had_crc) == ("PENA", "0AD", False)
    with pytest.raises(P.AuroraProtocolError) as e:
        P.parse_command(b"INIT:E3A6\r")
    assert e.value.where == "04"
    with pytest.raises(P.AuroraProtocolError) as e:
        P.parse_command(b"init:\r")
    assert e.value.where == "01"
    with pytest.raises(ValueError):
        P.encode_command("TX", "08\r01")


def test_error_codes_match_ndi_table():
    assert P.error_text(0x01) == "Invalid command"
    assert P.error_text(0x02) == "Command too long"
    assert P.error_text(0x03) == "Command too short"
    assert P.error_text(0x04) == "Invalid CRC calculated for command"
    assert P.error_text(0x05) == "Time-out on command execution"
    assert P.error_text(0x0C) == "Command is invalid while in the current mode"
    assert P.error_text(0x10) == "System not initialized"
    assert P.error_text(0x99) == "Unrecognized error code"
    st_ = P.classify_reply(b"ERROR0C")
    assert (st_.kind, st_.code) == ("ERROR", 0x0C)
    assert P.classify_reply(b"WARNING02").kind == "WARNING"
    assert P.classify_reply(b"OKAY").kind == "OKAY"
    with pytest.raises(P.AuroraProtocolError):
        P.classify_reply(b"ERRORZZ")


# A TX:0801 reply for two handles, written out field by field from the NDI layout:
# handle 0A: q = (0.5, -0.5, 0.5, -0.5), t = (123.45, -67.89, -150.00) mm, err 0.0123 mm,
#            port status 0x31 (occupied|initialised|enabled), frame 0x1A2B;
# handle 0B: MISSING, port status 0x71 (also out of volume), frame 0x1A2B; system status 0.
TX_TEXT = (b"02"
           b"0A" b"+05000" b"-05000" b"+05000" b"-05000" b"+012345" b"-006789" b"-015000" b"+00123"
           b"00000031" b"00001A2B" b"\n"
           b"0B" b"MISSING" b"00000071" b"00001A2B" b"\n"
           b"0000")


def test_decode_tx_reference_reply():
    f = P.decode_tx(TX_TEXT, 0x0801)
    a, b = f.samples
    assert a.handle == 0x0A and a.status == P.VALID
    assert a.quaternion == pytest.approx((0.5, -0.5, 0.5, -0.5))
    assert a.position_mm == pytest.approx((123.45, -67.89, -150.0))
    assert a.rms_error_mm == pytest.approx(0.0123)
    assert a.port_status == 0x31 and a.frame_number == 0x1A2B
    assert b.handle == 0x0B and b.status == P.MISSING and b.out_of_volume and b.frame_number == 0x1A2B
    assert f.system_status == 0
    # the encoder writes the same bytes
    assert P.encode_tx(f.samples) == TX_TEXT


def test_decode_tx_unoccupied_and_disabled():
    f = P.decode_tx(b"030AUNOCCUPIED\n0BDISABLED\n0CDISABLED0000001100000005\n0000")
    assert [s.status for s in f.samples] == [P.UNOCCUPIED, P.DISABLED, P.DISABLED]
    assert f.samples[2].frame_number == 5


def test_decode_tx_unoccupied_with_port_status_and_frame():
    # the form sawNDITracker and the public clients parse from real trackers: UNOCCUPIED,
    # then port status (8 hex) and frame number (8 hex), like MISSING; a valid tool after it
    valid = ("+05000-05000+05000-05000+012345-006789-015000+00123" "00000031" "00001A2B")
    for tail in ("0000000000001A2B", "00000000", ""):
        f = P.decode_tx(f"020AUNOCCUPIED{tail}\n0B{valid}\n0080".encode())
        a, b = f.samples
        assert a.status == P.UNOCCUPIED and a.port_status == 0 and not a.port_status & P.PORT_OCCUPIED
        assert a.frame_number == (0x1A2B if len(tail) == 16 else None)
        assert b.status == P.VALID and b.position_mm == pytest.approx((123.45, -67.89, -150.0))
        assert f.system_status == P.SYS_PORT_UNOCCUPIED
    with pytest.raises(P.AuroraProtocolError, match="UNOCCUPIED"):
        P.decode_tx(b"010AUNOCCUPIED0000\n0000")
    # the encoder writes the device's form
    assert P.encode_tx([P.ToolSample(0x0A, P.UNOCCUPIED, frame_number=7)]) == b"010AUNOCCUPIED0000000000000007\n0000"


def _small_crc_text():
    """A reply text whose CRC16 has a leading zero digit (so three digits carry it)."""
    for k in range(100000):
        text = b"DATA%d" % k
        if P.crc16(text) < 0x1000:
            return text, P.crc16(text)


@pytest.mark.parametrize("form", [" %03X", "+%03X", "{0}_{1}{2}", "%04x", "%04X"])
def test_crc_field_is_exactly_four_hex_digits(form):
    text, crc = _small_crc_text()
    h = "%03X" % crc
    field = (form.format(*h) if "{" in form else form % crc).encode()
    ok = form in ("%04x", "%04X")   # four hex digits, either case
    if ok:
        assert P.check_reply(text + field + b"\r") == text
    else:
        assert int(field, 16) == crc   # what int(..., 16) alone would have accepted
        with pytest.raises(P.AuroraCrcError, match="four hex digits"):
            P.check_reply(text + field + b"\r")
    cmd = b"BX:0801"                  # CRC 0x00EC: the same short forms exist for a command
    c = P.crc16(cmd)
    line = cmd + (form.format(*("%03X" % c)) if "{" in form else form % c).encode() + b"\r"
    if ok:
        assert P.parse_command(line).params == "0801"
    else:
        with pytest.raises(P.AuroraProtocolError) as e:
            P.parse_command(line)
        assert e.value.where == "04"       # the device answers ERROR04 (bad CRC)
    assert P.parse_crc_field(field) == (crc if ok else None)


def test_status_bits_described():
    assert P.describe_bits(0x0010, P.SYSTEM_STATUS_TEXT).startswith("hardware failure")
    assert P.describe_bits(0x0000, P.SYSTEM_STATUS_TEXT) == "none"
    assert P.describe_bits(0x41 | 0x100, P.PORT_STATUS_TEXT) == "occupied, out of volume, 0x100"


def _bx_by_hand():
    body = bytes([2])
    body += bytes([0x0A, 0x01]) + struct.pack("<8f", 1.0, 0.0, 0.0, 0.0, 10.5, -20.25, -150.0, 0.03)
    body += struct.pack("<II", 0x31, 77)
    body += bytes([0x0B, 0x02]) + struct.pack("<II", 0x71, 77)
    body += struct.pack("<H", 0)
    head = b"\xc4\xa5" + struct.pack("<H", len(body))
    head += struct.pack("<H", P.crc16(head))
    return head + body + struct.pack("<H", P.crc16(body)), body


def test_bx_reference_reply():
    frame, body = _bx_by_hand()
    assert P.check_bx(frame) == body
    f = P.decode_bx_body(body, 0x0801)
    a, b = f.samples
    assert a.status == P.VALID and a.position_mm == pytest.approx((10.5, -20.25, -150.0))
    assert a.rms_error_mm == pytest.approx(0.03) and a.frame_number == 77
    assert b.status == P.MISSING and b.out_of_volume
    assert P.encode_bx(f.samples) == frame
    # ndicapi checks a BX reply by running the CRC over everything before the last two bytes
    # and comparing with them; that agrees with separate header and body CRCs
    assert P.crc16(frame[:-2]) == struct.unpack("<H", frame[-2:])[0]


def test_phsr():
    assert P.decode_phsr(b"020A0010B031") == [(0x0A, 0x001), (0x0B, 0x031)]
    assert P.decode_phsr(b"00") == []
    with pytest.raises(P.AuroraProtocolError):
        P.decode_phsr(b"020A001")


def test_scanner_splits_and_resyncs():
    bx, body = _bx_by_hand()
    stream = b"junk\r" + P.encode_reply(TX_TEXT) + b"\x01\x02" + bx + P.encode_reply("OKAY")
    sc = P.ReplyScanner()
    out = []
    for i in range(0, len(stream), 7):  # arrives in pieces
        out += sc.feed(stream[i:i + 7])
    frames = [x for x in out if isinstance(x, P.Frame)]
    errors = [x for x in out if isinstance(x, P.AuroraProtocolError)]
    assert [f.payload for f in frames] == [TX_TEXT, body, b"OKAY"]
    assert [f.binary for f in frames] == [False, True, False]
    assert len(errors) == 2


# ---------------------------------------------------------------- property-based

VALID_FRAMES = [P.encode_reply(TX_TEXT), P.encode_reply("OKAY"), _bx_by_hand()[0], P.encode_reply("ERROR04")]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_scanner_never_raises_on_random_bytes(data):
    sc = P.ReplyScanner()
    for x in sc.feed(data) + sc.feed(data[::-1]):
        assert isinstance(x, (P.Frame, P.AuroraProtocolError))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 3))
def test_decoders_raise_only_their_error(data, which):
    funcs = [lambda d: P.decode_tx(d, 0x0801), lambda d: P.decode_bx_body(d, 0x0801), P.check_reply,
             P.check_bx, P.decode_phsr, P.classify_reply, P.parse_command, P.bx_header_length]
    for fn in funcs:
        try:
            fn(data)
        except P.AuroraProtocolError:
            pass


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(range(len(VALID_FRAMES))),
                          st.binary(max_size=30).filter(lambda g: 0xC4 not in g)), min_size=1, max_size=8),
       st.integers(1, 50))
def test_concatenated_frames_with_garbage_are_all_recovered(items, chunk):
    # garbage between replies, each garbage span ended by a CR (as a line-oriented device's would be)
    stream = b""
    for k, garbage in items:
        stream += garbage + (b"\r" if garbage else b"") + VALID_FRAMES[k]
    sc = P.ReplyScanner()
    out = []
    for i in range(0, len(stream), chunk):
        out += sc.feed(stream[i:i + chunk])
    frames = [x for x in out if isinstance(x, P.Frame)]
    expected = [P.Frame(P.check_bx(VALID_FRAMES[k]), True) if VALID_FRAMES[k][:2] == b"\xc4\xa5"
                else P.Frame(P.check_reply(VALID_FRAMES[k]), False) for k, _ in items]
    assert frames == expected


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(range(len(VALID_FRAMES))), st.data())
def test_corrupted_or_truncated_frame_never_decodes(k, data):
    frame = bytearray(VALID_FRAMES[k])
    kind = data.draw(st.sampled_from(["flip", "truncate", "drop"]))
    i = data.draw(st.integers(0, len(frame) - 2))
    if kind == "flip":
        frame[i] ^= data.draw(st.integers(1, 255))
    elif kind == "truncate":
        del frame[i + 1:]
        frame = frame[:-1] if frame.endswith(b"\r") else frame
    else:
        del frame[i]
    sc = P.ReplyScanner()
    out = sc.feed(bytes(frame))
    assert not [x for x in out if isinstance(x, P.Frame)], out
