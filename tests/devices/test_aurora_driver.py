"""The driver against the emulator over a real pseudo-terminal, including injected faults."""
import os
import time

import numpy as np
import pytest

from catheter_drake.devices.aurora import protocol as P
from catheter_drake.devices.aurora.driver import DEFAULT_TIMEOUTS, AuroraBringUpError, AuroraDriver

# the emulator answers at once: short time-outs keep the fault tests short
FAST_TIMEOUTS = {**{k: 0.15 for k in DEFAULT_TIMEOUTS}, "break": 0.1, "comm_settle": 0.02}
FAST = dict(timeouts=FAST_TIMEOUTS, max_consecutive_failures=3)


def wait_until(cond, timeout=3.0):
    t = time.monotonic() + timeout
    while time.monotonic() < t:
        if cond():
            return True
        time.sleep(0.01)
    return False


def commands_seen(emu):
    return [line.split(b":")[0].split(b" ")[0] for _, line in emu.log]


@pytest.mark.parametrize("binary", [False, True])
def test_bring_up_stream_and_close(aurora_pty, binary):
    moving = lambda t: [((0.01 + 0.001 * t, 0.02, -0.15), (1.0, 0.0, 0.0, 0.0), "ok"),
                        ((0.0, 0.0, -0.1), (0.0, 0.0, 0.0, 1.0), "ok")]
    emu, srv = aurora_pty(tools=2, pose_source=moving)
    with AuroraDriver(srv.port, binary=binary, **FAST) as d:
        assert d.handles == [0x0A, 0x0B]
        assert emu.baud == 115200 and srv.host_baud() == 115200  # COMM on both ends
        assert "Freeze Tag" in d.version
        p0 = d.wait_for_pose(1.0)
        p1 = d.wait_for_pose(1.0, after_frame=p0.frame_number + 3)
        assert p1 is not None and p1.frame_number > p0.frame_number
        # metres, from the emulator's pose source evaluated at the frame's time
        t1 = p1.frame_number / emu.rate_hz
        assert p1.position_m == pytest.approx([0.01 + 0.001 * t1, 0.02, -0.15], abs=2e-5)
        assert p1.usable and p1.rms_error_m == pytest.approx(emu.rms_error_mm / 1000, rel=1e-3)
        q = d.latest(0x0B).quaternion
        assert q == pytest.approx((0, 0, 0, 1))
        assert p1.host_time_s <= time.monotonic()
    seen = commands_seen(emu)
    for cmd in (b"INIT", b"COMM", b"PHSR", b"PINIT", b"PENA", b"TSTART", b"TSTOP"):
        assert cmd in seen
    assert srv.breaks == 1 and emu.resets == 1 and b"RESET" not in seen   # reset by the (flush +) break
    assert (b"BX" if binary else b"TX") in seen
    assert emu.mode == "setup" and emu.baud == 9600  # tracking stopped, rate restored


def test_reply_corruption_is_detected_and_stream_resyncs(aurora_pty):
    emu, srv = aurora_pty(tools=1)
    with AuroraDriver(srv.port, **dict(FAST, max_consecutive_failures=20)) as d:
        d.wait_for_pose(1.0)
        emu.faults.crc_error_next, emu.faults.garbage_next, emu.faults.drop_byte_next = 3, 3, 2
        assert wait_until(lambda: emu.faults.crc_error_next == emu.faults.garbage_next
                          == emu.faults.drop_byte_next == 0)
        f = d.latest().frame_number
        assert d.wait_for_pose(1.0, after_frame=f + 2) is not None  # still streaming
        assert d.stats["crc_errors"] >= 3
        assert d.stats["discarded_bytes"] > 0
        assert d.stats["recoveries"] == 0 and d.state == "tracking"


def test_random_faults_keep_streaming(aurora_pty):
    emu, srv = aurora_pty(tools=1, seed=3)
    emu.faults.crc_error_rate = emu.faults.garbage_rate = emu.faults.drop_byte_rate = 0.05
    with AuroraDriver(srv.port, **FAST) as d:  # noisy line from the start, bring-up included
        f = d.wait_for_pose(1.0).frame_number
        assert d.wait_for_pose(2.0, after_frame=f + 10) is not None
        assert d.stats["crc_errors"] + d.stats["protocol_errors"] + d.stats["timeouts"] > 0


def test_missing_unplugged_and_out_of_volume_tools_are_reported(aurora_pty):
    emu, srv = aurora_pty(tools=2)
    with AuroraDriver(srv.port, **FAST) as d:
        d.wait_for_pose(1.0)
        emu.faults.tool_status = {0: "missing", 1: "out_of_volume"}
        assert wait_until(lambda: d.latest(0x0A).status == P.MISSING)
        assert wait_until(lambda: d.latest(0x0B).out_of_volume)
        a, b = d.latest(0x0A), d.latest(0x0B)
        assert not a.usable and a.position_m is None
        assert not b.usable and b.position_m is not None  # 0x0800: reported but flagged
        emu.faults.tool_status = {0: "unplugged", 1: "partially_out_of_volume"}
        assert wait_until(lambda: d.latest(0x0A).status == P.UNOCCUPIED)
        assert wait_until(lambda: d.latest(0x0B).partially_out_of_volume)
        assert d.latest(0x0B).usable
        emu.faults.tool_status = {}
        assert wait_until(lambda: d.latest(0x0A).usable and d.latest(0x0B).usable)


