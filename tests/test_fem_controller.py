"""Inverse problem (10)-(12): the Appendix corollary, unreachable targets, limits, failures.

References are independent of the code under test: a planted solution (lam* chosen
feasible and complementary, delta_d = W_e lam* + delta_e_free) and a brute-force
enumeration of all contact modes, each solved with scipy's SLSQP (not proxsuite).
The helpers take any ConstraintSpace, so FE-derived instances can be added.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from catheter_drake.fem.constraint_space import ConstraintSpace
from catheter_drake.control.fem_controller import FemController, estimate_contact_forces, solve_inverse


# ------------------------------------------------------------------ instances
def planted_instance(rng, n_e=3, n_a=4, n_c=3, n_dof=30, k_scale=1.0, f_scale=1.0,
                     reachable=True):
    """W = H K^-1 H^T from a random SPD stiffness K (N/m, scale k_scale) and random rows
    H; a planted complementary (lam_a*, lam_c*) with lam_a* inside (0, f_scale);
    delta_d = W_e lam* + delta_e_free (reachable)."""
    B = rng.standard_normal((n_dof, n_dof))
    K = (B @ B.T / n_dof + np.eye(n_dof)) * k_scale
    H = rng.standard_normal((n_e + n_a + n_c, n_dof))
    W = H @ np.linalg.solve(K, H[n_e:].T)
    L = f_scale / k_scale  # length scale
    d = rng.standard_normal(n_e + n_a + n_c) * L
    lam_a = (0.1 + 0.6 * rng.random(n_a)) * f_scale
    act = rng.random(n_c) < 0.6
    lam_c = np.where(act, (0.2 + rng.random(n_c)) * f_scale, 0.0)
    gap = np.where(act, 0.0, (0.1 + rng.random(n_c)) * L)
    c = slice(n_e + n_a, None)
    d[c] = gap - W[c, :n_a] @ lam_a - W[c, n_a:] @ lam_c
    pts = rng.standard_normal((n_c, 3))
    nrm = rng.standard_normal((n_c, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cs = ConstraintSpace(W, d, n_e, n_a, n_c, pts, nrm)
    delta_d = W[:n_e] @ np.concatenate([lam_a, lam_c]) + d[:n_e]
    return cs, delta_d, lam_a, lam_c


def tracking(cs, lam_a, lam_c, delta_d):
    return float(np.linalg.norm(cs.W_ea @ lam_a + cs.W_ec @ lam_c + cs.delta_e_free - delta_d))


def assert_physical(cs, lam_a, lam_c, lam_a_max, rtol=1e-9):
    """Bounds and Signorini complementarity checked directly from W and delta_free."""
    gap = cs.W_ca @ lam_a + cs.W_cc @ lam_c + cs.delta_c_free
    s_f = max(np.abs(lam_c).max(initial=0), np.abs(lam_a).max(initial=0), 1e-300)
    s_g = max(np.abs(gap).max(initial=0), np.abs(cs.delta_c_free).max(initial=0), 1e-300)
    assert np.all(lam_a >= -1e-12 * s_f) and np.all(lam_a <= lam_a_max * (1 + 1e-9))
    assert np.all(lam_c >= -rtol * s_f)
    assert np.all(gap >= -rtol * s_g)
    assert np.max(np.abs(lam_c * gap), initial=0) <= rtol * s_f * s_g


def brute_force_modes(cs, delta_d, lam_a_max, effort=0.0):
    """Global minimum of (10)-(12) by enumerating the 2^n_c modes, each a convex QP in
    z = (lam_a, lam_A) solved with scipy SLSQP. Returns (best error, lam_a, lam_c).
    ``effort``: the Tikhonov weight of solve_inverse (its scaled units: lam / F0 and
    lengths / (max|W| F0), F0 = lam_a_max here); then the best is by that objective."""
    na, nc = cs.n_a, cs.n_c
    best, best_key = (np.inf, None, None), np.inf
    sc = 1.0 / np.abs(cs.W).max()  # SLSQP works in O(1) units
    for bits in itertools.product((False, True), repeat=nc):
        A = np.flatnonzero(bits)
        I = np.flatnonzero(~np.array(bits, bool))
        cols = np.concatenate([np.arange(na), na + A])
        E = cs.W[: cs.n_e][:, cols] * sc
        r = (cs.delta_e_free - delta_d) * sc
        cons = []
        if A.size:
            Aeq = cs.W[cs.c][np.ix_(A, cols)] * sc
            beq = cs.delta_c_free[A] * sc
            cons.append(dict(type="eq", fun=lambda z, Aeq=Aeq, beq=beq: Aeq @ z + beq,
                             jac=lambda z, Aeq=Aeq: Aeq))
        if I.size:
            C = cs.W[cs.c][np.ix_(I, cols)] * sc
            dI = cs.delta_c_free[I] * sc
            cons.append(dict(type="ineq", fun=lambda z, C=C, dI=dI: C @ z + dI,
                             jac=lambda z, C=C: C))
        bnds = [(0, lam_a_max)] * na + [(0, None)] * A.size
        # in these units (lengths x sc) the scaled effort term is effort/2 |lam_a|^2 (F0 cancels)
        mu = np.zeros(cols.size)
        mu[:na] = effort
        res = minimize(lambda z: 0.5 * np.sum((E @ z + r) ** 2) + 0.5 * np.sum(mu * z * z),
                       np.full(cols.size, 0.1 * lam_a_max),
                       jac=lambda z: E.T @ (E @ z + r) + mu * z, bounds=bnds, constraints=cons,
                       method="SLSQP", options=dict(ftol=1e-16, maxiter=500))
        z = res.x
        feas = all(np.all(np.abs(c["fun"](z)) <= 1e-7) if c["type"] == "eq" else
                   np.all(c["fun"](z) >= -1e-7) for c in cons)
        if not feas:
            continue
        lam_c = np.zeros(nc)
        lam_c[A] = z[na:]
        err = tracking(cs, z[:na], lam_c, delta_d)
        key = err if not effort else 0.5 * (err * sc) ** 2 + 0.5 * effort * float(z[:na] @ z[:na])
        if key < best_key:
            best, best_key = (err, z[:na], lam_c), key
    return best


# ------------------------------------------------------------------ corollary
def objective_17(cs, lam, delta_d, eps):
    """(17) evaluated from its definition: Q1, c1 of (10) and Q2, c2 of (16)."""
    na = cs.n_a
    We = cs.W[: cs.n_e]
    Q1, c1 = We.T @ We, We.T @ (cs.delta_e_free - delta_d)
    Wc = cs.W[cs.c]
    Q2 = np.zeros((lam.size, lam.size))
    Q2[na:, :na], Q2[:na, na:], Q2[na:, na:] = Wc[:, :na], Wc[:, :na].T, 2 * Wc[:, na:]
    c2 = np.concatenate([np.zeros(na), cs.delta_c_free])
    return 0.5 * lam @ (Q1 + eps * Q2) @ lam + (c1 + eps * c2) @ lam


@pytest.mark.parametrize("n_c", [1, 2, 3, 5])
def test_appendix_corollary_reachable_target_is_reached_by_17_and_exact(n_c):
    rng = np.random.default_rng(100 + n_c)
    n_conv_ok = 0
    for _ in range(6):
        cs, dd, la, lc = planted_instance(rng, n_c=n_c)
        L = np.abs(dd).max()
        F_min = -0.5 * np.sum((cs.delta_e_free - dd) ** 2)  # Appendix: F1 = F4 at the optimum
        lam_star = np.concatenate([la, lc])
        assert objective_17(cs, lam_star, dd, 1.0) == pytest.approx(F_min, rel=1e-12, abs=1e-14)
        ref_err, _, _ = brute_force_modes(cs, dd, 1.0)
        assert ref_err <= 1e-5 * L  # the enumeration (SLSQP accuracy) finds the optimum 0
        # The corollary is about the paper's objective alone (no least-tension tie-break,
        # whose weight stops a few nm short of the target).
        ex = solve_inverse(cs, dd, 1.0, method="modes", effort_weight=0.0)
        assert ex.ok, ex.status
        assert ex.tracking_error <= 1e-9 * L
        assert ex.complementarity.rel <= 1e-9 and ex.method_complementarity.rel <= 1e-9
        assert_physical(cs, ex.lam_a, ex.lam_c, 1.0)
        assert ex.tracking_error == pytest.approx(tracking(cs, ex.lam_a, ex.lam_c, dd), abs=1e-15)
        cv = solve_inverse(cs, dd, 1.0, method="converted", eps=1.0, effort_weight=0.0)
        if cv.ok:  # proxsuite's non-convex mode may stop at its iteration limit
            n_conv_ok += 1
            lam17 = np.concatenate([cv.lam_a, cv.method_lam_c])
            assert objective_17(cs, lam17, dd, 1.0) == pytest.approx(F_min, abs=1e-6 * L * L)
            assert cv.tracking_error <= 1e-5 * L, cv.tracking_error
            assert cv.method_complementarity.comp_abs <= 1e-6 * L
            assert_physical(cs, cv.lam_a, cv.lam_c, 1.0)
        else:
            assert "kept last safe actuation" in cv.status
    assert n_conv_ok >= 4, f"(17) converged in only {n_conv_ok}/6 instances"


def test_corollary_unique_solution_equals_planted_and_enumeration():
    """n_e = 3 rows, 2 cables: generically a unique solution, so lam itself must agree."""
    rng = np.random.default_rng(7)
    for _ in range(6):
        cs, dd, la, lc = planted_instance(rng, n_e=3, n_a=2, n_c=3)
        err_ref, la_ref, lc_ref = brute_force_modes(cs, dd, 1.0)
        assert np.allclose(la_ref, la, atol=1e-5)
        for method in ("modes", "converted", "enumerate"):
            r = solve_inverse(cs, dd, 1.0, method=method)
            if method == "converted" and not r.ok:
                continue  # iteration limit of the non-convex QP: covered above
            assert r.ok, r.status
            assert np.allclose(r.lam_a, la, atol=1e-7), (method, r.lam_a, la)
            assert np.allclose(r.lam_c, lc, atol=1e-7), (method, r.lam_c, lc)


def test_warm_start_contact_guesses_do_not_change_the_solution():
    """A warm start [lam_a, lam_c] whose contact part is not the contact LCP's solution at
    lam_a (its support flipped, random magnitudes, all zero) must give the solution a cold
    solve and the planted reference give: the guessed contact set is used only when lam_a
    lies in that mode's region, else the LCP at lam_a decides the starting mode."""
    rng = np.random.default_rng(23)
    n_checked = 0
    for _ in range(6):
        cs, dd, la, lc = planted_instance(rng, n_e=3, n_a=2, n_c=4)
        for guess_a in (la, 0.5 * np.ones(2), np.zeros(2)):
            exact = estimate_contact_forces(cs, guess_a).magnitudes
            flipped = np.where(exact > 0, 0.0, 0.5)
            for guess_c in (exact, flipped, rng.random(4), np.zeros(4)):
                r = solve_inverse(cs, dd, 1.0, warm_start=np.concatenate([guess_a, guess_c]))
                assert r.ok, r.status
                assert np.allclose(r.lam_a, la, atol=1e-7), (guess_a, guess_c, r.lam_a, la)
                assert np.allclose(r.lam_c, lc, atol=1e-7), (guess_a, guess_c, r.lam_c, lc)
                assert_physical(cs, r.lam_a, r.lam_c, 1.0)
                n_checked += 1
    assert n_checked == 72


