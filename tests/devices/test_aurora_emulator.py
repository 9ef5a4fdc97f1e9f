"""The emulator's bring-up state machine, spoken to byte by byte (in-process transport)."""
import time

import pytest

from catheter_drake.devices.aurora import protocol as P
from catheter_drake.devices.aurora.emulator import AuroraEmulator, EmulatorSerial


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def talk(port, line: bytes) -> bytes:
    port.write(line)
    out = b""
    while not out.endswith(b"\r"):
        b = port.read(1)
        assert b, f"no reply to {line!r}; got {out!r}"
        out += b
    return P.check_reply(out)


@pytest.fixture
def dev():
    clock = Clock()
    emu = AuroraEmulator(2, clock=clock, rate_hz=40.0)
    return emu, EmulatorSerial(emu, timeout=0.2), clock


def test_bring_up_sequence_and_errors(dev):
    emu, s, clock = dev
    c = lambda name, params="": talk(s, P.encode_command(name, params))
    assert c("TX", "0801") == b"ERROR10"        # before INIT: system not initialised
    assert c("PHSR", "02") == b"ERROR10"
    assert c("FOO") == b"ERROR01"               # unknown command
    assert talk(s, b"INIT:0000\r") == b"ERROR04"  # bad CRC
    assert c("INIT") == b"OKAY"
    assert c("TX", "0801") == b"ERROR0C"        # not tracking yet
    assert P.decode_phsr(c("PHSR", "02")) == [(0x0A, 0x001), (0x0B, 0x001)]
    assert c("PENA", "0AD") == b"ERROR0E"       # not initialised
    assert c("PINIT", "0A") == b"OKAY"
    assert c("PINIT", "77") == b"ERROR08"       # no such port handle
    assert talk(s, b"PINIT 0B\r") == b"OKAY"     # space form, no CRC
    assert c("PENA", "0AX") == b"ERROR09"       # priority must be S, D or B
    assert c("PENA", "0AD") == b"OKAY"
    assert P.decode_phsr(c("PHSR", "03")) == [(0x0B, 0x011)]
    assert c("PENA", "0BS") == b"OKAY"
    assert P.decode_phsr(c("PHSR", "04")) == [(0x0A, 0x031), (0x0B, 0x031)]
    assert c("TSTART") == b"OKAY"
    assert c("TSTART") == b"ERROR0C"
    assert c("PINIT", "0A") == b"ERROR0C"       # setup command while tracking
    assert c("BEEP", "2") == b"1"
    f = P.decode_tx(c("TX", "0801"), 0x0801)
    assert [x.handle for x in f.samples] == [0x0A, 0x0B]
    assert c("TSTOP") == b"OKAY"
    assert c("TSTOP") == b"ERROR0C"


def test_frame_numbers_follow_the_measurement_rate(dev):
    emu, s, clock = dev
    for name, params in [("INIT", ""), ("PINIT", "0A"), ("PENA", "0AD"), ("TSTART", "80")]:
        assert talk(s, P.encode_command(name, params)) == b"OKAY"
    f0 = P.decode_tx(talk(s, P.encode_command("TX", "0001"))).samples[0].frame_number
    clock.t += 0.5  # 20 frames at 40 Hz
    f1 = P.decode_tx(talk(s, P.encode_command("TX", "0001"))).samples[0].frame_number
    assert (f0, f1) == (0, 20)


def test_out_of_volume_reported_only_with_0800(dev):
    emu, s, clock = dev
    for name, params in [("INIT", ""), ("PINIT", "0A"), ("PENA", "0AD"), ("TSTART", "")]:
        talk(s, P.encode_command(name, params))
    emu.faults.tool_status = {0: "out_of_volume"}
    a = P.decode_tx(talk(s, P.encode_command("TX", "0001"))).samples[0]
    b = P.decode_tx(talk(s, P.encode_command("TX", "0801")), 0x0801).samples[0]
    assert a.status == P.MISSING and a.out_of_volume
    assert b.status == P.VALID and b.out_of_volume and b.position_mm is not None
    emu.faults.tool_status = {0: "partially_out_of_volume"}
    c = P.decode_tx(talk(s, P.encode_command("TX", "0001"))).samples[0]
    assert c.status == P.VALID and c.partially_out_of_volume and not c.out_of_volume


