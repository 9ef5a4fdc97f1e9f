"""The catheter's environment: a tube around a centreline and primitive obstacles, with
vectorised contact queries for collision detection at every real-time step.

Units SI (m, N), world frame. The catheter surface is represented by spheres (a point on the
catheter axis plus the catheter's outer radius); :meth:`Environment.query` returns, for the
points within a margin of the environment, the signed gap (positive = separated), the unit
contact normal (direction of the force the environment applies on the catheter, equal to the
gradient ∂gap/∂x), the environment surface point and the wall stiffness.

Tube (the catheter is inside it): ``gap = (r(s) − ρ − radius) / |∇g|`` with ρ the distance
to the centreline, s the arc length of the nearest centreline point and r(s) the inner
radius; g = r(s) − ρ − radius. For a constant radius |∇g| = 1 and ``normal = −(x − c)/ρ``
exactly. For a varying radius profile ∇g = r'(s) t / (1 − (x − c)·t'(s)) − (x − c)/ρ
(slope term through ds/dx); the gap is scaled by 1/|∇g| so that the normal is a unit
vector and the gap is, to first order, the distance to the wall along it: ``normal`` then
equals ∂gap/∂x exactly on the contact surface (gap = 0) and the linearised constraint
gap + normal·dx ≥ 0 is the same as g + ∇g·dx ≥ 0.

A point on the centreline (ρ ≤ 1e-12 m, where the radial direction is rounding noise) gets
the frame normal P_z(s) as its normal, deterministically; likewise a point at a sphere's
centre gets +z and one on a capsule's axis a fixed perpendicular of the axis.

Point obstacles (spheres, capsules) touch a bent catheter at a point that slides along it,
so :meth:`Environment.query_segments` also queries them against pieces of the catheter's
centreline, straight segments or cubic Hermite curves through two nodes with their axes as
end tangents (:func:`hermite`): the closest point of each piece, at a continuous parameter
xi, with the gap and the normal of that closest pair (the common normal where both closest
points are interior). By the envelope theorem the gap's derivative with respect to the
piece's data is that of n · x(xi) with xi held.

A soft wall or obstacle is a Winkler foundation of modulus k (N/m²): contact force per unit
catheter length per unit penetration; rigid ones report ``stiffness = inf``.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Literal

import numpy as np

from ..fem._jit import njit
from .centreline import Centreline, CentrelineSpec, _check_direction, _check_vec3
from ..yamlio import Where, check, check_metres, load_dataclass

__all__ = ["TubeSpec", "ObstacleSpec", "EnvironmentSpec", "Environment", "Tube", "ContactQuery",
           "SegmentQuery", "load_environment", "SOURCE_TUBE"]

SOURCE_TUBE = 0
"""``ContactQuery.source`` of tube contacts; obstacle i has source 1 + i."""


# ----------------------------------------------------------------------------- specs
LENGTH_BOUNDS = {              # m: plausible range of each length of an environment file
    "tube_radius": (1e-4, 0.5),        # inner radius, and r of a radius profile
    "centreline": (0.0, 10.0),         # a straight piece's length, an arc's radius (> 0), s of a profile
    "obstacle_radius": (0.0, 0.5),     # sphere and capsule radius (> 0)
    "position": (-5.0, 5.0),           # each coordinate of a point
}


def _check_point(value, where: Where) -> None:
    for i, x in enumerate(value):
        check_metres(x, where.child(i), *LENGTH_BOUNDS["position"])


def _check_centreline_lengths(spec: CentrelineSpec, where: Where) -> None:
    """Plausibility bounds (m) of a tube centreline's lengths and points."""
    lo, hi = LENGTH_BOUNDS["centreline"]
    if spec.start is not None:
        _check_point(spec.start, where.child("start"))
    for i, piece in enumerate(spec.pieces or ()):
        name = "length" if piece.kind == "straight" else "radius"
        check_metres(getattr(piece, name), where.child("pieces").child(i).child(name), lo, hi, lo_open=True)
    for i, p in enumerate(spec.points or ()):
        _check_point(p, where.child("points").child(i))


FRICTION_MAX = 2.0
"""Largest accepted Coulomb friction coefficient (wall or obstacle)."""


def _check_friction(value, where: Where) -> None:
    check(math.isfinite(value) and 0.0 <= value <= FRICTION_MAX, where, value,
          f"must be a finite Coulomb coefficient in [0, {FRICTION_MAX:g}] (0 = frictionless)")


def _check_stiffness(value, where: Where) -> None:
    if value is not None:
        check(value > 0, where, value, "must be > 0 (N/m², Winkler modulus) or null for rigid")


