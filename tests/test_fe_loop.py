"""The FE model loop (catheter_drake.control.fe_loop) closed on the real FE model.

Insertion through the paper's rigid S-tube at 2.4 mm/s with the loop at 100 Hz (24 um of
insertion per step: the one-Newton-step linearisation error per step is O(step^2) and the
next step corrects it; 100 Hz keeps the whole 130 mm insertion at ~5400 steps, ~20 s).
References: the tube's centreline distance by a global nearest-point search (itself
tested against brute force), the contact gaps re-detected on the new configurations,
the exact cable lengths of the new configurations and a static equilibrium solve of
the FE model with the loop's tensions.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from catheter_drake.control.fe_loop import FEControlLoop, FELoopResult, LoopMemory
from catheter_drake.fem.model import FEModel, Inputs

CATH = "models/catheters/paper_catheter.yaml"
TUBE = "models/environments/paper_rigid_tube.yaml"
RATE = 100.0        # Hz
SPEED = 2.4e-3      # m/s


@pytest.fixture(scope="module")
def model():
    return FEModel.from_files(CATH, TUBE)


@pytest.fixture(scope="module")
def insertion_run(model):
    """Insert until the tip is 2 mm before the end of the trajectory (~130 mm)."""
    traj = model.environment.centreline
    loop = FEControlLoop(model, traj)
    state = model.rest_state(0.0)
    mem = loop.initial_memory(state)
    hist = []
    saved = {}
    k = 0
    while True:
        k += 1
        ins = SPEED * k / RATE
        r = loop.step(state, ins, mem)
        d = float(traj.closest(r.tip).distance[0])  # global search: independent of the window
        rec = dict(ins=ins, dist=d, s=r.projection.s, n_act=int(np.sum(r.lam_c > 0)), ok=r.ok,
                   comp=r.complementarity, lam_a=r.lam_a.copy(), status=r.status)
        if k % 250 == 0:  # spot checks against the exact nonlinear read-outs
            rec["d_a"] = r.cable_displacement.copy()
            rec["d_a_exact"] = model.cable_displacements(r.state)
            c = model.detect_contacts(r.state)
            rec["touching_gaps"] = c.gap  # gaps of the new configuration's candidates
            rec["lam_c_max"] = float(r.lam_c.max(initial=0.0))
        hist.append(rec)
        if rec["n_act"] >= 1 and len(r.lam_c) >= 3 and len(r.lam_c) < saved.get("few_nc", 13):
            saved["few"] = (r.state, ins, r.memory)  # the smallest instance with active contacts
            saved["few_nc"] = len(r.lam_c)
        saved["last"] = (r.state, ins, r.memory)
        state, mem = r.state, r.memory
        if r.projection.s > traj.length - 0.002:
            break
    return SimpleNamespace(loop=loop, state=state, memory=mem, hist=hist, last=r, saved=saved)


def test_tip_stays_on_the_centreline_with_contacts_active(insertion_run):
    loop, hist = insertion_run.loop, insertion_run.hist
    ins = np.array([h["ins"] for h in hist])
    dist = np.array([h["dist"] for h in hist])
    assert ins[-1] > 0.125  # the tip went through both bends
    past = ins > 0.005
    print(f"\n{len(hist)} steps, insertion {ins[-1] * 1e3:.1f} mm, max distance past 5 mm "
          f"{dist[past].max() * 1e6:.3g} um")
    assert dist[past].max() <= 1e-4
    n_act = np.array([h["n_act"] for h in hist])
    assert np.sum(n_act > 0) > 0.1 * len(hist), "contacts must be active for a good part of the run"
    assert all(h["ok"] for h in hist), {h["status"] for h in hist}
    assert max(h["comp"] for h in hist) <= 1e-9
    lam = np.array([h["lam_a"] for h in hist])
    assert np.all(lam >= 0) and np.all(lam <= loop.lam_a_max)


def test_contact_forces_act_where_the_catheter_touches_the_wall(insertion_run):
    hist = insertion_run.hist
    checked = 0
    for h in hist:
        if "touching_gaps" in h and h["lam_c_max"] > 0:
            # after applying a positive contact force the catheter touches the wall: the
            # re-detected closest gap is ~0 (first-order step, so within a few um), never
            # a penetration
            assert h["touching_gaps"].min() >= -5e-6
            assert h["touching_gaps"].min() <= 5e-6
            checked += 1
    assert checked >= 3


def test_cable_displacement_output_matches_the_exact_cable_lengths(insertion_run):
    hist = insertion_run.hist
    pairs = [(h["d_a"], h["d_a_exact"]) for h in hist if "d_a" in h]
    assert len(pairs) >= 10
    for d, ex in pairs:
        assert np.allclose(d, ex, atol=1e-7), (d, ex)


def test_loop_state_is_a_static_equilibrium_of_the_model_with_its_tensions(model, insertion_run):
    """The quasi-static loop leaves the model where the full Newton solve with the same
    tensions puts it (the FE model's own forward problem, contacts by its LCP)."""
    state, last = insertion_run.state, insertion_run.last
    r = model.solve(state, Inputs(insertion=state.insertion, cable_tensions=last.lam_a), tol=1e-8,
                    max_iterations=50)
    assert r.converged, r.status
    assert np.linalg.norm(model.tip_position(r.state) - last.tip) <= 2e-5


def test_step_is_pure_and_returns_consistent_outputs(model):
    loop = FEControlLoop(model, model.environment.centreline)
    st = model.rest_state(0.0)
    mem = loop.initial_memory(st)
    p0, m0 = st.p.copy(), (mem.lam_a.copy(), mem.s)
    r = loop.step(st, 0.001, mem)
    assert isinstance(r, FELoopResult) and isinstance(r.memory, LoopMemory)
    assert np.array_equal(st.p, p0) and np.array_equal(mem.lam_a, m0[0]) and mem.s == m0[1]
    assert r.state.insertion == 0.001
    assert np.allclose(r.tip, model.tip_position(r.state))
    assert r.J_a.shape == (3, 4) and np.all(np.isfinite(r.J_a))
    assert r.contact_points.shape == (len(r.lam_c), 3)
    assert r.projection.s == pytest.approx(0.006, abs=1e-9)  # straight start: tip at 5 + 1 mm


def test_actuator_jacobian_predicts_the_forward_model():
    """J_a of a bent, contact-free configuration (no environment: in the tube the bent
    tip already touches the wall, and J_a ignores contacts) against the FE model's own
    response: a
    small tension change on one cable moves the tip by dtip and changes the four exact
    cable displacements by d_delta; eq. 20 says dtip = J_a d_delta."""
    from catheter_drake.control.robot_controller import actuator_jacobian
    model = FEModel.from_files(CATH)
    T = np.array([0.0, 0.3, 0.0, 0.0])
    base = model.solve(model.rest_state(0.0), Inputs(insertion=0.0, cable_tensions=T))
    assert base.converged
    moved = model.solve(base.state, Inputs(insertion=0.0, cable_tensions=T + [0.0, 0.005, 0.0, 0.0]))
    assert moved.converged
    dtip = model.tip_position(moved.state) - model.tip_position(base.state)
    dd = model.cable_displacements(moved.state) - model.cable_displacements(base.state)
    st = base.state.copy()
    st.lam_a = T  # the linearisation's geometric stiffness uses the current tensions
    J = actuator_jacobian(model.linearise(st, Inputs(insertion=0.0)).constraint_space)
    assert np.linalg.norm(dtip) > 1e-4
    assert np.linalg.norm(dtip - J @ dd) <= 0.02 * np.linalg.norm(dtip)


def test_invalid_arguments(model):
    traj = model.environment.centreline
    with pytest.raises(ValueError, match="method"):
        FEControlLoop(model, traj, method="nope")
    with pytest.raises(ValueError, match="lam_a_max"):
        FEControlLoop(model, traj, lam_a_max=-1.0)
    loop = FEControlLoop(model, traj)
    with pytest.raises(ValueError, match="memory.lam_a"):
        loop.step(model.rest_state(0.0), 0.0, LoopMemory(np.zeros(3), None))


# ------------------------------------------------------------------ FE-derived inverse problems
def fe_instance(model, loop, saved):
    """The projected constraint space of a real FE configuration in the S-tube (tube
    contacts active), linearised at its insertion, P of its tip."""
    state, ins, mem = saved
    cs = model.linearise(state, Inputs(insertion=ins)).constraint_space
    pf = loop.projection.project(model.tip_position(state), mem.s)
    return loop.projection.project_constraint_space(cs, pf)


def static_instance(model, loop, insertion, tensions):
    """A static equilibrium in the S-tube pulled against the wall by ``tensions`` (N)."""
    r = model.solve(model.rest_state(insertion), Inputs(insertion=insertion, cable_tensions=tensions),
                    load_steps=3)
    assert r.converged and np.any(r.lam_c > 0)
    st = r.state
    return fe_instance(model, loop, (st, insertion, LoopMemory(np.asarray(tensions, float), None)))


@pytest.fixture(scope="module")
def instance(request, model):
    """FE instances: two static equilibria pulled against the wall, and the smallest
    configuration with active contacts of the S-tube insertion run."""
    loop = FEControlLoop(model, model.environment.centreline)
    if request.param == "static_a":
        T = np.array([0.0, 0.3, 0.0, 0.0])
        return static_instance(model, loop, 0.02, T), T
    if request.param == "static_b":
        T = np.array([0.0, 0.6, 0.0, 0.0])
        return static_instance(model, loop, 0.01, T), T
    run = request.getfixturevalue("insertion_run")
    return fe_instance(model, run.loop, run.saved["few"]), run.saved["few"][2].lam_a


@pytest.mark.parametrize("instance", ["static_a", "static_b", "loop"], indirect=True)
def test_appendix_corollary_on_fe_instances(instance):
    """Reachable target planted on a real FE instance with tube contacts (lam_a* inside
    the box, lam_c* the exact contact LCP for it, delta_d = W_e lam* + delta_e_free): the
    exact method, the enumeration of all modes and (17) all reach it, (17)'s optimum has
    the value the Appendix predicts (F1 = F4), and, for n_c <= 5, the brute-force
    enumeration with SLSQP (independent of the code) finds the same optimum 0."""
    from test_fem_controller import assert_physical, brute_force_modes, objective_17

    from catheter_drake.control.fem_controller import estimate_contact_forces, solve_inverse

    cs, lam0 = instance
    assert cs.n_c >= 1
    rng = np.random.default_rng(0)
    amax = 3.0
    n_checked = 0
    for trial in range(6):
        la = np.clip(lam0 * rng.uniform(0.7, 1.3, 4) + rng.uniform(0.0, 0.05, 4), 0.0, amax)
        lc = estimate_contact_forces(cs, la).magnitudes
        if not np.any(lc > 0):
            continue  # the corollary is about active contacts
        assert_physical(cs, la, lc, amax)  # lam* feasible and complementary
        dd = cs.W_ea @ la + cs.W_ec @ lc + cs.delta_e_free
        L = max(np.abs(cs.delta_e_free - dd).max(), 1e-6)
        F_min = -0.5 * np.sum((cs.delta_e_free - dd) ** 2)
        if cs.n_c <= 5:
            ref_err, _, _ = brute_force_modes(cs, dd, amax)
            assert ref_err <= 1e-5 * L
        for method in ("modes", "enumerate") if cs.n_c <= 8 else ("modes",):
            r = solve_inverse(cs, dd, amax, method=method, effort_weight=0.0)  # the paper's objective
            assert r.ok, r.status
            # "enumerate" solves its mode QPs with proxsuite (eps_abs 1e-12 scaled)
            assert r.tracking_error <= (1e-9 if method == "modes" else 1e-8) * L, (method, r.tracking_error)
            assert r.complementarity.rel <= 1e-9
            assert_physical(cs, r.lam_a, r.lam_c, amax)
        cv = solve_inverse(cs, dd, amax, method="converted", eps=1.0, effort_weight=0.0)
        assert cv.ok, cv.status
        lam17 = np.concatenate([cv.lam_a, cv.method_lam_c])
        assert objective_17(cs, lam17, dd, 1.0) == pytest.approx(F_min, abs=1e-6 * L * L)
        # proxsuite stops at an objective accuracy ~1e-9 (scaled), i.e. a tracking error
        # ~sqrt(1e-9) of the scale max|W| F0 ~ 3 m: below 1 um, far inside 0.1 mm
        assert cv.tracking_error <= max(1e-5 * L, 1e-6), cv.tracking_error
        assert_physical(cs, cv.lam_a, cv.lam_c, amax, rtol=1e-6)
        n_checked += 1
    assert n_checked >= 2


def test_unreachable_target_on_fe_instances_exact_vs_converted(model, insertion_run):
    """delta_d far outside the workspace (20 cm off in the plane): the exact method keeps
    complementarity at round-off, (17) with a small eps trades it for tracking."""
    from test_fem_controller import assert_physical

    from catheter_drake.control.fem_controller import solve_inverse

    rows = []
    for key in ("few", "last"):
        cs = fe_instance(model, insertion_run.loop, insertion_run.saved[key])
        assert cs.n_c >= 3
        for far in ([0.2, 0.0], [0.0, -0.2], [-0.14, 0.14]):
            ex = solve_inverse(cs, np.array(far), 3.0, method="modes")
            cv = solve_inverse(cs, np.array(far), 3.0, method="converted", eps=1e-3)
            assert ex.ok and ex.method_complementarity.rel <= 1e-9 and ex.complementarity.rel <= 1e-9
            assert_physical(cs, ex.lam_a, ex.lam_c, 3.0)
            mc = cv.method_complementarity.rel if cv.method_complementarity is not None else np.nan
            rows.append((key, cs.n_c, ex.method_complementarity.rel, mc, ex.tracking_error,
                         cv.method_tracking_error, cv.tracking_error))
    print("\nFE unreachable: instance, n_c, rel compl. exact, rel compl. (17) eps=1e-3, error exact, "
          "error (17) own lam_c, error (17) physical lam_c")
    for r in rows:
        print("  ", r)
    assert sum(r[3] > 1e-6 for r in rows) >= len(rows) // 2


# ------------------------------------------------------------------ a far target, a post
ROD = "models/environments/soft_rod.yaml"   # capsule post: axis along y at x = 60 mm, z = -10 mm, r = 3 mm


def _rod_run(effort_weight, insertion, target_z, steps=250):
    from catheter_drake.geometry.centreline import Centreline
    m = FEModel.from_files(CATH, ROD)
    traj = Centreline.straight(np.array([0.0, 0.0, target_z]), np.array([1.0, 0.0, 0.0]), 0.2)
    loop = FEControlLoop(m, traj, window=0.02, effort_weight=effort_weight)
    st = m.rest_state(insertion)
    mem = loop.initial_memory(st)
    tips = [m.tip_position(st)]
    for _ in range(steps):
        r = loop.step(st, insertion, mem)
        st, mem = r.state, r.memory
        tips.append(r.tip)
    return m, loop, st, r, np.array(tips)


def test_far_target_is_approached_without_tunnelling_through_the_post():
    """The straight catheter 18 mm above a target line that the post (top at z = -7 mm)
    blocks at 75 mm insertion: the tip moves at most max_tip_step (the contact margin)
    per step in the bending plane (y, z here; along x the tip follows the bend), so the
    catheter comes to rest ON the post (the post pushes it up and no node passes below
    the post's axis), short of the target; a one-step jump there used to carry it
    through the post and under it."""
    m, loop, st, r, tips = _rod_run(1e-10, 0.075, -0.018)
    steps = np.linalg.norm(np.diff(tips[:, 1:], axis=0), axis=1)
    assert steps.max() <= loop.max_tip_step * (1 + 0.2)   # + the one-step linearisation error
    assert loop.max_tip_step == pytest.approx(m.sampler.margin)
    act = r.lam_c > 0
    assert act.any()
    assert np.all(r.contact_normals[act, 2] > 0.3)          # pushed up by the post
    near = np.abs(st.p[:, 0] - 0.060) < 0.006
    assert np.all(st.p[near, 2] > -0.010)                   # the catheter stays above the post's axis
    assert np.linalg.norm(r.projection.error_2d) > 3e-3     # the post keeps the target out of reach


def test_effort_weight_removes_antagonist_co_contraction():
    """Four cables, a 2D plane error: the paper's objective alone leaves the antagonist
    pairs (1, 3) and (2, 4) free to co-contract, and keeps whatever co-contraction the
    loop starts from (here 1 N on cables 1 and 3): the tip reaches the target line with
    the pair still pulling, the soft bending section compressed (tip x 5 mm short) and
    the post pressed harder. With the small Tikhonov weight the same start ends with at
    most one cable of each pair in tension, the target reached to a nanometre."""
    from catheter_drake.geometry.centreline import Centreline
    m = FEModel.from_files(CATH, ROD)
    traj = Centreline.straight(np.array([0.0, 0.0, -0.016]), np.array([1.0, 0.0, 0.0]), 0.2)
    out = {}
    for w in (0.0, 1e-10):
        loop = FEControlLoop(m, traj, window=0.02, effort_weight=w)
        st = m.rest_state(0.085)
        mem = LoopMemory(np.array([1.0, 0.0, 1.0, 0.3]), loop.initial_memory(st).s)
        for _ in range(250):
            r = loop.step(st, 0.085, mem)
            st, mem = r.state, r.memory
        assert np.linalg.norm(r.projection.error_2d) < 1e-8
        assert np.any(r.lam_c > 0)
        out[w] = r
    paper, tied = out[0.0].lam_a, out[1e-10].lam_a
    assert min(paper[0], paper[2]) > 0.3                       # co-contraction kept
    assert min(tied[0], tied[2]) < 1e-3 * tied.max() and min(tied[1], tied[3]) < 1e-3 * tied.max(), tied
    assert out[1e-10].tip[0] - out[0.0].tip[0] > 2e-3           # the section is no longer compressed
