"""Contact-mode QPs of the inverse problem reduced to the cable forces, and a small
primal active-set solver for them (a compiled kernel; no QP library). The maps below are built by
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
from scipy.linalg.lapack import dgesv as _dgesv

from ..fem._jit import njit

__all__ = ["active_set_qp", "ActiveSetResult"]


@dataclass
class ActiveSetResult:
    x: np.ndarray
    working: list           # indices of the working set at the end
    multipliers: np.ndarray  # (len(working),), >= 0 at an optimum (G x >= h convention)
    converged: bool
    iterations: int


def _solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """np.linalg.solve(A, B) (LU with partial pivoting, LAPACK dgesv called directly)."""
    _, _, x, info = _dgesv(A, B)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    if info < 0:
        raise ValueError(f"dgesv: illegal argument {-info}")
    return np.ascontiguousarray(x)


@njit
def _null_space(Gw, n):
    """Orthonormal basis (n, n - rank) of the null space of the rows Gw (SVD, rank at
    1e-11 of the largest singular value)."""
    if Gw.shape[0] == 0:
        return np.eye(n)
    _, s, Vt = np.linalg.svd(Gw, full_matrices=True)
    rank = 0
    for v in s:
        if v > 1e-11 * s[0]:
            rank += 1
    return np.ascontiguousarray(Vt[rank:].T)


@njit
def _lstsq(A, b):
    """Minimum-norm least-squares solution of A x = b (LAPACK gelsd, rcond 1e-12)."""
    return np.linalg.lstsq(A, b, rcond=1e-12)[0]


@njit
def _active_set_kernel(J, b, G, h, x0, max_iter, work, nw):
    """The primal active-set iteration of :func:`active_set_qp`.

    ``work`` (len(G),) holds the working set's row indices in order, its first ``nw``
    entries given. Returns (x, nw, mu, converged, iterations, g, have_g): the working set
    is work[:nw], mu its multipliers, g = J x + b at the returned x when have_g."""
    n = x0.size
    x = x0.copy()
    sub_opt = False
    g = J @ x + b
    for it in range(1, max_iter + 1):
        g = J @ x + b
        has_p = False
        p = np.zeros(n)
        if not sub_opt:
            if nw:
                Gw = np.empty((nw, n))
                for r in range(nw):
                    Gw[r] = G[work[r]]
                Z = _null_space(Gw, n)
                if Z.shape[1]:
                    p = Z @ _lstsq(J @ Z, -g)
                    has_p = True
            else:
                p = _lstsq(J, -g)
                has_p = True
        if not has_p:
            pn = 0.0
            stationary = not np.isnan(x.max())
        else:
            pn = np.abs(p).max()
            stationary = pn <= 1e-15 * (1.0 + np.abs(x).max())
        if stationary:
            if nw == 0:
                return x, nw, np.zeros(0), True, it, g, True
            grad = J.T @ g
            GwT = np.empty((n, nw))
            for r in range(nw):
                GwT[:, r] = G[work[r]]
            mu = _lstsq(GwT, grad)
            tol_mu = 1e-12 * max(np.abs(grad).max(), 1e-300) + 1e-18
            j = int(np.argmin(mu))
            if mu[j] >= -tol_mu:
                return x, nw, mu, True, it, g, True
            for r in range(j, nw - 1):     # drop row j, keeping the order
                work[r] = work[r + 1]
            nw -= 1
            sub_opt = False
            continue
        if not has_p:   # zero step with a non-finite x: x unchanged
            sub_opt = True
            continue
        Gp = G @ p
        block = -1
        rbest = np.inf
        slack_done = False
        slack = np.empty(0)
        for i in range(G.shape[0]):
            if not Gp[i] < -1e-14 * pn:
                continue
            inw = False
            for r in range(nw):
                if work[r] == i:
                    inw = True
                    break
            if inw:
                continue
            if not slack_done:
                slack = G @ x - h
                slack_done = True
            ratio = max(slack[i], 0.0) / (-Gp[i])
            if ratio < rbest:
                rbest = ratio
                block = i
        if block >= 0 and rbest < 1.0:
            x = x + rbest * p
            work[nw] = block
            nw += 1
        else:
            x = x + p
            sub_opt = True
    return x, nw, np.zeros(nw), False, max_iter, g, False


def active_set_qp(J: np.ndarray, b: np.ndarray, G: np.ndarray, h: np.ndarray, x0: np.ndarray,
                  max_iter: int = 60, working0=()) -> ActiveSetResult:
    """min 1/2 ||J x + b||^2 s.t. G x >= h, from ``x0`` (feasible up to round-off).
    Rows of G should be normalised (the feasibility tolerance is absolute)."""
    return _active_set(J, b, G, h, x0, max_iter, working0)[0]


def _active_set(J, b, G, h, x0, max_iter=60, working0=()):
    """:func:`active_set_qp`, also returning the residual J x + b at the returned x
    (None when the iteration limit was hit)."""
    x0 = np.asarray(x0, dtype=float)
    if x0.size == 0:  # nothing to move: stationary, with zero multipliers on any working rows
        return ActiveSetResult(x0.copy(), list(working0), np.zeros(len(working0)), True, 1), J @ x0 + b
    G = np.ascontiguousarray(G, dtype=float)
    work = np.zeros(max(G.shape[0], 1), dtype=np.int64)
    work[:len(working0)] = working0
    x, nw, mu, conv, its, g, have_g = _active_set_kernel(
        np.ascontiguousarray(J, dtype=float), np.ascontiguousarray(b, dtype=float), G,
        np.ascontiguousarray(h, dtype=float), x0, max_iter, work, len(working0))
    return ActiveSetResult(x, work[:nw].tolist(), mu, bool(conv), int(its)), (g if have_g else None)
