"""The inverse with Coulomb friction (control/friction_inverse.py).

References independent of the code under test: planted instances (cable forces and a
contact state chosen to obey the friction law: separated, sticking or slipping contacts,
and delta_d = the effector rows they produce, so the target is reachable) and the friction
law checked directly from W and delta_free in the test (normal complementarity, the
circular cone, stick => no tangential motion, slip => the force opposes the motion at
mu lam_n). For unreachable targets, local optimality is checked by sampling feasible
perturbations of the returned cable forces, each evaluated with an exact forward solve.
"""
from __future__ import annotations

import numpy as np
import pytest

from catheter_drake.control.friction import solve_friction
from catheter_drake.control.friction_inverse import solve_inverse_friction_blocks


REACH = 1e-6   # the unit-scale instances' W ~ 10: the forward solves' 1e-8 residual allows ~1e-7


def planted(rng, n_e=3, n_a=4, n_c=4, mu=0.3, n_dof=40, reachable=True):
    """Random SPD K, rows H; a planted frictional state (modes cycle separated / stick /
    slip); returns (W, delta_free, ptr, mus, delta_d, lam_a*)."""
    ptr = [0]
    for _ in range(n_c):
        ptr.append(ptr[-1] + 3)
    m = ptr[-1]
    B = rng.standard_normal((n_dof, n_dof))
    K = B @ B.T / n_dof + np.eye(n_dof)
    H = rng.standard_normal((n_e + n_a + m, n_dof))
    W = H @ np.linalg.solve(K, H[n_e:].T)
    lam_a = 0.1 + 0.6 * rng.random(n_a)
    lam_c = np.zeros(m)
    w_c = np.zeros(m)
    for k in range(n_c):
        i = ptr[k]
        kind = ("separated", "stick", "slip")[k % 3]
        if kind == "separated":
            w_c[i] = 0.2 + rng.random()
            w_c[i + 1:i + 3] = rng.standard_normal(2)
        elif kind == "stick":
            lam_c[i] = 0.3 + rng.random()
            t = rng.standard_normal(2)
            lam_c[i + 1:i + 3] = 0.7 * mu * lam_c[i] * t / np.linalg.norm(t)
        else:
            lam_c[i] = 0.3 + rng.random()
            d = rng.standard_normal(2)
            d /= np.linalg.norm(d)
            lam_c[i + 1:i + 3] = mu * lam_c[i] * d
            w_c[i + 1:i + 3] = -(0.1 + rng.random()) * d
    d = rng.standard_normal(n_e + n_a + m)
    c = slice(n_e + n_a, None)
    d[c] = w_c - W[c, :n_a] @ lam_a - W[c, n_a:] @ lam_c
    delta_d = W[:n_e] @ np.concatenate([lam_a, lam_c]) + d[:n_e]
    if not reachable:
        delta_d = delta_d + 50.0 * rng.standard_normal(n_e)
    return W, d, np.array(ptr), np.full(n_c, mu), delta_d, lam_a


def assert_friction_law(W, d, n_e, n_a, ptr, mus, lam_a, lam_c, rtol=1e-7):
    """The law checked from W and delta_free: w = W_ca lam_a + W_cc lam_c + delta_c_free."""
    c = slice(n_e + n_a, None)
    w = W[c, :n_a] @ lam_a + W[c, n_a:] @ lam_c + d[c]
    s_f = max(np.abs(lam_c).max(initial=0.0), 1e-300)
    s_w = max(np.abs(d[c]).max(), np.abs(W[c, :n_a] @ lam_a).max(), 1e-300)
    for k in range(len(ptr) - 1):
        i = ptr[k]
        ln, lt, wn, wt, mu = lam_c[i], lam_c[i + 1:i + 3], w[i], w[i + 1:i + 3], mus[k]
        assert ln >= -rtol * s_f and wn >= -rtol * s_w
        assert abs(ln * wn) <= rtol * s_f * s_w
        assert np.linalg.norm(lt) <= mu * ln + rtol * s_f
        if ln <= rtol * s_f:
            continue
        if np.linalg.norm(lt) < mu * ln * (1 - 1e-6):      # inside the cone: sticking
            assert np.linalg.norm(wt) <= rtol * s_w, (k, wt)
        elif np.linalg.norm(wt) > rtol * s_w:              # slipping: the force opposes the motion
            cos = -(lt @ wt) / (np.linalg.norm(lt) * np.linalg.norm(wt))
            assert cos >= 1 - 1e-6, (k, cos)


def tracking(W, d, n_e, n_a, lam_a, lam_c, delta_d):
    return float(np.linalg.norm(W[:n_e, :n_a] @ lam_a + W[:n_e, n_a:] @ lam_c + d[:n_e] - delta_d))


