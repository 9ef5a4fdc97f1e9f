"""The Drake system of an insertion input device: output ``insertion_request`` (1, m).

:class:`InsertionInput` polls an :class:`~catheter_drake.teleop.device.InsertionDevice` every
``1 / TeleopSpec.rate`` s (from the simulator's thread) and turns its readings into the
insertion request (the modes, deadband, scaling and limits of :mod:`catheter_drake.teleop.spec`):

* rate mode: ``speed = shaped(rate) * rate_scale``, clipped to ``max_speed``; the target
  advances by ``speed * h`` per period ``h``;
* position mode: ``target = device position + clutch offset`` (offset captured when the
  input becomes live and enabled, so engaging never jumps; 0 for an absolute device,
  which is shown the held insertion through ``on_hold`` instead; position changes below
  ``position_deadband`` ignored);
* steps add ``step_size`` m each to the target (rate mode) or to the clutch offset
  (position mode);
* the request moves toward the target at most ``max_speed * h`` per period and stays in
  [``min_insertion``, min(``max_insertion``, input ``insertion_limit``)]; the limit input
  (optional, from :class:`catheter_drake.teleop.gate.InsertionGate`) keeps a blocked rate input from
  winding up;
* **no motion** (target := request, clutch released, pending steps dropped) whenever
  the device is disconnected, has given no sign of life for ``timeout`` s (its clock),
  its dead-man switch is released, or a stop was requested; a stop is latched;
* **rejected readings** hold the request the same way (no motion that period), are
  counted in :attr:`InsertionInput.rejected` and logged (warning on the first of a run
  of them): a non-finite rate or position (a NaN would otherwise stay in the request for
  good, an infinite rate drive at full speed), and in position mode a change of a relative
  device's position by more than ``max_position_step`` (m) in one period, which no hand
  makes (an encoder glitch). After a rejected position the clutch re-engages on the next
  good reading, so neither a one-sample spike nor a real jump moves the target.

Discrete state: request (m), target (m), clutch offset (m, NaN = released), last used
device position (m, NaN), stop latch, live, enabled, request speed (m/s). Outputs:
``insertion_request`` (1, m) and ``input_status`` (4: stop latched, live, enabled,
request speed m/s), both functions of the state only (no feed-through), so the gate's
limit can feed back without an algebraic loop.
"""
from __future__ import annotations

import logging
import math

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

from .device import InsertionDevice
from .spec import TeleopSpec

__all__ = ["InsertionInput", "shape_rate", "STATUS_FIELDS"]

log = logging.getLogger(__name__)

STATUS_FIELDS = ("stop", "live", "enabled", "speed")
_REQ, _TGT, _CLUTCH, _LASTPOS, _STOP, _LIVE, _EN, _SPEED = range(8)


def shape_rate(a: float, deadband: float) -> float:
    """Deadband on a deflection fraction: 0 inside ``|a| <= deadband``, then linear from 0
    at the edge to +-1 at full deflection (input clipped to [-1, 1])."""
    a = float(np.clip(a, -1.0, 1.0))
    if abs(a) <= deadband:
        return 0.0
    return math.copysign((abs(a) - deadband) / (1.0 - deadband), a)


