"""The evdev gamepad back-end (teleop/gamepad.py).

This machine has no /dev/uinput (the kernel's user-space input devices), so the
decoder is fed evdev's own event objects (``evdev.InputEvent``, ``evdev.AbsInfo``) in the
order the kernel delivers them (value events, then SYN_REPORT; SYN_DROPPED on an
overflow); the uinput test runs where the kernel offers it. The axis fraction reference
is the absinfo range: value v on [min, max] is (v - (min+max)/2) / ((max-min)/2).
"""
import os
import subprocess
import sys
import time

import pytest

evdev = pytest.importorskip("evdev")
from evdev import AbsInfo, InputEvent, ecodes as e  # noqa: E402

from catheter_drake.teleop.gamepad import GamepadDevice, GamepadState  # noqa: E402
from catheter_drake.teleop.spec import GamepadSpec  # noqa: E402

AXIS = AbsInfo(value=128, min=0, max=255, fuzz=0, flat=15, resolution=0)


def ev(type_, code, value, t=0.0):
    return InputEvent(int(t), int((t % 1) * 1e6), type_, code, value)


def frame(state, *events):
    for x in events:
        state.feed(x)
    state.feed(ev(e.EV_SYN, e.SYN_REPORT, 0))


def test_axis_fraction_deadman_and_inversion():
    s = GamepadState(GamepadSpec(axis="ABS_Y", invert=True, deadman="BTN_TL"), AXIS)
    assert s.fraction == pytest.approx(-(128 - 127.5) / 127.5)
    assert not s.enabled
    frame(s, ev(e.EV_ABS, e.ABS_Y, 0), ev(e.EV_KEY, e.BTN_TL, 1))
    assert s.fraction == 1.0 and s.enabled                 # stick fully forward (min), inverted: +1
    s.feed(ev(e.EV_ABS, e.ABS_Y, 255))                     # not applied before its SYN_REPORT
    assert s.fraction == 1.0
    s.feed(ev(e.EV_SYN, e.SYN_REPORT, 0))
    assert s.fraction == -1.0
    frame(s, ev(e.EV_KEY, e.BTN_TL, 0))
    assert not s.enabled
    s2 = GamepadState(GamepadSpec(invert=False, deadman=None), AXIS)
    frame(s2, ev(e.EV_ABS, e.ABS_Y, 64))
    assert s2.enabled and s2.fraction == pytest.approx((64 - 127.5) / 127.5)


def test_steps_on_press_only_and_stop_latched():
    s = GamepadState(GamepadSpec(step_forward="BTN_DPAD_UP", step_back="BTN_DPAD_DOWN", stop_button="BTN_SOUTH"),
                     AXIS)
    frame(s, ev(e.EV_KEY, e.BTN_DPAD_UP, 1))
    frame(s, ev(e.EV_KEY, e.BTN_DPAD_UP, 2))               # auto-repeat: not a step
    frame(s, ev(e.EV_KEY, e.BTN_DPAD_UP, 0))
    frame(s, ev(e.EV_KEY, e.BTN_DPAD_UP, 1), ev(e.EV_KEY, e.BTN_DPAD_DOWN, 1))
    assert s.take() == (1 + 1 - 1, False)
    frame(s, ev(e.EV_KEY, e.BTN_SOUTH, 1))
    assert s.take() == (0, True) and s.take() == (0, False)


def test_syn_dropped_discards_frame_and_asks_for_resync():
    s = GamepadState(GamepadSpec(deadman="BTN_TL"), AXIS)
    frame(s, ev(e.EV_KEY, e.BTN_TL, 1))
    s.feed(ev(e.EV_ABS, e.ABS_Y, 0))
    s.feed(ev(e.EV_SYN, e.SYN_DROPPED, 0))
    s.feed(ev(e.EV_ABS, e.ABS_Y, 10))                      # part of the damaged frame
    s.feed(ev(e.EV_SYN, e.SYN_REPORT, 0))
    assert s.need_resync and s.value == 128
    s.resync(200, [])                                      # what the device state says now
    assert s.value == 200 and not s.enabled and not s.need_resync


def test_unknown_code_is_named():
    from catheter_drake.teleop.device import DeviceError
    with pytest.raises(DeviceError, match="BTN_NOPE"):
        GamepadState(GamepadSpec(deadman="BTN_NOPE"), AXIS)


def test_teleop_imports_without_evdev():
    code = ("import sys; sys.modules['evdev'] = None\n"
            "import catheter_drake.teleop.app, teleop.device, teleop.gamepad\n"
            "from catheter_drake.teleop.device import open_device, DeviceError\n"
            "try:\n    open_device('gamepad', '/dev/input/event0')\n"
            "except DeviceError as e:\n    print('ERR', e)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert p.returncode == 0, p.stderr
    assert "ERR" in p.stdout and "pip install evdev" in p.stdout


@pytest.mark.skipif(not os.path.exists("/dev/uinput"), reason="no /dev/uinput on this kernel")
def test_uinput_gamepad_end_to_end():
    cap = {e.EV_ABS: [(e.ABS_Y, AbsInfo(value=0, min=-32768, max=32767, fuzz=0, flat=0, resolution=0))],
           e.EV_KEY: [e.BTN_TL, e.BTN_SOUTH]}
    with evdev.UInput(cap, name="catheter-test-pad") as ui:
        time.sleep(0.2)
        dev = GamepadDevice(ui.device.path, GamepadSpec(), mode="rate")
        ui.write(e.EV_KEY, e.BTN_TL, 1)
        ui.write(e.EV_ABS, e.ABS_Y, -32768)
        ui.syn()
        time.sleep(0.05)
        r = dev.poll(0)
        assert r.enable and r.rate == pytest.approx(1.0, abs=1e-4)
        ui.write(e.EV_KEY, e.BTN_SOUTH, 1)
        ui.syn()
        time.sleep(0.05)
        assert dev.poll(0).stop
        dev.shutdown()