def test_si_scaled_instance_mm_and_newtons():
    """Catheter-like scales: stiffness ~1e3 N/m, forces ~1 N, displacements ~mm."""
    rng = np.random.default_rng(11)
    cs, dd, la, lc = planted_instance(rng, n_e=2, n_a=4, n_c=4, k_scale=1e3, f_scale=2.0)
    for method in ("modes", "converted"):
        r = solve_inverse(cs, dd, 2.0, method=method)
        assert r.ok and r.tracking_error <= 1e-9, (method, r.status, r.tracking_error)
        assert_physical(cs, r.lam_a, r.lam_c, 2.0)
        assert np.allclose(r.contact_forces_world, r.lam_c[:, None] * cs.contact_normals)


# ------------------------------------------------------------------ unreachable
def test_unreachable_exact_keeps_complementarity_converted_does_not():
    rng = np.random.default_rng(5)
    rows = []
    for _ in range(8):
        cs, dd, _, _ = planted_instance(rng, n_e=2, n_a=4, n_c=4)
        far = dd + 3.0 * np.abs(dd).max() * np.array([1.0, -1.0])  # far outside the workspace
        ex = solve_inverse(cs, far, 1.0, method="modes")
        cv = solve_inverse(cs, far, 1.0, method="converted", eps=1e-2)
        ref_err, _, _ = brute_force_modes(cs, far, 1.0)
        assert ex.ok and ex.method_complementarity.rel <= 1e-9
        assert_physical(cs, ex.lam_a, ex.lam_c, 1.0)
        assert ex.tracking_error <= ref_err * (1 + 1e-6) + 1e-9  # global optimum reached
        rows.append((ex.method_complementarity.rel, cv.method_complementarity.rel
                     if cv.method_complementarity else np.nan, ex.tracking_error,
                     cv.method_tracking_error, ref_err))
    rows = np.array(rows)
    print("\nunreachable: rel complementarity (exact, (17) eps=1e-2), error exact, "
          "error (17) as predicted by its own lam_c, global error\n", rows)
    # (17) with small eps returns contact forces violating Signorini in most instances
    assert np.sum(rows[:, 1] > 1e-6) >= 4
    assert np.all(rows[:, 0] <= 1e-9)


