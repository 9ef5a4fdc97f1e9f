"""Insertion sources: the operator's insertion request (m) as a function of time.

:class:`InsertionSource` evaluates an :class:`~catheter_drake.scenario.InsertionSpec`
(constant speed with optional delay and stop, or a piecewise-linear profile) at the
Context's time; output ``insertion_request`` (1, m). Stateless: a pure function of time.
"""
from __future__ import annotations

from pydrake.systems.framework import LeafSystem

from ..scenario import InsertionSpec

__all__ = ["InsertionSource"]


class InsertionSource(LeafSystem):
    def __init__(self, spec: InsertionSpec):
        super().__init__()
        self.spec = spec
        self.DeclareVectorOutputPort("insertion_request", 1,
                                     lambda c, o: o.SetFromVector([spec.value(c.get_time())]),
                                     {self.time_ticket()})
