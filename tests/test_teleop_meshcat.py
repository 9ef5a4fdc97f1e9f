"""Meshcat controls (teleop/meshcat_controls.py) operated through Meshcat's own
protocol: a loopback WebSocket peer (teleop/wsclient.py) connects like the browser page
and sends the messages Drake's control callbacks send ({"type": "slider" | "button",
...}, msgpack); Drake's server applies them and the back-end reads them through the
Meshcat API. Closing the peer is closing the browser.
"""
import dataclasses

import pytest
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from catheter_drake.teleop.input_system import InsertionInput
from catheter_drake.teleop.meshcat_controls import (POSITION_SLIDER, RATE_SLIDER, STEP_BACK_BUTTON, STEP_FORWARD_BUTTON,
                                     STOP_BUTTON, MeshcatControls)
from catheter_drake.teleop.spec import TeleopSpec
from catheter_drake.teleop.wsclient import MeshcatPeer, msgpack_map, wait_until

SPEC = TeleopSpec(rate=50.0, deadband=0.0, rate_scale=2e-3, max_speed=3e-3, step_size=5e-4, timeout=0.1)


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat(MeshcatParams(host="localhost"))



def rig(meshcat, spec, x0=0.05):
    dev = MeshcatControls(meshcat, spec)
    b = DiagramBuilder()
    inp = b.AddSystem(InsertionInput(dev, spec, x0))
    sim = Simulator(b.Build())
    return dev, inp, sim, inp.GetMyContextFromRoot(sim.get_context())


def test_msgpack_encoding_matches_the_spec():
    # msgpack spec: fixmap 0x8N, fixstr 0xa0|len, float 64 0xcb + IEEE 754 big endian
    assert msgpack_map({"type": "button"}) == b"\x81\xa4type\xa6button"
    assert msgpack_map({"v": 1.5}) == b"\x81\xa1v\xcb\x3f\xf8\x00\x00\x00\x00\x00\x00"


def test_rate_slider_buttons_and_browser_close(meshcat):
    dev, inp, sim, ctx = rig(meshcat, SPEC)
    sim.AdvanceTo(0.1)
    assert inp.request(ctx) == 0.05                    # no browser yet: silent
    peer = MeshcatPeer(meshcat.ws_url())
    assert wait_until(lambda: meshcat.GetNumActiveConnections() == 1)
    peer.slide(RATE_SLIDER, 1.0)                       # 1 mm/s = half of rate_scale
    assert wait_until(lambda: meshcat.GetSliderValue(RATE_SLIDER) == 1.0)
    sim.AdvanceTo(0.3)                                 # 10 updates at 1 mm/s
    x1 = inp.request(ctx)
    assert x1 == pytest.approx(0.05 + 10 * 0.02 * 1e-3, abs=1e-12)
    peer.slide(RATE_SLIDER, 0.0)
    peer.click(STEP_FORWARD_BUTTON)
    peer.click(STEP_FORWARD_BUTTON)
    peer.click(STEP_BACK_BUTTON)
    assert wait_until(lambda: meshcat.GetButtonClicks(STEP_BACK_BUTTON) == 1 and
                    meshcat.GetButtonClicks(STEP_FORWARD_BUTTON) == 2 and meshcat.GetSliderValue(RATE_SLIDER) == 0)
    sim.AdvanceTo(0.8)
    assert inp.request(ctx) == pytest.approx(x1 + SPEC.step_size, abs=1e-12)
    peer.slide(RATE_SLIDER, 2.0)
    assert wait_until(lambda: meshcat.GetSliderValue(RATE_SLIDER) == 2.0)
    peer.close()                                       # the browser goes away with the slider at full speed
    assert wait_until(lambda: meshcat.GetNumActiveConnections() == 0)
    x2 = inp.request(ctx)
    sim.AdvanceTo(1.2)
    assert inp.request(ctx) == x2                      # no motion
    assert dev.browser_closed
    assert meshcat.GetSliderValue(RATE_SLIDER) == 0.0  # a reconnecting browser does not resume the rate
    dev.shutdown()
    assert RATE_SLIDER not in meshcat.GetSliderNames()


def test_position_slider_and_stop_button(meshcat):
    spec = dataclasses.replace(SPEC, mode="position", position_deadband=0.0)
    dev, inp, sim, ctx = rig(meshcat, spec, x0=0.05)
    assert meshcat.GetSliderValue(POSITION_SLIDER) == pytest.approx(50.0)    # shows the insertion (mm)
    with MeshcatPeer(meshcat.ws_url()) as peer:
        assert wait_until(lambda: meshcat.GetNumActiveConnections() == 1)
        peer.slide(POSITION_SLIDER, 51.0)
        assert wait_until(lambda: meshcat.GetSliderValue(POSITION_SLIDER) == 51.0)
        sim.AdvanceTo(1.0)
        assert inp.request(ctx) == pytest.approx(0.051, abs=1e-12)
        peer.click(STEP_FORWARD_BUTTON)                # a step moves the slider itself
        assert wait_until(lambda: meshcat.GetButtonClicks(STEP_FORWARD_BUTTON) == 1)
        sim.AdvanceTo(1.5)
        assert meshcat.GetSliderValue(POSITION_SLIDER) == pytest.approx(51.5)
        assert inp.request(ctx) == pytest.approx(0.0515, abs=1e-12)
        peer.click(STOP_BUTTON)
        peer.slide(POSITION_SLIDER, 60.0)
        assert wait_until(lambda: meshcat.GetButtonClicks(STOP_BUTTON) == 1 and
                        meshcat.GetSliderValue(POSITION_SLIDER) == 60.0)
        sim.AdvanceTo(2.0)
        assert inp.stop_requested(ctx) and inp.request(ctx) == pytest.approx(0.0515, abs=1e-12)
    dev.shutdown()


def test_position_slider_follows_the_hold_while_no_browser(meshcat):
    spec = dataclasses.replace(SPEC, mode="position", position_deadband=0.0)
    dev, inp, sim, ctx = rig(meshcat, spec, x0=0.05)
    meshcat.SetSliderValue(POSITION_SLIDER, 70.0)     # moved while no browser is connected
    sim.AdvanceTo(0.1)
    assert inp.request(ctx) == 0.05 and meshcat.GetSliderValue(POSITION_SLIDER) == pytest.approx(50.0)
    dev.shutdown()