@dataclasses.dataclass
class TubeSpec:
    """A tube around ``centreline``; exactly one of ``inner_radius`` (m) and
    ``radius_profile`` ([[s, r], ...], m, piecewise linear in s, s strictly increasing,
    constant beyond its ends). ``wall``: rigid, or soft with ``wall_stiffness`` (N/m²).
    ``friction``: Coulomb coefficient mu of the wall (0 = frictionless, the paper's case)."""

    centreline: CentrelineSpec
    inner_radius: float | None = None
    radius_profile: list[list[float]] | None = None
    wall: Literal["rigid", "soft"] = "rigid"
    wall_stiffness: float | None = None
    open_ends: bool = True
    friction: float = 0.0

    def validate(self, where: Where) -> None:
        _check_friction(self.friction, where.child("friction"))
        check((self.inner_radius is None) != (self.radius_profile is None), where.child("inner_radius"),
              self.inner_radius, "give exactly one of 'inner_radius' and 'radius_profile'")
        if self.inner_radius is not None:
            check(self.inner_radius > 0, where.child("inner_radius"), self.inner_radius, "must be > 0 (m)")
            check_metres(self.inner_radius, where.child("inner_radius"), *LENGTH_BOUNDS["tube_radius"])
            r_max = self.inner_radius
        else:
            prof = self.radius_profile
            wp = where.child("radius_profile")
            check(len(prof) >= 1, wp, prof, "must have at least one [s, r] entry")
            for i, row in enumerate(prof):
                check(len(row) == 2, wp.child(i), row, "each entry must be [s (m), r (m)]")
                check(row[0] >= 0, wp.child(i).child(0), row[0], "s must be >= 0 (m)")
                check(row[1] > 0, wp.child(i).child(1), row[1], "r must be > 0 (m)")
                check_metres(row[0], wp.child(i).child(0), *LENGTH_BOUNDS["centreline"], what="s")
                check_metres(row[1], wp.child(i).child(1), *LENGTH_BOUNDS["tube_radius"], what="r")
                if i:
                    check(row[0] > prof[i - 1][0], wp.child(i).child(0), row[0],
                          "s must be strictly increasing")
            r_max = max(r for _, r in prof)
        if self.wall == "soft":
            check(self.wall_stiffness is not None, where.child("wall_stiffness"), None,
                  "a soft wall needs a wall_stiffness (N/m², Winkler modulus)")
            _check_stiffness(self.wall_stiffness, where.child("wall_stiffness"))
        else:
            check(self.wall_stiffness is None, where.child("wall_stiffness"), self.wall_stiffness,
                  "only a soft wall has a stiffness (set wall: soft)")
        _check_centreline_lengths(self.centreline, where.child("centreline"))
        try:
            cl = Centreline.from_spec(self.centreline)
        except ValueError as e:
            raise where.child("centreline").fail(None, str(e)) from e
        check(r_max < cl.min_radius_of_curvature, where.child("inner_radius" if self.inner_radius
                                                              is not None else "radius_profile"),
              r_max, f"tube radius must be below the centreline's smallest radius of curvature "
                     f"({cl.min_radius_of_curvature:.6g} m) so the nearest centreline point is unique")


_OBSTACLE_FIELDS = {"sphere": ("center", "radius"), "capsule": ("a", "b", "radius"),
                    "plane": ("point", "normal")}


@dataclasses.dataclass
class ObstacleSpec:
    """A rigid (``stiffness: null``) or soft (Winkler modulus, N/m²) obstacle.

    sphere: ``center`` (3, m), ``radius`` (m). capsule/rod: axis ``a``, ``b`` (3, m, distinct),
    ``radius`` (m). plane: ``point`` (3, m), ``normal`` (3, non-zero, normalised): the catheter
    stays on the side the normal points to. ``friction``: Coulomb coefficient mu (0 = frictionless).
    """

    kind: Literal["sphere", "capsule", "plane"]
    center: list[float] | None = None
    radius: float | None = None
    a: list[float] | None = None
    b: list[float] | None = None
    point: list[float] | None = None
    normal: list[float] | None = None
    stiffness: float | None = None
    friction: float = 0.0

    def validate(self, where: Where) -> None:
        _check_friction(self.friction, where.child("friction"))
        need = _OBSTACLE_FIELDS[self.kind]
        for f in ("center", "radius", "a", "b", "point", "normal"):
            v = getattr(self, f)
            if f in need:
                check(v is not None, where.child(f), None, f"required for a {self.kind}")
            else:
                check(v is None, where.child(f), v, f"not a field of a {self.kind} (it has {', '.join(need)})")
        for f in ("center", "a", "b", "point"):
            if getattr(self, f) is not None:
                _check_vec3(getattr(self, f), where.child(f), f)
                _check_point(getattr(self, f), where.child(f))
        if self.radius is not None:
            check(self.radius > 0, where.child("radius"), self.radius, "must be > 0 (m)")
            check_metres(self.radius, where.child("radius"), *LENGTH_BOUNDS["obstacle_radius"], lo_open=True)
        if self.normal is not None:
            _check_direction(self.normal, where.child("normal"), "normal")
        if self.kind == "capsule":
            check(np.linalg.norm(np.subtract(self.b, self.a)) > 1e-9, where.child("b"), self.b,
                  "capsule axis end points a and b must differ")
        _check_stiffness(self.stiffness, where.child("stiffness"))


