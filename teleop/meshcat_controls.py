"""Meshcat controls as the insertion input (the default: it needs only a browser).

Controls added to a ``pydrake.geometry.Meshcat`` (call it from the thread that created
it, DESIGN.md section 7; :meth:`MeshcatControls.poll` runs in the simulator's thread):

* rate mode: slider :data:`RATE_SLIDER` in mm/s, range +-``rate_scale``; a button
  :data:`ZERO_BUTTON` puts it back to 0;
* position mode: slider :data:`POSITION_SLIDER`, the insertion target in mm (absolute:
  no clutch), range [``min_insertion``, ``max_insertion``], initialised to the initial
  insertion and put back on the held insertion whenever the input holds (no browser,
  stop), so a browser that reconnects does not make the insertion jump;
* buttons :data:`STEP_FORWARD_BUTTON` / :data:`STEP_BACK_BUTTON` (one ``step_size``
  each click, in position mode by moving the slider; keyboard shortcuts ``MeshcatInputSpec.step_forward_key`` /
  ``step_back_key`` in the browser) and :data:`STOP_BUTTON` (latched stop; shortcut
  ``stop_key``).

Sign of life: at least one browser connected (``GetNumActiveConnections``). With none
the input is silent (no motion) and the rate slider is put back to 0 on the server, so
a browser that reconnects does not resume the old rate. :attr:`browser_closed` is True
once a browser had connected and none is left (the teleop app stops then).
"""
from __future__ import annotations

import time

from .device import InsertionDevice, Reading
from .spec import TeleopSpec

__all__ = ["MeshcatControls", "RATE_SLIDER", "POSITION_SLIDER", "STEP_FORWARD_BUTTON", "STEP_BACK_BUTTON",
           "STOP_BUTTON", "ZERO_BUTTON"]

RATE_SLIDER = "Insertion rate (mm/s)"
POSITION_SLIDER = "Insertion (mm)"
STEP_FORWARD_BUTTON = "Step forward"
STEP_BACK_BUTTON = "Step back"
STOP_BUTTON = "STOP"
ZERO_BUTTON = "Zero rate"


class MeshcatControls(InsertionDevice):
    modes = ("rate", "position")

    def __init__(self, meshcat, spec: TeleopSpec | None = None):
        self.mc = meshcat
        self.spec = spec or TeleopSpec()
        sp = self.spec
        self.mode = sp.mode
        self.channel_info = f"Meshcat controls at {meshcat.web_url()}"
        if self.mode == "rate":
            r = sp.rate_scale * 1e3
            self.slider = RATE_SLIDER
            meshcat.AddSlider(RATE_SLIDER, -r, r, r / 100.0, 0.0)
            meshcat.AddButton(ZERO_BUTTON)
        else:
            self.slider = POSITION_SLIDER
            meshcat.AddSlider(POSITION_SLIDER, sp.min_insertion * 1e3, sp.max_insertion * 1e3, 0.01,
                              sp.min_insertion * 1e3)
        km = sp.meshcat
        self._buttons = {STEP_FORWARD_BUTTON: km.step_forward_key, STEP_BACK_BUTTON: km.step_back_key,
                         STOP_BUTTON: km.stop_key}
        for name, key in self._buttons.items():
            if key:
                meshcat.AddButton(name, key)
            else:
                meshcat.AddButton(name)
        if self.mode == "rate":
            self._buttons[ZERO_BUTTON] = None
        self._clicks = {name: meshcat.GetButtonClicks(name) for name in self._buttons}
        self._stamp: float | None = None
        self.had_connection = False
        self._closed = False

    def reset(self, insertion: float) -> None:
        if self.mode == "position":
            self.mc.SetSliderValue(POSITION_SLIDER, insertion * 1e3)

    def _new_clicks(self, name: str) -> int:
        n = self.mc.GetButtonClicks(name)
        d, self._clicks[name] = n - self._clicks[name], n
        return max(0, d)

    @property
    def browser_closed(self) -> bool:
        return self.had_connection and self.mc.GetNumActiveConnections() == 0

    def poll(self, sim_time: float) -> Reading:
        mc = self.mc
        live = mc.GetNumActiveConnections() > 0
        if live:
            self.had_connection = True
            self._stamp = time.monotonic()
        steps = self._new_clicks(STEP_FORWARD_BUTTON) - self._new_clicks(STEP_BACK_BUTTON)
        stop = self._new_clicks(STOP_BUTTON) > 0
        if self.mode == "rate":
            if self._new_clicks(ZERO_BUTTON) > 0 or stop or not live:
                mc.SetSliderValue(RATE_SLIDER, 0.0)
            return Reading(rate=mc.GetSliderValue(RATE_SLIDER) / (self.spec.rate_scale * 1e3), steps=steps, stop=stop,
                           stamp=self._stamp)
        pos = mc.GetSliderValue(POSITION_SLIDER)
        if steps and live:      # position mode: a step moves the slider itself (it shows the target)
            pos = min(max(pos + steps * self.spec.step_size * 1e3, self.spec.min_insertion * 1e3),
                      self.spec.max_insertion * 1e3)
            mc.SetSliderValue(POSITION_SLIDER, pos)
        return Reading(position=pos * 1e-3, absolute=True, stop=stop, stamp=self._stamp)

    def on_hold(self, insertion: float) -> None:
        if self.mode == "position" and abs(self.mc.GetSliderValue(POSITION_SLIDER) - insertion * 1e3) > 1e-9:
            self.mc.SetSliderValue(POSITION_SLIDER, insertion * 1e3)

    def shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        names = set(self.mc.GetButtonNames())
        for name in self._buttons:
            if name in names:
                self.mc.DeleteButton(name)
        if self.slider in set(self.mc.GetSliderNames()):
            self.mc.DeleteSlider(self.slider)
