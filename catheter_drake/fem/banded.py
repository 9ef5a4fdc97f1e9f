"""Banded symmetric assembly and Cholesky factorisation for a chain of beam elements.

Global DOFs are node-major, 6 per node ([p, theta]); an element couples 12 consecutive
DOFs, so the stiffness has half-bandwidth 11. It is stored in LAPACK's lower band form
``ab[i - j, j] = K[i, j]`` (12 x n) and factored with ``dpbtrf``; solves use ``dpbtrs``.
No dense matrix, no inverse is ever formed.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

__all__ = ["BandAssembler", "BandedCholesky", "NotPositiveDefinite"]

BW = 12  # band rows (half-bandwidth 11, plus the diagonal)


class NotPositiveDefinite(np.linalg.LinAlgError):
    """The tangent stiffness is not positive definite (e.g. an unconstrained mode)."""


class BandAssembler:
    """Scatters per-element 12x12 matrices of a chain with ``n_nodes`` nodes into band form."""

    def __init__(self, n_nodes: int):
        self.n_nodes = n_nodes
        self.n = 6 * n_nodes
        r, c = np.tril_indices(12)
        ne = n_nodes - 1
        # Entry (r, c) of element e goes to band slot ab[r - c, 6e + c]; the lower triangle of
        # every element is gathered once and summed into the band by one bincount (shared
        # nodes add up there), column-major so that the band is Fortran-ordered for LAPACK.
        self._src = (np.arange(ne)[:, None] * 144 + (r * 12 + c)[None, :]).ravel()
        self._dst = ((6 * np.arange(ne)[:, None] + c[None, :]) * BW + (r - c)[None, :]).ravel()

    def assemble(self, Ke: np.ndarray) -> np.ndarray:
        """Band (12, 6N) of the sum of element matrices ``Ke`` (ne, 12, 12), Fortran-ordered
        (its column slices stay contiguous)."""
        vals = np.ascontiguousarray(Ke).reshape(-1)[self._src]
        return np.bincount(self._dst, vals, minlength=BW * self.n).reshape(self.n, BW).T

    def assemble_vector(self, ge: np.ndarray) -> np.ndarray:
        """Global vector (6N,) from per-element vectors ``ge`` (ne, 12)."""
        g = np.zeros((self.n_nodes, 6))
        g[:-1] += ge[:, :6]
        g[1:] += ge[:, 6:]
        return g.reshape(-1)


class BandedCholesky:
    """Cholesky factor of a symmetric positive definite band matrix (lower form)."""

    def __init__(self, ab: np.ndarray, overwrite: bool = False):
        """Factor the band ``ab`` (12, n); ``overwrite``: ``ab`` may be destroyed (saves a
        copy when it is Fortran-ordered)."""
        ab = np.asfortranarray(ab)
        c, info = lapack.dpbtrf(ab, lower=1, overwrite_ab=int(overwrite))
        if info != 0:
            raise NotPositiveDefinite(
                f"stiffness matrix is not positive definite (LAPACK dpbtrf info={info}, "
                f"at DOF {info - 1})" if info > 0 else f"dpbtrf argument error {info}")
        self._c = c
        self.n = ab.shape[1]

    def forward(self, b: np.ndarray, first: np.ndarray | None = None, groups: int = 3) -> np.ndarray:
        """L^-1 b (K = L L^T) for b of shape (n, k): half a solve, e.g. for W = Z^T Z.

        ``first[j]`` is the first row where column j of b may be non-zero. Forward
        substitution keeps rows above it at zero, so columns are solved in ``groups``
        batches, each only on the trailing block L[k:, k:] (itself banded: the band
        columns k..n). A tip effector row, whose support is the last node, then costs
        almost nothing; a cable row along the whole catheter costs a full solve.
        """
        b = np.asarray(b, float)
        if b.ndim == 1:
            b = b[:, None]
        if first is None or b.shape[1] <= 1:
            x, info = lapack.dtbtrs(self._c, b, uplo="L")
            if info != 0:  # pragma: no cover - only on argument errors
                raise ValueError(f"dtbtrs argument error {info}")
            return x
        m = b.shape[1]
        groups = 1 if m <= 4 else min(groups, m)
        order = np.argsort(first, kind="stable")
        out = np.zeros(b.shape, order="F")
        for chunk in (np.array_split(order, groups) if groups > 1 else (order,)):
            if not len(chunk):
                continue
            k = int(first[chunk].min())
            x, info = lapack.dtbtrs(self._c[:, k:], np.asfortranarray(b[k:, chunk]), uplo="L")
            if info != 0:  # pragma: no cover
                raise ValueError(f"dtbtrs argument error {info}")
            out[k:, chunk] = x
        return out

    def solve(self, b: np.ndarray) -> np.ndarray:
        """K^-1 b for b of shape (n,) or (n, k)."""
        x, info = lapack.dpbtrs(self._c, b, lower=1)
        if info != 0:  # pragma: no cover - only on argument errors
            raise ValueError(f"dpbtrs argument error {info}")
        return x