@dataclasses.dataclass
class EnvironmentSpec:
    """An environment file: an optional tube and a list of obstacles."""

    name: str
    description: str = ""
    tube: TubeSpec | None = None
    obstacles: list[ObstacleSpec] = dataclasses.field(default_factory=list)

    def validate(self, where: Where) -> None:
        check(self.name.strip() != "", where.child("name"), self.name, "must not be empty")


# ----------------------------------------------------------------------------- results
@dataclasses.dataclass
class ContactQuery:
    """Contact candidates: arrays over the k query points whose gap < margin.

    ``index`` (k,) query point; ``gap`` (k,) m, positive = separated; ``normal`` (k, 3) unit,
    direction of the force on the catheter (= ∂gap/∂x); ``surface_point`` (k, 3) m, on the
    environment surface; ``stiffness`` (k,) N/m² (inf = rigid); ``source`` (k,) 0 = tube,
    1 + i = obstacle i; ``s`` (k,) tube arc length of tube contacts (nan otherwise).
    """

    index: np.ndarray
    gap: np.ndarray
    normal: np.ndarray
    surface_point: np.ndarray
    stiffness: np.ndarray
    source: np.ndarray
    s: np.ndarray

    @property
    def count(self) -> int:
        return len(self.index)


@dataclasses.dataclass
class SegmentQuery(ContactQuery):
    """Contact candidates of segments (:meth:`Environment.query_segments`): ``index`` (k,) is
    the segment, ``xi`` (k,) in [0, 1] the position of its closest point along it (a + xi
    (b - a)); ``point`` (k, 3) m that closest point; the other fields as in ContactQuery."""

    xi: np.ndarray = None
    point: np.ndarray = None


