"""Cable actuators routed through the catheter wall.

Cable k passes through a guide at every node i of its routing (first..last), at the
offset r_k = r (0, cos a, sin a) in the node's cross-section frame, and is anchored at the
last one. Its path length is L(x) = sum |g_{i+1} - g_i| with g_i = p_i + R_i r_k, and its
actuator displacement is delta_a = L0 - L(x) (pulling is positive), L0 being the length in
the straight reference configuration.

The row H_a = d delta_a / dx has translational and rotational parts at every guide, so a
tension lambda_a gives, through H_a^T lambda_a, the correct force at every guide (pointing
along the bisector of the cable's turn) and the anchoring force at the termination - not a
tip wrench. For a straight tip-terminated cable this gives a constant moment T r, i.e. a
circular arc of curvature T r / EI.
"""
from __future__ import annotations

import numpy as np
from .catheter import CatheterSpec
from .so3 import cross, hat

__all__ = ["Cables"]

_D3 = np.arange(3)


class Cables:
    """All cables of one catheter: routing data and the vectorised length/Jacobian."""

    def __init__(self, n_nodes: int, routes: list[tuple[int, int]], offsets: np.ndarray,
                 names: list[str] | None = None, max_tension=None, displacement_limits=None):
        self.n_nodes = n_nodes
        self.routes = [np.arange(a, b + 1) for a, b in routes]
        self.offsets = np.asarray(offsets, float).reshape(-1, 3)  # local frame, m
        self.names = names or [f"cable_{k + 1}" for k in range(len(routes))]
        self.max_tension = (np.full(len(routes), np.inf) if max_tension is None
                            else np.asarray(max_tension, float))
        self.displacement_limits = (np.tile([-np.inf, np.inf], (len(routes), 1)) if displacement_limits is None
                                    else np.asarray(displacement_limits, float))
        self.L0 = np.zeros(len(routes))

    @classmethod
    def from_spec(cls, spec: CatheterSpec) -> "Cables":
        routes = [spec.cable_nodes(c) for c in spec.cables]
        offsets = [[0.0, c.offset_radius * np.cos(c.angle), c.offset_radius * np.sin(c.angle)]
                   for c in spec.cables]
        return cls(spec.nodes, routes, np.array(offsets).reshape(-1, 3), [c.name for c in spec.cables],
                   [c.max_tension for c in spec.cables],
                   [[c.min_displacement, c.max_displacement] for c in spec.cables])

    @property
    def count(self) -> int:
        return len(self.routes)

    def set_reference(self, p: np.ndarray, R: np.ndarray) -> None:
        """Take the current path lengths as L0 (call with the straight rest configuration)."""
        self.L0 = self.lengths(p, R)

    def _prepare(self):
        """Guides on a (node, cable) grid, so every cable is evaluated at once: guide (i, k)
        exists where node i is on cable k's routing, span (i, k) joins guides (i, k) and
        (i + 1, k)."""
        N, a = self.n_nodes, self.count
        on = np.zeros((N, a), bool)
        for k, r in enumerate(self.routes):
            on[r, k] = True
        self._on = on
        self._span_on = on[:-1] & on[1:]
        self._full = bool(on.all())
        self._offT = np.ascontiguousarray(self.offsets.T)   # (3, a)

    def _spans(self, p, R):
        """Guide offsets w and points g (N, a, 3), spans s (ne, a, 3) and their lengths (ne, a)
        (spans off a routing: length 1, direction masked by the caller)."""
        if not hasattr(self, "_on"):
            self._prepare()
        w = np.swapaxes(R @ self._offT, 1, 2)               # w_ik = R_i r_k
        g = p[:, None, :] + w
        s = g[1:] - g[:-1]
        ln = np.sqrt(np.einsum("eki,eki->ek", s, s))
        if not self._full:
            ln = np.where(self._span_on, ln, 1.0)
        return w, g, s, ln

    def _total(self, ln: np.ndarray) -> np.ndarray:
        """Path length of every cable (a,) from the span lengths (ne, a) of :meth:`_spans`."""
        return ln.sum(axis=0) if self._full else np.where(self._span_on, ln, 0.0).sum(axis=0)

    def lengths(self, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Path lengths L(x) (a,), m."""
        if not self.count:
            return np.zeros(0)
        return self._total(self._spans(p, R)[3])

    def guide_points(self, p: np.ndarray, R: np.ndarray) -> list[np.ndarray]:
        """World positions of every cable's guides, one (k_i, 3) array per cable."""
        g = self._spans(p, R)[1]
        return [g[r, k] for k, r in enumerate(self.routes)]

    def displacement_and_jacobian(self, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """delta_a = L0 - L(x) (a,) and H_a = d delta_a / dq (a, 6N), q node-major [p, theta]."""
        delta, H, _ = self.evaluate(p, R)
        return delta, H

    def geometric_stiffness(self, p: np.ndarray, R: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """Tangent of the cable loads T d^2 L / dq^2 as per-element blocks (ne, 12, 12)."""
        return self.evaluate(p, R, tensions)[2]

    def evaluate(self, p: np.ndarray, R: np.ndarray, tensions: np.ndarray | None = None):
        """delta_a (a,), H_a (a, 6N) and, with ``tensions`` (N), the tangent of the cable
        loads T d^2 L / dq^2 as per-element blocks (ne, 12, 12) (else None).

        A tensioned cable resists being pulled off its straight spans: each span (guides
        at nodes i, i+1) adds E^T (T / l)(I - t t^T) E with E = [I, -[w_a]x, -I, [w_b]x],
        and each guide adds T (sym(f w^T) - (f . w) I) on its rotation (the second-order
        rotation of its offset w). This term balances the compressive geometric stiffness
        a tendon puts into the beam; without it Newton steps drift out of the bending
        plane under large tensions.
        """
        a = self.count
        N = self.n_nodes
        if not a:
            return np.zeros(0), np.zeros((0, 6 * N)), None
        w, g, s, ln = self._spans(p, R)
        if np.any(ln <= 0):
            e, k = np.argwhere(ln <= 0)[0]
            raise FloatingPointError(f"cable {self.names[k]}: two guides coincide (zero-length span at "
                                     f"nodes {e}-{e + 1})")
        t = s / ln[:, :, None]
        if not self._full:
            t *= self._span_on[:, :, None]
        f = np.zeros((N, a, 3))  # dL/dg_i = t_{i-1} - t_i
        f[1:] = t
        f[:-1] -= t
        H = np.empty((a, N, 6))
        H[:, :, :3] = -np.swapaxes(f, 0, 1)
        H[:, :, 3:] = np.swapaxes(cross(f.reshape(-1, 3), w.reshape(-1, 3)).reshape(N, a, 3), 0, 1)
        delta = self.L0 - self._total(ln)
        K = None
        T = None if tensions is None else np.asarray(tensions, float)
        sel = None if T is None else np.flatnonzero(T > 0)   # slack cables add nothing
        if sel is not None and len(sel):
            # Span block E^T P E, P = (T / l)(I - t t^T), E = [I, -Wa, -I, Wb] (W = [w]x):
            # with the projector Q = sqrt(T / l)(I - t t^T) (Q^T Q = P) it is A^T A for
            # A = Q E = [Q, -Q Wa, -Q, Q Wb]; the spans of one element (one per cable) are
            # stacked so that a single product per element sums them.
            ne, na = N - 1, len(sel)
            ts = t[:, sel]
            sq = np.sqrt(T[sel] / ln[:, sel])                   # (ne, na)
            Q = -ts[:, :, :, None] * ts[:, :, None, :]
            Q[:, :, _D3, _D3] += 1.0
            Q *= sq[:, :, None, None]
            if not self._full:
                Q *= self._span_on[:, sel, None, None]
            A = np.empty((ne, na, 3, 12))
            A[..., 0:3] = Q
            A[..., 6:9] = -Q
            A[..., 3:6] = -(Q @ hat(w[:-1, sel]))
            A[..., 9:12] = Q @ hat(w[1:, sel])
            A = A.reshape(ne, 3 * na, 12)
            K = np.swapaxes(A, 1, 2) @ A
            # Each guide adds T (sym(f w^T) - (f . w) I) on its node's rotation.
            X = np.swapaxes(f[:, sel] * T[sel][None, :, None], 1, 2) @ w[:, sel]   # (N, 3, 3)
            Mg = 0.5 * (X + np.swapaxes(X, 1, 2))
            Mg[:, _D3, _D3] -= np.trace(X, axis1=1, axis2=2)[:, None]
            K4 = K.reshape(ne, 4, 3, 4, 3)
            K4[:, 1, :, 1, :] += Mg[:ne]
            K4[ne - 1, 3, :, 3, :] += Mg[ne]
        return delta, H.reshape(a, -1), K
