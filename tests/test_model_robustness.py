"""Bad inputs raise clear errors, failures are flagged, and the caller's state is untouched."""
import numpy as np
import pytest

from catheter_drake.fem.cables import Cables
from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import BeamState, CatheterSim, FEModel, Inputs, ModelError


def model():
    ne = 10
    cab = Cables(ne + 1, [(0, ne)], np.array([[0.0, 0.0, -0.002]]), max_tension=[2.0])
    return FEModel(Sections.uniform(0.1, ne, EA=1e3, GA=1e3, EI=1e-3, GJ=1e-3), cab)


def snapshot(s: BeamState):
    return s.p.copy(), s.R.copy(), s.insertion


def unchanged(s, snap):
    return np.array_equal(s.p, snap[0]) and np.array_equal(s.R, snap[1]) and s.insertion == snap[2]


@pytest.mark.parametrize("bad, match", [
    (Inputs(cable_tensions=[np.nan]), r"cable_tensions.*finite"),
    (Inputs(tip_force=[0, np.inf, 0]), r"tip_force.*finite"),
    (Inputs(insertion=np.nan), r"insertion.*finite"),
    (Inputs(cable_tensions=[2.5]), r"cable_tensions\[0\] \(cable_1\) = 2.5 N: must be in \[0, 2\]"),
    (Inputs(cable_tensions=[-0.1]), r"cables only pull"),
    (Inputs(cable_tensions=[0.1, 0.2]), r"cable_tensions: expected shape \(1,\)"),
    (Inputs(cable_tensions=[0.1], cable_displacements=[0.001]), r"not both"),
    (Inputs(prescribed_tip=([[0, 0, 1.0], [0, 0, 2.0]], [0.0, 0.0])), r"linearly dependent"),
])
def test_bad_inputs_raise_model_error_and_leave_state(bad, match):
    m = model()
    s = m.rest_state()
    snap = snapshot(s)
    for call in (m.step, m.solve):
        with pytest.raises(ModelError, match=match):
            call(s, bad)
        assert unchanged(s, snap)


def test_non_finite_state_is_rejected():
    m = model()
    s = m.rest_state()
    s.p[3, 1] = np.nan
    with pytest.raises(ModelError, match="not finite"):
        m.step(s)


def test_infinite_frame_is_rejected_by_solve():
    m = model()
    s = m.rest_state()
    s.R[4, 2, 2] = -np.inf
    with pytest.raises(ModelError, match="not finite"):
        m.solve(s)


@pytest.mark.parametrize("tol", [0.0, -1e-6, np.nan, np.inf])
def test_solve_rejects_a_tolerance_that_is_not_positive(tol):
    m = model()
    with pytest.raises(ModelError, match=r"FEModel.solve: tol = .*must be a finite number > 0"):
        m.solve(m.rest_state(), Inputs(cable_tensions=[0.5]), tol=tol)


def test_non_convergence_is_flagged_not_raised():
    m = model()
    s = m.rest_state()
    snap = snapshot(s)
    r = m.solve(s, Inputs(cable_tensions=[2.0]), max_iterations=2, tol=1e-12)
    assert not r.converged and r.status == "not converged"
    assert r.residual > 0
    assert unchanged(s, snap)


def test_real_time_steps_converge_to_the_equilibrium():
    """Repeated one-linearisation steps reach the same equilibrium as the full solve."""
    m = model()
    inp = Inputs(cable_tensions=[0.5])
    ref = m.solve(m.rest_state(), inp, tol=1e-11)
    s = m.rest_state()
    for _ in range(60):
        r = m.step(s, inp)
        s = r.state
        if r.converged:
            break
    assert r.converged
    assert np.abs(s.p - ref.state.p).max() < 1e-8


def test_sim_commits_only_successful_calls():
    sim = CatheterSim(model())
    sim.set_cable_tensions([1.0])
    r = sim.solve(max_iterations=1)
    assert not r.converged
    assert np.allclose(sim.nodes[:, 2], 0.0)  # still straight
    r = sim.solve()
    assert r.converged and sim.tip[2] < -0.009  # kappa = T r / EI = 2 /m: w ~ L^2 kappa / 2
    assert sim.W.shape == (4, 1)
