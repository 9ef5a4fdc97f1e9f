"""Exact solver for the (box-)LCP of a symmetric PSD compliance, shared by the forward
FE model (contacts and position-controlled cables) and the inverse problem.

Problem (``upper`` all infinite, the contact LCP of eq. 4/12)::

    w = W lam + q,   0 <= lam  ⊥  w >= 0

Mixed bounds ``0 <= lam <= u`` (the box-LCP, equivalent to the bound-constrained QP
``min 1/2 lam^T W lam + q^T lam, 0 <= lam <= u`` for W symmetric PSD)::

    lam_i = 0        ->  w_i >= 0
    0 < lam_i < u_i  ->  w_i  = 0
    lam_i = u_i      ->  w_i <= 0

Units are the caller's: in constraint space lam in N, W in m/N, q and w in m.

Method (``solve_lcp``):

1. Block principal pivoting (Judice & Pires 1994, with Murty's single-pivot fallback
   after ``p_max`` non-improving block exchanges, which is finite for P-matrices, i.e.
   W positive definite). Each pivot solves the equality system of the current free set
   ``W_FF lam_F = -(q_F + W_FU u_U)`` exactly (LU; min-norm least squares when W_FF is
   singular). Warm start with ``lam0`` (its support is the first free set): in a time-
   stepping loop the active set rarely changes, so one or two solves suffice.
2. If pivoting fails (singular free-set systems of a rank-deficient W, cycling),
   Lemke's complementary pivoting method with a lexicographic ratio test (exact for a
   PSD W; the box-LCP goes through its doubled standard form [[W, I], [-I, 0]], also
   copositive-plus) either finds a solution or ends on a secondary ray, which proves
   the LCP infeasible (status ``"failed: infeasible ..."``). Its active set is then
   re-solved exactly (the "polish": the equality system of the detected free set,
   least squares allowed) and the better-verified candidate kept.
3. Every candidate is verified with :func:`lcp_residual`; a result whose relative
   residual exceeds ``tol`` is returned with ``status`` starting with ``"failed"`` (the
   best candidate is returned so the caller can inspect it, but it is marked unverified).

Residual (``LcpResidual``), with s_lam = max|lam| and s_w = max(max|q|, max|W lam|)
(each replaced by 1 when zero):

* ``comp_abs``: max_i of |lam_i| w_i^+ (and, for finite u_i, also (u_i - lam_i) w_i^-;
  for infinite u_i: |lam_i w_i|), the complementarity products;
* ``comp_rel`` = comp_abs / (s_lam s_w);
* ``lam_violation``: max(0, -min lam, max(lam - u)), ``w_violation``: max(0, -min w over
  components with infinite upper bound) (absolute, and relative /s_lam, /s_w);
* ``min_lam``, ``min_w``: the raw minima (for logs);
* ``rel`` = max(comp_rel, lam_violation/s_lam, w_violation/s_w): the single number
  compared with ``tol``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..fem._jit import njit

__all__ = ["LcpResidual", "LcpResult", "lcp_residual", "solve_lcp"]

_L, _F, _U = 0, 1, 2  # labels: at lower bound, free, at upper bound (_first_stage relies on _L = 0, _F = 1)


@dataclass(frozen=True)
class LcpResidual:
    """Complementarity and feasibility residuals of a (box-)LCP candidate (see module doc)."""

    comp_abs: float
    comp_rel: float
    lam_violation: float
    w_violation: float
    min_lam: float
    min_w: float
    rel: float


@dataclass
class LcpResult:
    """Result of :func:`solve_lcp`.

    lam: (n,) solution; w: (n,) = W lam + q; residual: :class:`LcpResidual`;
    status: ``"solved"`` (block pivoting alone), ``"solved_lemke"`` (Lemke then
    polish), or ``"failed: <reason>"`` (unverified, do not use as
    physical); iterations: pivoting iterations (all stages); time_s: wall time (s).
    """

    lam: np.ndarray
    w: np.ndarray
    residual: LcpResidual
    status: str
    iterations: int
    time_s: float

    @property
    def ok(self) -> bool:
        return not self.status.startswith("failed")


def lcp_residual(W: np.ndarray, q: np.ndarray, lam: np.ndarray,
                 upper: np.ndarray | None = None, w: np.ndarray | None = None) -> LcpResidual:
    """Residual of ``lam`` for the (box-)LCP (W, q, upper); definitions in the module doc.

    ``upper`` None means no upper bounds; ``w`` may be passed if already computed.
    """
    lam = np.asarray(lam, float)
    n = lam.shape[0]
    if n == 0:
        return LcpResidual(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    Wl = W @ lam
    if w is None:
        w = Wl + q
    if upper is None:
        return _lcp_residual_free(lam, w, q, Wl)
    abs_lam = np.abs(lam)
    u = np.broadcast_to(np.asarray(upper, float), (n,))
    fin = np.isfinite(u)
    uu = np.where(fin, u, 0.0)
    prod = np.where(fin, np.maximum(abs_lam * np.maximum(w, 0.0),
                                    np.abs(uu - lam) * np.maximum(-w, 0.0)),
                    np.abs(lam * w))
    lam_v = max(0.0, -float(lam.min()), float((lam - uu)[fin].max()) if fin.any() else 0.0)
    w_v = max(0.0, -float(w[~fin].min())) if (~fin).any() else 0.0
    comp_abs = float(prod.max())
    s_lam = float(abs_lam.max()) or 1.0
    s_w = max(float(np.abs(q).max()), float(np.abs(Wl).max())) or 1.0
    comp_rel = comp_abs / (s_lam * s_w)
    rel = max(comp_rel, lam_v / s_lam, w_v / s_w)
    return LcpResidual(comp_abs, comp_rel, lam_v, w_v, float(lam.min()), float(w.min()), rel)


def _lcp_residual_free(lam, w, q, Wl) -> LcpResidual:
    """:func:`lcp_residual` without upper bounds, from lam (n > 0), w = Wl + q, q and
    Wl = W lam (one compiled pass)."""
    return LcpResidual(*_residual_free_kernel(lam, w, q, Wl))


@njit
def _residual_free_kernel(lam, w, q, Wl):
    """(comp_abs, comp_rel, lam_violation, w_violation, min lam, min w, rel) of the LCP
    without upper bounds (module doc); a NaN anywhere propagates into the figures."""
    n = lam.shape[0]
    lam_min = lam[0]
    lam_max = lam[0]
    w_min = w[0]
    comp = q_max = wl_max = 0.0
    nan = False
    for i in range(n):
        li, wi = lam[i], w[i]
        if np.isnan(li) or np.isnan(wi) or np.isnan(q[i]) or np.isnan(Wl[i]):
            nan = True
        lam_min = min(lam_min, li)
        lam_max = max(lam_max, li)
        w_min = min(w_min, wi)
        comp = max(comp, abs(li * wi))
        q_max = max(q_max, abs(q[i]))
        wl_max = max(wl_max, abs(Wl[i]))
    if nan:
        v = np.nan
        return v, v, v, v, v, v, v
    lam_v = max(0.0, -lam_min)
    w_v = max(0.0, -w_min)
    s_lam = max(lam_max, -lam_min)
    if s_lam == 0.0:
        s_lam = 1.0
    s_w = max(q_max, wl_max)
    if s_w == 0.0:
        s_w = 1.0
    comp_rel = comp / (s_lam * s_w)
    rel = max(comp_rel, lam_v / s_lam, w_v / s_w)
    return comp, comp_rel, lam_v, w_v, lam_min, w_min, rel


TOL = 1e-12
"""solve_lcp's default acceptance threshold on the relative residual."""