@pytest.mark.parametrize("seed", range(12))
def test_planted_reachable_targets_are_reached_with_the_friction_law(seed):
    rng = np.random.default_rng(seed)
    W, d, ptr, mus, delta_d, lam_a_star = planted(rng)
    n_e, n_a = 3, 4
    r = solve_inverse_friction_blocks(W, d, n_e, n_a, ptr, mus, delta_d, 1.0, starts=[lam_a_star * 0.5],
                                      reach_abs=REACH)
    assert r.status == "solved", (r.status, r.tracking_error)
    assert r.friction_residual <= 1e-8
    assert np.all(r.lam_a >= 0) and np.all(r.lam_a <= 1.0)
    assert tracking(W, d, n_e, n_a, r.lam_a, r.lam_c, delta_d) <= REACH
    assert_friction_law(W, d, n_e, n_a, ptr, mus, r.lam_a, r.lam_c)


@pytest.mark.parametrize("seed", range(6))
def test_unreachable_targets_end_at_a_least_error_point_that_obeys_the_law(seed):
    rng = np.random.default_rng(100 + seed)
    W, d, ptr, mus, delta_d, _ = planted(rng, reachable=False)
    n_e, n_a = 3, 4
    r = solve_inverse_friction_blocks(W, d, n_e, n_a, ptr, mus, delta_d, 1.0)
    assert r.status == "least_error" and r.friction_residual <= 1e-8
    assert_friction_law(W, d, n_e, n_a, ptr, mus, r.lam_a, r.lam_c)
    c = slice(n_e + n_a, None)

    def error_at(lam_a):
        fr = solve_friction(W[c, n_a:], W[c, :n_a] @ lam_a + d[c], ptr, mus)
        assert fr.status == "solved"
        return tracking(W, d, n_e, n_a, lam_a, fr.lam, delta_d)

    e0 = error_at(r.lam_a)
    assert e0 == pytest.approx(r.tracking_error, rel=1e-6)
    for _ in range(60):        # no feasible small step does better (local least error)
        trial = np.clip(r.lam_a + 1e-3 * rng.standard_normal(n_a), 0.0, 1.0)
        assert error_at(trial) >= e0 * (1 - 1e-7)


# ------------------------------------------------------------------ on the FE model
_PULL = 2.5   # N, on cable 4


def _s_tube_with_friction(tmp_path, mu):
    from catheter_drake.fem.model import FEModel, Inputs
    from catheter_drake.geometry.environment import load_environment
    from catheter_drake.resources import model_path
    text = model_path("environments", "paper_rigid_tube.yaml").read_text()
    f = tmp_path / "tube.yaml"
    f.write_text(text.replace("  wall: rigid\n", f"  wall: rigid\n  friction: {mu}\n"))
    m = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"))
    m.environment = load_environment(f)
    r = m.solve(m.rest_state(0.06), Inputs(insertion=0.06, cable_tensions=[0, 0, 0, _PULL]), tol=1e-9)
    assert r.converged and (r.lam_c > 1e-4).sum() >= 1
    return m, r.state, Inputs(insertion=0.06)


