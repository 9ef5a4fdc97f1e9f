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
from .centreline import (_NO_BOUNDS, Centreline, CentrelineSpec, _check_direction, _check_vec3,
                         _closest_pieces, _window_bounds)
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

_SPHERE, _CAPSULE, _PLANE = 0, 1, 2      # obstacle kinds in the kernels' tables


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
        self.pieces = centreline.kernel_tables()   # None for a spline centreline
        L = centreline.length
        cap_t = np.array([centreline.tangent(0.0), -centreline.tangent(L)])   # into the tube
        self.kernel_data = (
            np.array([1.0, float(self.pieces is not None), L, float(self.constant_radius), self._grad_max,
                      float(self.open_ends), self.stiffness]),
            (self._ps, self._pr, self._slopes if self._slopes.size else np.zeros(1)),
            (np.array([centreline.point(0.0), centreline.point(L)]), cap_t, np.array([0.0, L])))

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

    def closest_for_kernel(self, x: np.ndarray, bounds):
        """The nearest centreline points of a spline centreline (which has no kernel) as the
        tube kernel takes them: (s, point, tangent, distance, curvature vector, frame normal
        P_z), the last two only where the kernel may read them (else zeros); for a piece
        centreline (closest points found inside the kernel) empty arrays."""
        if self.pieces is not None:
            return _NO_PRE
        b = self.centreline._b
        s, c, t, d = b.closest(x, bounds)
        n = len(x)
        kv = b.evaluate(s, "kappa") if not self.constant_radius else np.zeros((n, 3))
        pz = b.evaluate(s, "normal") if (not self.open_ends or (d.size and d.min() <= 2 * _RHO_ZERO)) \
            else np.zeros((n, 3))
        return (s, np.ascontiguousarray(c), np.ascontiguousarray(t), d, np.ascontiguousarray(kv),
                np.ascontiguousarray(pz))


_NO_PRE = (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
_NO_PIECES = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0),
              np.zeros(0), np.zeros(0, np.bool_), np.zeros(0), np.zeros(0, np.bool_), np.zeros((0, 3)),
              np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
_NO_TUBE = (np.zeros(7), (np.zeros(1), np.zeros(1), np.zeros(1)), (np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2)))


def radius_arr(radii, n: int) -> np.ndarray:
    """Catheter radii as an (n,) array (a scalar applies to every point)."""
    r = np.asarray(radii, dtype=float)
    if r.ndim == 0:
        return np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"radii must be a scalar or have shape ({n},), got {r.shape}")
    return r


# ----------------------------------------------------------------------------- obstacles
def _obstacle_tables(obstacles: list[ObstacleSpec]):
    """The obstacles as the kernels take them: kind (m,) (_SPHERE, _CAPSULE, _PLANE), P (m, 3)
    centre / axis start / plane normal, D (m, 3) capsule axis b - a, radius (m,), |D|^2 (m,),
    stiffness (m,) N/m² (inf = rigid), fallback normal (m, 3) of a point on the centre or
    axis, plane offset n . point (m,)."""
    m = len(obstacles)
    kind = np.zeros(m, np.int64)
    P, D, fb = np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((m, 3))
    r, dd, k, off = np.zeros(m), np.ones(m), np.zeros(m), np.zeros(m)
    for j, o in enumerate(obstacles):
        k[j] = math.inf if o.stiffness is None else float(o.stiffness)
        fb[j] = (0.0, 0.0, 1.0)
        if o.kind == "sphere":
            kind[j], P[j], r[j] = _SPHERE, o.center, o.radius
        elif o.kind == "capsule":
            kind[j], P[j], r[j] = _CAPSULE, o.a, o.radius
            D[j] = np.asarray(o.b, float) - P[j]
            dd[j] = float(D[j] @ D[j])
            fb[j] = _perpendicular(D[j] / math.sqrt(dd[j]))
        else:
            n = np.asarray(o.normal, float)
            kind[j], P[j] = _PLANE, n / np.linalg.norm(n)
            off[j] = float(P[j] @ np.asarray(o.point, float))
    return kind, P, D, r, dd, k, fb, off


