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
from scipy import sparse

from .catheter import CatheterSpec
from .so3 import cross, hat

__all__ = ["Cables"]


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
        """Concatenated routing of all cables, so every cable is evaluated at once."""
        self._idx = np.concatenate(self.routes)
        self._off = np.concatenate([np.tile(self.offsets[k], (len(r), 1)) for k, r in enumerate(self.routes)])
        ends = np.cumsum([len(r) for r in self.routes])
        # Span j joins guides j and j+1; spans across two cables are masked out.
        valid = np.ones(len(self._idx) - 1, bool) if len(self._idx) else np.zeros(0, bool)
        valid[ends[:-1] - 1] = False
        self._span = np.nonzero(valid)[0]
        self._cable_of_span = np.searchsorted(ends, self._span, side="right")
        self._cable_of_guide = np.repeat(np.arange(self.count), [len(r) for r in self.routes])
        ne = self.n_nodes - 1

        def summing(keys):
            """Sparse 0/1 matrix adding the rows with equal keys, and the distinct keys."""
            uniq, inv = np.unique(keys, return_inverse=True)
            S = sparse.csr_matrix((np.ones(len(keys)), (inv, np.arange(len(keys)))), shape=(len(uniq), len(keys)))
            return S, uniq

        a_node = self._idx[self._span]  # span j lies on element a_node[j]
        self._span_sum, self._span_el = summing(a_node)
        # A guide's rotation term sits on node i: element i (block 1) or, for the tip node,
        # element ne-1 (block 3).
        key = np.where(self._idx < ne, 2 * self._idx, 2 * (ne - 1) + 1)
        self._guide_sum, gk = summing(key)
        self._guide_el, self._guide_blk = gk // 2, np.where(gk % 2 == 0, 1, 3)

    def _spans(self, p, R):
        if not hasattr(self, "_idx"):
            self._prepare()
        w = (R[self._idx] @ self._off[:, :, None])[:, :, 0]
        g = p[self._idx] + w
        s = g[self._span + 1] - g[self._span]
        ln = np.sqrt(np.einsum("ij,ij->i", s, s))
        return w, g, s, ln

    def lengths(self, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Path lengths L(x) (a,), m."""
        if not self.count:
            return np.zeros(0)
        ln = self._spans(p, R)[3]
        return np.bincount(self._cable_of_span, ln, minlength=self.count)

    def guide_points(self, p: np.ndarray, R: np.ndarray) -> list[np.ndarray]:
        """World positions of every cable's guides, one (k_i, 3) array per cable."""
        g = self._spans(p, R)[1]
        return [g[self._cable_of_guide == k] for k in range(self.count)]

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
        H = np.zeros((a, self.n_nodes, 6))
        if not a:
            return np.zeros(0), H.reshape(0, -1), None
        w, g, s, ln = self._spans(p, R)
        if np.any(ln <= 0):
            k = self._cable_of_span[np.argmax(ln <= 0)]
            raise FloatingPointError(f"cable {self.names[k]}: two guides coincide (zero-length span)")
        t = s / ln[:, None]
        f = np.zeros((len(self._idx), 3))  # dL/dg_i = t_{i-1} - t_i
        f[self._span + 1] += t
        f[self._span] -= t
        H[self._cable_of_guide, self._idx, :3] = -f
        H[self._cable_of_guide, self._idx, 3:] = -cross(w, f)
        delta = self.L0 - np.bincount(self._cable_of_span, ln, minlength=a)
        K = None
        T = None if tensions is None else np.asarray(tensions, float)
        if T is not None and np.any(T):
            # Span block E^T P E with E = [I, -Wa, -I, Wb] = [Ga, -Gb], G = [I, -W] (W = [w]x):
            # [[Ga^T P Ga, -Ga^T P Gb], [-Gb^T P Ga, Gb^T P Gb]]. The three 6x6 products are
            # summed over the spans of each element, then laid out once per element.
            Ts = T[self._cable_of_span]
            P = (Ts / ln)[:, None, None] * (np.eye(3) - t[:, :, None] * t[:, None, :])
            ns = len(P)
            G = np.empty((2, ns, 3, 6))
            G[:, :, :, :3] = np.eye(3)
            G[0, :, :, 3:] = -hat(w[self._span])
            G[1, :, :, 3:] = -hat(w[self._span + 1])
            Q = P[None] @ G                                      # P Ga, P Gb
            GT = np.swapaxes(G, 2, 3)
            parts = np.empty((ns, 3, 6, 6))
            np.matmul(GT[0], Q[0], out=parts[:, 0])
            np.matmul(GT[0], Q[1], out=parts[:, 1])
            np.matmul(GT[1], Q[1], out=parts[:, 2])
            S = (self._span_sum @ parts.reshape(ns, -1)).reshape(-1, 3, 6, 6)
            Ke = np.empty((len(S), 12, 12))
            Ke[:, :6, :6] = S[:, 0]
            Ke[:, :6, 6:] = -S[:, 1]
            Ke[:, 6:, :6] = -np.swapaxes(S[:, 1], 1, 2)
            Ke[:, 6:, 6:] = S[:, 2]
            K = np.zeros((self.n_nodes - 1, 12, 12))
            K[self._span_el] = Ke
            fw = 0.5 * (f[:, :, None] * w[:, None, :] + w[:, :, None] * f[:, None, :])
            fw -= np.einsum("ij,ij->i", f, w)[:, None, None] * np.eye(3)
            fw *= T[self._cable_of_guide][:, None, None]
            sums = (self._guide_sum @ fw.reshape(len(fw), -1)).reshape(-1, 3, 3)
            K4 = K.reshape(-1, 4, 3, 4, 3)
            K4[self._guide_el, self._guide_blk, :, self._guide_blk, :] += sums
        return delta, H.reshape(a, -1), K