def _check_args(W, q, upper):
    W = np.asarray(W, float)
    q = np.asarray(q, float)
    if W.ndim != 2 or W.shape[0] != W.shape[1]:
        raise ValueError(f"solve_lcp: W must be square, got shape {W.shape}")
    n = W.shape[0]
    if q.shape != (n,):
        raise ValueError(f"solve_lcp: q must have shape ({n},), got {q.shape}")
    if not np.isfinite(W).all():
        raise ValueError("solve_lcp: W contains non-finite entries")
    if not np.isfinite(q).all():
        raise ValueError("solve_lcp: q contains non-finite entries")
    if upper is None:
        u = _no_bounds(n)
    else:
        u = np.broadcast_to(np.asarray(upper, float), (n,)).copy()
        if np.any(np.isnan(u)) or np.any(u < 0):
            raise ValueError("solve_lcp: upper must be >= 0 (inf allowed), got "
                             f"min {np.nanmin(u) if np.any(~np.isnan(u)) else 'nan'}")
    return W, q, u


@njit
def _cholesky_solve(A, b):
    """(x, True) with A x = b by Cholesky (as LAPACK dposv), b (n,) or (n, k); (b, False)
    when A is not numerically positive definite (a pivot <= 0 or NaN)."""
    n = A.shape[0]
    if n == 0:
        return b.copy(), True
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return b, False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    x = b.copy()
    X = x.reshape((n, -1))   # a view: the columns of a 2-D b, or b itself, solved in scalar loops
    for c in range(X.shape[1]):
        for i in range(n):
            for k in range(i):
                X[i, c] -= L[i, k] * X[k, c]
            X[i, c] /= L[i, i]
        for i in range(n - 1, -1, -1):
            for k in range(i + 1, n):
                X[i, c] -= L[k, i] * X[k, c]
            X[i, c] /= L[i, i]
    return x, True


