"""Contact-mode QPs of the inverse problem reduced to the cable forces, and a small
primal active-set solver for them (numpy; no QP library). The maps below are built by
:func:`catheter_drake.control.fem_controller._solve_mode`; this module holds the solver.

In contact mode A (contacts in A touching, delta_A = 0; the others I open, lam_I = 0)
the contact forces are an affine function of the cable forces, from
W_AA lam_A + W_Aa lam_a + delta_A,free = 0::

    lam_A   = M_A lam_a + m_A,            M_A = -W_AA^-1 W_Aa,  m_A = -W_AA^-1 delta_A,free
    delta_I = M_I lam_a + m_I,            M_I = W_Ia + W_IA M_A, m_I = delta_I,free + W_IA m_A
    delta_e = J lam_a + b,                J = W_ea + W_eA M_A,   b = delta_e,free - delta_d + W_eA m_A

so the mode QP of (10)-(12) is a QP in lam_a alone (n_a = 4 variables)::

    min 1/2 ||J lam_a + b||^2   s.t.  0 <= lam_a <= lam_a,max,  M_A lam_a + m_A >= 0,
                                      M_I lam_a + m_I >= 0  (, M_A lam_a + m_A <= lam_c,max)

whose solutions satisfy complementarity by construction (the mode's region). The
Hessian J^T J has rank <= n_e = 2 < n_a: the problem is redundant. The active-set steps
are least-change (minimum-norm) steps in the null space of the working set, so a
warm-started solve never drifts along the redundant directions (co-contraction): the
cable forces change only as much as the tracking needs.

:func:`active_set_qp` is the textbook primal active-set method (Nocedal & Wright,
Algorithm 16.3) for min 1/2 ||J x + b||^2 s.t. G x >= h from a feasible x, with the
equality-constrained steps solved as least-squares problems on the working set's null
space (so a semidefinite Hessian needs no regularisation). Finite for non-degenerate
problems; capped at ``max_iter`` iterations (the iterate stays feasible and the
objective never increases, so a capped result is still a physical, complementary one).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgelsd as _dgelsd, dgelsd_lwork as _dgelsd_lwork
from scipy.linalg.lapack import dgesdd as _dgesdd, dgesdd_lwork as _dgesdd_lwork
from scipy.linalg.lapack import dgesv as _dgesv

__all__ = ["active_set_qp", "ActiveSetResult"]


@dataclass
class ActiveSetResult:
    x: np.ndarray
    working: list           # indices of the working set at the end
    multipliers: np.ndarray  # (len(working),), >= 0 at an optimum (G x >= h convention)
    converged: bool
    iterations: int


# LAPACK drivers called directly: the very routines (and workspace sizes) numpy.linalg
# uses for solve (dgesv), lstsq (dgelsd, optimal workspace) and svd (dgesdd, jobz = 'A',
# optimal workspace; results returned in numpy's C layout), without numpy's per-call wrapper overhead (several us on these
# 2x4 .. 25x25 problems). Same failures: LinAlgError on a singular matrix or a
# non-converged SVD.
_LSTSQ_WORK: dict = {}
_SVD_WORK: dict = {}


def _solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """np.linalg.solve(A, B) (LU with partial pivoting, dgesv)."""
    _, _, x, info = _dgesv(A, B)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    if info < 0:
        raise ValueError(f"dgesv: illegal argument {-info}")
    return np.ascontiguousarray(x)  # numpy's layout (it decides the BLAS calls downstream)


def _lstsq(A: np.ndarray, b: np.ndarray, rcond: float) -> np.ndarray:
    """np.linalg.lstsq(A, b, rcond)[0] for a 1-D b (dgelsd, minimum-norm solution)."""
    m, n = A.shape
    lw = _LSTSQ_WORK.get((m, n))
    if lw is None:
        work, iwork, info = _dgelsd_lwork(m, n, 1, rcond)
        if info != 0:
            raise ValueError(f"dgelsd workspace query failed (info {info})")
        lw = _LSTSQ_WORK[(m, n)] = (int(work), max(int(iwork), 1))
    if m < n:
        bb = np.zeros(n)
        bb[:m] = b
    else:
        bb = b
    x, _, _, info = _dgelsd(A, bb, lw[0], lw[1], rcond)
    if info != 0:
        raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")
    return x[:n] if m > n else x


def _svd_vt(A: np.ndarray):
    """(s, Vt) of np.linalg.svd(A) (full matrices, dgesdd)."""
    m, n = A.shape
    lw = _SVD_WORK.get((m, n))
    if lw is None:
        work, info = _dgesdd_lwork(m, n, compute_uv=1, full_matrices=1)
        if info != 0:
            raise ValueError(f"dgesdd workspace query failed (info {info})")
        lw = _SVD_WORK[(m, n)] = int(work)
    _, s, vt, info = _dgesdd(A, compute_uv=1, full_matrices=1, lwork=lw)
    if info != 0:
        raise np.linalg.LinAlgError("SVD did not converge")
    return s, np.ascontiguousarray(vt)  # numpy's layout (it decides the BLAS calls downstream)


def _null_space(Gw: np.ndarray, n: int) -> np.ndarray:
    if Gw.shape[0] == 0:
        return np.eye(n)
    s, Vt = _svd_vt(Gw)
    rank = int(np.count_nonzero(s > 1e-11 * s[0])) if s.size else 0
    return Vt[rank:].T


def active_set_qp(J: np.ndarray, b: np.ndarray, G: np.ndarray, h: np.ndarray, x0: np.ndarray,
                  max_iter: int = 60, working0=()) -> ActiveSetResult:
    """min 1/2 ||J x + b||^2 s.t. G x >= h, from ``x0`` (feasible up to round-off).
    Rows of G should be normalised (the feasibility tolerance is absolute)."""
    return _active_set(J, b, G, h, x0, max_iter, working0)[0]


def _active_set(J, b, G, h, x0, max_iter=60, working0=()):
    """:func:`active_set_qp`, also returning the residual J x + b at the returned x
    (None when the iteration limit was hit)."""
    n = x0.size
    x = x0.astype(float, copy=True)
    if n == 0:  # nothing to move: stationary, with zero multipliers on any working rows
        return ActiveSetResult(x, list(working0), np.zeros(len(working0)), True, 1), J @ x + b
    work = list(working0)
    sub_opt = False  # x is the optimum of the current working set's subproblem
    for it in range(1, max_iter + 1):
        g = J @ x + b
        p = None  # None: the zero step
        if not sub_opt:
            if work:
                Z = _null_space(G.take(work, 0), n)
                if Z.shape[1]:
                    p = Z @ _lstsq(J @ Z, -g, 1e-12)
            else:
                # empty working set: Z = I, so J Z = J and Z y = y (exactly, up to the
                # sign of zeros)
                p = _lstsq(J, -g, 1e-12)
        if p is None:
            # pn = 0 <= 1e-15 (1 + max|x|) unless max|x| is NaN, i.e. unless x has a NaN
            pn = 0.0
            stationary = not math.isnan(float(x.max()))
        else:
            pn = float(np.abs(p).max())
            stationary = pn <= 1e-15 * (1.0 + float(np.abs(x).max()))
        if stationary:
            if not work:
                return ActiveSetResult(x, work, np.zeros(0), True, it), g
            grad = J.T @ g
            mu = _lstsq(G.take(work, 0).T, grad, 1e-12)
            tol_mu = 1e-12 * max(float(np.abs(grad).max()), 1e-300) + 1e-18
            j = int(mu.argmin())
            if mu[j] >= -tol_mu:
                return ActiveSetResult(x, work, mu, True, it), g
            work.pop(j)
            sub_opt = False
            continue
        if p is None:  # zero step with a non-finite x (the threshold test failed): x unchanged
            sub_opt = True
            continue
        Gp = G @ p
        cand = Gp < -1e-14 * pn
        if work:
            cand[work] = False
        idx = cand.nonzero()[0]
        block = None
        if idx.size:  # ratio test (the slacks are only needed here)
            slack = G @ x - h
            sl = slack.take(idx)
            np.maximum(sl, 0.0, out=sl)  # = np.maximum(G x - h, 0)[idx]
            gp = Gp.take(idx)
            np.negative(gp, out=gp)
            ratios = sl / gp
            k = int(ratios.argmin())
            rk = float(ratios[k])
            if rk < 1.0:
                block = int(idx[k])
                x = x + rk * p
        if block is not None:
            work.append(block)
        else:
            x = x + p  # the full step (alpha = 1: 1.0 * p is p)
            sub_opt = True  # full least-squares step: next iteration checks the multipliers
    return ActiveSetResult(x, work, np.zeros(len(work)), False, max_iter), None