class InsertionInput(LeafSystem):
    """Args: the device (owned: shut down by :meth:`shutdown`), the teleop spec, the
    initial insertion (m; the request starts there and the device is told so),
    ``max_position_step`` (m per period, position mode, relative devices): a larger change
    between two readings is rejected as implausible; default 0.01 m per 20 ms period
    scaled to the input rate (0.5 m/s of hand motion), and never below 20 x the request's
    own ``max_speed * h``."""

    def __init__(self, device: InsertionDevice, spec: TeleopSpec, initial_insertion: float = 0.0,
                 max_position_step: float | None = None):
        super().__init__()
        self.device = device
        self.spec = spec
        self.period = 1.0 / spec.rate
        x0 = np.array([initial_insertion, initial_insertion, np.nan, np.nan, 0.0, 0.0, 0.0, 0.0])
        self._x = self.DeclareDiscreteState(x0)
        self._limit = self.DeclareVectorInputPort("insertion_limit", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("insertion_request", 1, lambda c, o: o.SetFromVector(self._xv(c)[:1]), xd)
        self.DeclareVectorOutputPort("input_status", 4,
                                     lambda c, o: o.SetFromVector(self._xv(c)[[_STOP, _LIVE, _EN, _SPEED]]), xd)
        if not math.isfinite(initial_insertion):
            raise ValueError(f"initial insertion {initial_insertion!r} m is not finite")
        step = max(0.5 / spec.rate, 20.0 * spec.max_speed / spec.rate) if max_position_step is None \
            else float(max_position_step)
        if not step > 0:
            raise ValueError(f"max_position_step {max_position_step!r} m must be > 0")
        self.max_position_step = step
        device.reset(float(initial_insertion))
        self.last_reading = None
        self.rejected = {"non_finite": 0, "position_jump": 0}
        self._rejecting = False

    def _xv(self, context):
        return context.get_discrete_state(self._x).get_value()

    # -------------------------------------------------------------- context helpers
    def request(self, context) -> float:
        return float(self._xv(context)[_REQ])

    def stop_requested(self, context) -> bool:
        return bool(self._xv(context)[_STOP] > 0.5)

    def halt(self, context) -> None:
        """Latch a stop in ``context`` (between simulator advances): no further motion."""
        x = np.array(self._xv(context))
        x[_STOP], x[_TGT], x[_SPEED], x[_CLUTCH] = 1.0, x[_REQ], 0.0, np.nan
        context.SetDiscreteState(0, x)

    def shutdown(self) -> None:
        self.device.shutdown()

    # -------------------------------------------------------------- the update
    def _reject(self, r, x, sp, t) -> str | None:
        """Why reading ``r`` must not be used (and count and log it), or None."""
        why = None
        for name in ("rate", "position"):
            v = getattr(r, name)
            if v is not None and not math.isfinite(float(v)):
                why, kind = f"non-finite {name} {v!r}", "non_finite"
                break
        else:
            if (sp.mode == "position" and r.position is not None and not r.absolute and not math.isnan(x[_CLUTCH])
                    and abs(float(r.position) - x[_LASTPOS]) > self.max_position_step):
                why, kind = (f"position jump {1e3 * (float(r.position) - x[_LASTPOS]):+.1f} mm in one period "
                             f"(plausible: {1e3 * self.max_position_step:.1f} mm)"), "position_jump"
        if why is None:
            self._rejecting = False
            return None
        self.rejected[kind] += 1
        if not self._rejecting:
            log.warning("input %s at t = %.3f s: %s; reading rejected, insertion held", self.device.channel_info,
                        t, why)
        self._rejecting = True
        return why

    def _update(self, context, discrete_state):
        sp, h = self.spec, self.period
        x = np.array(self._xv(context))
        t = context.get_time()
        hi = sp.max_insertion
        if self._limit.HasValue(context):
            hi = min(hi, float(self._limit.Eval(context)[0]))
        lo = sp.min_insertion
        r = self.device.poll(t)
        self.last_reading = r
        now = self.device.clock(t)
        live = bool(r.connected and r.stamp is not None and now - r.stamp <= sp.timeout)
        stop = x[_STOP] > 0.5 or bool(r.stop)
        req = x[_REQ]
        enabled = bool(r.enable)
        bad = self._reject(r, x, sp, t) if live and enabled and not stop else None
        if bad is not None or stop or not live or not enabled:   # no motion (clutch re-engages afterwards)
            tgt, x[_CLUTCH], x[_LASTPOS] = req, np.nan, np.nan
            self.device.on_hold(req)
        elif sp.mode == "rate":
            v = 0.0 if r.rate is None else shape_rate(r.rate, sp.deadband) * sp.rate_scale
            v = float(np.clip(v, -sp.max_speed, sp.max_speed))
            tgt = x[_TGT] + v * h + r.steps * sp.step_size
        else:
            if r.position is None:
                tgt = x[_TGT] + r.steps * sp.step_size
            else:
                p = float(r.position)
                if math.isnan(x[_CLUTCH]):
                    x[_CLUTCH], x[_LASTPOS] = (0.0 if r.absolute else req - p), p
                elif abs(p - x[_LASTPOS]) > sp.position_deadband:
                    x[_LASTPOS] = p
                x[_CLUTCH] += r.steps * sp.step_size
                tgt = x[_LASTPOS] + x[_CLUTCH]
        moving = not (stop or not live or not enabled or bad is not None)
        if moving:   # (no motion: the request holds exactly, even outside the limits)
            tgt = float(np.clip(tgt, lo, max(lo, hi)))
        dmax = sp.max_speed * h
        new = req + float(np.clip(tgt - req, -dmax, dmax))
        x[_REQ], x[_TGT] = new, tgt
        x[_STOP], x[_LIVE], x[_EN], x[_SPEED] = float(stop), float(live), float(enabled), (new - req) / h
        discrete_state.get_mutable_vector(0).SetFromVector(x)
        return EventStatus.Succeeded()
