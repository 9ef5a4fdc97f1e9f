"""Operator feedback in Meshcat: contact-force warning and block, tracking error,
insertion, input state.

:class:`OperatorDisplay` (LeafSystem, publishes at ``rate`` Hz and at initialisation,
from the simulator's thread: DESIGN.md section 7):

* inputs ``gate_status`` (4, :class:`catheter_drake.teleop.gate.InsertionGate`), ``input_status`` (4,
  :class:`catheter_drake.teleop.input_system.InsertionInput`), ``tracking_error`` (3, m),
  ``measured_insertion`` (1, m), ``insertion_request`` (1, m);
* colour: the scene background and a status lamp (a sphere at ``lamp_position``) turn
  orange at the warning threshold and red while insertion is blocked (green lamp and
  the default background otherwise, grey lamp when the input is silent or stopped);
* text: a Meshcat button labelled with the status message (:attr:`message`; clicking it
  does nothing) is replaced whenever the message changes; it is also printed by the
  teleop application;
* gauges: read-only sliders :data:`FORCE_GAUGE` (N), :data:`ERROR_GAUGE` (mm) and
  :data:`INSERTION_GAUGE` (mm, measured) set every publish; with the optional input
  ``contact_forces`` (:class:`~catheter_drake.systems.ports.ContactSet`, the set the gate
  reads) connected, :data:`FRICTION_GAUGE` (N): the axial part of the contacts' friction,
  :func:`axial_friction`, what the wall's friction adds to the force the insertion stage
  pushes with (0 when the set has no friction: a frictionless model).
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus, LeafSystem

from catheter_drake.systems.ports import ContactSet

from .gate import GATE_BLOCKED, GATE_WARNING
from .spec import TeleopSpec

__all__ = ["OperatorDisplay", "status_message", "axial_friction", "FORCE_GAUGE", "ERROR_GAUGE", "INSERTION_GAUGE",
           "FRICTION_GAUGE", "STATUS_PREFIX",
           "LAMP_PATH", "BACKGROUND", "LAMP_RGBA"]

FORCE_GAUGE = "Contact force (N)"
ERROR_GAUGE = "Tracking error (mm)"
INSERTION_GAUGE = "Measured insertion (mm)"
FRICTION_GAUGE = "Axial friction (N)"
STATUS_PREFIX = "Status: "
LAMP_PATH = "/teleop/lamp"
#: (top, bottom) background colours: meshcat's default, warning, blocked
BACKGROUND = {"ok": ([0.529, 0.808, 0.980], [0.098, 0.098, 0.439]),
              "warning": ([1.0, 0.75, 0.3], [0.55, 0.3, 0.0]),
              "blocked": ([1.0, 0.35, 0.35], [0.5, 0.0, 0.0])}
LAMP_RGBA = {"ok": Rgba(0.1, 0.8, 0.1, 1.0), "warning": Rgba(1.0, 0.6, 0.0, 1.0), "blocked": Rgba(1.0, 0.0, 0.0, 1.0),
             "idle": Rgba(0.5, 0.5, 0.5, 1.0)}


def axial_friction(cs: ContactSet, axis) -> float:
    """The axial part of the contacts' friction (N): -sum_i friction_i . axis, the unit
    insertion axis; positive when the wall's friction resists insertion (the force on the
    catheter points back along the axis), negative while it resists a retraction."""
    ft = cs.friction_forces
    if not len(ft):
        return 0.0
    a = np.asarray(axis, float)
    return float(-np.sum(ft @ (a / np.linalg.norm(a))))


def status_message(spec: TeleopSpec, gate_status, input_status) -> tuple[str, str]:
    """(level, message) for the operator: level ``ok``/``warning``/``blocked``/``idle``."""
    state, force = int(gate_status[0]), float(gate_status[1])
    stop, live, enabled = (float(v) > 0.5 for v in input_status[:3])
    f = spec.forces
    if state == GATE_BLOCKED:
        return "blocked", (f"INSERTION BLOCKED: contact force {force:.2f} N >= {f.limit:g} N; "
                           f"retract {f.retract_release * 1e3:g} mm to release")
    if state == GATE_WARNING:
        return "warning", f"WARNING: contact force {force:.2f} N >= {f.warning:g} N (limit {f.limit:g} N)"
    if stop:
        return "idle", "STOPPED"
    if not live:
        return "idle", "no input (silent or disconnected): holding"
    if not enabled:
        return "idle", "dead-man released: holding"
    return "ok", "OK"


class OperatorDisplay(LeafSystem):
    def __init__(self, meshcat, spec: TeleopSpec, rate: float = 10.0, lamp_position=(-0.01, 0.0, 0.02),
                 max_error_mm: float = 10.0, insertion_axis=(1.0, 0.0, 0.0)):
        super().__init__()
        self.mc, self.spec = meshcat, spec
        self._g = self.DeclareVectorInputPort("gate_status", 4)
        self._i = self.DeclareVectorInputPort("input_status", 4)
        self._e = self.DeclareVectorInputPort("tracking_error", 3)
        self._m = self.DeclareVectorInputPort("measured_insertion", 1)
        self._r = self.DeclareVectorInputPort("insertion_request", 1)
        self._c = self.DeclareAbstractInputPort("contact_forces", AbstractValue.Make(ContactSet()))
        self.axis = np.asarray(insertion_axis, float)
        self.DeclarePeriodicPublishEvent(1.0 / rate, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        meshcat.SetObject(LAMP_PATH, Sphere(0.004), LAMP_RGBA["idle"])
        meshcat.SetTransform(LAMP_PATH, RigidTransform(np.asarray(lamp_position, float)))
        meshcat.AddSlider(FORCE_GAUGE, 0.0, 2.0 * spec.forces.limit, spec.forces.limit / 100.0, 0.0)
        meshcat.AddSlider(ERROR_GAUGE, 0.0, max_error_mm, 0.01, 0.0)
        meshcat.AddSlider(FRICTION_GAUGE, -spec.forces.limit, spec.forces.limit, spec.forces.limit / 1000.0, 0.0)
        self.friction_N = 0.0   # the last axial friction shown (N, unclipped)
        meshcat.AddSlider(INSERTION_GAUGE, spec.min_insertion * 1e3, spec.max_insertion * 1e3, 0.01,
                          spec.min_insertion * 1e3)
        self.level, self.message = None, ""
        self._button = None
        self.history: list[tuple[float, str, str]] = []   # (t, level, message) at every change

    def _set_level(self, level: str) -> None:
        top, bottom = BACKGROUND["ok" if level == "idle" else level]
        self.mc.SetProperty("/Background", "top_color", top)
        self.mc.SetProperty("/Background", "bottom_color", bottom)
        self.mc.SetProperty(LAMP_PATH, "color", list(LAMP_RGBA[level].rgba))

    def _publish(self, context):
        g, i = self._g.Eval(context), self._i.Eval(context)
        level, msg = status_message(self.spec, g, i)
        if level != self.level:
            self._set_level(level)
        # the numbers inside a message change every publish: re-label only on a new state
        if level != self.level or (level == "idle" and msg != self.message):
            if self._button is not None:
                self.mc.DeleteButton(self._button)
            self._button = STATUS_PREFIX + msg
            self.mc.AddButton(self._button)
            self.history.append((context.get_time(), level, msg))
        self.level, self.message = level, msg
        self.mc.SetSliderValue(FORCE_GAUGE, float(min(g[1], 2.0 * self.spec.forces.limit)))
        self.mc.SetSliderValue(ERROR_GAUGE, float(np.linalg.norm(self._e.Eval(context)) * 1e3))
        self.mc.SetSliderValue(INSERTION_GAUGE, float(self._m.Eval(context)[0] * 1e3))
        if self._c.HasValue(context):
            lim = self.spec.forces.limit
            self.friction_N = axial_friction(self._c.Eval(context), self.axis)
            self.mc.SetSliderValue(FRICTION_GAUGE, float(np.clip(self.friction_N, -lim, lim)))
        return EventStatus.Succeeded()

    def remove(self) -> None:
        """Delete the display's controls (the lamp stays in the scene)."""
        if self._button is not None and self._button in set(self.mc.GetButtonNames()):
            self.mc.DeleteButton(self._button)
        names = set(self.mc.GetSliderNames())
        for s in (FORCE_GAUGE, ERROR_GAUGE, INSERTION_GAUGE, FRICTION_GAUGE):
            if s in names:
                self.mc.DeleteSlider(s)
