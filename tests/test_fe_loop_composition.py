"""FEControlLoop.step is the composition its module documents, of public functions.

The step validates its constraint space once (in the plane) and shares the contact rows'
constants between its predict step and its inverse solve; its predicted tip, projection
and plane rows are one compiled call (Projection.plane_space) that sums in its own order.
Its outputs must be those of the documented sequence of public calls to round-off
(forces to 1e-12 N, positions and frames to 1e-15): FEModel.linearise, estimate_contact_forces for the
last actuation, Projection.project of the predicted tip, project_constraint_space,
solve_inverse, FEModel.apply (and, for a step moving a node by more than twice
max_tip_step, the cut step: estimate_contact_forces and apply for the scaled actuation).
"""
import numpy as np
import pytest

from catheter_drake.control.fe_loop import FEControlLoop, LoopMemory
from catheter_drake.control.fem_controller import estimate_contact_forces, solve_inverse
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.resources import model_path


@pytest.fixture(scope="module")
def model():
    return FEModel.from_files(model_path("catheters/paper_catheter.yaml"),
                              model_path("environments/paper_rigid_tube.yaml"))


def public_step(loop, state, insertion, memory):
    m = loop.model
    lin = m.linearise(state, Inputs(insertion=insertion))
    cs = lin.constraint_space
    lam_last = np.asarray(memory.lam_a, float)
    guess = None
    if state.lam_c_sample is not None and cs.n_c:
        guess = np.asarray(state.lam_c_sample, float)[lin.contacts.sample]
    lam_c0 = estimate_contact_forces(cs, lam_last, lam_c0=guess).magnitudes
    tip_pred = cs.delta_e_free + cs.W_ea @ lam_last + cs.W_ec @ lam_c0
    pf0 = loop.projection.project(tip_pred, memory.s)
    cs2 = loop.projection.project_constraint_space(cs, pf0)
    e = pf0.error_2d
    n = float(np.hypot(e[0], e[1]))
    delta_d = np.zeros(2) if n <= loop.max_tip_step else e * (1.0 - loop.max_tip_step / n)
    reached = max(loop.REACHED, 1e-6 * loop.max_tip_step)
    r = solve_inverse(cs2, delta_d, loop.lam_a_max, loop.lam_c_max, method=loop.method, eps=loop.eps,
                      warm_start=np.concatenate([lam_last, lam_c0]), last_safe=lam_last,
                      effort_weight=loop.effort_weight, restarts=memory.unreached % loop.RESTART_EVERY == 0,
                      reach_abs=reached)
    new = m.apply(lin, r.lam_a, r.lam_c)
    lam_a, lam_c = r.lam_a, r.lam_c
    move = new.p[1:] - state.p[1:] - (insertion - state.insertion) * m.axis
    d_max = float(np.sqrt(np.max(np.einsum("ij,ij->i", move, move))))
    if d_max > 2.0 * loop.max_tip_step:
        lam_a = lam_last + (2.0 * loop.max_tip_step / d_max) * (lam_a - lam_last)
        lam_c = estimate_contact_forces(cs, lam_a, lam_c0=lam_c).magnitudes
        new = m.apply(lin, lam_a, lam_c)
    return r, lam_a, lam_c, new, cs


@pytest.mark.parametrize("insertion, tensions, unreached", [
    (0.12, [0.1, 0.0, 0.0, 0.2], 0),    # on the wall of the S-tube, 14 candidates, restarts due
    (0.12, [0.1, 0.0, 0.0, 0.2], 3),    # the same without restarts
    (0.09, [0.0, 0.0, 0.2, 0.0], 0),    # another wall contact
    (0.005, [0.0, 0.0, 0.0, 0.0], 0),   # free: no contact candidates
])
def test_step_equals_the_public_composition(model, insertion, tensions, unreached):
    T = np.array(tensions)
    s = model.solve(model.rest_state(insertion), Inputs(insertion=insertion, cable_tensions=T),
                    load_steps=3)
    assert s.converged
    loop = FEControlLoop(model, model.environment.centreline)
    mem0 = loop.initial_memory(s.state)
    mem = LoopMemory(T, mem0.s, unreached)
    ins = insertion + 2.4e-5   # one step at 2.4 mm/s, 100 Hz
    got = loop.step(s.state, ins, mem)
    r, lam_a, lam_c, new, cs = public_step(loop, s.state, ins, mem)
    if insertion > 0.05:
        assert cs.n_c > 0 and np.any(lam_c > 0)
    else:
        assert cs.n_c == 0
    assert got.lam_c.shape == lam_c.shape
    assert np.abs(got.lam_a - lam_a).max() <= 1e-12 and np.abs(got.lam_c - lam_c).max(initial=0.0) <= 1e-12
    assert got.status.startswith(r.status)
    if lam_a is r.lam_a:
        assert abs(got.complementarity - float(r.complementarity.rel)) <= 1e-12
    assert np.abs(got.state.p - new.p).max() <= 1e-15 and np.abs(got.state.R - new.R).max() <= 1e-15
    assert np.abs(got.tip - model.tip_position(new)).max() <= 1e-15
