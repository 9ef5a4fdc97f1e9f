"""solve_lcp against independent references: enumeration of complementary bases (k <= 10,
3^k box labelings for k <= 7) and scipy's L-BFGS-B on the equivalent bound-constrained
convex QP for larger k."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from catheter_drake.control.lcp import lcp_residual, solve_lcp


# ---------------------------------------------------------------- instances
def w_pd(rng, n):
    A = rng.standard_normal((n, n + 3))
    return A @ A.T / n


def w_rank_deficient(rng, n):
    A = rng.standard_normal((n, max(1, n // 3)))  # tall-thin: rank n//3
    return A @ A.T


def w_hkh(rng, n):
    """Projected compliance of a random SPD stiffness: W = H K^-1 H^T."""
    m = 3 * n + 6
    B = rng.standard_normal((m, m))
    K = B @ B.T + m * np.eye(m)
    H = rng.standard_normal((n, m))
    return H @ np.linalg.solve(K, H.T)


def planted(rng, W, upper=None):
    """(q, lam*, w*): q built from a chosen complementary pair, so a solution is known."""
    n = W.shape[0]
    u = np.full(n, np.inf) if upper is None else np.asarray(upper, float)
    lab = rng.integers(0, 3, n)
    lab[(lab == 2) & ~np.isfinite(u)] = 1
    lam = np.where(lab == 1, rng.random(n) * np.where(np.isfinite(u), u, 1.0), 0.0)
    lam = np.where(lab == 2, np.where(np.isfinite(u), u, 0.0), lam)
    w = np.where(lab == 0, rng.random(n), 0.0)
    w = np.where(lab == 2, -rng.random(n), w)
    return w - W @ lam, lam, w


def solvable_q(rng, W, upper=None):
    return planted(rng, W, upper)[0]


# ---------------------------------------------------------------- references
def enumerate_lcp(W, q, upper=None):
    """All labelings (L: lam=0, F: w=0, U: lam=u) whose free block is nonsingular;
    returns the list of feasible complementary solutions. For PSD W a solvable LCP has
    one with W_FF nonsingular (move along a null vector of W_FF to shrink the support)."""
    n = W.shape[0]
    u = np.full(n, np.inf) if upper is None else np.asarray(upper, float)
    choices = [(0, 1, 2) if np.isfinite(u[i]) else (0, 1) for i in range(n)]
    sols = []
    scale = max(np.abs(W).max(), np.abs(q).max())
    for lab in itertools.product(*choices):
        lab = np.array(lab)
        lam = np.where(lab == 2, u, 0.0)
        lam = np.where(np.isfinite(lam), lam, 0.0)
        F = np.flatnonzero(lab == 1)
        if F.size:
            A = W[np.ix_(F, F)]
            if np.linalg.cond(A) > 1e10:
                continue
            lam[F] = np.linalg.solve(A, -(q[F] + W[F] @ lam))
        w = W @ lam + q
        t = 1e-9 * scale * max(1.0, np.abs(lam).max())
        ok = (np.all(lam >= -t) and np.all(lam <= u + t)
              and np.all(w[lab == 0] >= -t) and np.all(w[lab == 2] <= t))
        if ok:
            sols.append((lam, w))
    return sols


def lbfgsb_qp(W, q, upper=None):
    n = W.shape[0]
    bnds = [(0.0, None if upper is None or not np.isfinite(upper[i]) else upper[i]) for i in range(n)]
    r = minimize(lambda x: 0.5 * x @ W @ x + q @ x, np.zeros(n), jac=lambda x: W @ x + q,
                 method="L-BFGS-B", bounds=bnds,
                 options=dict(ftol=1e-15, gtol=1e-12, maxiter=20000, maxcor=50))
    return r.x


def qp_obj(W, q, lam):
    return 0.5 * lam @ W @ lam + q @ lam


# ---------------------------------------------------------------- tests
KINDS = {"pd": w_pd, "rank_deficient": w_rank_deficient, "HKinvHT": w_hkh}


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("box", [False, True])
def test_small_against_enumeration(kind, box):
    rng = np.random.default_rng(10 + len(kind) + 100 * box)
    for trial in range(12):
        n = int(rng.integers(1, 8 if box else 11))
        W = KINDS[kind](rng, n)
        u = rng.random(n) * 2 + 0.1 if box else None
        if box and trial % 3 == 0:
            u[rng.random(n) < 0.5] = np.inf  # mixed bounds
        q = solvable_q(rng, W, u) if kind == "rank_deficient" else rng.standard_normal(n)
        sols = enumerate_lcp(W, q, u)
        assert sols, "reference found no solution for a solvable instance"
        r = solve_lcp(W, q, upper=u)
        assert r.ok, r.status
        assert r.residual.rel <= 1e-9
        assert np.allclose(r.w, W @ r.lam + q, atol=1e-12 * max(1, np.abs(q).max()))
        # w and the QP objective are unique over the solution set of a PSD LCP
        lam_ref, w_ref = sols[0]
        s = max(1.0, np.abs(q).max(), np.abs(w_ref).max())
        assert np.allclose(r.w, w_ref, atol=1e-8 * s), (r.w, w_ref)
        assert abs(qp_obj(W, q, r.lam) - qp_obj(W, q, lam_ref)) <= 1e-8 * s * max(1, np.abs(lam_ref).max())
        if kind != "rank_deficient":
            assert np.allclose(r.lam, lam_ref, atol=1e-8 * max(1, np.abs(lam_ref).max()))


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("box", [False, True])
def test_large_against_scipy_lbfgsb(kind, box):
    rng = np.random.default_rng(7 + len(kind) + 50 * box)
    for n in (16, 24, 40):
        W = KINDS[kind](rng, n)
        u = rng.random(n) + 0.05 if box else None
        q = solvable_q(rng, W, u) if kind == "rank_deficient" else rng.standard_normal(n)
        r = solve_lcp(W, q, upper=u)
        assert r.ok, r.status
        assert r.residual.rel <= 1e-9, r.residual
        if kind == "rank_deficient":
            # L-BFGS-B stalls on the singular W: compare with the planted solution
            # instead (w is unique over the solution set of a PSD LCP).
            q, lam_p, w_p = planted(rng, W, u)
            r = solve_lcp(W, q, upper=u)
            assert r.ok and r.residual.rel <= 1e-9, r.status
            assert np.allclose(r.w, w_p, atol=1e-9 * max(1.0, np.abs(q).max()))
            continue
        x = lbfgsb_qp(W, q, u)
        f_ref, f = qp_obj(W, q, x), qp_obj(W, q, r.lam)
        # exact solution is the QP minimiser: never worse than the iterative reference,
        # and the reference gets close to it
        assert f <= f_ref + 1e-12 * max(1.0, abs(f_ref))
        assert f_ref - f <= 1e-6 * max(1.0, abs(f))
        if kind != "rank_deficient":
            assert np.allclose(r.lam, x, atol=1e-3 * max(1.0, np.abs(x).max()))


def test_warm_start_gives_the_same_solution_in_few_iterations():
    rng = np.random.default_rng(3)
    W = w_hkh(rng, 24)
    q = rng.standard_normal(24)
    r = solve_lcp(W, q)
    r2 = solve_lcp(W, q + 1e-6 * rng.standard_normal(24), lam0=r.lam)
    assert r2.ok and r2.iterations == 1
    assert np.allclose(r2.lam, r.lam, atol=1e-4)


def test_infeasible_lcp_is_reported_not_returned_as_solved():
    # two opposite unilateral supports squeezing one point: w1 + w2 = -2 < 0 always
    W = np.array([[1.0, -1.0], [-1.0, 1.0]])
    r = solve_lcp(W, np.array([-1.0, -1.0]))
    assert not r.ok and "infeasible" in r.status
    r = solve_lcp(np.zeros((1, 1)), np.array([-1.0]))
    assert not r.ok and "infeasible" in r.status


def test_residual_definition_on_hand_cases():
    W = np.eye(2)
    q = np.array([-1.0, 2.0])
    good = lcp_residual(W, q, np.array([1.0, 0.0]))
    assert good.rel == 0.0 and good.comp_abs == 0.0
    bad = lcp_residual(W, q, np.array([1.0, 0.5]))  # w = [0, 2.5], lam2 w2 = 1.25
    assert bad.comp_abs == pytest.approx(1.25)
    assert bad.comp_rel == pytest.approx(1.25 / (1.0 * 2.0))  # s_lam = 1, s_w = max(|q|, |W lam|) = 2
    neg = lcp_residual(W, q, np.array([0.0, 0.0]))  # w1 = -1 infeasible
    assert neg.w_violation == pytest.approx(1.0) and neg.rel == pytest.approx(0.5)
    # box: lam at upper bound with w < 0 is complementary
    box = lcp_residual(W, np.array([-3.0]) [:1] * np.ones(2), np.array([1.0, 1.0]), upper=np.array([1.0, 1.0]))
    assert box.rel == 0.0


@pytest.mark.parametrize("args, name", [
    ((np.eye(2), np.zeros(3)), "q"),
    ((np.ones((2, 3)), np.zeros(2)), "W"),
    ((np.array([[np.nan, 0], [0, 1]]), np.zeros(2)), "W"),
    ((np.eye(2), np.array([0, np.inf])), "q"),
])
def test_invalid_arguments_raise_value_error(args, name):
    with pytest.raises(ValueError, match=name):
        solve_lcp(*args)
    with pytest.raises(ValueError, match="upper"):
        solve_lcp(np.eye(2), np.zeros(2), upper=np.array([-1.0, 1.0]))


def test_continuation_from_stage_two_against_enumeration(monkeypatch):
    """_solve_checked given the stage-1 result a caller already has (FEModel._forces,
    fem_controller._Contacts.solve) goes on from stage 2 without running stage 1 again, and
    reaches the enumerated solution where block pivoting alone fell short."""
    from catheter_drake.control import lcp as L
    rng = np.random.default_rng(5)
    short = solved = 0
    calls = []
    first_stage = L._first_stage
    for _ in range(400):
        n = int(rng.integers(3, 11))
        W = w_rank_deficient(rng, n)
        q = rng.standard_normal(n)   # (not planted: often unsolvable, stage 1 then fails)
        u = L._no_bounds(n)
        first = first_stage(W, q, u, None, None, 10 * n + 20)
        if first[4] is not None and first[4].rel <= 1e-12:
            continue
        short += 1
        monkeypatch.setattr(L, "_first_stage", lambda *a: calls.append(a) or first_stage(*a))
        r = L._solve_checked(W, q, u, None, 1e-12, None, 10 * n + 20, 0.0, first)
        monkeypatch.setattr(L, "_first_stage", first_stage)
        assert not calls, "stage 1 was run again"
        sols = enumerate_lcp(W, q)
        assert r.ok == bool(sols), (r.status, len(sols))
        if sols:
            s = max(1.0, np.abs(q).max(), np.abs(sols[0][1]).max())
            assert r.residual.rel <= 1e-9 and np.allclose(r.w, sols[0][1], atol=1e-8 * s)
            solved += 1
        if short >= 12:
            break
    assert short >= 12 and solved >= 1, f"{short} instances where stage 1 fell short, {solved} solvable"
