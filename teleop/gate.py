"""The insertion gate: between the input device and the station's ``insertion_request``,
it warns at a contact-force threshold and blocks further insertion above a hard limit
until the operator retracts.

:class:`InsertionGate` (a LeafSystem, period ``1 / TeleopSpec.rate``):

* inputs ``requested_insertion`` (1, m: the input device's request) and
  ``contact_forces`` (:class:`~catheter_drake.systems.ports.ContactSet`, N);
* output ``insertion_request`` (1, m) = the request while open; while blocked
  ``min(request, hold)``, where ``hold`` starts at the gate output when the block began
  and follows the request down (so re-advancing during a block is stopped again);
* output ``insertion_limit`` (1, m): ``hold`` while blocked, +inf while open (state only;
  fed back to :class:`catheter_drake.teleop.input_system.InsertionInput` against wind-up);
* output ``gate_status`` (4): state (0 ok, 1 warning, 2 blocked), the force measure (N),
  the blocking point (m, NaN while never blocked), the number of blocks so far.

Force measure: ``sum`` or ``max`` of the contact magnitudes (:class:`ForceLimitSpec`).
Transitions at each update: open -> blocked when force >= ``limit`` (the blocking point
is the request at that update, i.e. what the station is being sent: no step back); blocked -> open when the request is at least
``retract_release`` m below the blocking point *and* force < ``limit``.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from catheter_drake.systems.ports import ContactSet

from .spec import ForceLimitSpec

__all__ = ["InsertionGate", "force_measure", "GATE_OK", "GATE_WARNING", "GATE_BLOCKED"]

GATE_OK, GATE_WARNING, GATE_BLOCKED = 0, 1, 2
_STATE, _FORCE, _POINT, _COUNT, _HOLD, _OUT = range(6)


def force_measure(cs: ContactSet, how: str = "sum") -> float:
    """Scalar contact force (N) of a ContactSet: ``sum`` or ``max`` of its magnitudes."""
    m = np.asarray(cs.magnitudes, float)
    if m.size == 0:
        return 0.0
    return float(np.sum(m) if how == "sum" else np.max(m))


class InsertionGate(LeafSystem):
    def __init__(self, spec: ForceLimitSpec, period: float, initial_insertion: float = 0.0):
        super().__init__()
        self.spec = spec
        self.period = float(period)
        x0 = np.array([GATE_OK, 0.0, np.nan, 0.0, np.inf, initial_insertion])
        self._x = self.DeclareDiscreteState(x0)
        self._req = self.DeclareVectorInputPort("requested_insertion", 1)
        self._cs = self.DeclareAbstractInputPort("contact_forces", AbstractValue.Make(ContactSet()))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("insertion_request", 1, self._calc_out,
                                     {self.xd_ticket(), self._req.ticket()})
        self.DeclareVectorOutputPort("insertion_limit", 1, lambda c, o: o.SetFromVector(
            [self._xv(c)[_HOLD] if self._xv(c)[_STATE] == GATE_BLOCKED else np.inf]), xd)
        self.DeclareVectorOutputPort("gate_status", 4, lambda c, o: o.SetFromVector(self._xv(c)[:4]), xd)

    def _xv(self, context):
        return context.get_discrete_state(self._x).get_value()

    def _gated(self, x, req: float) -> float:
        return min(req, x[_HOLD]) if x[_STATE] == GATE_BLOCKED else req

    def _calc_out(self, context, output):
        output.SetFromVector([self._gated(self._xv(context), float(self._req.Eval(context)[0]))])

    def _update(self, context, discrete_state):
        sp = self.spec
        x = np.array(self._xv(context))
        req = float(self._req.Eval(context)[0])
        f = force_measure(self._cs.Eval(context), sp.measure)
        blocked = x[_STATE] == GATE_BLOCKED
        if blocked:
            x[_HOLD] = min(x[_HOLD], req)
            if req <= x[_POINT] - sp.retract_release and f < sp.limit:
                blocked = False
                x[_HOLD] = np.inf
        elif f >= sp.limit:
            blocked = True
            x[_POINT] = x[_HOLD] = req      # what the station is being sent now (open: output = request)
            x[_COUNT] += 1
        x[_STATE] = GATE_BLOCKED if blocked else (GATE_WARNING if f >= sp.warning else GATE_OK)
        x[_FORCE] = f
        x[_OUT] = self._gated(x, req)
        discrete_state.get_mutable_vector(0).SetFromVector(x)
        return EventStatus.Succeeded()