_OK, _SINGULAR, _INCONSISTENT, _LIMIT = 0, 1, 2, 3
_REASONS = ("", "singular free-set system", "inconsistent free-set system", "pivoting iteration limit")


@njit
def _svd(A):
    """Singular value decomposition of a small A (m, n) by one-sided Jacobi rotations
    (Hestenes; Demmel & Veselic 1992): V orthogonal (n, n) with the columns of B = A V
    mutually orthogonal, B_i = s_i u_i. Returns (B, s (n,), V), unsorted. A pair of
    columns is rotated while its cosine exceeds 1e-15; each singular value comes out to
    a few ulps of itself relative (rank-deficient A included: its null directions get
    s = 0 or round-off). A column whose squared norm falls to 1e-30 ||A||_F^2 (a null
    direction of a wide or rank-deficient A, at round-off) is left alone: it cannot become
    orthogonal to the others in floating point, and rotating it on (up to the sweep
    limit) changes nothing above the rank tolerances its callers apply (>= 1e-13 s_max)."""
    m, n = A.shape
    B = np.empty((m, n))
    fro2 = 0.0
    for i in range(m):
        for j in range(n):
            B[i, j] = A[i, j]
            fro2 += A[i, j] * A[i, j]
    tiny = 1e-30 * fro2
    V = np.eye(n)
    for _ in range(60):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                al = be = ga = 0.0
                for i in range(m):
                    al += B[i, p] * B[i, p]
                    be += B[i, q] * B[i, q]
                    ga += B[i, p] * B[i, q]
                if not abs(ga) > 1e-15 * np.sqrt(al * be) or min(al, be) <= tiny:
                    continue
                rotated = True
                zeta = (be - al) / (2.0 * ga)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                c = 1.0 / np.sqrt(1.0 + t * t)
                sn = c * t
                for i in range(m):
                    bp, bq = B[i, p], B[i, q]
                    B[i, p] = c * bp - sn * bq
                    B[i, q] = sn * bp + c * bq
                for i in range(n):
                    vp, vq = V[i, p], V[i, q]
                    V[i, p] = c * vp - sn * vq
                    V[i, q] = sn * vp + c * vq
        if not rotated:
            break
    s = np.empty(n)
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += B[i, j] * B[i, j]
        s[j] = np.sqrt(acc)
    return B, s, V


@njit
def _lstsq(A, b, rcond):
    """Minimum-norm least-squares solution of A x = b (singular values at or below
    ``rcond`` times the largest dropped, as LAPACK gelsd): x = sum over the kept
    singular triplets of (B_i . b / s_i^2) v_i, B_i = A v_i = s_i u_i (:func:`_svd`)."""
    m, n = A.shape
    B, s, V = _svd(A)
    x = np.zeros(n)
    if n == 0:
        return x
    tol = rcond * s.max()
    for j in range(n):
        if s[j] > tol:
            acc = 0.0
            for i in range(m):
                acc += B[i, j] * b[i]
            f = acc / (s[j] * s[j])
            for i in range(n):
                x[i] += f * V[i, j]
    return x


