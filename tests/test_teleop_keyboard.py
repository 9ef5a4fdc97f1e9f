"""The keyboard back-end (teleop/keyboard.py) on a real pseudo-terminal: the test types
on the pty master, the device reads the slave in non-canonical mode.

Key bytes are those a terminal sends: arrows as ECMA-48 CSI sequences (ESC [ A / B) or,
in application-cursor mode, SS3 (ESC O A / B). Hold-to-move timing (KeyboardSpec) uses
the wall clock, so the test sleeps past the hold windows (never asserting on speed).
"""
import os
import termios
import time

import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from catheter_drake.teleop.device import DeviceError
from catheter_drake.teleop.input_system import InsertionInput
from catheter_drake.teleop.keyboard import KeyboardDevice, decode_keys
from catheter_drake.teleop.spec import KeyboardSpec, TeleopSpec

KS = KeyboardSpec(first_hold=0.3, repeat_hold=0.08)


@pytest.fixture
def pty():
    master, slave = os.openpty()
    yield master, slave
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def test_decode_terminal_sequences():
    assert decode_keys(b"\x1b[A\x1bOBw+ Q") == (["up", "down", "w", "+", " ", "q"], b"")
    assert decode_keys(b"k\x1b[") == (["k"], b"\x1b[")            # unfinished sequence kept
    assert decode_keys(b"\x1b[1;5A-")[0] == ["-"]                  # other CSI sequences skipped


def test_raw_mode_set_and_restored(pty):
    master, slave = pty
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON
    k = KeyboardDevice(KS, fd=slave)
    mode = termios.tcgetattr(slave)
    assert not mode[3] & termios.ICANON and not mode[3] & termios.ECHO and mode[3] & termios.ISIG
    k.shutdown()
    assert termios.tcgetattr(slave)[3] == before[3]


def test_not_a_terminal_is_refused(tmp_path):
    with open(tmp_path / "f", "w") as f:
        with pytest.raises(DeviceError, match="not a terminal"):
            KeyboardDevice(KS, fd=f.fileno())


def test_tap_hold_release_steps_and_quit(pty):
    master, slave = pty
    k = KeyboardDevice(KS, fd=slave)
    os.write(master, b"\x1b[A")                    # a tap
    r = k.poll(0)
    assert r.rate == 1.0 and r.connected
    time.sleep(KS.first_hold + 0.05)
    assert k.poll(0).rate == 0.0                   # a tap moves at most first_hold
    # a held key: the first press then auto-repeats every 30 ms
    os.write(master, b"s")
    assert k.poll(0).rate == -1.0
    for _ in range(12):
        time.sleep(0.03)
        os.write(master, b"s")
        assert k.poll(0).rate == -1.0
    time.sleep(KS.repeat_hold + 0.03)              # released: stops within repeat_hold
    assert k.poll(0).rate == 0.0
    os.write(master, b"w ")                        # space halts at once
    assert k.poll(0).rate == 0.0
    os.write(master, b"+]=-")
    r = k.poll(0)
    assert r.steps == 2 and not r.stop
    os.write(master, b"q")
    assert k.poll(0).stop
    k.shutdown()


def test_hangup_is_a_disconnect_and_holds(pty):
    master, slave = pty
    spec = TeleopSpec(rate=50.0, deadband=0.0, rate_scale=2e-3, timeout=0.1, keyboard=KS)
    dev = KeyboardDevice(KS, fd=slave)
    b = DiagramBuilder()
    inp = b.AddSystem(InsertionInput(dev, spec, 0.05))
    sim = Simulator(b.Build())
    ctx = inp.GetMyContextFromRoot(sim.get_context())
    os.write(master, b"\x1bOA")                    # insert (SS3 form), then the terminal goes away
    sim.AdvanceTo(0.1)                             # 5 updates, well within first_hold of wall time
    x1 = inp.request(ctx)
    assert x1 == pytest.approx(0.05 + 5 * 0.02 * 2e-3, abs=1e-12)
    os.close(master)
    sim.AdvanceTo(0.2)
    assert inp.request(ctx) == x1                  # no motion after the hang-up
    assert not dev.poll(0).connected
    dev.shutdown()
