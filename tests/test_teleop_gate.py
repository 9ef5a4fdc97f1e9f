"""The insertion gate (teleop/gate.py) on fixed inputs: force measure, warning, block at
the hard limit (output min(request, hold)), no release before the operator has
retracted retract_release below the blocking point with the force below the limit."""
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from catheter_drake.systems.ports import ContactSet
from catheter_drake.teleop.gate import GATE_BLOCKED, GATE_OK, GATE_WARNING, InsertionGate, force_measure
from catheter_drake.teleop.spec import ForceLimitSpec

SPEC = ForceLimitSpec(warning=0.1, limit=0.2, retract_release=1e-3)


def cs(*mags):
    n = len(mags)
    return ContactSet(np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), np.array(mags, float))


def test_force_measure():
    assert force_measure(cs()) == 0.0
    assert force_measure(cs(0.05, 0.07, 0.01)) == pytest.approx(0.13)
    assert force_measure(cs(0.05, 0.07, 0.01), "max") == pytest.approx(0.07)


def test_warn_block_hold_and_release():
    gate = InsertionGate(SPEC, 0.02, initial_insertion=0.05)
    sim = Simulator(gate)
    ctx = sim.get_mutable_context()
    req = gate.GetInputPort("requested_insertion")
    force = gate.GetInputPort("contact_forces")
    t = [0.0]

    def step(request, *mags):
        req.FixValue(ctx, [request])
        force.FixValue(ctx, AbstractValue.Make(cs(*mags)))
        t[0] += 0.02
        sim.AdvanceTo(t[0])            # one update (the one at t[0] comes with the next step)
        st = gate.GetOutputPort("gate_status").Eval(ctx)
        return int(st[0]), float(gate.GetOutputPort("insertion_request").Eval(ctx)[0]), st

    req.FixValue(ctx, [0.05])
    force.FixValue(ctx, AbstractValue.Make(cs()))
    sim.Initialize()
    assert step(0.051, 0.05)[0] == GATE_OK
    assert step(0.052, 0.06, 0.05)[0] == GATE_WARNING          # sum 0.11 >= 0.1
    state, out, st = step(0.053, 0.15, 0.06)                   # sum 0.21 >= 0.2: blocked
    assert state == GATE_BLOCKED and st[3] == 1
    point = st[2]
    assert point == pytest.approx(0.053)       # the blocking point: the request passed at that update
    assert gate.GetOutputPort("insertion_limit").Eval(ctx)[0] == point
    # the operator keeps pushing: output stays at the point
    assert step(0.056, 0.25)[1] == pytest.approx(point)
    # retracting 0.5 mm: followed, still blocked; re-advancing is held at the new low
    state, out, _ = step(point - 0.5e-3, 0.12)
    assert state == GATE_BLOCKED and out == pytest.approx(point - 0.5e-3)
    assert step(point, 0.12)[1] == pytest.approx(point - 0.5e-3)
    # retracted 1 mm but the force is still at the limit: stays blocked
    assert step(point - 1.1e-3, 0.2)[0] == GATE_BLOCKED
    # force below the limit and 1 mm retracted: released (warning level remains)
    state, out, st = step(point - 1.1e-3, 0.15)
    assert state == GATE_WARNING and out == pytest.approx(point - 1.1e-3)
    assert gate.GetOutputPort("insertion_limit").Eval(ctx)[0] == np.inf
    assert step(point - 0.5e-3, 0.05)[1] == pytest.approx(point - 0.5e-3)  # free to advance again
