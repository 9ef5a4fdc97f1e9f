"""The serial handle (teleop/serial_handle.py) through a real pseudo-terminal: the test
writes protocol lines on the pty master, the back-end reads the slave with pyserial.

Checksum reference: the NMEA 0183 XOR checksum of a published sentence,
``$GPGLL,5300.97914,N,00259.98174,E,125926,A*28``. Protocol records are written by
hand from the documented format, not with the module's encoder.
"""
import os
import time

import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from catheter_drake.teleop.device import DeviceError, open_device
from catheter_drake.teleop.input_system import InsertionInput
from catheter_drake.teleop.serial_handle import HandleEmulator, SerialHandle, checksum, parse_record
from catheter_drake.teleop.spec import SerialSpec, TeleopSpec


def line(seq, count, buttons):
    body = f"INS,{seq},{count},{buttons:X}"
    cs = 0
    for ch in body.encode():
        cs ^= ch
    return f"${body}*{cs:02X}\r\n".encode()


@pytest.fixture
def pty():
    master, slave = os.openpty()
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def settle(handle):
    time.sleep(0.02)        # let the pty deliver what was written


def test_checksum_matches_published_nmea_example():
    assert checksum("GPGLL,5300.97914,N,00259.98174,E,125926,A") == "28"
    assert parse_record("$INS,7,-120,1*60").count == -120
    with pytest.raises(ValueError, match="checksum"):
        parse_record("$INS,7,-120,1*61")
    with pytest.raises(ValueError, match="expected INS"):
        parse_record(f"$INS,7,1*{checksum('INS,7,1')}")


def test_position_counts_steps_stop_and_bad_lines(pty):
    master, name = pty
    spec = SerialSpec(baudrate=115200, metres_per_count=1e-5)
    h = open_device("serial", name, spec, mode="position")
    assert h.poll(0.0).stamp is None                       # nothing heard yet: not live
    os.write(master, line(0, 250, 0x1))
    settle(h)
    r = h.poll(0.0)
    assert r.position == pytest.approx(250 * 1e-5) and r.enable and r.steps == 0 and not r.stop
    # step forward pressed (edge) and held, step back pressed, bad checksum, garbage
    os.write(master, line(1, 260, 0x5) + line(2, 260, 0x5) + b"$INS,3,999,1*00\r\n" + b"hello\n"
             + line(4, 270, 0x9) + line(5, 270, 0x0))
    settle(h)
    r = h.poll(0.0)
    assert r.steps == 1 - 1                                 # one forward edge, one back edge
    assert r.position == pytest.approx(270e-5) and not r.enable
    assert h.errors == 2 and h.lost == 1                    # seq 3 was the bad line
    # a line split across reads is joined
    rec = line(6, -40, 0x3)
    os.write(master, rec[:7])
    settle(h)
    h.poll(0.0)
    os.write(master, rec[7:])
    settle(h)
    r = h.poll(0.0)
    assert r.position == pytest.approx(-40e-5) and r.stop and r.enable
    h.shutdown()


def test_rate_mode_and_silence_stop_motion(pty):
    """A handle streaming full deflection moves the request at rate_scale; when the
    stream stops the request holds (timeout 0.1 s), it does not keep the rate."""
    master, name = pty
    spec = TeleopSpec(rate=50.0, deadband=0.0, rate_scale=2e-3, max_speed=3e-3, timeout=0.1)
    dev = SerialHandle(name, SerialSpec(full_scale=1000), mode="rate")
    b = DiagramBuilder()
    inp = b.AddSystem(InsertionInput(dev, spec, 0.05))
    sim = Simulator(b.Build())
    ctx = inp.GetMyContextFromRoot(sim.get_context())
    em = HandleEmulator(master)
    em.send(1000, 0x1)
    settle(dev)
    sim.AdvanceTo(0.2)                                      # 10 updates, all within the timeout
    x1 = inp.request(ctx)
    assert x1 == pytest.approx(0.05 + 10 * 0.02 * 2e-3, abs=1e-12)
    time.sleep(0.2)                                         # handle silent for > timeout
    sim.AdvanceTo(0.4)
    assert inp.request(ctx) == x1
    assert inp.GetOutputPort("input_status").Eval(ctx)[1] == 0.0     # not live
    em.send(-500, 0x0)                                      # back, but dead-man released: no motion
    settle(dev)
    sim.AdvanceTo(0.6)
    assert inp.request(ctx) == x1
    em.send(-500, 0x1)
    settle(dev)
    sim.AdvanceTo(0.64)                                     # 2 updates at half speed back
    assert inp.request(ctx) == pytest.approx(x1 - 2 * 0.02 * 1e-3, abs=1e-12)
    dev.shutdown()


def test_port_gone_is_a_disconnect(pty):
    master, name = pty
    h = SerialHandle(name)
    os.write(master, line(0, 10, 1))
    settle(h)
    assert h.poll(0.0).connected
    os.close(master)
    r = h.poll(0.0)
    assert not r.connected
    h.shutdown()


def test_bad_port_names_the_port():
    with pytest.raises(DeviceError, match="/dev/nonexistent_handle"):
        SerialHandle("/dev/nonexistent_handle")