@njit
def _pivot(W, q, u, labels, max_iter, allow_lstsq, p_max):
    """Block principal pivoting from ``labels`` (Judice-Pires: flip every infeasible index
    while their number falls, ``p_max`` tries of grace when it does not, else only the last
    one, Murty's rule, which terminates). Each pivot solves the free set's equality system
    W_FF lam_F = -(q_F + W_FU u_U) by Cholesky; when W_FF is not positive definite the fast
    stage gives up and the polish stage (``allow_lstsq``) takes the min-norm least-squares
    solution and checks its consistency. Returns (lam, w, iterations, code), code one of
    _OK, _SINGULAR, _INCONSISTENT, _LIMIT."""
    n = q.shape[0]
    labels = labels.copy()
    fin = np.isfinite(u)
    boxed = False
    uu = np.zeros(n)
    umax = 0.0
    for i in range(n):
        if fin[i]:
            boxed = True
            uu[i] = u[i]
            umax = max(umax, u[i])
    best_ninf = n + 1
    p = p_max
    s_q = np.abs(q).max()
    lam = np.zeros(n)
    bad = np.zeros(n, dtype=np.bool_)
    for it in range(1, max_iter + 1):
        lam = np.zeros(n)
        if boxed:
            for i in range(n):
                if labels[i] == _U:
                    lam[i] = uu[i]
            rhs = -(q + W @ lam)
        else:
            rhs = -q
        nF = 0
        for i in range(n):
            if labels[i] == _F:
                nF += 1
        idx = np.empty(nF, dtype=np.int64)
        k = 0
        for i in range(n):
            if labels[i] == _F:
                idx[k] = i
                k += 1
        ok = True
        s_lam = 0.0
        if nF:
            A = np.empty((nF, nF))
            bF = np.empty(nF)
            for r in range(nF):
                bF[r] = rhs[idx[r]]
                for c in range(nF):
                    A[r, c] = W[idx[r], idx[c]]
            lamF, pd = _cholesky_solve(A, bF)
            if not pd:
                if not allow_lstsq:
                    return lam, W @ lam + q, it, _SINGULAR
                lamF = _lstsq(A, bF, 1e-13)
                r_ = A @ lamF - bF
                ok = np.abs(r_).max() <= 1e-10 * (np.abs(A).max() * np.abs(lamF).max() + np.abs(bF).max()
                                                  + 1e-300)
            for r in range(nF):
                lam[idx[r]] = lamF[r]
            s_lam = np.abs(lamF).max()
        w = W @ lam + q
        if boxed:
            s_lam = max(s_lam, umax)
        tl = 1e-14 * s_lam
        tw = 1e-14 * max(s_q, np.abs(w).max())
        ninf = 0
        for i in range(n):
            lab = labels[i]
            if lab == _L:
                bi = w[i] < -tw
            elif lab == _F:
                bi = lam[i] < -tl or (boxed and fin[i] and lam[i] > uu[i] + tl)
            else:
                bi = boxed and w[i] > tw
            bad[i] = bi
            if bi:
                ninf += 1
        if ninf == 0:
            if not ok:
                return lam, w, it, _INCONSISTENT
            return lam, w, it, _OK
        if ninf < best_ninf:
            best_ninf = ninf
            p = p_max
            last = -1
        elif p > 0:
            p -= 1
            last = -1
        else:
            last = n - 1
            while not bad[last]:
                last -= 1
        for i in range(n):
            if not bad[i] or (last >= 0 and i != last):
                continue
            lab = labels[i]
            if lab == _L or lab == _U:
                labels[i] = _F
            elif lam[i] < -tl:
                labels[i] = _L
            else:
                labels[i] = _U
    return lam, W @ lam + q, max_iter, _LIMIT