def _perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to unit v, chosen deterministically."""
    e = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    p = e - np.dot(e, v) * v
    return p / np.linalg.norm(p)


_RHO_ZERO = 1e-12
"""Distances (m) at or below this count as zero: the direction of w is rounding noise there."""


def _unit_rows(w: np.ndarray, d: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """w / d row-wise, with ``fallback`` rows where d <= _RHO_ZERO."""
    out = np.empty_like(w)
    ok = d > _RHO_ZERO
    out[ok] = w[ok] / d[ok, None]
    if not ok.all():
        out[~ok] = fallback
    return out


# ----------------------------------------------------------------------------- tube
class Tube:
    """A tube: centreline, inner radius r(s) (m) and wall stiffness (N/m², inf = rigid)."""

    def __init__(self, centreline: Centreline, radius_profile: np.ndarray, stiffness: float,
                 open_ends: bool = True, friction: float = 0.0):
        self.centreline = centreline
        self.friction = float(friction)
        prof = np.atleast_2d(np.asarray(radius_profile, dtype=float))
        self._ps, self._pr = prof[:, 0].copy(), prof[:, 1].copy()
        self._slopes = np.diff(self._pr) / np.diff(self._ps) if len(self._ps) > 1 else np.zeros(0)
        self.constant_radius = bool(np.all(self._pr == self._pr[0]))
        # Upper bound of |grad g| (g = r(s) - rho - radius): sqrt(1 + (r' / (1 - rho kappa))^2),
        # rho <= max r, kappa <= 1 / min radius of curvature. A point is a candidate when
        # its gap g / |grad g| is below the margin, which needs g < margin * this bound.
        if self.constant_radius or self._slopes.size == 0:
            self._grad_max = 1.0
        else:
            kappa = 1.0 / centreline.min_radius_of_curvature
            denom = max(1.0 - float(self._pr.max()) * kappa, 1e-3)
            self._grad_max = math.sqrt(1.0 + (float(np.abs(self._slopes).max()) / denom) ** 2)
        self.stiffness = float(stiffness)
        self.open_ends = bool(open_ends)

    @classmethod
    def from_spec(cls, spec: TubeSpec) -> "Tube":
        prof = [[0.0, spec.inner_radius]] if spec.inner_radius is not None else spec.radius_profile
        k = spec.wall_stiffness if spec.wall == "soft" else math.inf
        return cls(Centreline.from_spec(spec.centreline), prof, k, spec.open_ends, spec.friction)

    def radius(self, s) -> np.ndarray:
        """Inner radius r(s) (m), piecewise linear, constant beyond the profile's ends."""
        return np.interp(s, self._ps, self._pr)

    def radius_slope(self, s) -> np.ndarray:
        """dr/ds (dimensionless); at a profile vertex the slope of the following segment."""
        s = np.asarray(s, dtype=float)
        if self._slopes.size == 0:
            return np.zeros_like(s)
        i = np.searchsorted(self._ps, s, side="right") - 1
        inside = (i >= 0) & (i < len(self._slopes))
        return np.where(inside, self._slopes[np.minimum(np.maximum(i, 0), len(self._slopes) - 1)], 0.0)

    def query(self, x, radii, margin, s_hint=None, window=None):
        """Tube contact candidates: (index, gap, normal, surface_point, s) arrays."""
        cl = self.centreline
        L = cl.length
        cq = cl.closest(x, s_hint, window)
        s, c, t = cq.s, cq.point, cq.tangent
        w = x - c
        rho = cq.distance
        beyond = np.zeros(len(x), bool)
        ends = np.flatnonzero((s <= 0.0) | (s >= L))
        if ends.size:   # clamped at an end: beyond it when outside the end cap's plane
            wt = np.einsum("ij,ij->i", w[ends], t[ends])
            beyond[ends] = ((s[ends] <= 0.0) & (wt < 0.0)) | ((s[ends] >= L) & (wt > 0.0))
        if self.open_ends:
            sel = ~beyond
        else:  # capped ends: beyond a cap, the lateral wall is the end's straight extension
            sel = None
            b = np.flatnonzero(beyond)
            if b.size:
                rho = rho.copy()
                wp = w[b] - np.einsum("ij,ij->i", w[b], t[b])[:, None] * t[b]
                w[b] = wp
                rho[b] = np.linalg.norm(wp, axis=1)
        r = self.radius(s) if not self.constant_radius else self._pr[0]
        g = r - rho - radius_arr(radii, len(x))
        cand = g < margin * self._grad_max  # gap = g / |∇g| < margin needs g < margin |∇g|
        if sel is not None:
            cand &= sel
        idx = np.flatnonzero(cand)
        out = self._rows(idx, x, w, rho, s, t, g, r, beyond, margin)
        if not self.open_ends:
            caps = self._caps(x, radii, margin)
            out = tuple(np.concatenate([a, b]) for a, b in zip(out, caps))
        return out

    def _rows(self, idx, x, w, rho, s, t, g, r, beyond, margin):
        w, rho, s, t, g = w[idx], rho[idx], s[idx], t[idx], g[idx]
        zero = rho <= _RHO_ZERO
        fallback = self.centreline.frames(s[zero])[..., 2] if zero.any() else None
        e = _unit_rows(w, rho, fallback)
        if self.constant_radius:
            return idx, g, -e, x[idx] - w + r * e, s
        slope = np.where(beyond[idx], 0.0, self.radius_slope(s))   # s clamped there: ds/dx = 0
        kv = self.centreline.curvature_vector(s)
        denom = 1.0 - np.einsum("ij,ij->i", w, kv)
        grad = (slope / denom)[:, None] * t - e
        nrm = np.linalg.norm(grad, axis=1)
        gap = g / nrm
        keep = gap < margin
        idx, s, w, e = idx[keep], s[keep], w[keep], e[keep]
        return idx, gap[keep], grad[keep] / nrm[keep, None], x[idx] - w + self.radius(s)[:, None] * e, s

    def _caps(self, x, radii, margin):
        cl = self.centreline
        L = cl.length
        rad = radius_arr(radii, len(x))
        parts = []
        for s_end, sign in ((0.0, 1.0), (L, -1.0)):
            c, t = cl.point(s_end), cl.tangent(s_end) * sign   # t: into the tube
            g = (x - c) @ t - rad
            idx = np.flatnonzero(g < margin)
            sp = x[idx] - ((x[idx] - c) @ t)[:, None] * t
            parts.append((idx, g[idx], np.tile(t, (len(idx), 1)), sp, np.full(len(idx), s_end)))
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(5))


def radius_arr(radii, n: int) -> np.ndarray:
    """Catheter radii as an (n,) array (a scalar applies to every point)."""
    r = np.asarray(radii, dtype=float)
    if r.ndim == 0:
        return np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"radii must be a scalar or have shape ({n},), got {r.shape}")
    return r