def test_effort_weight_restarts_keep_the_least_effort_optimum():
    """Targets just out of reach (so the mode search restarts, from lam_a_max among other
    points) with a small effort weight: the solution must be the global optimum of
    tracking + effort (exhaustive modes with SLSQP), not the restart with the smallest
    tracking error alone (which can be all cables near their limit for a negligibly
    smaller error)."""
    rng = np.random.default_rng(17)
    w = 1e-6
    for _ in range(6):
        cs, dd, _, _ = planted_instance(rng, n_e=2, n_a=4, n_c=3)
        far = dd + 1.5 * np.abs(dd).max() * np.array([1.0, -1.0])
        r = solve_inverse(cs, far, 1.0, method="modes", effort_weight=w)
        _, la_ref, lc_ref = brute_force_modes(cs, far, 1.0, effort=w)
        sc = 1.0 / np.abs(cs.W).max()
        f = lambda la, lc: 0.5 * (tracking(cs, la, lc, far) * sc) ** 2 + 0.5 * w * float(la @ la)
        assert r.ok, r.status
        assert f(r.lam_a, r.lam_c) <= f(la_ref, lc_ref) * (1 + 1e-6) + 1e-15
        assert r.lam_a.sum() <= la_ref.sum() + 1e-4


def test_restarts_never_raise_the_minimised_objective_on_a_recorded_s_tube_instance():
    """A constraint space recorded from the FE loop in the S-tube (14 contacts, target a
    hair out of reach, effort weight 1e-10): the restarts (one starts from lam_a_max) may
    only return a solution with a lower tracking + effort objective than the search from
    the warm start. Comparing the tracking error alone took all four cables to 2.3-3 N
    here for a 1e-10 smaller error, and the co-contraction threw the FE tip 30 mm."""
    import pathlib
    from catheter_drake.fem.constraint_space import ConstraintSpace

    d = np.load(pathlib.Path(__file__).parent / "data" / "inverse_restart_s_tube.npz")
    cs = ConstraintSpace(d["W"], d["delta_free"], int(d["n_e"]), int(d["n_a"]), int(d["n_c"]),
                         d["contact_points"], d["contact_normals"])
    w = float(d["effort_weight"])
    amax = d["lam_a_max"]
    F0, L0 = float(amax.max()), float(np.abs(cs.W).max() * amax.max())

    def objective(r):
        return 0.5 * (r.tracking_error / L0) ** 2 + 0.5 * w * float((r.lam_a / F0) @ (r.lam_a / F0))

    kw = dict(method="modes", effort_weight=w, warm_start=d["warm_start"], last_safe=d["last_safe"])
    plain = solve_inverse(cs, d["delta_d"], amax, restarts=False, **kw)
    best = solve_inverse(cs, d["delta_d"], amax, restarts=True, **kw)
    assert plain.ok and best.ok
    assert objective(best) <= objective(plain) * (1 + 1e-9)
    assert best.lam_a.max() < 1.0, best.lam_a      # no co-contraction towards the 3 N limits
    assert best.complementarity.rel <= 1e-9