# ----------------------------------------------------------------------------- kernels
@njit
def _bisect_right(a, x):
    """np.searchsorted(a, x, side="right") for a sorted a and one x (numba's generic
    searchsorted costs seconds of compilation)."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit
def _interp(s, ps, pr):
    """np.interp(s, ps, pr) for one s."""
    n = ps.shape[0]
    if s <= ps[0]:
        return pr[0]
    if s >= ps[n - 1]:
        return pr[n - 1]
    j = _bisect_right(ps, s) - 1
    return (pr[j + 1] - pr[j]) / (ps[j + 1] - ps[j]) * (s - ps[j]) + pr[j]


@njit
def _piece_vector(s, tab, what, out):
    """The centreline's curvature vector dt/ds (``what`` 0), frame normal P_z (1) or tangent
    (2) at arc length s, on the piece found as :meth:`_PieceCurve._locate` finds it (tables
    ``tab`` from :meth:`Centreline.kernel_tables`), into ``out`` (3,)."""
    s0, arc, E1, E2, N0, V1, R = tab[8], tab[9], tab[10], tab[11], tab[12], tab[13], tab[14]
    j = min(max(_bisect_right(s0, s) - 1, 0), s0.shape[0] - 1)
    psi = (s - s0[j]) / R[j]
    c, sn = np.cos(psi), np.sin(psi)
    for i in range(3):
        if what == 0:
            out[i] = (-c / R[j] * E1[j, i] - sn / R[j] * E2[j, i]) if arc[j] else 0.0
        elif what == 1:
            out[i] = N0[j, i] + V1[j] * c * E1[j, i] + V1[j] * sn * E2[j, i]
        else:
            out[i] = (-sn * E1[j, i] + c * E2[j, i]) if arc[j] else E1[j, i]


@njit
def _tube_rows(x, rad, margin, lo, hi, par, prof, caps, tab, pre, out, k):
    """Rows of the tube's contact candidates of the points ``x`` (n, 3), from row ``k`` of
    the buffers ``out`` = (index, gap, normal, surface point, stiffness, source, s); returns
    the new row count. ``par`` = [has tube, piece centreline, length, constant radius,
    bound of |grad g|, open ends, stiffness]; the nearest centreline points are found here
    for a piece centreline (``tab``) within [lo, hi] (empty: everywhere), else given in
    ``pre`` (Tube.closest_for_kernel). See the module docstring for the gap and normal;
    beyond a closed end the lateral wall is the end's straight extension, and the end caps
    are planes (their rows after the wall's)."""
    n = x.shape[0]
    if par[0] == 0.0 or n == 0:
        return k
    L, constant, grad_max, open_ends, stiff = par[2], par[3] != 0.0, par[4], par[5] != 0.0, par[6]
    ps, pr, slopes = prof
    if par[1] != 0.0:
        s, c, t, d = np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        # A point nearer the centreline than near (m) has g > margin |grad g| (the wall at
        # least the narrowest radius away; 1 nm for round-off): no row, and the nearest
        # point search may stop at any piece that near.
        near = np.empty(n)
        r_min = pr.min()
        for i in range(n):
            near[i] = r_min - rad[i] - margin * grad_max - 1e-9
        _closest_pieces(x, lo, hi, tab[0], tab[1], tab[2], tab[3], tab[4], tab[5], tab[6], tab[7], L, s, c, t, d,
                        near)
    else:
        s, c, t, d = pre[0], pre[1], pre[2], pre[3]
    idx, gap, nrm, sp, stf, src, s_out = out
    w = np.empty(3)
    e = np.empty(3)
    gr = np.empty(3)
    kv = np.empty(3)
    for i in range(n):
        si = s[i]
        for a in range(3):
            w[a] = x[i, a] - c[i, a]
        rho = d[i]
        beyond = False
        if si <= 0.0 or si >= L:    # clamped at an end: beyond it when outside the end cap's plane
            wt = w[0] * t[i, 0] + w[1] * t[i, 1] + w[2] * t[i, 2]
            beyond = (si <= 0.0 and wt < 0.0) or (si >= L and wt > 0.0)
            if beyond:
                if open_ends:
                    continue
                for a in range(3):
                    w[a] -= wt * t[i, a]
                rho = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        r = pr[0] if constant else _interp(si, ps, pr)
        g = r - rho - rad[i]
        if not g < margin * grad_max:   # gap = g / |grad g| < margin needs g < margin |grad g|
            continue
        if rho > _RHO_ZERO:
            for a in range(3):
                e[a] = w[a] / rho
        elif par[1] != 0.0:
            _piece_vector(si, tab, np.int64(1), e)
        else:
            for a in range(3):
                e[a] = pre[5][i, a]
        if constant:
            g_out = g
            for a in range(3):
                gr[a] = -e[a]
        else:
            slope = 0.0   # s is clamped beyond an end: ds/dx = 0
            if not beyond:
                j = _bisect_right(ps, si) - 1
                if 0 <= j < ps.shape[0] - 1:
                    slope = slopes[j]
            if par[1] != 0.0:
                _piece_vector(si, tab, np.int64(0), kv)
            else:
                for a in range(3):
                    kv[a] = pre[4][i, a]
            f = slope / (1.0 - (w[0] * kv[0] + w[1] * kv[1] + w[2] * kv[2]))
            for a in range(3):
                gr[a] = f * t[i, a] - e[a]
            gn = np.sqrt(gr[0] * gr[0] + gr[1] * gr[1] + gr[2] * gr[2])
            g_out = g / gn
            if not g_out < margin:
                continue
            for a in range(3):
                gr[a] /= gn
        idx[k], gap[k], stf[k], src[k], s_out[k] = i, g_out, stiff, SOURCE_TUBE, si
        for a in range(3):
            nrm[k, a] = gr[a]
            sp[k, a] = x[i, a] - w[a] + r * e[a]
        k += 1
    if not open_ends:
        cc, ct, cs = caps
        for end in range(2):
            k = _plane_rows(x, rad, margin, cc[end], ct[end], 0.0, stiff, np.int64(SOURCE_TUBE), cs[end], out, k)
    return k


@njit
def _plane_rows(x, rad, margin, c, normal, offset, stiff, source, s, out, k):
    """Rows, from row k, of the points x (n, 3) whose gap (x - c) . normal - offset - rad to a
    plane is below the margin (normal: unit, the side the catheter stays on); ``s`` is
    their arc length (a tube's end cap) or nan; returns the new row count."""
    idx, gap, nrm, sp, stf, src, s_out = out
    for i in range(x.shape[0]):
        h = (x[i, 0] - c[0]) * normal[0] + (x[i, 1] - c[1]) * normal[1] + (x[i, 2] - c[2]) * normal[2] - offset
        g = h - rad[i]
        if g < margin:
            idx[k], gap[k], stf[k], src[k], s_out[k] = i, g, stiff, source, s
            for a in range(3):
                nrm[k, a] = normal[a]
                sp[k, a] = x[i, a] - h * normal[a]
            k += 1
    return k


@njit
def _pair_row(x, q, r, rad, margin, fb, out, k, i, j, stiff):
    """Row k of the pair (x on the catheter axis, q on an obstacle's axis or centre, of
    radius r) when its gap is below the margin: gap |x - q| - r - rad, normal (x - q) /
    |x - q| (``fb`` at distance 0), surface point q + r n; returns the new row count."""
    w0, w1, w2 = x[0] - q[0], x[1] - q[1], x[2] - q[2]
    dist = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    g = dist - r - rad
    if not g < margin:
        return k
    idx, gap, nrm, sp, stf, src = out[0], out[1], out[2], out[3], out[4], out[5]
    if dist > _RHO_ZERO:
        nrm[k, 0], nrm[k, 1], nrm[k, 2] = w0 / dist, w1 / dist, w2 / dist
    else:
        nrm[k, 0], nrm[k, 1], nrm[k, 2] = fb[0], fb[1], fb[2]
    for a in range(3):
        sp[k, a] = q[a] + r * nrm[k, a]
    idx[k], gap[k], stf[k], src[k] = i, g, stiff, 1 + j
    return k + 1


@njit
def _obstacle_rows(x, rad, margin, obs, point_obstacles, out, k):
    """Rows of the obstacles' candidates of the points x (n, 3) from row k (``out`` as in
    :func:`_tube_rows`): all spheres by point, then the other obstacles in their order
    (capsules only with ``point_obstacles``); returns the new row count."""
    kind, P, D, R, DD, K, FB, OFF = obs
    n, m = x.shape[0], kind.shape[0]
    q = np.empty(3)
    origin = np.zeros(3)
    if point_obstacles:
        for i in range(n):
            for j in range(m):
                if kind[j] == _SPHERE:
                    k = _pair_row(x[i], P[j], R[j], rad[i], margin, FB[j], out, k, i, j, K[j])
    for j in range(m):
        if kind[j] == _CAPSULE and point_obstacles:
            for i in range(n):
                u = ((x[i, 0] - P[j, 0]) * D[j, 0] + (x[i, 1] - P[j, 1]) * D[j, 1]
                     + (x[i, 2] - P[j, 2]) * D[j, 2]) / DD[j]
                u = min(max(u, 0.0), 1.0)
                for a in range(3):
                    q[a] = P[j, a] + u * D[j, a]
                k = _pair_row(x[i], q, R[j], rad[i], margin, FB[j], out, k, i, j, K[j])
        elif kind[j] == _PLANE:
            k = _plane_rows(x, rad, margin, origin, P[j], OFF[j], K[j], 1 + j, np.nan, out, k)
    return k


@njit
def _point_buffers(n, tube_par, n_obstacles):
    """Row buffers (index, gap, normal, surface point, stiffness, source, s) large enough for
    every candidate of n points."""
    cap = n * (n_obstacles + (0 if tube_par[0] == 0.0 else (1 if tube_par[5] != 0.0 else 3)))
    s = np.empty(cap)
    s[:] = np.nan
    return (np.empty(cap, np.int64), np.empty(cap), np.empty((cap, 3)), np.empty((cap, 3)), np.empty(cap),
            np.empty(cap, np.int64), s)


@njit
def query_points_kernel(x, rad, margin, lo, hi, tube, tab, pre, obs, point_obstacles):
    """:meth:`Environment.query` (tube rows, then obstacle rows): the row count and the
    buffers (index, gap, normal, surface point, stiffness, source, s)."""
    out = _point_buffers(x.shape[0], tube[0], obs[0].shape[0])
    k = _tube_rows(x, rad, margin, lo, hi, tube[0], tube[1], tube[2], tab, pre, out, np.int64(0))
    k = _obstacle_rows(x, rad, margin, obs, point_obstacles, out, k)
    return k, out


@njit
def hermite_weights(xi):
    """Cubic Hermite basis (h00, h10, h01, h11) at xi (a number, or an array: each of the
    same shape); the curve is h00 a + h10 ell t_a + h01 b + h11 ell t_b."""
    x2 = xi * xi
    x3 = x2 * xi
    return 2 * x3 - 3 * x2 + 1, x3 - 2 * x2 + xi, 3 * x2 - 2 * x3, x3 - x2


@njit
def _hermite_point(a, b, ta, tb, ell, xi, out, order):
    """x (order 0), dx/dxi (1) or d2x/dxi2 (2) of the cubic Hermite curve from a to b with
    end tangents ell ta, ell tb, at xi, into ``out`` (3,)."""
    x2 = xi * xi
    if order == 0:
        w0, w1, w2, w3 = hermite_weights(xi)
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
def _curve_newton(a, b, ta, tb, ell, z, centre, A, d, dd, iterations, x):
    """Closest point of the cubic Hermite curve x(xi) (:func:`_hermite_point`) by Newton
    from ``z`` on f(xi) = (x - q) . P x' = 0, the stationarity of 1/2 |P (x(xi) - q)|^2, xi
    kept in [0, 1]: q = ``centre`` (3,) with P = I when ``dd`` = 0, else the point of the
    axis segment A + u d nearest x, with P the projector normal to the axis while that point
    is inside the segment (else the end point and P = I). f' = x' . P x' + (x - q) . P x'' > 0
    while the curve's radius of curvature exceeds the distance (no wrapping). Iterates until
    the step is below 1e-12 (at most ``iterations``). Returns xi; the point into x (3,)."""
    p1 = np.empty(3)
    p2 = np.empty(3)
    w = np.empty(3)
    for _ in range(iterations):
        _hermite_point(a, b, ta, tb, ell, z, x, np.int64(0))
        _hermite_point(a, b, ta, tb, ell, z, p1, np.int64(1))
        _hermite_point(a, b, ta, tb, ell, z, p2, np.int64(2))
        q1 = q2 = 0.0     # projections of x', x'' on the axis while it is the nearest feature
        if dd == 0.0:
            for i in range(3):
                w[i] = x[i] - centre[i]
        else:
            u = ((x[0] - A[0]) * d[0] + (x[1] - A[1]) * d[1] + (x[2] - A[2]) * d[2]) / dd
            uc = min(max(u, 0.0), 1.0)
            for i in range(3):
                w[i] = x[i] - A[i] - uc * d[i]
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
    _hermite_point(a, b, ta, tb, ell, z, x, np.int64(0))
    return z


@njit
def query_segments_kernel(a, b, rad, margin, ta, tb, ell, obs):
    """:meth:`Environment.query_segments` for the segments a_k b_k (k, 3), or with ``ell``
    of length k the Hermite curves with end tangents ell ta, ell tb: the row count and the
    buffers (index, gap, normal, surface point, stiffness, source, xi, point), sphere rows
    by segment first, then each capsule's."""
    kind, P, D, R, DD, K, FB = obs[0], obs[1], obs[2], obs[3], obs[4], obs[5], obs[6]
    ns, m = a.shape[0], kind.shape[0]
    curve = ell.shape[0] == ns
    cap = ns * m
    out = (np.empty(cap, np.int64), np.empty(cap), np.empty((cap, 3)), np.empty((cap, 3)), np.empty(cap),
           np.empty(cap, np.int64))
    xis = np.empty(cap)
    pts = np.empty((cap, 3))
    x = np.empty(3)
    q = np.empty(3)
    d1 = np.empty(3)
    k = np.int64(0)   # (not a literal: typing would compile _pair_row for it too)
    for s in range(ns):    # spheres, screened with the segment's bounding sphere
        half2 = 0.0
        for i in range(3):
            d1[i] = b[s, i] - a[s, i]
            half2 += d1[i] * d1[i]
        aa = half2
        half = 0.5 * np.sqrt(half2)
        if curve:   # the curve minus the chord is h10 (ell ta - d) + h11 (ell tb - d), |h| <= 4/27
            ea = eb = 0.0
            for i in range(3):
                ea += (ell[s] * ta[s, i] - d1[i]) ** 2
                eb += (ell[s] * tb[s, i] - d1[i]) ** 2
            half += (4.0 / 27.0) * (np.sqrt(ea) + np.sqrt(eb))
        for j in range(m):
            if kind[j] != _SPHERE:
                continue
            dm = 0.0
            for i in range(3):
                dm += (0.5 * (a[s, i] + b[s, i]) - P[j, i]) ** 2
            reach = R[j] + rad[s] + half + margin + 1e-9
            if not dm < reach * reach:
                continue
            xi = ((P[j, 0] - a[s, 0]) * d1[0] + (P[j, 1] - a[s, 1]) * d1[1] + (P[j, 2] - a[s, 2]) * d1[2]) / aa
            xi = min(max(xi, 0.0), 1.0)
            if curve:
                xi = _curve_newton(a[s], b[s], ta[s], tb[s], ell[s], xi, P[j], P[j], D[j], 0.0, 30, x)
            else:
                for i in range(3):
                    x[i] = a[s, i] + xi * d1[i]
            k1 = _pair_row(x, P[j], R[j], rad[s], margin, FB[j], out, k, s, j, K[j])
            if k1 > k:
                xis[k] = xi
                pts[k] = x
            k = k1
    for j in range(m):
        if kind[j] != _CAPSULE:
            continue
        ee = DD[j]
        for s in range(ns):
            # Closest points of two segments (Ericson, Real-Time Collision Detection, 5.1.9):
            # x = a + xi d1 on the chord, q = A + u d2 on the axis; both lengths are > 0.
            aa = c = bb = f = 0.0
            for i in range(3):
                d1[i] = b[s, i] - a[s, i]
                r = a[s, i] - P[j, i]
                aa += d1[i] * d1[i]
                f += r * D[j, i]
                c += d1[i] * r
                bb += d1[i] * D[j, i]
            den = aa * ee - bb * bb
            xi = 0.0 if den <= 1e-12 * aa * ee else min(max((bb * f - c * ee) / den, 0.0), 1.0)  # parallel: 0
            u = (bb * xi + f) / ee
            if u < 0.0:
                xi = min(max(-c / aa, 0.0), 1.0)
            elif u > 1.0:
                xi = min(max((bb - c) / aa, 0.0), 1.0)
            if curve:   # from the chord's closest point to the curve's
                xi = _curve_newton(a[s], b[s], ta[s], tb[s], ell[s], xi, P[j], P[j], D[j], ee, 30, x)
            else:
                for i in range(3):
                    x[i] = a[s, i] + xi * d1[i]
            u = ((x[0] - P[j, 0]) * D[j, 0] + (x[1] - P[j, 1]) * D[j, 1] + (x[2] - P[j, 2]) * D[j, 2]) / ee
            u = min(max(u, 0.0), 1.0)
            for i in range(3):
                q[i] = P[j, i] + u * D[j, i]
            k1 = _pair_row(x, q, R[j], rad[s], margin, FB[j], out, k, s, j, K[j])
            if k1 > k:
                xis[k] = xi
                pts[k] = x
            k = k1
    return k, out, xis, pts


# ----------------------------------------------------------------------------- environment
class Environment:
    """Tube (optional) and obstacles, with :meth:`query` for contact detection."""

    def __init__(self, tube: Tube | None, obstacles: list[ObstacleSpec], name: str = "",
                 description: str = "", spec: EnvironmentSpec | None = None):
        self.tube = tube
        self.obstacle_specs = list(obstacles)
        self.obstacles = _obstacle_tables(self.obstacle_specs)
        self.tube_data = _NO_TUBE if tube is None else tube.kernel_data
        self.tube_tables = _NO_PIECES if tube is None or tube.pieces is None else tube.pieces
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
        # (a few entries, read every linearisation: Python's any, not numpy's reduction)
        return any(mu > 0.0 for mu in self.friction.tolist())

    @property
    def has_point_obstacles(self) -> bool:
        """Whether there are spheres or capsules (see :meth:`query_segments`)."""
        tables = self.obstacles
        if getattr(self, "_point_tables", None) is not tables:   # (once per obstacle tables)
            self._point_tables, self._point_obstacles = tables, bool(np.any(tables[0] != _PLANE))
        return self._point_obstacles

    def tube_closest(self, x: np.ndarray, bounds=None):
        """What the kernels need of a spline centreline's nearest points (see
        :meth:`Tube.closest_for_kernel`); empty arrays without a tube or for pieces."""
        return _NO_PRE if self.tube is None else self.tube.closest_for_kernel(x, bounds)

    def query(self, points, radii, margin: float, tube_s_hint=None, tube_window=None,
              point_obstacles: bool = True) -> ContactQuery:
        """Contact candidates of catheter spheres (``points`` (n, 3) m, ``radii`` scalar or
        (n,) m) whose gap to the environment is below ``margin`` (m).

        ``tube_s_hint`` / ``tube_window`` (m) restrict the tube's nearest-centreline search to
        an arc-length window (see :meth:`Centreline.closest`); by default the whole
        centreline is searched (unambiguous inside the tube, whose radius is below the
        centreline's radius of curvature). ``point_obstacles=False`` leaves spheres and
        capsules out (for a caller that queries them by segment, :meth:`query_segments`).
        Rows: the tube's (then its end caps'), spheres by point, the other obstacles in
        their order.
        """
        x = np.ascontiguousarray(points, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("points must be finite")
        n = len(x)
        rad = np.ascontiguousarray(radius_arr(radii, n))
        bounds = None
        if self.tube is not None:
            bounds = _window_bounds(n, self.tube.centreline.length, tube_s_hint, tube_window)
        lo, hi = (_NO_BOUNDS, _NO_BOUNDS) if bounds is None else (np.ascontiguousarray(bounds[0]),
                                                                  np.ascontiguousarray(bounds[1]))
        k, out = query_points_kernel(x, rad, float(margin), lo, hi, self.tube_data, self.tube_tables,
                                     self.tube_closest(x, bounds), self.obstacles, bool(point_obstacles))
        return ContactQuery(*(o[:k] for o in out))

    def query_segments(self, a, b, radii, margin: float, tangents=None, lengths=None) -> SegmentQuery:
        """Contact candidates of catheter segments against the spheres and capsules.

        Segment k runs from ``a[k]`` to ``b[k]`` ((k, 3) m, distinct end points), swept by a
        sphere of radius ``radii`` (scalar or (k,) m): per segment and obstacle, the closest
        point of the segment to the obstacle, kept when its gap is below ``margin`` (m).
        With ``tangents`` = (ta, tb) ((k, 3) unit) and ``lengths`` (k,) m, the segment is the
        cubic Hermite curve from a to b with end tangents lengths * ta, lengths * tb
        (the catheter's centreline through its nodes and node frames)
        and the closest point is that of the curve. The normal (unit, the force direction
        on the catheter) is that of the closest pair, normal to the segment or curve where
        the point is inside it, and equals the gap's gradient with respect to the closest
        point; ``xi`` locates it. The tube and planes are not queried here (see :meth:`query`).
        Rows: spheres by segment, then each capsule's by segment.
        """
        a = np.ascontiguousarray(a, dtype=float)
        b = np.ascontiguousarray(b, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3 or b.shape != a.shape:
            raise ValueError(f"segment end points must have shapes (k, 3), got {a.shape} and {b.shape}")
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError("segment end points must be finite")
        rad = np.ascontiguousarray(radius_arr(radii, len(a)))
        if tangents is None:
            ta = tb = np.zeros((0, 3))
            ell = np.zeros(0)
        else:
            ta, tb = (np.ascontiguousarray(t, dtype=float) for t in tangents)
            ell = np.ascontiguousarray(radius_arr(lengths, len(a)))
            if ta.shape != a.shape or tb.shape != a.shape or not (np.isfinite(ta).all() and np.isfinite(tb).all()
                                                                  and np.isfinite(ell).all()):
                raise ValueError(f"segment tangents must be finite with shape {a.shape}, lengths finite")
        k, out, xi, pt = query_segments_kernel(a, b, rad, float(margin), ta, tb, ell, self.obstacles)
        z = np.full(k, np.nan)
        return SegmentQuery(*(o[:k] for o in out), z, xi[:k], pt[:k])


def load_environment(path: str | Path) -> Environment:
    """Load and validate an environment YAML file (raises :class:`ConfigError`)."""
    return Environment.from_spec(load_dataclass(EnvironmentSpec, path))