# ----------------------------------------------------------------------------- obstacles
class _Obstacle:
    def __init__(self, spec: ObstacleSpec):
        self.kind = spec.kind
        self.stiffness = math.inf if spec.stiffness is None else float(spec.stiffness)
        if self.kind == "sphere":
            self.center = np.asarray(spec.center, float)
            self.radius = float(spec.radius)
        elif self.kind == "capsule":
            self.a = np.asarray(spec.a, float)
            self.ab = np.asarray(spec.b, float) - self.a
            self.ab2 = float(self.ab @ self.ab)
            self.radius = float(spec.radius)
            self.fallback = _perpendicular(self.ab / math.sqrt(self.ab2))
        else:
            n = np.asarray(spec.normal, float)
            self.normal = n / np.linalg.norm(n)
            self.offset = float(self.normal @ np.asarray(spec.point, float))

    def query(self, x, rad, margin):
        """(index, gap, normal, surface_point) of the points with gap < margin."""
        if self.kind == "plane":
            h = x @ self.normal - self.offset
            g = h - rad
            idx = np.flatnonzero(g < margin)
            n = np.broadcast_to(self.normal, (len(idx), 3))
            return idx, g[idx], n, x[idx] - h[idx, None] * self.normal
        if self.kind == "sphere":
            w = x - self.center
        else:
            u = np.minimum(np.maximum(((x - self.a) @ self.ab) / self.ab2, 0.0), 1.0)
            w = x - self.a - u[:, None] * self.ab
        d = np.sqrt(np.einsum("ij,ij->i", w, w))
        g = d - self.radius - rad
        idx = np.flatnonzero(g < margin)
        w, d = w[idx], d[idx]
        fb = np.array([0.0, 0.0, 1.0]) if self.kind == "sphere" else self.fallback
        n = _unit_rows(w, d, fb)
        return idx, g[idx], n, x[idx] - w + self.radius * n

    def query_segments(self, a, b, rad, margin, curve=None):
        """(index, xi, gap, normal, point, surface_point) of the segments a_k b_k (k, 3)
        whose closest point to this capsule has gap < margin; with ``curve`` = (ta, tb,
        ell), of the cubic Hermite curves :func:`hermite` instead."""
        # Closest points of two segments (Ericson, Real-Time Collision Detection, 5.1.9):
        # x = a + xi d1 on the chord, q = A + u d2 on the axis; both lengths are > 0.
        d1 = b - a
        aa = np.einsum("ij,ij->i", d1, d1)
        d2, ee = self.ab, self.ab2
        r = a - self.a
        f = r @ d2
        c = np.einsum("ij,ij->i", d1, r)
        bb = d1 @ d2
        den = aa * ee - bb * bb
        par = den <= 1e-12 * aa * ee   # parallel: any xi will do, take 0
        xi = np.where(par, 0.0, np.minimum(np.maximum((bb * f - c * ee) / np.where(par, 1.0, den), 0.0), 1.0))
        u = (bb * xi + f) / ee
        lo, hi = u < 0.0, u > 1.0
        xi = np.where(lo, np.minimum(np.maximum(-c / aa, 0.0), 1.0), xi)
        xi = np.where(hi, np.minimum(np.maximum((bb - c) / aa, 0.0), 1.0), xi)
        x = a + xi[:, None] * d1
        if curve is not None:  # from the chord's closest point to the curve's
            xi, x = _closest_on_curves(a, b, *curve, xi, axis=(self.a, self.ab, self.ab2))
        u = np.minimum(np.maximum(((x - self.a) @ self.ab) / self.ab2, 0.0), 1.0)
        return _closest_pairs(x, self.a + u[:, None] * self.ab, xi, self.radius, rad, margin, self.fallback)


def _closest_pairs(x, q, xi, radius, rad, margin, fallback):
    """(index, xi, gap, normal, point, surface_point) of the pairs (x on the catheter axis,
    q on the obstacle's axis or centre, obstacle radius ``radius``) with gap < margin."""
    w = x - q
    dist = np.sqrt(np.einsum("ij,ij->i", w, w))
    g = dist - radius - rad
    idx = np.flatnonzero(g < margin)
    n = _unit_rows(w[idx], dist[idx], fallback)
    rq = radius[idx, None] if np.ndim(radius) else radius
    return idx, xi[idx], g[idx], n, x[idx], q[idx] + rq * n


def _closest_to_points(a, b, centre, curve=None):
    """xi and point of the closest point of each segment a_k b_k, or with ``curve`` = (ta,
    tb, ell) of each Hermite curve, to the point centre_k (all (k, 3))."""
    d1 = b - a
    xi = np.minimum(np.maximum(np.einsum("ij,ij->i", centre - a, d1) / np.einsum("ij,ij->i", d1, d1), 0.0), 1.0)
    if curve is None:
        return xi, a + xi[:, None] * d1
    return _closest_on_curves(a, b, *curve, xi, centre=centre)