def test_pose_source_in_metres_reaches_wire_in_mm():
    clock = Clock()
    emu = AuroraEmulator(1, clock=clock, pose_source=lambda t: [((0.1, -0.2, 0.3), (0, 1, 0, 0), "ok")])
    s = EmulatorSerial(emu, timeout=0.2)
    for name, params in [("INIT", ""), ("PINIT", "0A"), ("PENA", "0AD"), ("TSTART", "")]:
        talk(s, P.encode_command(name, params))
    body = talk(s, P.encode_command("TX", "0001"))
    smp = P.decode_tx(body).samples[0]
    assert smp.position_mm == pytest.approx((100.0, -200.0, 300.0))
    assert smp.quaternion == pytest.approx((0, 1, 0, 0))


def test_comm_changes_baud_after_okay_and_mismatch_garbles(dev):
    emu, s, clock = dev
    talk(s, P.encode_command("INIT"))
    assert talk(s, P.encode_command("COMM", "50000")) == b"OKAY"  # reply at the old 9600
    assert emu.baud == 115200
    s.write(P.encode_command("VER", "4"))  # host still at 9600: the device hears noise
    assert b"\r" not in s.read(200)
    s.baudrate = 115200
    # the noise it heard is still in its line buffer: the first good line is invalid
    assert talk(s, P.encode_command("VER", "4")) == b"ERROR01"
    assert b"Freeze Tag" in talk(s, P.encode_command("VER", "4"))
    assert talk(s, P.encode_command("COMM", "Z0000")) == b"ERROR23"


def test_break_and_reset_command_return_to_9600(dev):
    emu, s, clock = dev
    talk(s, P.encode_command("INIT"))
    talk(s, P.encode_command("COMM", "60000"))
    s.baudrate = 921600
    assert talk(s, P.encode_command("RESET", "0")) == b"RESET"   # at the current rate
    assert emu.baud == 9600 and emu.mode == "reset"
    s.baudrate = 9600
    talk(s, P.encode_command("INIT"))
    s.send_break()
    assert P.check_reply(s.read(10)) == b"RESET"
    assert emu.mode == "reset"


def test_init_clears_port_handles_and_lower_case_baud_code(dev):
    emu, s, clock = dev
    c = lambda name, params="": talk(s, P.encode_command(name, params))
    for name, params in [("INIT", ""), ("PINIT", "0A"), ("PENA", "0AD"), ("PINIT", "0B")]:
        assert c(name, params) == b"OKAY"
    assert [h for h, _ in P.decode_phsr(c("PHSR", "04"))] == [0x0A]
    assert c("INIT") == b"OKAY"                       # re-initialising frees the port handles
    assert P.decode_phsr(c("PHSR", "04")) == []
    assert P.decode_phsr(c("PHSR", "02")) == [(0x0A, 0x001), (0x0B, 0x001)]
    assert c("PENA", "0AD") == b"ERROR0E"
    assert c("COMM", "a0000") == b"OKAY"              # lower-case hex code: 230400
    assert emu.baud == 230400


def test_second_session_on_the_pty_after_a_baud_change(aurora_pty):
    """A first client leaves the device at 921600 (it ended without COMM back to 9600). A
    second client that opens the port at 9600 and resets the device the way ndicapi does
    (flush, serial break, read RESET at 9600) finds it: the pty cannot carry the break,
    the flush before it stands for it."""
    import serial
    emu, srv = aurora_pty(tools=1)
    first = serial.Serial(srv.port, 9600, timeout=0.5)
    first.reset_output_buffer()                 # ndicapi's probe: flush after opening, INIT at once
    first.write(P.encode_command("INIT"))
    assert P.check_reply(first.read_until(b"\r")) == b"OKAY"
    first.write(P.encode_command("COMM", "60000"))
    assert P.check_reply(first.read_until(b"\r")) == b"OKAY"
    first.baudrate = 921600
    time.sleep(0.05)
    first.write(P.encode_command("VER", "4"))
    assert b"Freeze Tag" in P.check_reply(first.read_until(b"\r"))
    first.close()
    assert emu.baud == 921600

    second = serial.Serial(srv.port, 9600, timeout=1.0)
    second.reset_output_buffer()
    second.send_break(0.25)
    assert P.check_reply(second.read_until(b"\r")) == b"RESET"
    assert emu.baud == 9600 and emu.mode == "reset" and srv.breaks == 2     # the two flushes
    second.write(P.encode_command("INIT"))
    assert P.check_reply(second.read_until(b"\r")) == b"OKAY"
    second.close()
