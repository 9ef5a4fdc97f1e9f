"""Contact-mode QPs of the inverse problem reduced to the cable forces, and a small
primal active-set solver for them (numpy; no QP library).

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

from dataclasses import dataclass

import numpy as np

__all__ = ["ModeMaps", "mode_maps", "active_set_qp", "ActiveSetResult"]


@dataclass
class ModeMaps:
    """Affine maps of one contact mode (see module doc); A, I index arrays of contacts."""

    A: np.ndarray
    I: np.ndarray
    MA: np.ndarray   # (|A|, n_a)
    mA: np.ndarray   # (|A|,)
    MI: np.ndarray   # (|I|, n_a)
    mI: np.ndarray   # (|I|,)
    J: np.ndarray    # (n_e, n_a)
    b: np.ndarray    # (n_e,)


def mode_maps(We: np.ndarray, r: np.ndarray, Wc: np.ndarray, dc: np.ndarray, n_a: int,
              act: np.ndarray) -> ModeMaps:
    """Maps of mode ``act`` (bool (n_c,)). We (n_e, n_a + n_c), r = delta_e,free - delta_d,
    Wc (n_c, n_a + n_c) = [W_ca | W_cc], dc = delta_c,free. Raises LinAlgError when W_AA
    is singular (dependent contact rows)."""
    A = np.flatnonzero(act)
    I = np.flatnonzero(~act)
    Wca = Wc[:, :n_a]
    Wcc = Wc[:, n_a:]
    if A.size:
        WcA = Wcc[:, A]
        X = np.linalg.solve(WcA[A], np.column_stack([Wca[A], dc[A]]))
        MA, mA = -X[:, :n_a], -X[:, n_a]
        WeA = We[:, n_a + A]
        WIA = WcA[I]
        return ModeMaps(A, I, MA, mA, Wca[I] + WIA @ MA, dc[I] + WIA @ mA,
                        We[:, :n_a] + WeA @ MA, r + WeA @ mA)
    return ModeMaps(A, I, np.zeros((0, n_a)), np.zeros(0), Wca[I].copy(), dc[I].copy(),
                    We[:, :n_a].copy(), r.copy())


@dataclass
class ActiveSetResult:
    x: np.ndarray
    working: list           # indices of the working set at the end
    multipliers: np.ndarray  # (len(working),), >= 0 at an optimum (G x >= h convention)
    converged: bool
    iterations: int


def _null_space(Gw: np.ndarray, n: int) -> np.ndarray:
    if Gw.shape[0] == 0:
        return np.eye(n)
    _, s, Vt = np.linalg.svd(Gw)
    rank = int(np.sum(s > 1e-11 * s[0])) if s.size else 0
    return Vt[rank:].T


def active_set_qp(J: np.ndarray, b: np.ndarray, G: np.ndarray, h: np.ndarray, x0: np.ndarray,
                  max_iter: int = 60, working0=()) -> ActiveSetResult:
    """min 1/2 ||J x + b||^2 s.t. G x >= h, from ``x0`` (feasible up to round-off).
    Rows of G should be normalised (the feasibility tolerance is absolute)."""
    n = x0.size
    x = x0.astype(float, copy=True)
    work = list(working0)
    sub_opt = False  # x is the optimum of the current working set's subproblem
    for it in range(1, max_iter + 1):
        g = J @ x + b
        Z = None if sub_opt else _null_space(G[work], n)
        if sub_opt:
            p = np.zeros(n)
        elif Z.shape[1]:
            JZ = J @ Z
            y = np.linalg.lstsq(JZ, -g, rcond=1e-12)[0]
            p = Z @ y
        else:
            p = np.zeros(n)
        pn = float(np.abs(p).max(initial=0.0))
        if pn <= 1e-15 * (1.0 + float(np.abs(x).max(initial=0.0))):
            grad = J.T @ g
            if not work:
                return ActiveSetResult(x, work, np.zeros(0), True, it)
            mu = np.linalg.lstsq(G[work].T, grad, rcond=1e-12)[0]
            tol_mu = 1e-12 * max(float(np.abs(grad).max(initial=0.0)), 1e-300) + 1e-18
            j = int(np.argmin(mu))
            if mu[j] >= -tol_mu:
                return ActiveSetResult(x, work, mu, True, it)
            work.pop(j)
            sub_opt = False
            continue
        Gp = G @ p
        slack = np.maximum(G @ x - h, 0.0)
        cand = Gp < -1e-14 * pn
        if work:
            cand[work] = False
        alpha, block = 1.0, None
        if cand.any():
            idx = np.flatnonzero(cand)
            ratios = slack[idx] / -Gp[idx]
            k = int(np.argmin(ratios))
            if ratios[k] < 1.0:
                alpha, block = float(ratios[k]), int(idx[k])
        x = x + alpha * p
        if block is not None:
            work.append(block)
        else:
            sub_opt = True  # full least-squares step: next iteration checks the multipliers
    return ActiveSetResult(x, work, np.zeros(len(work)), False, max_iter)