def _closest_on_curves(a, b, ta, tb, ell, xi, centre=None, axis=None, iterations: int = 30):
    """Newton from ``xi`` on f(xi) = (x - q) . P x' = 0, the stationarity of
    1/2 |P (x(xi) - q)|^2 for the Hermite curves x(xi) (:func:`hermite_weights`), xi kept in
    [0, 1]: q = ``centre`` (k, 3) with P = I, or for ``axis`` = (A, d, |d|^2), a segment,
    the point of the axis nearest x, with P the projector normal to the axis while that
    point is inside the segment (else the end point and P = I). f' = x' . P x' + (x - q) .
    P x'' > 0 while the curve's radius of curvature exceeds the distance (no wrapping).
    Each curve iterates until its step is below 1e-12 (at most ``iterations``). Returns
    xi, x(xi)."""
    k = len(xi)
    xi = np.array(xi, dtype=float)
    x = np.empty((k, 3))
    if axis is None:
        A, d, dd, c = _NO_AXIS, _NO_AXIS, 1.0, np.ascontiguousarray(centre, dtype=float)
    else:
        A, d, dd = (np.asarray(axis[0], dtype=float), np.asarray(axis[1], dtype=float), float(axis[2]))
        c = np.zeros((0, 3))
    _curve_newton(np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float),
                  np.ascontiguousarray(ta, dtype=float), np.ascontiguousarray(tb, dtype=float),
                  np.ascontiguousarray(ell, dtype=float), c, A, d, dd, iterations, xi, x)
    return xi, x


_NO_AXIS = np.zeros(3)


@njit
def _hermite_point(a, b, ta, tb, ell, xi, out, order):
    """x (order 0), dx/dxi (1) or d2x/dxi2 (2) of the cubic Hermite curve from a to b with
    end tangents ell ta, ell tb, at xi, into ``out`` (3,)."""
    x2 = xi * xi
    if order == 0:
        x3 = x2 * xi
        w0, w1, w2, w3 = 2 * x3 - 3 * x2 + 1, x3 - 2 * x2 + xi, 3 * x2 - 2 * x3, x3 - x2
        for i in range(3):
            out[i] = w0 * a[i] + w1 * ell * ta[i] + w2 * b[i] + w3 * ell * tb[i]
        return
    if order == 1:
        d00, d10, d11 = 6 * x2 - 6 * xi, 3 * x2 - 4 * xi + 1, 3 * x2 - 2 * xi
    else:
        d00, d10, d11 = 12 * xi - 6, 6 * xi - 4, 6 * xi - 2
    for i in range(3):
        out[i] = d00 * (a[i] - b[i]) + d10 * ell * ta[i] + d11 * ell * tb[i]


@njit
def _curve_newton(a, b, ta, tb, ell, centre, A, d, dd, iterations, xi, x):
    """:func:`_closest_on_curves` for every curve k (``centre`` (k, 3), or none and the axis
    A + u d); xi updated in place, the points into x."""
    k = xi.shape[0]
    by_point = centre.shape[0] == k
    p = np.empty(3)
    p1 = np.empty(3)
    p2 = np.empty(3)
    w = np.empty(3)
    for j in range(k):
        z = xi[j]
        for _ in range(iterations):
            _hermite_point(a[j], b[j], ta[j], tb[j], ell[j], z, p, 0)
            _hermite_point(a[j], b[j], ta[j], tb[j], ell[j], z, p1, 1)
            _hermite_point(a[j], b[j], ta[j], tb[j], ell[j], z, p2, 2)
            q1 = q2 = 0.0     # projections of x', x'' on the axis while it is the nearest feature
            if by_point:
                for i in range(3):
                    w[i] = p[i] - centre[j, i]
            else:
                u = ((p[0] - A[0]) * d[0] + (p[1] - A[1]) * d[1] + (p[2] - A[2]) * d[2]) / dd
                uc = min(max(u, 0.0), 1.0)
                for i in range(3):
                    w[i] = p[i] - A[i] - uc * d[i]
                if 0.0 < u < 1.0:
                    q1 = (p1[0] * d[0] + p1[1] * d[1] + p1[2] * d[2]) / dd
                    q2 = (p2[0] * d[0] + p2[1] * d[1] + p2[2] * d[2]) / dd
            f = df = n1 = 0.0
            for i in range(3):
                px1 = p1[i] - q1 * d[i]
                px2 = p2[i] - q2 * d[i]
                f += w[i] * px1
                df += p1[i] * px1 + w[i] * px2
                n1 += p1[i] * p1[i]
            df = max(df, 1e-3 * n1)
            new = min(max(z - f / df, 0.0), 1.0)
            step = abs(new - z)
            z = new
            if step <= 1e-12:
                break
        xi[j] = z
        _hermite_point(a[j], b[j], ta[j], tb[j], ell[j], z, p, 0)
        for i in range(3):
            x[j, i] = p[i]


def hermite_weights(xi):
    """Cubic Hermite basis at xi (k,): (h00, h10, h01, h11), each (k,)."""
    x2 = xi * xi
    x3 = x2 * xi
    return 2 * x3 - 3 * x2 + 1, x3 - 2 * x2 + xi, 3 * x2 - 2 * x3, x3 - x2


