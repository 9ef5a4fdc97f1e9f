"""Collision detection between the catheter surface and its environment.

The catheter surface is swept by spheres of the element's outer radius centred at
``m`` sample points along every element chord (xi = 0, 1/m, ..., (m-1)/m, plus the tip
node), so contacts are found between nodes, not only at them. Each sample is queried
against the environment (``Environment.query``: tube, spheres, capsules, planes); every
sample within ``margin`` of a part becomes a contact candidate, a constraint row with
gap delta_c (m, positive = separated) and normal n (unit gradient of the gap, the
direction of the contact force on the catheter). Samples are fixed material points, so
the active set changes only as points come into or out of contact: choosing instead the
closest sample per element makes the contact point jump along the chord between
iterations and Newton cycle between two active sets (seen in the S-tube). Its Jacobian row is
H_c = n^T d(point)/dq = n^T [(1 - xi) I at node a, xi I at node b].

A soft environment (finite Winkler modulus k_w, N/m^2) adds the compliance
1 / (k_w * tributary length) to the contact's diagonal of W_cc, the tributary length
being the chord length a sample stands for (L0 / m).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ContactSampler", "Contacts"]


@dataclass
class Contacts:
    """Contact candidates of one configuration (arrays over the n_c candidates)."""

    gap: np.ndarray            # (c,) m
    normal: np.ndarray         # (c, 3) unit, force direction on the catheter
    point: np.ndarray          # (c, 3) sample point on the catheter axis, m
    surface_point: np.ndarray  # (c, 3) m
    element: np.ndarray        # (c,) int
    xi: np.ndarray             # (c,) position along the element chord, 0..1
    compliance: np.ndarray     # (c,) m/N added to W_cc (0 for rigid)
    source: np.ndarray         # (c,) 0 = tube, 1+i = obstacle i
    radius: np.ndarray         # (c,) catheter radius at the point, m
    s: np.ndarray = None       # (c,) tube arc length of tube contacts (nan otherwise)
    sample: np.ndarray = None  # (c,) index of the sample point (fixed material point)

    @property
    def count(self) -> int:
        return len(self.gap)

    def jacobian(self, n_nodes: int) -> np.ndarray:
        """H_c (c, 6N)."""
        H = np.zeros((self.count, 6 * n_nodes))
        self.jacobian_into(H)
        return H

    def jacobian_into(self, H: np.ndarray) -> None:
        """Write H_c into the zero rows ``H`` (c, 6N) (a view: the model's H block)."""
        if not H.flags.c_contiguous:
            raise ValueError("Contacts.jacobian_into: H must be C-contiguous (written through a view)")
        n_nodes = H.shape[1] // 6
        H3 = H.reshape(self.count, n_nodes, 6)
        rows = np.arange(self.count)
        H3[rows, self.element, :3] = (1.0 - self.xi)[:, None] * self.normal
        nb = np.minimum(self.element + 1, n_nodes - 1)
        H3[rows, nb, :3] += self.xi[:, None] * self.normal

    @classmethod
    def empty(cls) -> "Contacts":
        z = np.zeros(0)
        return cls(z, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), z, z,
                   np.zeros(0, int), z, z, np.zeros(0, int))

    def curvature_blocks(self, environment, lam_per_sample: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tangent of the contact forces from the wall's curvature: element indices (k,) and
        their 12x12 blocks (k, 12, 12), one per loaded tube contact (add them up per element).

        A force lambda pressing on the inside of a tube of radial distance rho varies as
        the point slides round the wall; that is -lambda d^2 gap / dx^2 = (lambda / rho)
        (I - n n^T - t t^T), t the centreline tangent. It is stabilising and, like the
        other geometric terms, only improves the Newton rate (lambda is the last solve's).
        Obstacle contacts (convex, destabilising) are left out.
        """
        none = np.zeros(0, int), np.zeros((0, 12, 12))
        if not self.count or environment is None or environment.tube is None:
            return none
        lam = lam_per_sample[self.sample]
        sel = np.flatnonzero((lam > 0) & (self.source == 0) & np.isfinite(self.s))
        if not len(sel):
            return none
        lam = lam[sel]
        tube = environment.tube
        s = self.s[sel]
        rho = tube.radius(s) - self.radius[sel] - self.gap[sel]
        t = tube.centreline.tangent(s)
        n = self.normal[sel]
        P = np.eye(3) - n[:, :, None] * n[:, None, :] - t[:, :, None] * t[:, None, :]
        Kp = (lam / np.maximum(rho, 1e-6))[:, None, None] * P
        xi = self.xi[sel]
        # the point is (1 - xi) p_a + xi p_b: blocks w w^T (x) Kp on the two positions
        wv = np.zeros((len(sel), 4))
        wv[:, 0], wv[:, 2] = 1.0 - xi, xi
        blocks = (wv[:, :, None, None, None] * wv[:, None, None, :, None]  # (k, 4, 1, 4, 1)
                  * Kp[:, None, :, None, :]).reshape(len(sel), 12, 12)
        return self.element[sel], blocks


class ContactSampler:
    """Samples the catheter chord and asks the environment for contact candidates."""

    def __init__(self, n_nodes: int, radius_per_element: np.ndarray, L0: np.ndarray,
                 samples_per_element: int = 3, margin: float = 1e-3):
        self.n_nodes = n_nodes
        m = int(samples_per_element)
        ne = n_nodes - 1
        xi = np.arange(m) / m
        self.element = np.concatenate([np.repeat(np.arange(ne), m), [ne - 1]])
        self.xi = np.concatenate([np.tile(xi, ne), [1.0]])
        self.radius = np.asarray(radius_per_element, float)[self.element]
        # Length of catheter each sample stands for (a soft wall's Winkler modulus times it
        # is the sample's contact stiffness).
        self.tributary = np.asarray(L0, float)[self.element] / m
        self.margin = float(margin)
        self.n_samples = len(self.xi)
        self.m = m

    def points(self, p: np.ndarray) -> np.ndarray:
        a = p[self.element]
        b = p[np.minimum(self.element + 1, self.n_nodes - 1)]
        return a + self.xi[:, None] * (b - a)

    def detect(self, p: np.ndarray, environment) -> Contacts:
        if environment is None:
            return Contacts.empty()
        pts = self.points(p)
        q = environment.query(pts, self.radius, self.margin)
        if len(q.index) == 0:
            return Contacts.empty()
        idx = np.asarray(q.index)
        gap = np.asarray(q.gap)
        stiff = np.asarray(q.stiffness, float)
        trib = self.tributary[idx]
        with np.errstate(divide="ignore"):
            compliance = np.where(np.isfinite(stiff), 1.0 / (stiff * trib), 0.0)
        return Contacts(gap, np.asarray(q.normal), pts[idx], np.asarray(q.surface_point), self.element[idx],
                        self.xi[idx], compliance, np.asarray(q.source), self.radius[idx], np.asarray(q.s, float),
                        idx)
