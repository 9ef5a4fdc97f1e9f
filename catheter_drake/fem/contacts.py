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

from dataclasses import dataclass

import numpy as np

from . import so3
from ._jit import njit
from ..geometry.environment import (_NO_PRE, _interp, _piece_vector, hermite_weights, query_points_kernel,
                                    query_segments_kernel)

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
        wb = self.xi if self.weight is None else self.weight
        rot = _NO_ROT if self.rot is None else self.rot
        _jacobian_rows(H, 0, self.element, wb, self.normal, rot)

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
        Obstacle contacts (convex, destabilising) are left out. See :func:`curvature_kernel`.
        """
        if not self.count or environment is None or environment.tube is None:
            return np.zeros(0, int), np.zeros((0, 12, 12))
        lam = np.ascontiguousarray(lam_per_sample, dtype=float)
        return curvature_kernel(self.element, self.xi, self.normal, self.sample, self.source, self.s,
                                self.radius, self.gap, lam, environment.tube_data, environment.tube_tables,
                                self.tube_tangents(environment, lam))

    def tube_tangents(self, environment, lam_per_sample: np.ndarray) -> np.ndarray:
        """The tube centreline's tangents at the contacts' arc lengths (c, 3) where
        :func:`curvature_kernel` needs them from outside: a spline centreline with loaded
        contacts (a piece centreline's are computed in the kernel); else empty."""
        tube = environment.tube
        if tube is None or tube.pieces is not None or not self.count or not np.any(lam_per_sample > 0):
            return _NO_TANGENTS
        return np.ascontiguousarray(tube.centreline.tangent(np.where(np.isfinite(self.s), self.s, 0.0)))


_NO_ROT = np.zeros((0, 2, 3))
_NO_TANGENTS = np.zeros((0, 3))


@njit
def _jacobian_rows(H, col0, element, weight, normal, rot):
    """H_c into the zero rows H (c, n): n^T d(point)/dq, i.e. (1 - w) n at node a's position
    and w n at node b's (b = a + 1, or a at the last node), and ``rot`` (c, 2, 3) (when of
    length c) at their rotations; column j of H is DOF j + ``col0`` (DOFs before col0, the
    clamped base's, dropped)."""
    n_nodes = (H.shape[1] + col0) // 6
    with_rot = rot.shape[0] == element.shape[0]
    for r in range(element.shape[0]):
        a = element[r]
        b = min(a + 1, n_nodes - 1)
        w = weight[r]
        for i in range(3):
            ca, cb = 6 * a + i - col0, 6 * b + i - col0
            if ca >= 0:
                H[r, ca] = (1.0 - w) * normal[r, i]
            if cb >= 0:
                H[r, cb] += w * normal[r, i]
            if with_rot:
                if ca >= 0:
                    H[r, ca + 3] = rot[r, 0, i]
                if cb >= 0:
                    H[r, cb + 3] += rot[r, 1, i]


@njit
def curvature_kernel(element, xi, normal, sample, source, s, radius, gap, lam_per_sample, tube, tab, tangents):
    """:meth:`Contacts.curvature_blocks`: (elements (k,), blocks (k, 12, 12)) of the loaded
    tube contacts (force of their sample > 0, source 0, finite s): (lambda / max(rho,
    1e-6)) (I - n n^T - t t^T) on the point (1 - xi) p_a + xi p_b, i.e. w w^T (x) that with
    w = (1 - xi, 0, xi, 0) over (p_a, th_a, p_b, th_b); rho = r(s) - radius - gap, t the
    centreline tangent at s (from the piece tables ``tab``, or ``tangents`` (c, 3))."""
    par, prof = tube[0], tube[1]
    c = element.shape[0]
    sel = np.empty(c, np.int64)
    k = 0
    for j in range(c):
        lam = lam_per_sample[sample[j]]
        if lam > 0 and source[j] == 0 and np.isfinite(s[j]):
            sel[k] = j
            k += 1
    el = np.empty(k, np.int64)
    blocks = np.zeros((k, 12, 12))
    t = np.empty(3)
    P = np.empty((3, 3))
    w = np.zeros(4)
    for r in range(k):
        j = sel[r]
        el[r] = element[j]
        rho = _interp(s[j], prof[0], prof[1]) - radius[j] - gap[j]
        if par[1] != 0.0:
            _piece_vector(s[j], tab, np.int64(2), t)
        else:
            for a in range(3):
                t[a] = tangents[j, a]
        f = lam_per_sample[sample[j]] / max(rho, 1e-6)
        for a in range(3):
            for b in range(3):
                P[a, b] = f * ((1.0 if a == b else 0.0) - normal[j, a] * normal[j, b] - t[a] * t[b])
        w[0], w[2] = 1.0 - xi[j], xi[j]
        for u in (0, 2):
            for v in (0, 2):
                for a in range(3):
                    for b in range(3):
                        blocks[r, 3 * u + a, 3 * v + b] = w[u] * w[v] * P[a, b]
    return el, blocks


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
        nodes and their axes (else on the element chords). One compiled call
        (:func:`_detect_kernel`) but for a spline tube's nearest points."""
        if environment is None:
            return Contacts.empty()
        p = np.ascontiguousarray(p, dtype=float)
        by_element = environment.has_point_obstacles
        frames = by_element and R is not None
        R = np.ascontiguousarray(R, dtype=float) if frames else _NO_FRAMES
        pre = _NO_PRE if environment.tube is None or environment.tube.pieces is not None \
            else environment.tube_closest(self.points(p))
        out = _detect_kernel(p, R, frames, self.element, self.xi, self.radius, self.tributary, self.radius_element,
                             self.L0, self.m, self.margin, by_element, environment.tube_data,
                             environment.tube_tables, pre, environment.obstacles)
        n_el = out[-1]
        if not len(out[0]):
            return Contacts.empty()
        c = Contacts(*out[:-1])
        c.curve = np.zeros(c.count, bool)
        c.curve[c.count - n_el:] = frames   # the point-obstacle rows come last
        if not n_el:
            c.weight = c.rot = None   # sample contacts only: the weight is xi, no rotation terms
        return c


_NO_FRAMES = np.zeros((0, 3, 3))


@njit
def _detect_kernel(p, R, frames, element, xi, radius, tributary, radius_element, L0, m, margin, by_element,
                   tube, tab, pre, obs):
    """:meth:`ContactSampler.detect`: the candidates of the sample points (tube and planes;
    with ``by_element`` False also spheres and capsules) followed by, with ``by_element``,
    those of the point obstacles on each element's centreline (its Hermite curve with
    ``frames``, else its chord), one row per closest point (see the module docstring).
    Returns the fields of :class:`Contacts` in order and the count of point-obstacle rows."""
    N = p.shape[0]
    ne = N - 1
    ns = element.shape[0]
    pts = np.empty((ns, 3))
    for i in range(ns):
        e = element[i]
        nb = min(e + 1, N - 1)
        for a in range(3):
            pts[i, a] = p[e, a] + xi[i] * (p[nb, a] - p[e, a])
    nob = np.empty(0)   # (a local: a global array would be a read-only type, another specialisation)
    k1, o1 = query_points_kernel(pts, radius, margin, nob, nob, tube, tab, pre, obs, not by_element)
    ta = np.empty((ne if frames else 0, 3))
    tb = np.empty((ne if frames else 0, 3))
    for e in range(ta.shape[0]):
        for a in range(3):
            ta[e, a] = R[e, a, 0]
            tb[e, a] = R[e + 1, a, 0]
    # (without point obstacles, by_element False, there is no segment row: the query is skipped)
    if by_element:
        k2, o2, sxi, spt = query_segments_kernel(p[:-1], p[1:], radius_element, margin, ta, tb,
                                                 L0 if frames else L0[:0], obs)
    else:
        k2, sxi, spt = 0, np.empty(0), np.empty((0, 3))
        o2 = (np.empty(0, np.int64), np.empty(0), np.empty((0, 3)), np.empty((0, 3)), np.empty(0),
              np.empty(0, np.int64))
    # One row per closest point: an element's closest point clamped at its end (xi = 1)
    # is the next one's start and counted there (the tip: on the last element); one
    # clamped at its start (xi = 0) is the centreline's closest point only when the
    # previous element's is clamped at its end too (else that one is closer).
    open_end = np.zeros((ne, 1 + obs[0].shape[0]), np.bool_)
    for r in range(k2):
        if sxi[r] < 1.0:
            open_end[o2[0][r], o2[5][r]] = True
    keep = np.empty(k2, np.bool_)
    n_keep = 0
    for r in range(k2):
        el = o2[0][r]
        keep[r] = (sxi[r] < 1.0 or el == ne - 1) and not (sxi[r] <= 0.0 and el > 0 and open_end[el - 1, o2[5][r]])
        n_keep += keep[r]
    c = k1 + n_keep
    gap, normal, point, sp = np.empty(c), np.empty((c, 3)), np.empty((c, 3)), np.empty((c, 3))
    el_out, xi_out, comp, src, rad = np.empty(c, np.int64), np.empty(c), np.empty(c), np.empty(c, np.int64), np.empty(c)
    s_out, sample, weight, rot = np.empty(c), np.empty(c, np.int64), np.empty(c), np.zeros((c, 2, 3))
    for r in range(k1):
        i = o1[0][r]
        gap[r], el_out[r], xi_out[r], src[r], rad[r], s_out[r], sample[r] = \
            o1[1][r], element[i], xi[i], o1[5][r], radius[i], o1[6][r], i
        weight[r] = xi[i]
        k = o1[4][r]
        comp[r] = 1.0 / (k * tributary[i]) if np.isfinite(k) else 0.0
        for a in range(3):
            normal[r, a], point[r, a], sp[r, a] = o1[2][r, a], pts[i, a], o1[3][r, a]
    c = k1
    for r in range(k2):
        if not keep[r]:
            continue
        el, z = o2[0][r], sxi[r]
        smp = min(el * m + int(np.rint(z * m)), ns - 1)
        gap[c], el_out[c], xi_out[c], src[c], rad[c], s_out[c], sample[c] = \
            o2[1][r], el, z, o2[5][r], radius_element[el], np.nan, smp
        k = o2[4][r]
        comp[c] = 1.0 / (k * tributary[smp]) if np.isfinite(k) else 0.0
        for a in range(3):
            normal[c, a], point[c, a], sp[c, a] = o2[2][r, a], spt[r, a], o2[3][r, a]
        if frames:   # d gap = n . d x(xi), xi held; d(ell t) = ell dtheta x t: n . (dtheta x t) = dtheta . (t x n)
            _, h10, wb, h11 = hermite_weights(z)
            weight[c] = wb
            h10, h11 = h10 * L0[el], h11 * L0[el]
            n0, n1, n2 = normal[c, 0], normal[c, 1], normal[c, 2]
            for j in range(2):
                nd, h = (el, h10) if j == 0 else (el + 1, h11)
                t0, t1, t2 = R[nd, 0, 0], R[nd, 1, 0], R[nd, 2, 0]
                rot[c, j, 0] = h * (t1 * n2 - t2 * n1)
                rot[c, j, 1] = h * (t2 * n0 - t0 * n2)
                rot[c, j, 2] = h * (t0 * n1 - t1 * n0)
        else:
            weight[c] = z
        c += 1
    return gap, normal, point, sp, el_out, xi_out, comp, src, rad, s_out, sample, weight, rot, n_keep