def test_slow_replies_time_out_then_recover(aurora_pty):
    emu, srv = aurora_pty(tools=1)
    with AuroraDriver(srv.port, **dict(FAST, max_consecutive_failures=50)) as d:
        d.wait_for_pose(1.0)
        emu.faults.reply_delay_s = 0.3  # slower than the 0.15 s time-out
        assert wait_until(lambda: d.stats["timeouts"] >= 2)
        emu.faults.reply_delay_s = 0.0
        f = d.latest().frame_number
        assert d.wait_for_pose(2.0, after_frame=f + 2) is not None
        assert d.state == "tracking"


def test_device_reset_mid_stream_is_recovered(aurora_pty):
    emu, srv = aurora_pty(tools=2)
    emu.faults.reset_after_s = 0.3
    with AuroraDriver(srv.port, **FAST) as d:
        assert wait_until(lambda: emu.resets >= 2)  # the driver's own reset, then the fault
        assert wait_until(lambda: d.stats["recoveries"] >= 1 and d.state == "tracking", 5.0)
        f = d.latest().frame_number
        assert d.wait_for_pose(2.0, after_frame=f) is not None
        assert emu.mode == "tracking" and emu.baud == 115200
        assert d.handles == [0x0A, 0x0B]


def test_dead_device_fails_safe_without_hanging(aurora_pty):
    emu, srv = aurora_pty(tools=1)
    d = AuroraDriver(srv.port, max_recoveries=1, **FAST).open()
    d.wait_for_pose(1.0)
    emu.faults.mute = True
    assert wait_until(lambda: d.state == "failed", 10.0)
    assert "no valid reply" in d.last_error or "recovery failed" in d.last_error
    n = len(d.history)
    time.sleep(0.1)
    assert len(d.history) == n  # no new poses from a dead device
    t = time.monotonic()
    d.close()
    assert d.state == "closed" and time.monotonic() - t < 3.0


def test_no_device_raises_bring_up_error(aurora_pty):
    emu, srv = aurora_pty(tools=1)
    emu.faults.mute = True
    with pytest.raises(AuroraBringUpError):
        AuroraDriver(srv.port, **FAST).open()


def test_exception_inside_with_block_stops_tracking(aurora_pty):
    emu, srv = aurora_pty(tools=1)
    with pytest.raises(ZeroDivisionError):
        with AuroraDriver(srv.port, **FAST) as d:
            d.wait_for_pose(1.0)
            1 / 0
    assert emu.mode == "setup" and emu.baud == 9600


def test_device_left_at_high_baud_is_found(aurora_pty):
    emu, srv = aurora_pty(tools=1)
    emu.receive(P.encode_command("INIT"))
    emu.receive(P.encode_command("COMM", "60000"))  # a previous session left it at 921600
    emu.pop_due(time.monotonic() + 1)
    assert emu.baud == 921600
    with AuroraDriver(srv.port, **FAST) as d:
        assert d.wait_for_pose(1.0) is not None
    assert np.isclose(emu.baud, 9600)


def test_one_unplugged_sensor_does_not_stop_the_others(aurora_pty):
    # the emulator answers an unplugged port as a real tracker does: UNOCCUPIED + port status + frame
    emu, srv = aurora_pty(tools=2)
    with AuroraDriver(srv.port, **FAST) as d:
        d.wait_for_pose(1.0)
        emu.faults.tool_status = {0: "unplugged"}
        assert wait_until(lambda: d.latest(0x0A).status == P.UNOCCUPIED)
        f = d.latest(0x0B).frame_number
        p = d.wait_for_pose(1.0, after_frame=f + 4, handle=0x0B)
        assert p is not None and p.usable
        assert d.stats["failed_polls"] == 0 and d.stats["protocol_errors"] == 0
        assert d.latest(0x0A).invalid_reason.startswith("tool unoccupied")


def test_slow_device_is_brought_up_without_resending():
    """A device with a real Aurora's latencies (seconds for the RESET after a break, INIT,
    PINIT; the rate switches 0.1 s after COMM's OKAY), over the in-process line, which
    carries the break: the default time-out table brings it up with every setup command
    sent once."""
    from catheter_drake.devices.aurora.emulator import SLOW_DEVICE_LATENCY_S, AuroraEmulator, EmulatorSerial
    emu = AuroraEmulator(tools=2, slow=True)
    assert emu.faults.latency_s["INIT"] == SLOW_DEVICE_LATENCY_S["INIT"] >= 1.0
    with AuroraDriver(EmulatorSerial(emu, timeout=0.01)) as d:
        assert d.handles == [0x0A, 0x0B] and emu.baud == 115200
        assert d.wait_for_pose(2.0) is not None
    seen = commands_seen(emu)
    assert b"RESET" not in seen and emu.resets == 1                       # the break, answered in 3 s
    for cmd, n in ((b"INIT", 1), (b"VER", 1), (b"PINIT", 2), (b"PENA", 2), (b"TSTART", 1), (b"COMM", 2)):
        assert seen.count(cmd) == n, (cmd, seen)                         # COMM: up, and back at close
    assert d.stats["timeouts"] == 0


