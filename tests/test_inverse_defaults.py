"""The inverse problem's public defaults pick the least-tension actuation (DESIGN.md section 12).

With four cables and a 2D plane error the paper's objective (9) is blind to antagonist
co-contraction (a 2D null space of cable forces). Left to it, a solve may return all four
cables pulling near their limits: the linearised target is met, but the co-contraction
compresses the soft bending section and the nonlinear model ends far from the target.

The case: the shipped catheter in the shipped rigid S-tube at 120 mm insertion, at
equilibrium under tensions T0 = [0.1, 0, 0, 0.2] N and touching the wall. The target is
planted: the linearised tip under lam* = [0.12, 0, 0, 0.24] N (one cable of each
antagonist pair slack: the least-tension actuation that reaches it) with its exact contact
forces, 1.17 mm from the current tip in the bending plane. References: the planted forces,
and the nonlinear FE model's static equilibrium under the returned tensions (its tip must
land on the target to the linearisation's own error, that of lam* itself, ~0.016 mm).
"""
import numpy as np
import pytest

from catheter_drake.control.fe_loop import FEControlLoop
from catheter_drake.control.fem_controller import FemController, estimate_contact_forces, solve_inverse
from catheter_drake.control.projection import Projection
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.geometry.centreline import Centreline
from catheter_drake.resources import model_path

INSERTION = 0.12
T0 = np.array([0.1, 0.0, 0.0, 0.2])
PLANTED = np.array([0.12, 0.0, 0.0, 0.24])


@pytest.fixture(scope="module")
def case():
    m = FEModel.from_files(model_path("catheters/paper_catheter.yaml"),
                           model_path("environments/paper_rigid_tube.yaml"))
    r = m.solve(m.rest_state(INSERTION), Inputs(insertion=INSERTION, cable_tensions=T0), load_steps=3)
    assert r.converged and np.any(r.lam_c > 0)
    state = r.state
    pf = Projection(m.environment.centreline).project(m.tip_position(state), None)
    cs3 = m.linearise(state, Inputs(insertion=INSERTION)).constraint_space
    cs = Projection(m.environment.centreline).project_constraint_space(cs3, pf)
    lc = estimate_contact_forces(cs, PLANTED).magnitudes
    assert np.any(lc > 0)  # the planted actuation keeps the catheter on the wall
    target = cs.W_ea @ PLANTED + cs.W_ec @ lc + cs.delta_e_free
    assert np.linalg.norm(target - pf.error_2d) == pytest.approx(1.17e-3, abs=0.01e-3)

    def miss(lam_a):
        """Plane distance (m) from the target of the nonlinear equilibrium under lam_a."""
        s = m.solve(state, Inputs(insertion=INSERTION, cable_tensions=lam_a), load_steps=3)
        assert s.converged
        return float(np.linalg.norm(pf.plane @ (m.tip_position(s.state) - pf.P) - target))

    planted_miss = miss(PLANTED)
    assert planted_miss < 0.02e-3  # the linearisation's own error over 1.17 mm
    return m, state, pf, cs, target, miss, planted_miss


def _check_least_tension(lam_a, miss, planted_miss):
    assert np.abs(lam_a - PLANTED).max() < 1e-3, lam_a
    assert miss(lam_a) < planted_miss + 1e-6


def test_solve_inverse_default_is_least_tension(case):
    m, state, pf, cs, target, miss, planted_miss = case
    r = solve_inverse(cs, target, m.cables.max_tension)  # cold: no warm start
    assert r.ok, r.status
    assert r.tracking_error < 1e-8
    _check_least_tension(r.lam_a, miss, planted_miss)


def test_fem_controller_default_is_least_tension(case):
    m, state, pf, cs, target, miss, planted_miss = case
    r = FemController(m.cables.max_tension).step(cs, target)
    assert r.ok, r.status
    _check_least_tension(r.lam_a, miss, planted_miss)


def test_fe_loop_default_is_least_tension(case):
    """The FE loop with its defaults, driven onto a line through the target (along the
    tube's tangent there), from the equilibrium under T0: it ends with one cable of each
    antagonist pair slack and the plane error closed."""
    m, state, pf, cs, target, miss, planted_miss = case
    point = pf.P + pf.plane.T @ target
    line = Centreline.straight(point - 0.05 * pf.frame[:, 0], pf.frame[:, 0], 0.1)
    loop = FEControlLoop(m, line, window=0.02)
    mem = loop.initial_memory(state)
    s = state
    for _ in range(20):
        r = loop.step(s, INSERTION, mem)
        s, mem = r.state, r.memory
    assert r.ok, r.status
    assert np.linalg.norm(r.projection.error_2d) < 1e-5
    la = r.lam_a
    assert min(la[0], la[2]) < 1e-3 * la.max() and min(la[1], la[3]) < 1e-3 * la.max(), la
    assert np.abs(la - PLANTED).max() < 0.01, la



def test_default_does_not_restart_for_the_least_tension_shortfall():
    # the least-tension optimum stops short of a reachable target (here 0.3 nm); the
    # default reached tolerance (REACH_ABS) must take that as reached, or every call runs
    # the restarts (7 more mode searches) for nothing: the same solution, eight times the work
    from catheter_drake.control.fem_controller import REACH_ABS
    from catheter_drake.fem.constraint_space import ConstraintSpace
    rng = np.random.default_rng(0)
    n, n_a, n_c = 120, 4, 8
    A = rng.standard_normal((n, n))
    K = 1e3 * (A @ A.T / n + np.eye(n))
    H = np.zeros((2 + n_a + n_c, n))
    H[:2, -2:] = np.eye(2)
    H[2:2 + n_a] = rng.standard_normal((n_a, n)) * np.linspace(0.1, 1, n) / np.sqrt(n)
    for j in range(n_c):
        k = rng.integers(0, n - 6)
        H[2 + n_a + j, k:k + 6] = rng.standard_normal(6)
    W = H @ np.linalg.solve(K, H[2:].T)
    lam_a = 0.1 + 0.6 * rng.random(n_a)
    act = rng.random(n_c) < 0.5
    lam_c = np.where(act, 0.2 + rng.random(n_c), 0.0)
    d = rng.standard_normal(2 + n_a + n_c) * 1e-3
    d[2 + n_a:] = np.where(act, 0.0, 1e-4) - W[2 + n_a:] @ np.concatenate([lam_a, lam_c])
    cs = ConstraintSpace(W, d, 2, n_a, n_c)
    target = W[:2] @ np.concatenate([lam_a, lam_c]) + d[:2]       # reachable: planted
    strict = solve_inverse(cs, target, 1.0, reach_abs=0.0)
    assert 0 < strict.tracking_error <= REACH_ABS                # short of it by the tie-break
    ws = np.concatenate([strict.lam_a, strict.lam_c])
    warm_strict = solve_inverse(cs, target, 1.0, reach_abs=0.0, warm_start=ws)
    warm = solve_inverse(cs, target, 1.0, warm_start=ws)
    assert warm_strict.iterations > 2                            # the strict tolerance restarts
    assert warm.iterations <= 2
    np.testing.assert_allclose(warm.lam_a, warm_strict.lam_a, atol=1e-9)
