"""Collision detection between the catheter surface and its environment.

The catheter surface is swept by spheres of the element's outer radius centred on its
axis. Every candidate within ``margin`` of a part of the environment becomes a constraint
row with gap delta_c (m, positive = separated) and normal n (unit gradient of the gap, the
direction of the contact force on the catheter), acting at a point xi along an element.

* The tube and planes are queried at ``m`` sample points along every chord (xi = 0, 1/m,
  ..., (m-1)/m, plus the tip node), so contacts are found between nodes, not only at
  them. Samples are fixed material points, so the active set changes only as points come
  into or out of contact: choosing instead the closest sample per element makes the
  contact point jump along the chord between iterations and Newton cycle between two
  active sets (seen in the S-tube).
  Their Jacobian row is H_c = n^T d(point)/dq = n^T [(1 - xi) I at node a, xi I at b].
* Point obstacles (spheres, capsules) are queried against each element's centreline
  (``Environment.query_segments``): the cubic Hermite curve x(xi) through its nodes with
  the node axes as end tangents (times L0), so the contact point is the centreline's
  closest point to the obstacle, continuous along the element, and the force acts along
  the common normal (normal to the centreline). A fixed sample would put the force on the
  line from the obstacle to the sample, tilted off the rod's normal when the true contact
  point lies elsewhere (up to ~17 deg at large deflection: a friction-like tangential
  force on a frictionless support); the chord's closest point would still tilt it by up
  to half the element's bend angle. One row per closest point: a closest point at the
  far end of an element (xi = 1) is the next element's xi = 0 and is kept there (the tip:
  on the last element), and an element's start (xi = 0) only when the previous element's
  closest point is its end (two rows at one point would make W_cc singular).
  The row is the gap's derivative with xi held (envelope theorem): with x = h00 p_a +
  h10 L0 t_a + h01 p_b + h11 L0 t_b and dt = dtheta x t, H_c = [h00 n, h10 L0 (t_a x n)]
  at node a and [h01 n, h11 L0 (t_b x n)] at node b. Each such contact is attributed,
  for the warm-start and tangent hints, to the sample nearest its xi.

A soft environment (finite Winkler modulus k_w, N/m^2) adds the compliance
1 / (k_w * tributary length) to the contact's diagonal of W_cc, the tributary length
being the chord length a sample stands for (L0 / m; a point obstacle's contact on an
element counts as one sample).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from . import so3
from ..geometry.environment import hermite_weights

__all__ = ["ContactSampler", "Contacts"]


@dataclass
class Contacts:
    """Contact candidates of one configuration (arrays over the n_c candidates)."""

    gap: np.ndarray            # (c,) m
    normal: np.ndarray         # (c, 3) unit, force direction on the catheter
    point: np.ndarray          # (c, 3) contact point on the catheter axis, m
    surface_point: np.ndarray  # (c, 3) m
    element: np.ndarray        # (c,) int
    xi: np.ndarray             # (c,) position along the element (chord or centreline curve), 0..1
    compliance: np.ndarray     # (c,) m/N added to W_cc (0 for rigid)
    source: np.ndarray         # (c,) 0 = tube, 1+i = obstacle i
    radius: np.ndarray         # (c,) catheter radius at the point, m
    s: np.ndarray = None       # (c,) tube arc length of tube contacts (nan otherwise)
    sample: np.ndarray = None  # (c,) index of the sample point (fixed material point; for a
    #                            point obstacle's contact the sample nearest its xi)
    weight: np.ndarray = None  # (c,) d(point)/d(p_b), the weight of node b (1 - it: node a); None = xi
    rot: np.ndarray = None     # (c, 2, 3) gap gradient w.r.t. the rotations of nodes a, b; None = 0
    curve: np.ndarray = None   # (c,) bool: the point is on the element's Hermite curve (else its chord)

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
        wb = self.xi if self.weight is None else self.weight
        H3[rows, self.element, :3] = (1.0 - wb)[:, None] * self.normal
        nb = np.minimum(self.element + 1, n_nodes - 1)
        H3[rows, nb, :3] += wb[:, None] * self.normal
        if self.rot is not None:
            H3[rows, self.element, 3:] = self.rot[:, 0]
            H3[rows, nb, 3:] += self.rot[:, 1]

    @classmethod
    def empty(cls) -> "Contacts":
        z = np.zeros(0)
        return cls(z, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, int), z, z,
                   np.zeros(0, int), z, z, np.zeros(0, int), z, np.zeros((0, 2, 3)), np.zeros(0, bool))

    def tangent_basis(self, p: np.ndarray) -> np.ndarray:
        """(c, 2, 3) orthonormal tangents (t1, t2) of each contact, t2 = n x t1: t1 is the
        element's chord direction made orthogonal to the normal (a perpendicular of n when
        the chord is along it)."""
        n_nodes = len(p)
        d = p[np.minimum(self.element + 1, n_nodes - 1)] - p[self.element]
        t1 = d - np.einsum("ij,ij->i", d, self.normal)[:, None] * self.normal
        norm = np.linalg.norm(t1, axis=1)
        weak = norm <= 1e-3 * np.linalg.norm(d, axis=1)
        if np.any(weak):
            n = self.normal[weak]
            ref = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
            t1[weak] = ref - np.einsum("ij,ij->i", ref, n)[:, None] * n
            norm = np.linalg.norm(t1, axis=1)
        t1 /= norm[:, None]
        return np.stack([t1, so3.cross(self.normal, t1)], axis=1)

    def tangential_rows_into(self, H: np.ndarray, sel: np.ndarray, T: np.ndarray, p: np.ndarray,
                             R: np.ndarray, anchor_p: np.ndarray, anchor_R: np.ndarray,
                             L0: np.ndarray, surface: bool = False) -> np.ndarray:
        """Tangential rows of the contacts ``sel`` (k,) with bases ``T`` (k, 2, 3): write their
        Jacobian into the zero rows ``H`` (2k, 6N) (rows 2j, 2j+1: tangents t1, t2 of contact
        sel[j]) and return their values (2k,) m, the tangential displacement of the catheter's
        material point since the anchor configuration (``anchor_p``, ``anchor_R``, the step's
        start).

        The material point is the axis point X of the normal row (chord, or Hermite curve
        whose node-axis terms give the rows their rotation part): t . (X(x) - X(anchor)), the
        friction force then acting on the axis like the normal force. With ``surface`` it is
        the point on the catheter's surface, X - r n: the displacement gains - r psi . (n x t),
        psi = (1 - w) psi_a + w psi_b the nodes' rotation vectors since the anchor (R =
        exp([psi]) R_anchor), and the row -r (n x t) at each node with its weight (the
        friction's moment r x f about the axis). That couples friction with the section
        rotations, which a very flexible rod hardly constrains (its discrete rotations are
        held by a residual shear stiffness ~12 EI / L0^2), so it is an option.
        """
        if not H.flags.c_contiguous:
            raise ValueError("Contacts.tangential_rows_into: H must be C-contiguous (written through a view)")
        k = len(sel)
        n_nodes = H.shape[1] // 6
        H3 = H.reshape(k, 2, n_nodes, 6)
        el = self.element[sel]
        nb = np.minimum(el + 1, n_nodes - 1)
        xi = self.xi[sel]
        wb = xi if self.weight is None else self.weight[sel]
        curve = np.zeros(k, bool) if self.curve is None else self.curve[sel]
        n = self.normal[sel]
        r = self.radius[sel] if surface else np.zeros(k)
        # the anchor material point, on the same interpolation as the current one
        X0 = (1.0 - wb)[:, None] * anchor_p[el] + wb[:, None] * anchor_p[nb]
        rot_a = np.zeros((k, 2, 3))
        rot_b = np.zeros((k, 2, 3))
        if np.any(curve):
            h00, h10, h01, h11 = hermite_weights(xi[curve])
            ell = L0[el[curve]]
            ta0, tb0 = anchor_R[el[curve], :, 0], anchor_R[nb[curve], :, 0]
            X0[curve] = (h00[:, None] * anchor_p[el[curve]] + (h10 * ell)[:, None] * ta0
                         + h01[:, None] * anchor_p[nb[curve]] + (h11 * ell)[:, None] * tb0)
            ta, tb = R[el[curve], :, 0], R[nb[curve], :, 0]
            for j in range(2):
                rot_a[curve, j] = (h10 * ell)[:, None] * so3.cross(ta, T[curve, j])
                rot_b[curve, j] = (h11 * ell)[:, None] * so3.cross(tb, T[curve, j])
        psi = so3.log(np.einsum("kij,klj->kil", R, anchor_R))  # R R_anchor^T per node
        psi_c = (1.0 - wb)[:, None] * psi[el] + wb[:, None] * psi[nb]
        dX = self.point[sel] - X0
        delta = np.empty((k, 2))
        rows = np.arange(k)
        for j in range(2):
            t = T[:, j]
            nxt = so3.cross(n, t)
            delta[:, j] = np.einsum("ij,ij->i", t, dX) - r * np.einsum("ij,ij->i", psi_c, nxt)
            H3[rows, j, el, :3] = (1.0 - wb)[:, None] * t
            H3[rows, j, nb, :3] += wb[:, None] * t
            H3[rows, j, el, 3:] = rot_a[:, j] - (r * (1.0 - wb))[:, None] * nxt
            H3[rows, j, nb, 3:] += rot_b[:, j] - (r * wb)[:, None] * nxt
        return delta.reshape(-1)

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
        self.radius_element = np.asarray(radius_per_element, float)
        self.L0 = np.asarray(L0, float)
        self.radius = self.radius_element[self.element]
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

    def detect(self, p: np.ndarray, environment, R: np.ndarray | None = None) -> Contacts:
        """Contact candidates at node positions ``p`` (N, 3) m; ``R`` (N, 3, 3) node frames
        (axis first): point obstacles are then met on the centreline curve through the
        nodes and their axes (else on the element chords)."""
        if environment is None:
            return Contacts.empty()
        pts = self.points(p)
        by_element = environment.has_point_obstacles
        q = environment.query(pts, self.radius, self.margin, point_obstacles=not by_element)
        idx = np.asarray(q.index)
        c = Contacts(np.asarray(q.gap), np.asarray(q.normal), pts[idx], np.asarray(q.surface_point),
                     self.element[idx], self.xi[idx], self._compliance(q.stiffness, self.tributary[idx]),
                     np.asarray(q.source), self.radius[idx], np.asarray(q.s, float), idx)
        if by_element:
            c = _concatenate(c, self._detect_elements(p, R, environment))
        return c if c.count else Contacts.empty()

    def _detect_elements(self, p: np.ndarray, R: np.ndarray | None, environment) -> Contacts:
        """Candidates of the point obstacles: the closest point of each element's centreline,
        the cubic Hermite curve through its nodes with the node axes as tangents (scaled by
        L0), or its chord without frames."""
        ne = self.n_nodes - 1
        if R is None:
            q = environment.query_segments(p[:-1], p[1:], self.radius_element, self.margin)
        else:
            t = R[:, :, 0]
            q = environment.query_segments(p[:-1], p[1:], self.radius_element, self.margin,
                                           (t[:-1], t[1:]), self.L0)
        # One row per closest point: an element's closest point clamped at its end (xi = 1)
        # is the next one's start and counted there (the tip: on the last element); one
        # clamped at its start (xi = 0) is the centreline's closest point only when the
        # previous element's is clamped at its end too (else that one is closer).
        keep = (q.xi < 1.0) | (q.index == ne - 1)
        start = np.flatnonzero((q.xi <= 0.0) & (q.index > 0))
        if len(start):
            open_end = np.zeros((ne, 1 + int(q.source.max())), bool)  # (element, source): xi < 1
            open_end[q.index[q.xi < 1.0], q.source[q.xi < 1.0]] = True
            keep[start[open_end[q.index[start] - 1, q.source[start]]]] = False
        el = q.index[keep]
        xi = q.xi[keep]
        n = q.normal[keep]
        sample = np.minimum(el * self.m + np.rint(xi * self.m).astype(int), self.n_samples - 1)
        rot = np.zeros((len(el), 2, 3))
        if R is None:
            wb = xi
        else:  # d gap = n . d x(xi), xi held; d(ell t) = ell dtheta x t: n . (dtheta x t) = dtheta . (t x n)
            _, h10, wb, h11 = hermite_weights(xi)
            ell = self.L0[el]
            rot[:, 0] = (h10 * ell)[:, None] * so3.cross(t[el], n)
            rot[:, 1] = (h11 * ell)[:, None] * so3.cross(t[el + 1], n)
        return Contacts(q.gap[keep], n, q.point[keep], q.surface_point[keep], el, xi,
                        self._compliance(q.stiffness[keep], self.tributary[sample]), q.source[keep],
                        self.radius_element[el], q.s[keep], sample, wb, rot,
                        np.full(len(el), R is not None))

    @staticmethod
    def _compliance(stiffness, tributary) -> np.ndarray:
        stiff = np.asarray(stiffness, float)
        with np.errstate(divide="ignore"):
            return np.where(np.isfinite(stiff), 1.0 / (stiff * tributary), 0.0)


def _concatenate(a: Contacts, b: Contacts) -> Contacts:
    """Sample contacts ``a`` (weight, rot None) followed by point-obstacle contacts ``b``."""
    if not b.count:
        return a
    if not a.count:
        return b
    cols = {f.name: (getattr(a, f.name), getattr(b, f.name)) for f in fields(Contacts)}
    cols["weight"] = (a.xi, b.weight)
    cols["rot"] = (np.zeros((a.count, 2, 3)), b.rot)
    cols["curve"] = (np.zeros(a.count, bool), b.curve)
    return Contacts(**{k: np.concatenate(v) for k, v in cols.items()})