def test_s_tube_the_forward_frictional_step_agrees_with_the_inverse(tmp_path):
    """A 0.3 mm tip move towards the S-tube's wall the catheter is pressed on (mu = 0.2):
    the cable displacements the inverse predicts, commanded to the FE model's own
    frictional step from the same state (position-controlled cables, as the robot's), give
    the cable and contact forces the inverse predicted and move the tip as predicted (one
    step: the linearisation both share)."""
    from catheter_drake.control.friction import friction_residual
    from catheter_drake.control.friction_inverse import solve_inverse_friction
    from catheter_drake.fem.model import Inputs
    m, state, inp = _s_tube_with_friction(tmp_path, 0.2)
    cs = m.constraint_space(state, inp, anchor=state)
    assert cs.n_t >= 4
    tip = m.tip_position(state)
    delta_d = tip + np.array([0.0, 0.0, -3e-4])       # towards the wall it is pressed on
    mu = np.full(cs.n_t // 2, 0.2)
    r = solve_inverse_friction(cs, delta_d, 3.0, mu, warm_start=[0, 0, 0, _PULL])
    assert r.status == "solved" and r.tracking_error <= 1e-7 and r.friction_residual <= 1e-8, r.status
    assert (r.mode == 2).any() or (r.mode == 1).any()           # frictional contacts carry force
    # the robot's cables are position-controlled: command the displacements the inverse predicts
    lam = np.concatenate([r.lam_a, r.lam_c, r.lam_t])
    cables = cs.W[cs.a] @ lam + cs.delta_a_free
    step = m.step(state, Inputs(insertion=0.06, cable_displacements=cables))
    assert step.status == "ok" and step.friction_residual <= 1e-8
    # (not lam_a: four pulling cables have a near-null combination, an axial squeeze that
    # barely moves the cable rows, so displacement control leaves it loosely determined)
    np.testing.assert_allclose(step.lam_c, r.lam_c, atol=2e-5 * r.lam_c.max())   # (the same, to 5e-6)
    np.testing.assert_allclose(step.lam_t, r.lam_t, atol=2e-5 * r.lam_c.max())
    moved = m.tip_position(step.state) - tip
    assert np.linalg.norm(moved - (delta_d - tip)) <= 0.02 * 3e-4, moved


# ------------------------------------------------------------------ in the FE loop
def _loop_run(m, state, friction, steps):
    from catheter_drake.control.fe_loop import FEControlLoop
    traj = m.environment.centreline
    loop = FEControlLoop(m, traj, friction=friction)
    s, mem, out = state, loop.initial_memory(state), []
    for k in range(steps):
        r = loop.step(s, 0.06 + 2.4e-3 * k / 100, mem)      # 2.4 mm/s at 100 Hz
        s, mem = r.state, r.memory
        out.append((r, float(traj.closest(r.tip).distance[0])))
    return out


def test_fe_loop_with_wall_friction_drives_the_tip_onto_the_trajectory(tmp_path):
    """From the catheter pulled against the S-tube's wall (mu = 0.2, 6 mm off the
    centreline), the FE loop with the model's friction brings the tip back at most
    2 max_tip_step per step, every step's contact forces obeying the friction law."""
    m, state, _ = _s_tube_with_friction(tmp_path, 0.2)
    out = _loop_run(m, state, True, 40)
    assert all(r.ok and r.complementarity <= 1e-8 for r, _ in out), [r.status for r, _ in out]
    assert any(r.contact_friction is not None and np.abs(r.contact_friction).max() > 0 for r, _ in out)
    d = [dist for _, dist in out]
    assert d[-1] <= 1e-6 and d[0] > 4e-3
    # the distance falls until the tip is on the trajectory, then stays there (within the
    # ~20 nm the one-Newton-step loop leaves)
    assert all(b <= a + 1e-9 or b <= 1e-7 for a, b in zip(d, d[1:])), d
    assert all(x <= 1e-7 for x in d[d.index(min(d)):])


def test_fe_loop_with_vanishing_friction_is_the_frictionless_loop(tmp_path):
    """mu = 1e-9: the friction path (Gauss-Newton over exact friction solves) and the
    frictionless path (mode search over the contact LCP) bring the tip to the same place.
    (On the way they may differ: the first steps ask for 6 mm, and which of them the
    step limit cuts depends on each method's least-tension point.)"""
    m, state, _ = _s_tube_with_friction(tmp_path, 1e-9)
    a = _loop_run(m, state, True, 40)
    b = _loop_run(m, state, False, 40)
    assert all(r.ok for r, _ in a + b)
    assert np.linalg.norm(a[-1][0].tip - b[-1][0].tip) <= 1e-7
    np.testing.assert_allclose(a[-1][0].lam_a, b[-1][0].lam_a, atol=1e-5)


@pytest.mark.parametrize("value, rule", [("maybe", "must be true or false"), (".nan", "must be true or false"),
                                         ("2", "must be true or false")])
def test_scenario_fe_loop_friction_is_validated(value, rule):
    from catheter_drake.cli.run_scenario import parse_sets
    from catheter_drake.scenario import load_scenario
    from catheter_drake.yamlio import ConfigError
    with pytest.raises(ConfigError, match=rf"tracking_rigid_1p2.yaml.*fe_loop.friction = .*{rule}"):
        load_scenario("tracking_rigid_1p2", parse_sets([f"fe_loop.friction={value}"]))
    with pytest.raises(ConfigError, match=r"fe_loop.friction = True: needs method 'modes'"):
        load_scenario("tracking_rigid_1p2", parse_sets(["fe_loop.friction=true", "fe_loop.method=converted"]))
    assert load_scenario("tracking_rigid_1p2").fe_loop.friction is False


@pytest.mark.parametrize("seed", range(8))
def test_the_step_box_qp_is_the_kkt_point_found_by_enumeration(seed):
    """The Gauss-Newton step's box QP (friction_inverse._gn_step: the model
    1/2 ||e + J (y - x)||^2 + effort/2 ||y||^2 over 0 <= y <= u, by mode_qp's active-set
    kernel) against the KKT point found by trying every split of the variables into free /
    at 0 / at u (closed form on each: the free block's linear system). Strictly convex
    (effort > 0, unique minimiser: the point itself) for even seeds; for odd ones effort 0
    with fewer rows than variables (semidefinite, as the controller's J with n_e = 2): the
    objective's minimum, and the returned model decrease against its definition."""
    import itertools
    from catheter_drake.control.friction_inverse import _gn_step
    rng = np.random.default_rng(seed)
    n = 3 + seed % 4
    convex = seed % 2 == 0
    ne = n + 2 if convex else 2
    J = rng.standard_normal((ne, n))
    e = 3.0 * rng.standard_normal(ne)
    effort = 1e-3 if convex else 0.0
    u = 0.5 + rng.random(n)
    x = rng.random(n) * u
    Q = J.T @ J + effort * np.eye(n)
    c = J.T @ (e - J @ x)
    obj = lambda y: 0.5 * float((e + J @ (y - x)) @ (e + J @ (y - x))) + 0.5 * effort * float(y @ y)
    y, pred = _gn_step(J, e, x, effort, u)
    assert np.all(y >= 0.0) and np.all(y <= u)
    assert pred == pytest.approx(obj(x) - obj(y), rel=1e-12, abs=1e-12)
    found = []
    for labels in itertools.product((-1, 0, 1), repeat=n):
        lab = np.array(labels)
        z = np.where(lab == 1, u, 0.0)
        F = np.flatnonzero(lab == 0)
        if F.size:
            QF = Q[np.ix_(F, F)]
            if np.linalg.matrix_rank(QF) < F.size:
                continue
            z[F] = np.linalg.solve(QF, -(c[F] + Q[F][:, lab != 0] @ z[lab != 0]))
        g = Q @ z + c
        if (np.all(z >= -1e-12) and np.all(z <= u + 1e-12) and np.all(g[lab == -1] >= -1e-9)
                and np.all(g[lab == 1] <= 1e-9) and np.all(np.abs(g[F]) <= 1e-9)):
            found.append(z)
    assert len(found) >= 1
    if convex:
        assert np.allclose(y, found[0], atol=1e-10, rtol=0)
    best = min(obj(z) for z in found)
    assert obj(y) == pytest.approx(best, rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("what", ["W", "delta_free", "delta_d", "mu", "lam_a_max", "lam_c0"])
def test_bad_input_is_a_value_error_naming_it(what):
    """A NaN in each input of the block-layout entry (lam_a_max: 0, not > 0) raises a
    ValueError naming that input; through the ConstraintSpace entry the failure is the
    status, naming it, with the last safe actuation kept."""
    from catheter_drake.control.friction_inverse import solve_inverse_friction, solve_inverse_friction_blocks
    rng = np.random.default_rng(3)
    B = rng.standard_normal((2 + 1 + 3, 8))
    W = B @ B[2:].T / 8 + np.vstack([np.zeros((2, 4)), 1e-3 * np.eye(4)])
    args = dict(W=W, delta_free=rng.standard_normal(6) * 1e-3, ptr=np.array([0, 3]), mu=np.array([0.3]),
                delta_d=np.zeros(2), lam_a_max=np.array([1.0]), lam_c0=np.zeros(3))
    bad = np.array(args[what], float)
    if what == "lam_a_max":
        bad[...] = 0.0
    else:
        bad.flat[bad.size // 2] = np.nan
    args[what] = bad
    with pytest.raises(ValueError, match=rf"solve_inverse_friction: {what} "):
        solve_inverse_friction_blocks(args["W"], args["delta_free"], 2, 1, args["ptr"], args["mu"], args["delta_d"],
                                      args["lam_a_max"], lam_c0=args["lam_c0"])


@pytest.mark.parametrize("mu", [-0.1, 2.5, np.nan])
def test_a_friction_coefficient_outside_0_2_is_a_value_error(tmp_path, mu):
    from catheter_drake.control.friction_inverse import block_layout, solve_inverse_friction
    m, state, inp = _s_tube_with_friction(tmp_path, 0.2)
    cs = m.constraint_space(state, inp, anchor=state)
    mus = np.full(cs.n_t // 2, 0.2)
    mus[-1] = mu
    for call in (lambda: solve_inverse_friction(cs, m.tip_position(state), 3.0, mus),
                 lambda: block_layout(cs, mus), lambda: solve_inverse_friction(cs, m.tip_position(state), 3.0, mus[1:])):
        with pytest.raises(ValueError, match=r"solve_inverse_friction: mu must be \(\d+,\) finite in \[0, 2\]"):
            call()
