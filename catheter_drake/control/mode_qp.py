"""Contact-mode QPs of the inverse problem reduced to the cable forces, and a small
primal active-set solver for them (a compiled kernel; no QP library), and the descent over
contact modes built on them (:func:`_descent`, called by
:mod:`catheter_drake.control.fem_controller`).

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

from ..fem._jit import njit
from .lcp import _cholesky_solve, _lstsq, _svd

__all__ = ["active_set_qp", "ActiveSetResult"]


@dataclass
class ActiveSetResult:
    x: np.ndarray
    working: list           # indices of the working set at the end
    multipliers: np.ndarray  # (len(working),), >= 0 at an optimum (G x >= h convention)
    converged: bool
    iterations: int


@njit
def _null_space(Gw, n):
    """Orthonormal basis (n, n - rank) of the null space of the rows Gw (SVD, rank at
    1e-11 of the largest singular value)."""
    if Gw.shape[0] == 0:
        return np.eye(n)
    _, s, V = _svd(Gw)
    tol = 1e-11 * s.max()
    k = 0
    for v in s:
        if not v > tol:
            k += 1
    Z = np.empty((n, k))
    c = 0
    for j in range(n):
        if not s[j] > tol:
            for i in range(n):
                Z[i, c] = V[i, j]
            c += 1
    return Z


@njit
def _mv(A, x, c, csign):
    """A x + csign c (c (m,), or empty: none) for a small A (m, n), in plain loops (no BLAS
    binding to compile)."""
    m, n = A.shape
    y = np.empty(m)
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += A[i, j] * x[j]
        y[i] = acc + csign * c[i] if c.shape[0] else acc
    return y


@njit
def _neg(v):
    out = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        out[i] = -v[i]
    return out


@njit
def _rows(G, idx, nr, transpose):
    """Rows idx[:nr] of G (nr, n), or their transpose (n, nr)."""
    n = G.shape[1]
    out = np.empty((n, nr)) if transpose else np.empty((nr, n))
    for r in range(nr):
        for j in range(n):
            if transpose:
                out[j, r] = G[idx[r], j]
            else:
                out[r, j] = G[idx[r], j]
    return out


@njit
def _absmax(v):
    """max |v_i| (0 for an empty v, NaN when any entry is NaN)."""
    a = 0.0
    for x in v:
        if np.isnan(x):
            return x
        a = max(a, abs(x))
    return a


@njit
def _active_set_kernel(J, b, G, h, x0, max_iter, work, nw):
    """The primal active-set iteration of :func:`active_set_qp`.

    ``work`` (len(G),) holds the working set's row indices in order, its first ``nw``
    entries given. Returns (x, nw, mu, converged, iterations, g, have_g): the working set
    is work[:nw], mu its multipliers, g = J x + b at the returned x when have_g."""
    n = x0.size
    x = np.empty(n)
    for j in range(n):
        x[j] = x0[j]
    # no offset for _mv (an empty view, no allocation), and _rows' flags, as plain
    # (writeable, non-literal) values: a global array (read-only) or literal flags would
    # compile a second specialisation of each
    none = x[:0]
    tr = n >= 0
    sub_opt = False
    g = _mv(J, x, b, 1.0)
    for it in range(1, max_iter + 1):
        g = _mv(J, x, b, 1.0)
        has_p = False
        p = np.zeros(n)
        if not sub_opt:
            if nw:
                Z = _null_space(_rows(G, work, nw, not tr), n)
                if Z.shape[1]:
                    JZ = np.empty((J.shape[0], Z.shape[1]))
                    for i in range(J.shape[0]):
                        for c in range(Z.shape[1]):
                            acc = 0.0
                            for j in range(n):
                                acc += J[i, j] * Z[j, c]
                            JZ[i, c] = acc
                    p = _mv(Z, _lstsq(JZ, _neg(g), 1e-12), none, 0.0)
                    has_p = True
            else:
                p = _lstsq(J, _neg(g), 1e-12)
                has_p = True
        if not has_p:
            pn = 0.0
            stationary = True
            for v in x:
                if np.isnan(v):
                    stationary = False
        else:
            pn = _absmax(p)
            stationary = pn <= 1e-15 * (1.0 + _absmax(x))
        if stationary:
            if nw == 0:
                return x, nw, np.zeros(0), True, it, g, True
            grad = np.zeros(n)    # J^T g
            for i in range(J.shape[0]):
                for j in range(n):
                    grad[j] += J[i, j] * g[i]
            mu = _lstsq(_rows(G, work, nw, tr), grad, 1e-12)
            tol_mu = 1e-12 * max(_absmax(grad), 1e-300) + 1e-18
            j = 0
            for r in range(1, nw):
                if mu[r] < mu[j]:
                    j = r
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
        Gp = _mv(G, p, none, 0.0)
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
                slack = _mv(G, x, h, -1.0)
                slack_done = True
            ratio = max(slack[i], 0.0) / (-Gp[i])
            if ratio < rbest:
                rbest = ratio
                block = i
        if block >= 0 and rbest < 1.0:
            for j in range(n):
                x[j] += rbest * p[j]
            work[nw] = block
            nw += 1
        else:
            for j in range(n):
                x[j] += p[j]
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


_INSIDE, _OUTSIDE, _NOT_PD = 0, 1, 2


@njit
def _mode_kernel(Wcc, Wc_aug, We_aug, WeC, box, cmax, capped, act, x0, effort, check_start, start_tol, big,
                 work):
    """The maps of the module doc for mode ``act``, built in augmented form [G | h] (rows:
    box lam_a >= 0 and <= lam_a,max, A, caps, I; normalised): with
    Y = -W_AA^-1 [W_Aa | -dc_A] = [M_A | -m_A] the A rows are Y itself, the I rows
    [M_I | -m_I] = [W_Ia | -dc_I] + W_IA Y and [J | -b] = [W_ea | -r] + W_eA Y; then the
    active-set QP. Returns (code, x, lam_c, e, nw, mu, its, converged); code _OUTSIDE when
    ``check_start`` and x0 lies outside the mode's region, _NOT_PD when W_AA (factored by
    Cholesky) is not positive definite (the rest is then meaningless), else _INSIDE."""
    ne, na1 = We_aug.shape
    na = na1 - 1
    nc = Wcc.shape[0]
    k = 0
    for i in range(nc):
        if act[i]:
            k += 1
    nI = nc - k
    A = np.empty(k, dtype=np.int64)
    I = np.empty(nI, dtype=np.int64)
    ia = ii = 0
    for i in range(nc):
        if act[i]:
            A[ia] = i
            ia += 1
        else:
            I[ii] = i
            ii += 1
    nb = box.shape[0]
    Y = np.empty((k, na1))
    JB = np.empty((ne, na1))
    for r in range(ne):
        for j in range(na1):
            JB[r, j] = We_aug[r, j]
    ncap = 0
    capped_rows = np.zeros(k, dtype=np.bool_)
    if k:
        WAA = np.empty((k, k))
        rhs = np.empty((k, na1))
        for r in range(k):
            for c in range(k):
                WAA[r, c] = Wcc[A[r], A[c]]
            for j in range(na1):
                rhs[r, j] = Wc_aug[A[r], j]
        Y, pd = _cholesky_solve(WAA, rhs)   # W_AA: a principal block of the symmetrised W_cc
        if not pd:
            return _NOT_PD, x0, np.zeros(nc), np.zeros(ne), 0, np.zeros(0), 0, False
        for r in range(k):
            for j in range(na1):
                Y[r, j] = -Y[r, j]
        for r in range(ne):
            for c in range(k):
                w = WeC[r, A[c]]
                for j in range(na1):
                    JB[r, j] += w * Y[c, j]
        if capped:
            for r in range(k):
                cA = cmax[A[r]]
                if np.isfinite(cA) and cA < big:
                    capped_rows[r] = True
                    ncap += 1
    i0 = nb + k + ncap
    Gh = np.empty((i0 + nI, na1))
    for r in range(nb):
        for j in range(na1):
            Gh[r, j] = box[r, j]
    if k:
        for r in range(k):
            for j in range(na1):
                Gh[nb + r, j] = Y[r, j]
        q = nb + k
        for r in range(k):
            if capped_rows[r]:
                for j in range(na):
                    Gh[q, j] = -Y[r, j]
                Gh[q, na] = -Y[r, na] - cmax[A[r]]
                q += 1
    for r in range(nI):
        for j in range(na1):
            Gh[i0 + r, j] = Wc_aug[I[r], j]
        for c in range(k):
            w = Wcc[I[r], A[c]]
            for j in range(na1):
                Gh[i0 + r, j] += w * Y[c, j]
    for r in range(nb, i0 + nI):   # normalise the mode rows (the box rows have unit norm)
        s = 0.0
        for j in range(na):
            s += Gh[r, j] * Gh[r, j]
        s = np.sqrt(s)
        if s == 0.0:
            s = 1.0
        for j in range(na1):
            Gh[r, j] /= s
    nG = i0 + nI
    G = np.empty((nG, na))
    h = np.empty(nG)
    for r in range(nG):
        for j in range(na):
            G[r, j] = Gh[r, j]
        h[r] = Gh[r, na]
    if check_start:
        r_ = _mv(G, x0, h, -1.0)
        for v in r_:
            if v < -start_tol:
                return _OUTSIDE, x0, np.zeros(nc), np.zeros(ne), 0, np.zeros(0), 0, False
    if effort:   # [J; sqrt(effort) I] x + [b; 0]
        J = np.zeros((ne + na, na))
        b = np.zeros(ne + na)
        for r in range(ne):
            for j in range(na):
                J[r, j] = JB[r, j]
            b[r] = -JB[r, na]
        se = np.sqrt(effort)
        for j in range(na):
            J[ne + j, j] = se
    else:
        J = np.empty((ne, na))
        b = np.empty(ne)
        for r in range(ne):
            for j in range(na):
                J[r, j] = JB[r, j]
            b[r] = -JB[r, na]
    # 60 iterations from an empty working set, as plain int64 values: literal ones would
    # compile a second _active_set_kernel beside that of active_set_qp's calls, and
    # literal-0 twins of its callees
    n0 = nc - nc
    x, nw, mu, conv, its, g, have_g = _active_set_kernel(J, b, G, h, x0, n0 + 60, work, n0)
    e = g if have_g else _mv(J, x, b, 1.0)
    lam_c = np.zeros(nc)
    for r in range(k):
        v = -Y[r, na]
        for j in range(na):
            v += Y[r, j] * x[j]
        lam_c[A[r]] = max(v, 0.0)
    # the contact a working row's activity would flip (box and cap rows: none)
    for r in range(nw):
        w = work[r]
        if nb <= w < nb + k:
            work[r] = A[w - nb]
        elif w >= i0:
            work[r] = I[w - i0]
        else:
            work[r] = -1
    return _INSIDE, x, lam_c, e, nw, mu, its, conv


@njit
def _candidates(work, nw, mu, cm, cc):
    """The flip candidates of a mode solution, best first, into (cm, cc): the contacts
    (work[:nw] as mapped by :func:`_mode_kernel`, >= 0) whose boundary multiplier exceeds
    1e-9 of the largest |mu|, sorted by (multiplier, contact) descending. Returns their
    number."""
    a = 0.0
    for r in range(nw):
        a = max(a, abs(mu[r]))
    tol = 1e-9 * max(a, 1e-300)
    k = 0
    for r in range(nw):
        c, m = work[r], mu[r]
        if c >= 0 and m > tol:
            j = k   # insertion, keeping (m, c) descending
            while j > 0 and (cm[j - 1] < m or (cm[j - 1] == m and cc[j - 1] < c)):
                cm[j] = cm[j - 1]
                cc[j] = cc[j - 1]
                j -= 1
            cm[j] = m
            cc[j] = c
            k += 1
    return k


@njit
def _descent(Wcc, Wc_aug, We_aug, WeC, box, cmax, capped, act0, x0, effort, check_start, start_tol, big,
             max_modes):
    """The descent over contact modes (scaled units; module doc of
    :mod:`.fem_controller`): the mode QP of ``act0`` from ``x0`` (:func:`_mode_kernel`),
    then, while fewer than ``max_modes`` QPs are spent, the flip of each candidate
    boundary (:func:`_candidates`, best first) is solved from the current point and the
    first that lowers the objective f = 1/2 |residual|^2 by more than 1e-13 max(1, |f|)
    is taken; stop when none does. A neighbour whose W_AA is not positive definite is
    skipped (no QP spent). Returns (code, x = lam_a, lam_c, f, act, QPs, tracking error
    of the effector rows); code _OUTSIDE / _NOT_PD (of the start mode) as
    :func:`_mode_kernel`, the rest then meaningless."""
    nc = act0.shape[0]
    ne = We_aug.shape[0]
    off = nc < 0   # False as a plain bool: a literal False would compile another _mode_kernel
    nwork = box.shape[0] + 2 * nc + 1   # >= the rows of G
    act = act0.copy()
    work = np.zeros(nwork, dtype=np.int64)
    code, x, lam_c, e, nw, mu, its, conv = _mode_kernel(Wcc, Wc_aug, We_aug, WeC, box, cmax, capped, act, x0,
                                                        effort, check_start, start_tol, big, work)
    if code != _INSIDE:
        return code, x, lam_c, 0.0, act, 0, 0.0
    f = 0.5 * _dot(e, e, e.shape[0])
    n_qp = 1
    cm = np.empty(nc)
    cc = np.empty(nc, dtype=np.int64)
    new = np.empty(nc, dtype=np.bool_)
    while n_qp < max_modes:
        nk = _candidates(work, nw, mu, cm, cc)
        improved = False
        for q in range(nk):
            for i in range(nc):
                new[i] = act[i]
            new[cc[q]] = not new[cc[q]]
            w2 = np.zeros(nwork, dtype=np.int64)
            c2, x2, l2, e2, nw2, mu2, _, _ = _mode_kernel(Wcc, Wc_aug, We_aug, WeC, box, cmax, capped, new, x,
                                                          effort, off, start_tol, big, w2)
            if c2 == _INSIDE:
                n_qp += 1
                f2 = 0.5 * _dot(e2, e2, e2.shape[0])
                if f2 < f - 1e-13 * max(1.0, abs(f)):
                    act = new.copy()
                    x, lam_c, e, f, work, nw, mu = x2, l2, e2, f2, w2, nw2, mu2
                    improved = True
                    break
            if n_qp >= max_modes:
                break
        if not improved:
            break
    return _INSIDE, x, lam_c, f, act, n_qp, np.sqrt(_dot(e, e, ne))


@njit
def _dot(u, v, n):
    """sum of u_i v_i over the first n entries."""
    acc = 0.0
    for i in range(n):
        acc += u[i] * v[i]
    return acc