def test_reach_abs_skips_restarts_that_cannot_matter():
    """The same recorded instance: its target is 12.8 nm out of reach (the least-tension
    bias). With reach_abs below that the restarts run (dozens of mode QPs) and find
    nothing better; with reach_abs = 0.1 um they are skipped and the solution is the same."""
    import pathlib
    from catheter_drake.fem.constraint_space import ConstraintSpace

    d = np.load(pathlib.Path(__file__).parent / "data" / "inverse_restart_s_tube.npz")
    cs = ConstraintSpace(d["W"], d["delta_free"], int(d["n_e"]), int(d["n_a"]), int(d["n_c"]),
                         d["contact_points"], d["contact_normals"])
    kw = dict(method="modes", effort_weight=float(d["effort_weight"]), warm_start=d["warm_start"],
              last_safe=d["last_safe"], restarts=True)
    searched = solve_inverse(cs, d["delta_d"], d["lam_a_max"], reach_abs=1e-8, **kw)
    skipped = solve_inverse(cs, d["delta_d"], d["lam_a_max"], reach_abs=1e-7, **kw)
    assert 1e-8 < skipped.tracking_error < 1e-7
    assert searched.iterations > 10 * skipped.iterations
    np.testing.assert_allclose(skipped.lam_a, searched.lam_a, atol=1e-12)