def _lemke(M, q, max_pivots):
    """Lemke's complementary pivoting with a lexicographic ratio test.

    Solves w = M z + q, 0 <= z ⊥ w >= 0. For M copositive-plus (e.g. PSD, and the
    doubled box-LCP matrix [[W, I], [-I, 0]]) it ends either with a solution or on a
    secondary ray, which proves the LCP infeasible (Cottle, Pang & Stone, Thm 4.4.13).
    Returns (z, status) with status "ok", "ray" or "pivot limit".
    """
    n = q.shape[0]
    if float(q.min()) >= 0.0:
        return np.zeros(n), "ok"
    # Tableau rows: I w - M z - 1 z0 = q ; columns [w (n) | z (n) | z0 | rhs].
    T = np.hstack([np.eye(n), -M, -np.ones((n, 1)), q[:, None]]).astype(float)
    basis = np.arange(n)
    z0 = 2 * n
    scale = max(float(np.abs(T).max()), 1.0)
    tol = 1e-13 * scale

    def lex_row(cand, col):
        c = T[cand, col]
        for k in [-1] + list(range(n)):
            v = T[cand, k] / c
            m = v.min()
            cand = cand[v <= m + tol * max(1.0, abs(m))]
            c = T[cand, col]
            if cand.size == 1:
                break
        return int(cand[0])

    # First pivot: z0 enters, the row of the most negative q leaves (lexicographically).
    r = int(np.argmin(T[:, -1]))
    entering = z0
    for _ in range(max_pivots):
        # pivot on (r, entering)
        piv = T[r, entering]
        T[r] /= piv
        col = T[:, entering].copy()
        col[r] = 0.0
        T -= np.outer(col, T[r])
        leaving = int(basis[r])
        basis[r] = entering
        if leaving == z0:
            break
        entering = leaving + n if leaving < n else leaving - n
        c = T[:, entering]
        cand = np.flatnonzero(c > tol)
        if cand.size == 0:
            return None, "ray"
        zrow = np.flatnonzero(basis[cand] == z0)
        ratios = T[cand, -1] / c[cand]
        mr = ratios.min()
        if zrow.size and ratios[zrow[0]] <= mr + tol * max(1.0, abs(mr)):
            r = int(cand[zrow[0]])
        else:
            r = lex_row(cand, entering)
    else:
        return None, "pivot limit"
    x = np.zeros(2 * n + 1)
    x[basis] = T[:, -1]
    return np.maximum(x[n:2 * n], 0.0), "ok"


def _lemke_box(W, q, u, max_pivots):
    """The box-LCP through Lemke on its doubled standard form (finite u_i only)."""
    fin = np.flatnonzero(np.isfinite(u))
    n, k = q.shape[0], fin.size
    if k == 0:
        return _lemke(W, q, max_pivots)
    E = np.zeros((n, k))
    E[fin, np.arange(k)] = 1.0
    M = np.block([[W, E], [-E.T, np.zeros((k, k))]])
    z, st = _lemke(M, np.concatenate([q, u[fin]]), max_pivots)
    return (None if z is None else z[:n]), st


def _labels_from(lam, w, u, s_lam, s_w):
    n = lam.shape[0]
    labels = np.full(n, _F)
    fin = np.isfinite(u)
    tl = 1e-8 * s_lam
    labels[(lam <= tl) & (w >= -1e-8 * s_w)] = _L
    labels[fin & (lam >= np.where(fin, u, 0.0) - tl) & (w <= 1e-8 * s_w)] = _U
    return labels


def _first_stage(W, q, u, upper, lam0, max_iter):
    """Stage 1 of :func:`solve_lcp` on its checked arguments (``u`` the bounds as an (n,)
    array, ``upper`` as given, ``lam0`` None or finite (n,)): block pivoting from the support
    of ``lam0`` (and its components at their bound), or from the signs of q, and the
    residual of its solution when the pivoting ends without error. Returns (lam, w,
    iterations, code, :class:`LcpResidual` or None)."""
    # (_F = 1 where the test holds, else _L = 0: the booleans as integer labels)
    if lam0 is None:
        labels = np.less(q, 0.0).astype(np.int64)
    else:
        labels = np.greater(lam0, 0.0).astype(np.int64)
        if upper is not None:   # (else every u_i is inf: no index starts at its upper bound)
            fin = np.isfinite(u)
            labels[fin & (lam0 >= np.where(fin, u, 0.0))] = _U
    lam, w, its, code = _pivot(W, q, u, labels, max_iter, False, 3)
    if code != _OK:
        return lam, w, its, code, None
    if upper is None:   # (= lcp_residual(W, q, lam, None, w); n > 0)
        return lam, w, its, code, _lcp_residual_free(lam, w, q, W @ lam)
    return lam, w, its, code, lcp_residual(W, q, lam, u, w)