def test_timeout_table():
    from catheter_drake.devices.aurora.driver import timeout_table
    t = timeout_table({"INIT": 9, "GETINFO": 1.5})
    assert t["INIT"] == 9.0 and t["GETINFO"] == 1.5 and t["PINIT"] == DEFAULT_TIMEOUTS["PINIT"]
    for bad in ({"init": 1.0}, {"INIT": 0}, {"INIT": float("nan")}, {"INIT": "soon"}, {"break": -1}):
        with pytest.raises(ValueError, match="time-out"):
            timeout_table(bad)


def test_unplugged_adapter_is_reopened_by_its_stable_path(aurora_pty, tmp_path, monkeypatch):
    """USB unplug under a running stream: the emulator's pty is closed (reads fail with
    EIO, as on a vanished ttyUSB); the device comes back on a new pty, which its
    /dev/serial/by-id/ style alias now points to. The driver, opened on the raw path,
    reopens the alias, brings the device up and streams again."""
    import os
    from catheter_drake.devices.aurora import driver as D
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    monkeypatch.setattr(D, "BY_ID_DIR", str(by_id))
    emu1, srv1 = aurora_pty(tools=1)
    link = by_id / "usb-NDI_Aurora_SCU_P6-EMU01-if00-port0"
    link.symlink_to(srv1.port)
    with AuroraDriver(srv1.port, **FAST) as d:
        assert d.reopen_path == str(link)
        d.wait_for_pose(1.0)
        srv1.stop()                                      # unplugged
        assert wait_until(lambda: d.state == "reconnecting", 3.0)
        emu2, srv2 = aurora_pty(tools=1)                 # plugged in again, another tty
        tmp = by_id / "tmp-link"
        tmp.symlink_to(srv2.port)
        os.replace(tmp, link)
        assert wait_until(lambda: d.state == "tracking" and d.stats["reconnects"] == 1, 10.0), d.last_error
        f = d.latest().frame_number
        assert d.wait_for_pose(2.0, after_frame=f) is not None
        assert emu2.mode == "tracking" and b"TX" in commands_seen(emu2)


def test_port_errors_say_what_to_do(aurora_pty, tmp_path):
    from catheter_drake.devices.aurora.driver import AuroraPortError
    with pytest.raises(AuroraPortError, match=r"/dev/ttyNOSUCH.*no such port.*ls -l /dev/serial/by-id/"):
        AuroraDriver("/dev/ttyNOSUCH", **FAST).open()
    emu, srv = aurora_pty(tools=1)
    with AuroraDriver(srv.port, **FAST) as d:            # exclusive: a second client is refused
        with pytest.raises(AuroraPortError, match="in use by another program"):
            AuroraDriver(srv.port, **FAST).open()
        assert d.wait_for_pose(1.0) is not None
    locked = tmp_path / "tty"
    locked.write_text("")
    locked.chmod(0)
    if os.geteuid() != 0:
        with pytest.raises(AuroraPortError, match="dialout"):
            AuroraDriver(str(locked), **FAST).open()


def test_tool_without_srom_needs_its_rom_file(aurora_pty, tmp_path):
    """A sensor without SROM on port 02: PINIT fails (ERROR13) until its tool definition is
    written with PVWR (64-byte blocks, ndicapi's format); with tool_roms it tracks."""
    from catheter_drake.devices.aurora.emulator import AuroraEmulator, EmulatedTool, PtyServer
    rom = bytes(range(256)) * 2 + b"tail"                  # 516 bytes -> 9 blocks, zero-padded
    f = tmp_path / "catheter_tip.rom"
    f.write_bytes(rom)

    def make():
        tools = [EmulatedTool(0x0A, "01"), EmulatedTool(0x0B, "02", has_srom=False)]
        return aurora_pty(tools=tools)
    emu, srv = make()
    with pytest.raises(AuroraBringUpError, match="ERROR13"):
        AuroraDriver(srv.port, **FAST).open()
    emu, srv = make()
    with AuroraDriver(srv.port, tool_roms={"02": str(f)}, **FAST) as d:
        assert d.handles == [0x0A, 0x0B]
        assert d.wait_for_pose(1.0, handle=0x0B) is not None
    assert bytes(emu.tools[1].rom) == rom + bytes(-len(rom) % 64) and not emu.tools[0].rom
    assert commands_seen(emu).count(b"PVWR") == 9
    with pytest.raises(ValueError, match="tool ROM for port 03: cannot read"):
        AuroraDriver(srv.port, tool_roms={"3": str(tmp_path / "none.rom")})