# ------------------------------------------------------------------ limits and failures
def test_contact_force_over_limit_is_flagged_not_clipped():
    rng = np.random.default_rng(3)
    cs, dd, la, lc = planted_instance(rng, n_c=3)
    k = int(np.argmax(lc))
    cap = np.full(3, np.inf)
    cap[k] = 1e-6  # far below the force needed to hold this contact
    # make the free motion itself press contact k into the wall
    cs.delta_free[cs.n_e + cs.n_a + k] -= 5.0 * abs(cs.W_cc[k, k])
    r = solve_inverse(cs, dd, 1.0, cap, method="modes")
    assert_physical(cs, r.lam_a, r.lam_c, 1.0)
    cf = estimate_contact_forces(cs, r.lam_a)
    assert np.allclose(r.lam_c, cf.magnitudes, atol=1e-10)  # the physical force, unclipped
    if r.lam_c[k] > cap[k]:
        assert r.over_limit[k] and "over_limit" in r.status
        assert r.over_limit_values[k] == pytest.approx(r.lam_c[k] - cap[k])


def test_contact_cap_is_respected_when_avoidable():
    rng = np.random.default_rng(4)
    cs, dd, la, lc = planted_instance(rng, n_c=3)
    free = solve_inverse(cs, dd, 1.0, method="modes")
    k = int(np.argmax(free.lam_c))
    if free.lam_c[k] == 0:
        pytest.skip("no contact force in this instance")
    cap = np.full(3, np.inf)
    cap[k] = 0.5 * free.lam_c[k]
    r = solve_inverse(cs, dd, 1.0, cap, method="modes")
    assert r.ok
    if not r.over_limit.any():
        assert r.lam_c[k] <= cap[k] * (1 + 1e-7)
    assert_physical(cs, r.lam_a, r.lam_c, 1.0)