def solve_lcp(W: np.ndarray, q: np.ndarray, upper: np.ndarray | None = None,
              tol: float = TOL, lam0: np.ndarray | None = None,
              max_iter: int | None = None) -> LcpResult:
    """Solve ``0 <= lam (<= upper) ⊥ w = W lam + q`` exactly (see module doc).

    Args:
        W: (n, n) symmetric positive semi-definite (possibly singular).
        q: (n,).
        upper: None (no upper bounds), a scalar or (n,) array of upper bounds >= 0
            (``np.inf`` for none on that component).
        tol: acceptance threshold on the relative residual ``LcpResidual.rel``.
        lam0: optional warm start; its support (and components at their upper bound)
            gives the first free (and upper) sets.
        max_iter: pivoting iteration limit per stage (default 10 n + 20).

    Raises:
        ValueError: on shape mismatches or non-finite W, q, or negative ``upper``.
    """
    t0 = time.perf_counter()
    W, q, u = _check_args(W, q, upper)
    n = q.shape[0]
    if n == 0:
        res = LcpResidual(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # = lcp_residual of n = 0
        return LcpResult(np.zeros(0), np.zeros(0), res, "solved", 0, time.perf_counter() - t0)
    if max_iter is None:
        max_iter = _max_iter(n)
    if lam0 is not None:
        lam0 = np.asarray(lam0, float)
        if lam0.shape != (n,) or not np.isfinite(lam0).all():
            raise ValueError(f"solve_lcp: lam0 must be finite with shape ({n},), got {lam0.shape}")
    return _solve_checked(W, q, u, upper, tol, lam0, max_iter, t0)


def _max_iter(n: int) -> int:
    """solve_lcp's default pivoting iteration limit per stage for n rows."""
    return 10 * n + 20


_INF = np.full(1024, np.inf)   # (no upper bounds: slices of it as the (n,) bounds; never written)


def _no_bounds(n: int) -> np.ndarray:
    """The (n,) bounds array of an LCP without upper bounds (all inf; read only by the solvers)."""
    return _INF[:n] if n <= _INF.shape[0] else np.full(n, np.inf)


def _solve_checked(W, q, u, upper, tol, lam0, max_iter, t0, first=None) -> LcpResult:
    """:func:`solve_lcp` from its stage 1 on arguments it has checked (or that are known
    valid): W (n, n) and q (n,) finite float arrays with n > 0, ``u`` the (n,) bounds
    (:func:`_no_bounds` for none), ``upper`` None exactly when there are none, ``lam0`` None
    or finite (n,), ``max_iter`` an int, ``t0`` the perf_counter start of the solve.
    ``first``: the result of :func:`_first_stage` already run on these arguments (a caller
    that tried stage 1 alone); the solve then continues from stage 2 without repeating it."""
    n = q.shape[0]
    lam, w, its, code, res = _first_stage(W, q, u, upper, lam0, max_iter) if first is None else first
    reason = _REASONS[code]
    if code == _OK:
        if res.rel <= tol:
            return LcpResult(lam, w, res, "solved", its, time.perf_counter() - t0)
        reason = f"pivoting residual {res.rel:.2e} > tol"
    first = (lam, w)
    # Stage 2: Lemke (exact for PSD, certifies infeasibility), then the exact equality
    # solve of the active set it found ("polish", least squares allowed).
    z, lstat = _lemke_box(W, q, u, max_pivots=50 * n + 100)
    if z is None and lstat == "ray":
        res = lcp_residual(W, q, first[0], u, first[1])
        return LcpResult(first[0], first[1], res,
                         "failed: infeasible (Lemke secondary ray: no lam in the bounds with "
                         "the required sign of w)", its, time.perf_counter() - t0)
    cands = []
    if z is not None:
        wz = W @ z + q
        resz = lcp_residual(W, q, z, u, wz)
        cands.append((resz.rel, z, wz, resz))
        s_lam = max(float(np.abs(z).max()), 1e-300)
        s_w = max(float(np.abs(q).max()), float(np.abs(wz).max()), 1e-300)
        labels = _labels_from(z, wz, u, s_lam, s_w)
        lam2, w2, its2, _ = _pivot(W, q, u, labels, max_iter, True, 3)
        its += its2
        res2 = lcp_residual(W, q, lam2, u, w2)
        cands.append((res2.rel, lam2, w2, res2))
        best = min(cands, key=lambda c: c[0])
        if best[0] <= tol:
            return LcpResult(best[1], best[2], best[3], "solved_lemke", its, time.perf_counter() - t0)
    res = lcp_residual(W, q, first[0], u, first[1])
    cands.append((res.rel, first[0], first[1], res))
    best = min(cands, key=lambda c: c[0])
    return LcpResult(best[1], best[2], best[3],
                     f"failed: pivoting: {reason}; Lemke: {lstat}; best rel residual "
                     f"{best[0]:.2e} > tol {tol:.1e} (unverified)", its, time.perf_counter() - t0)