# ----------------------------------------------------------------------------- environment
class Environment:
    """Tube (optional) and obstacles, with :meth:`query` for contact detection."""

    def __init__(self, tube: Tube | None, obstacles: list[ObstacleSpec], name: str = "",
                 description: str = "", spec: EnvironmentSpec | None = None):
        self.tube = tube
        self._obstacles = [_Obstacle(o) for o in obstacles]
        # All spheres are tested in one vectorised pass (environments may hold many).
        sph = [i for i, o in enumerate(self._obstacles) if o.kind == "sphere"]
        self._sphere_ids = np.array(sph, int)
        self._sphere_c = np.array([self._obstacles[i].center for i in sph]).reshape(-1, 3)
        self._sphere_c2 = np.einsum("ij,ij->i", self._sphere_c, self._sphere_c)
        self._sphere_r = np.array([self._obstacles[i].radius for i in sph])
        self._others = [(i, o) for i, o in enumerate(self._obstacles) if o.kind != "sphere"]
        self._capsules = [(i, o) for i, o in enumerate(self._obstacles) if o.kind == "capsule"]
        self._sphere_k = np.array([self._obstacles[i].stiffness for i in sph])
        self.obstacle_specs = list(obstacles)
        self.friction = np.array([0.0 if tube is None else tube.friction]
                                 + [float(o.friction) for o in obstacles])
        self.name = name
        self.description = description
        self.spec = spec

    @classmethod
    def from_spec(cls, spec: EnvironmentSpec) -> "Environment":
        tube = Tube.from_spec(spec.tube) if spec.tube is not None else None
        return cls(tube, spec.obstacles, spec.name, spec.description, spec)

    @property
    def centreline(self) -> Centreline | None:
        """The tube's centreline (the default desired trajectory), or None without a tube."""
        return None if self.tube is None else self.tube.centreline

    @property
    def frictional(self) -> bool:
        """Whether any wall or obstacle has a Coulomb coefficient > 0 (``friction[source]``:
        the coefficient of a contact's source, 0 = tube, 1 + i = obstacle i)."""
        return bool(np.any(self.friction > 0.0))

    @property
    def has_point_obstacles(self) -> bool:
        """Whether there are spheres or capsules (see :meth:`query_segments`)."""
        return bool(len(self._sphere_ids) or self._capsules)

    def query(self, points, radii, margin: float, tube_s_hint=None, tube_window=None,
              point_obstacles: bool = True) -> ContactQuery:
        """Contact candidates of catheter spheres (``points`` (n, 3) m, ``radii`` scalar or
        (n,) m) whose gap to the environment is below ``margin`` (m).

        ``tube_s_hint`` / ``tube_window`` (m) restrict the tube's nearest-centreline search to
        an arc-length window (see :meth:`Centreline.closest`); by default the whole
        centreline is searched (unambiguous inside the tube, whose radius is below the
        centreline's radius of curvature). ``point_obstacles=False`` leaves spheres and
        capsules out (for a caller that queries them by segment, :meth:`query_segments`).
        """
        x = np.asarray(points, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("points must be finite")
        n = len(x)
        rad = radius_arr(radii, n)
        margin = float(margin)
        parts = []
        if self.tube is not None and n:
            idx, gap, nrm, sp, s = self.tube.query(x, rad, margin, tube_s_hint, tube_window)
            parts.append((idx, gap, nrm, sp, np.full(len(idx), self.tube.stiffness),
                          np.full(len(idx), SOURCE_TUBE), s))
        if len(self._sphere_ids) and n and point_obstacles:
            # Screen all point-sphere pairs with |x - c|^2 = |x|^2 + |c|^2 - 2 x.c (one matrix
            # product; its rounding, ~eps |x|^2, is far below the 1 nm slack), then evaluate
            # the candidates exactly.
            c = self._sphere_c
            d2 = np.einsum("ij,ij->i", x, x)[:, None] + self._sphere_c2[None] - 2.0 * (x @ c.T)
            reach = (self._sphere_r[None] + rad[:, None] + (margin + 1e-9))
            ip, js = np.nonzero(d2 < reach * reach)
            if len(ip):
                wv = x[ip] - c[js]
                dv = np.sqrt(np.einsum("ij,ij->i", wv, wv))
                gv = dv - self._sphere_r[js] - rad[ip]
                keep = gv < margin
                ip, js, wv, dv, gv = ip[keep], js[keep], wv[keep], dv[keep], gv[keep]
            if len(ip):
                nrm = _unit_rows(wv, dv, np.array([0.0, 0.0, 1.0]))
                parts.append((ip, gv, nrm, x[ip] - wv + self._sphere_r[js, None] * nrm,
                              self._sphere_k[js], 1 + self._sphere_ids[js], np.full(len(ip), np.nan)))
        for i, ob in self._others:
            if ob.kind == "capsule" and not point_obstacles:
                continue
            idx, gap, nrm, sp = ob.query(x, rad, margin)
            if len(idx):
                k = len(idx)
                parts.append((idx, gap, nrm, sp, np.full(k, ob.stiffness), np.full(k, 1 + i),
                              np.full(k, np.nan)))
        if not parts:
            z = np.zeros(0)
            return ContactQuery(np.zeros(0, int), z, np.zeros((0, 3)), np.zeros((0, 3)), z,
                                np.zeros(0, int), z)
        if len(parts) == 1:
            p = parts[0]
            return ContactQuery(p[0], p[1], np.ascontiguousarray(p[2]), p[3], p[4], p[5], p[6])
        cols = [np.concatenate([p[j] for p in parts]) for j in range(7)]
        return ContactQuery(*cols)

    def query_segments(self, a, b, radii, margin: float, tangents=None, lengths=None) -> SegmentQuery:
        """Contact candidates of catheter segments against the spheres and capsules.

        Segment k runs from ``a[k]`` to ``b[k]`` ((k, 3) m, distinct end points), swept by a
        sphere of radius ``radii`` (scalar or (k,) m): per segment and obstacle, the closest
        point of the segment to the obstacle, kept when its gap is below ``margin`` (m).
        With ``tangents`` = (ta, tb) ((k, 3) unit) and ``lengths`` (k,) m, the segment is the
        cubic Hermite curve from a to b with end tangents lengths * ta, lengths * tb
        (:func:`hermite`; the catheter's centreline through its nodes and node frames)
        and the closest point is that of the curve. The normal (unit, the force direction
        on the catheter) is that of the closest pair, normal to the segment or curve where
        the point is inside it, and equals the gap's gradient with respect to the closest
        point; ``xi`` locates it. The tube and planes are not queried here (see :meth:`query`).
        """
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3 or b.shape != a.shape:
            raise ValueError(f"segment end points must have shapes (k, 3), got {a.shape} and {b.shape}")
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError("segment end points must be finite")
        rad = radius_arr(radii, len(a))
        margin = float(margin)
        curve = None
        parts = []
        if len(a):
            mid, half = 0.5 * (a + b), 0.5 * np.sqrt(np.einsum("ij,ij->i", b - a, b - a))
            if tangents is not None:
                ta, tb = (np.asarray(t, dtype=float) for t in tangents)
                ell = radius_arr(lengths, len(a))
                curve = (ta, tb, ell)
                # the curve minus the chord is h10 (ell ta - d) + h11 (ell tb - d), |h| <= 4/27
                d = b - a
                half = half + (4.0 / 27.0) * (np.linalg.norm(ell[:, None] * ta - d, axis=1)
                                              + np.linalg.norm(ell[:, None] * tb - d, axis=1))
            if len(self._sphere_ids):
                # all segment-sphere pairs screened at once with the segments' bounding spheres
                # (|m - c|^2 = |m|^2 + |c|^2 - 2 m.c, as in query)
                d2 = np.einsum("ij,ij->i", mid, mid)[:, None] + self._sphere_c2[None] - 2.0 * (mid @ self._sphere_c.T)
                reach = self._sphere_r[None] + (rad + half + (margin + 1e-9))[:, None]
                ip, js = np.nonzero(d2 < reach * reach)
                if len(ip):
                    cv = None if curve is None else tuple(c[ip] for c in curve)
                    xi, x = _closest_to_points(a[ip], b[ip], self._sphere_c[js], cv)
                    idx, xi, gap, nrm, pt, sp = _closest_pairs(x, self._sphere_c[js], xi, self._sphere_r[js],
                                                               rad[ip], margin, np.array([0.0, 0.0, 1.0]))
                    if len(idx):
                        js = js[idx]
                        parts.append((ip[idx], gap, nrm, sp, self._sphere_k[js], 1 + self._sphere_ids[js],
                                      np.full(len(idx), np.nan), xi, pt))
            for i, ob in self._capsules:
                idx, xi, gap, nrm, pt, sp = ob.query_segments(a, b, rad, margin, curve)
                if len(idx):
                    k = len(idx)
                    parts.append((idx, gap, nrm, sp, np.full(k, ob.stiffness), np.full(k, 1 + i),
                                  np.full(k, np.nan), xi, pt))
        if not parts:
            z = np.zeros(0)
            return SegmentQuery(np.zeros(0, int), z, np.zeros((0, 3)), np.zeros((0, 3)), z,
                                np.zeros(0, int), z, z, np.zeros((0, 3)))
        return SegmentQuery(*[np.concatenate([p[j] for p in parts]) for j in range(9)])


def load_environment(path: str | Path) -> Environment:
    """Load and validate an environment YAML file (raises :class:`ConfigError`)."""
    return Environment.from_spec(load_dataclass(EnvironmentSpec, path))