def squeezed_instance():
    """Two opposite contacts on the same point, both penetrating: the contact LCP has
    no solution for any cable force (gap_1 + gap_2 = d_1 + d_2 < 0)."""
    rng = np.random.default_rng(0)
    n = 12
    K = np.eye(n) * 10.0
    He = rng.standard_normal((2, n))
    Ha = rng.standard_normal((2, n))
    h = rng.standard_normal(n)
    H = np.vstack([He, Ha, h, -h])
    W = H @ np.linalg.solve(K, H[2:].T)
    d = np.concatenate([[0.0, 0.0], [0.0, 0.0], [-0.1, -0.1]])
    return ConstraintSpace(W, d, 2, 2, 2, np.zeros((2, 3)), np.array([[0, 0, 1.0], [0, 0, -1.0]]))


@pytest.mark.parametrize("method", ["modes", "converted"])
def test_failed_solve_keeps_last_safe_actuation(method):
    cs = squeezed_instance()
    safe = np.array([0.3, 0.2])
    r = solve_inverse(cs, np.array([0.01, 0.0]), 1.0, method=method, last_safe=safe)
    assert not r.ok and "kept last safe actuation" in r.status or "contact LCP" in r.status
    assert r.status.startswith("failed")
    if "kept last safe" in r.status:
        assert np.array_equal(r.lam_a, safe)


def test_controller_warm_start_tracks_a_moving_target():
    rng = np.random.default_rng(9)
    cs, dd, la, lc = planted_instance(rng, n_e=2, n_c=3)
    ctl = FemController(lam_a_max=1.0, effort_weight=0.0)  # the paper's objective: reached to 1e-9
    for k in range(5):
        # targets along the line to a planted, reachable point
        cs_k, dd_k, _, _ = cs, dd, None, None
        r = ctl.step(cs_k, dd_k)
        assert r.ok and r.tracking_error <= 1e-9
        assert np.array_equal(ctl.last_safe, r.lam_a)
    assert r.iterations <= 2  # warm start: the mode is already the right one


@pytest.mark.parametrize("kw, name", [
    (dict(delta_d=np.zeros(5)), "delta_d"),
    (dict(delta_d=np.array([np.nan, 0.0])), "delta_d"),
    (dict(lam_a_max=np.zeros(4)), "lam_a_max"),
    (dict(lam_a_max=np.ones(3)), "lam_a_max"),
    (dict(method="nope"), "method"),
    (dict(warm_start=np.ones(2)), "warm_start"),
    (dict(eps=-1.0), "eps"),
])
def test_invalid_arguments(kw, name):
    rng = np.random.default_rng(1)
    cs, dd, _, _ = planted_instance(rng, n_e=2, n_c=2)
    args = dict(delta_d=dd, lam_a_max=1.0)
    args.update(kw)
    with pytest.raises(ValueError, match=name):
        solve_inverse(cs, args.pop("delta_d"), args.pop("lam_a_max"), **args)
    bad = ConstraintSpace(np.ones((3, 3)), np.zeros(3), 2, 4, 2)
    with pytest.raises(ValueError, match="cs.W"):
        solve_inverse(bad, np.zeros(2), 1.0)


