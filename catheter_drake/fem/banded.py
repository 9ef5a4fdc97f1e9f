"""Banded symmetric assembly and Cholesky factorisation for a chain of beam elements.

Global DOFs are node-major, 6 per node ([p, theta]); an element couples 12 consecutive
DOFs, so the stiffness has half-bandwidth 11 and is block tridiagonal in 6 x 6 node
blocks (the factorisation and the substitutions use that: a band always starts at a
node and holds whole nodes). It is stored in LAPACK's lower band form
``ab[i - j, j] = K[i, j]`` (12 x n), Fortran-ordered, i.e. each column's band is
contiguous. The factorisation, the solves and the projected compliance W = H K^-1 H^T
are compiled kernels; no dense matrix, no inverse is ever formed.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit

__all__ = ["BandAssembler", "BandedCholesky", "NotPositiveDefinite"]

BW = 12  # band rows (half-bandwidth 11, plus the diagonal)


class NotPositiveDefinite(np.linalg.LinAlgError):
    """The tangent stiffness is not positive definite (e.g. an unconstrained mode)."""


@njit
def _assemble_band(Ke, out):
    """out[6e + c, r - c] += Ke[e, r, c] for r >= c: the lower band, transposed (n, 12)."""
    for e in range(Ke.shape[0]):
        o = 6 * e
        for c in range(12):
            for r in range(c, 12):
                out[o + c, r - c] += Ke[e, r, c]


@njit
def _assemble_vector(ge, out):
    """out (N, 6): the global vector of per-element vectors ``ge`` (ne, 12)."""
    for e in range(ge.shape[0]):
        for k in range(6):
            out[e, k] += ge[e, k]
            out[e + 1, k] += ge[e, 6 + k]


@njit
def _cholesky(c):
    """In-place lower band Cholesky of ``c`` (n, 12) = ab^T; returns 0, or j + 1 at the
    first non-positive pivot j.

    The band is that of a chain of 6-DOF nodes starting at a node (n a multiple of 6, DOF
    j in node j // 6): K is block tridiagonal in 6 x 6 node blocks, and so is its factor
    (no fill), so column j has entries only down to the end of the next node, 11 - j % 6
    below the diagonal; the band entries beyond are ignored (they are zero in K). Per
    node, on a local 12 x 6 panel P = [D; A21] (its diagonal block, already reduced by the
    previous node, over the block below it): the panel is factored right-looking, column
    by column (pivot, scale, rank-1 update of the columns to its right), which gives L11
    and L21 = A21 L11^-T together; the next node's diagonal block is then loaded and
    reduced by L21 L21^T into the panel's top."""
    n = c.shape[0]
    nb = n // 6
    P = np.empty((12, 6))
    for s in range(6):
        for r in range(s, 6):
            P[r, s] = c[s, r - s]
    for I in range(nb):
        o = 6 * I
        last = I == nb - 1
        rows = 6 if last else 12
        if not last:                        # A21[r, s] = K[o + 6 + r, o + s] = c[o + s, 6 + r - s]
            for s in range(6):
                for r in range(6):
                    P[6 + r, s] = c[o + s, 6 + r - s]
        for s in range(6):
            acc = P[s, s]
            if not acc > 0.0:
                return o + s + 1
            d = np.sqrt(acc)
            iv = 1.0 / d
            P[s, s] = d
            for r in range(s + 1, rows):
                P[r, s] *= iv
            for t in range(s + 1, 6):
                lts = P[t, s]
                for r in range(t, rows):
                    P[r, t] -= P[r, s] * lts
        for s in range(6):
            for r in range(s, rows):
                c[o + s, r - s] = P[r, s]
        if last:
            break
        for s in range(6):                  # the next diagonal block: A22 - L21 L21^T (lower part)
            for r in range(s, 6):
                acc = c[o + 6 + s, r - s]
                for k in range(6):
                    acc -= P[6 + r, k] * P[6 + s, k]
                P[r, s] = acc
    return 0


@njit
def _forward_rows(c, Z, j0, j1, k):
    """Rows j0 .. j1 - 1 of forward substitution L Z = B for the first k columns of Z (n, m),
    in place (column j of L has 11 - j % 6 entries below the diagonal, see :func:`_cholesky`)."""
    n = c.shape[0]
    for j in range(j0, j1):
        inv = 1.0 / c[j, 0]
        ni = min(BW - j % 6, n - j)
        if k == 1:
            z = Z[j, 0] * inv
            Z[j, 0] = z
            for i in range(1, ni):
                Z[j + i, 0] -= c[j, i] * z
            continue
        for a in range(k):
            Z[j, a] *= inv
        for i in range(1, ni):
            l = c[j, i]
            for a in range(k):
                Z[j + i, a] -= l * Z[j, a]


@njit
def _backward(c, b):
    """x = L^-T y for the factor ``c`` (n, 12) and y = b (n, k), in place."""
    n = c.shape[0]
    k = b.shape[1]
    for j in range(n - 1, -1, -1):
        inv = 1.0 / c[j, 0]
        ni = min(BW - j % 6, n - j)
        if k == 1:                 # two partial sums: half the dependent chain
            a0 = b[j, 0]
            a1 = 0.0
            i = 1
            while i + 1 < ni:
                a0 -= c[j, i] * b[j + i, 0]
                a1 -= c[j, i + 1] * b[j + i + 1, 0]
                i += 2
            if i < ni:
                a0 -= c[j, i] * b[j + i, 0]
            b[j, 0] = (a0 + a1) * inv
            continue
        for i in range(1, ni):
            l = c[j, i]
            for a in range(k):
                b[j, a] -= l * b[j + i, a]
        for a in range(k):
            b[j, a] *= inv


@njit
def _solve(c, b):
    """x = K^-1 b for the factor ``c`` (n, 12), b (n,) or (n, k) as (n, k) C-ordered, in place."""
    _forward_rows(c, b, np.int64(0), c.shape[0], b.shape[1])   # L y = b (not literals: one specialisation)
    _backward(c, b)                                  # L^T x = y


@njit
def _projected_compliance(c, H, first, W, Z, order, hb):
    """W = H K^-1 H^T = Z_H^T Z_H with Z_H = L^-1 H^T, and hb = H K^-1 b = Z_H^T L^-1 b, for
    rows H (m, n) whose entries before ``first[i]`` are zero and b = Z[:, 0] on entry.

    Columns of Z_H are kept in ``order`` (written: the rows sorted by ``first``): forward
    substitution leaves a column zero above its first non-zero, so at band row j only the
    columns already started take part, a prefix of that order (a tip effector row costs
    almost nothing, a cable row along the whole catheter a full solve), and the products
    are accumulated row by row. On return Z (n, m + 1) holds [L^-1 b | Z_H], what the
    update needs: K^-1 (b + H^T lam) = L^-T (Z[:, 0] + Z_H lam[order])."""
    n = c.shape[0]
    m = H.shape[0]
    for a in range(m):       # stable insertion sort by first (numba's argsort costs seconds to compile)
        v = first[a]
        b = a
        while b > 0 and first[order[b - 1]] > v:
            order[b] = order[b - 1]
            b -= 1
        order[b] = a
    for a in range(m):
        row = order[a]
        f = max(first[row], 0)
        for j in range(f):
            Z[j, 1 + a] = 0.0
        for j in range(f, n):
            Z[j, 1 + a] = H[row, j]
    Ws = np.zeros((m + 1, m + 1))
    k = np.int64(1)   # (not literals: typing would compile _forward_rows for them too)
    j = np.int64(0)
    while j < n:
        while k < m + 1 and first[order[k - 1]] <= j:
            k += 1
        # rows j .. j1 - 1 have the same k columns started (j1: the next column's first row);
        # each is final once substituted, so W's products follow the segment's substitution
        j1 = n if k == m + 1 else min(n, max(first[order[k - 1]], j + 1))
        _forward_rows(c, Z, j, j1, k)
        for r in range(j, j1):
            for a in range(1, k):      # (Ws[0, 0], |L^-1 b|^2, is not needed)
                za = Z[r, a]
                for b in range(a + 1):
                    Ws[a, b] += za * Z[r, b]
        j = j1
    for a in range(m):
        hb[order[a]] = Ws[1 + a, 0]
        for b in range(a + 1):
            W[order[a], order[b]] = Ws[1 + a, 1 + b]
            W[order[b], order[a]] = Ws[1 + a, 1 + b]


class BandAssembler:
    """Scatters per-element 12x12 matrices of a chain with ``n_nodes`` nodes into band form."""

    def __init__(self, n_nodes: int):
        self.n_nodes = n_nodes
        self.n = 6 * n_nodes

    def assemble(self, Ke: np.ndarray) -> np.ndarray:
        """Band (12, 6N) of the sum of element matrices ``Ke`` (ne, 12, 12), Fortran-ordered
        (its column slices stay contiguous)."""
        out = np.zeros((self.n, BW))
        _assemble_band(np.ascontiguousarray(Ke, dtype=float), out)
        return out.T

    def assemble_vector(self, ge: np.ndarray) -> np.ndarray:
        """Global vector (6N,) from per-element vectors ``ge`` (ne, 12)."""
        g = np.zeros((self.n_nodes, 6))
        _assemble_vector(np.ascontiguousarray(ge, dtype=float), g)
        return g.reshape(-1)


class BandedCholesky:
    """Cholesky factor of a symmetric positive definite band matrix (lower form)."""

    def __init__(self, ab: np.ndarray, overwrite: bool = False):
        """Factor the band ``ab`` (12, n); ``overwrite``: ``ab`` may be destroyed (saves a
        copy when it is Fortran-ordered)."""
        if ab.shape[0] != BW or ab.shape[1] % 6:
            raise ValueError(f"BandedCholesky: band of shape {ab.shape}, expected ({BW}, 6k): the DOFs of whole "
                             f"6-DOF nodes of a chain")
        c = ab.T
        if not (overwrite and c.flags.c_contiguous and c.dtype == np.float64):
            c = np.array(c, dtype=float, order="C")
        info = _cholesky(c)
        if info != 0:
            raise NotPositiveDefinite(f"stiffness matrix is not positive definite (pivot at DOF {info - 1})")
        self._c = c
        self.n = c.shape[0]

    @classmethod
    def from_factor(cls, c: np.ndarray) -> "BandedCholesky":
        """The factor ``c`` (n, 12) computed elsewhere (by :func:`_cholesky`), not copied."""
        self = cls.__new__(cls)
        self._c = c
        self.n = c.shape[0]
        return self

    def solve(self, b: np.ndarray) -> np.ndarray:
        """K^-1 b for b of shape (n,) or (n, k)."""
        b = np.asarray(b, dtype=float)
        x = np.array(b.reshape(self.n, -1), order="C")
        _solve(self._c, x)
        return x.reshape(b.shape)

    def projected(self, H: np.ndarray, first: np.ndarray) -> np.ndarray:
        """H K^-1 H^T (m, m) for rows ``H`` (m, n); ``first[i]``: the first column where row i
        may be non-zero (entries before it are ignored)."""
        H = np.ascontiguousarray(H, dtype=float)
        m = H.shape[0]
        W = np.empty((m, m))
        _projected_compliance(self._c, H, np.ascontiguousarray(first, dtype=np.int64), W, np.zeros((self.n, m + 1)),
                              np.empty(m, np.int64), np.empty(m))
        return W