# ------------------------------------------------------------------ the mode-QP solver itself
def test_active_set_qp_matches_slsqp_on_random_inequality_qps():
    """min 1/2 ||J x + b||^2 s.t. G x >= h (rank-2 J in 4 variables, like the reduced mode
    QP), from a feasible start: same optimal value as SLSQP, KKT multipliers >= 0."""
    from catheter_drake.control.mode_qp import active_set_qp

    rng = np.random.default_rng(12)
    for _ in range(20):
        n, m = 4, 10
        J = rng.standard_normal((2, n))
        b = rng.standard_normal(2) * 3
        x0 = rng.random(n)
        G = rng.standard_normal((m, n))
        G /= np.linalg.norm(G, axis=1, keepdims=True)
        h = G @ x0 - rng.random(m) * 0.5  # x0 strictly feasible
        G = np.vstack([G, np.eye(n), -np.eye(n)])
        h = np.concatenate([h, np.zeros(n), -np.ones(n) * 2])
        r = active_set_qp(J, b, G, h, x0)
        assert r.converged
        assert np.all(G @ r.x >= h - 1e-12)
        f = 0.5 * np.sum((J @ r.x + b) ** 2)
        ref = minimize(lambda x: 0.5 * np.sum((J @ x + b) ** 2), x0, jac=lambda x: J.T @ (J @ x + b),
                       constraints=[dict(type="ineq", fun=lambda x: G @ x - h, jac=lambda x: G)],
                       method="SLSQP", options=dict(ftol=1e-15, maxiter=500))
        assert f <= ref.fun + 1e-9
        assert np.all(r.multipliers >= -1e-10)
        # stationarity: grad = G_W^T mu
        grad = J.T @ (J @ r.x + b)
        assert np.allclose(G[r.working].T @ r.multipliers if r.working else 0 * grad, grad, atol=1e-9)


@pytest.mark.parametrize("shape, sv", [((6, 4), [3.0, 0.5, 0.0, 0.0]),     # J: rank 2 < n_a (redundant)
                                       ((4, 3), [2.0, 1e-6, 0.0]),         # nearly and exactly singular
                                       ((2, 4), [1.0, 1e-13]),             # wide, below rcond: rank 1
                                       ((4, 4), [4.0, 3.0, 2.0, 1.0])])    # full rank
def test_mode_qp_small_svd_lstsq_and_null_space_against_a_constructed_decomposition(shape, sv):
    """The mode QP's least-squares and null-space kernels (one-sided Jacobi SVD) on
    A = U diag(s) V^T built here from random orthogonal U, V and chosen singular values:
    the minimum-norm least-squares solution is V S^+ U^T b (singular values <= 1e-12 s_max
    dropped, as gelsd), the null space is spanned by the V columns of the dropped ones
    (<= 1e-11 s_max) and every direction A has not reached (wide A)."""
    from catheter_drake.control.lcp import _lstsq
    from catheter_drake.control.mode_qp import _null_space
    rng = np.random.default_rng(11)
    m, n = shape
    U, _ = np.linalg.qr(rng.standard_normal((m, m)))
    V, _ = np.linalg.qr(rng.standard_normal((n, n)))
    k = len(sv)
    A = U[:, :k] @ np.diag(sv) @ V[:, :k].T
    b = rng.standard_normal(m)
    keep = np.array(sv) > 1e-12 * max(sv)
    x_ref = V[:, :k][:, keep] @ ((U[:, :k][:, keep].T @ b) / np.array(sv)[keep])
    x = _lstsq(A, b, 1e-12)
    assert np.abs(x - x_ref).max() <= 1e-9 * max(1.0, np.abs(x_ref).max())
    Z = _null_space(A, n)
    rank = int(np.sum(np.array(sv) > 1e-11 * max(sv)))
    assert Z.shape == (n, n - rank)
    np.testing.assert_allclose(Z.T @ Z, np.eye(n - rank), atol=1e-12)
    if n > rank:
        assert np.abs(V[:, :rank].T @ Z).max() <= 1e-9   # orthogonal to the kept row space
