"""Arc-length parametrised smooth 3D curves: tube centrelines and desired tip trajectories.

A :class:`Centreline` is built either from *pieces* (straight segments and circular arcs,
joined tangent-continuously, G1) or from *points* (a C2 cubic spline through them,
reparametrised by arc length). All lengths are in metres, angles in radians, positions and
directions in the world frame. Every query is vectorised over arrays of arc lengths ``s``
(clamped to ``[0, length]``) or of query points ``x`` (shape ``(n, 3)``).

Frames: :meth:`Centreline.frames` returns rotation matrices whose columns are
``(P_x, P_y, P_z)`` with ``P_x`` the unit tangent, ``P_z`` a rotation-minimising
(parallel-transported) normal that starts as the component of ``up`` normal to the initial
direction, and ``P_y = P_z × P_x`` (right-handed). For pieces the frame is exact in closed
form (along a circular arc the parallel-transported frame rotates about the arc's binormal);
for splines it is propagated on a fine grid by the double-reflection method and interpolated.

Arc bending directions (``PieceSpec.bend_direction``) are measured about the current tangent
from the current transported normal ``P_z``: 0 bends towards ``P_z``, π away from it, π/2
towards ``-P_y``... i.e. the bending direction is ``cos β P_z + sin β (P_x × P_z)``.
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from pathlib import Path
from typing import Literal

import numpy as np

from ..fem._jit import njit
from ..yamlio import Where, check, load_dataclass

__all__ = ["PieceSpec", "CentrelineSpec", "Centreline", "Closest", "load_centreline"]

_TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------------------- specs
def _check_vec3(value, where: Where, name: str) -> np.ndarray:
    check(len(value) == 3, where, value, f"{name} must have 3 components")
    return np.asarray(value, dtype=float)


def _check_direction(value, where: Where, name: str) -> np.ndarray:
    v = _check_vec3(value, where, name)
    n = float(np.linalg.norm(v))
    check(n > 1e-12, where, value, f"{name} must be a non-zero vector (it is normalised)")
    return v / n


@dataclasses.dataclass
class PieceSpec:
    """One piece of a centreline.

    ``straight``: ``length`` (m, > 0). ``arc``: ``radius`` (m, > 0), ``angle`` (rad, in
    (0, 2π]) and ``bend_direction`` (rad): rotation of the bending direction about the
    current tangent, measured from the current transported normal ``P_z`` (0 = bend towards
    ``P_z``, π = bend away from it).
    """

    kind: Literal["straight", "arc"]
    length: float | None = None
    radius: float | None = None
    angle: float | None = None
    bend_direction: float = 0.0

    def validate(self, where: Where) -> None:
        if self.kind == "straight":
            check(self.length is not None, where.child("length"), self.length,
                  "a straight piece needs a length (m)")
            check(self.length > 0, where.child("length"), self.length, "must be > 0 (m)")
            check(self.radius is None, where.child("radius"), self.radius,
                  "only arc pieces have a radius")
            check(self.angle is None, where.child("angle"), self.angle,
                  "only arc pieces have an angle")
        else:
            check(self.length is None, where.child("length"), self.length,
                  "an arc is given by radius and angle, not length")
            check(self.radius is not None, where.child("radius"), self.radius,
                  "an arc piece needs a radius (m)")
            check(self.radius > 0, where.child("radius"), self.radius, "must be > 0 (m)")
            check(self.angle is not None, where.child("angle"), self.angle,
                  "an arc piece needs an angle (rad)")
            check(0 < self.angle <= _TWO_PI + 1e-12, where.child("angle"), self.angle,
                  "must be in (0, 2π] rad")


@dataclasses.dataclass
class CentrelineSpec:
    """A centreline / trajectory as written in a YAML file.

    Exactly one of ``pieces`` and ``points``.

    * pieces: ``start`` (3, m) and ``direction`` (3, normalised, non-zero) are required.
    * points (each (3,), m, at least 2, no two consecutive equal): a C2 cubic spline through
      them. ``start``, if given, must equal the first point; ``direction``, if given, clamps
      the initial tangent (otherwise natural end conditions).

    ``up`` (3, optional): reference for the initial normal ``P_z`` (its component normal to the
    initial direction); must not be parallel to it. Default: world +z, or world +y when the
    initial direction is within ~25° of ±z.
    """

    start: list[float] | None = None
    direction: list[float] | None = None
    up: list[float] | None = None
    pieces: list[PieceSpec] | None = None
    points: list[list[float]] | None = None

    def validate(self, where: Where) -> None:
        check((self.pieces is None) != (self.points is None), where.child("pieces"),
              "both given" if self.pieces is not None else None,
              "give exactly one of 'pieces' and 'points'")
        d = None
        if self.direction is not None:
            d = _check_direction(self.direction, where.child("direction"), "direction")
        if self.start is not None:
            _check_vec3(self.start, where.child("start"), "start")
        if self.pieces is not None:
            check(self.start is not None, where.child("start"), None,
                  "required with 'pieces' (3 numbers, m)")
            check(d is not None, where.child("direction"), None,
                  "required with 'pieces' (3 numbers)")
            check(len(self.pieces) > 0, where.child("pieces"), self.pieces, "must not be empty")
        else:
            pts = self.points
            check(len(pts) >= 2, where.child("points"), pts, "a spline needs at least 2 points")
            for i, p in enumerate(pts):
                _check_vec3(p, where.child("points").child(i), "each point")
            arr = np.asarray(pts, dtype=float)
            steps = np.linalg.norm(np.diff(arr, axis=0), axis=1)
            for i, st in enumerate(steps):
                check(st > 1e-9, where.child("points").child(i + 1), pts[i + 1],
                      "must differ from the previous point (duplicate consecutive points)")
            if self.start is not None:
                check(np.linalg.norm(arr[0] - np.asarray(self.start, float)) <= 1e-9,
                      where.child("start"), self.start, "must equal points[0] when both are given")
            if d is None:
                d = (arr[1] - arr[0]) / steps[0]
        if self.up is not None:
            u = _check_direction(self.up, where.child("up"), "up")
            check(np.linalg.norm(np.cross(u, d)) > 1e-6, where.child("up"), self.up,
                  "must not be parallel to the initial direction")


def _initial_normal(direction: np.ndarray, up) -> np.ndarray:
    t = direction / np.linalg.norm(direction)
    if up is None:
        up = np.array([0.0, 0.0, 1.0]) if abs(t[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    up = np.asarray(up, dtype=float)
    n = up - np.dot(up, t) * t
    nn = np.linalg.norm(n)
    if nn < 1e-9:
        raise ValueError(f"up {up.tolist()} is parallel to the initial direction {t.tolist()}")
    return n / nn


# ----------------------------------------------------------------------------- results
@dataclasses.dataclass
class Closest:
    """Nearest points on a centreline for ``n`` query points (world frame, m).

    ``s`` (n,) arc length; ``point`` (n, 3); ``tangent`` (n, 3) unit; ``distance`` (n,).
    """

    s: np.ndarray
    point: np.ndarray
    tangent: np.ndarray
    distance: np.ndarray


def _as_s(s, length: float):
    s = np.asarray(s, dtype=float)
    return np.minimum(np.maximum(s.ravel(), 0.0), length), s.shape


def _as_points(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"query points must have shape (n, 3), got {np.shape(x)}")
    if not np.all(np.isfinite(x)):
        raise ValueError("query points must be finite")
    return x


def _window_bounds(n: int, length: float, s_hint, window):
    """Per-point arc-length search interval [lo, hi] (n,), or None for the whole curve."""
    if s_hint is None and window is None:
        return None
    if s_hint is None or window is None:
        raise ValueError("give both s_hint and window, or neither")
    if not window >= 0:
        raise ValueError(f"window must be >= 0 (m), got {window}")
    hint = np.broadcast_to(np.asarray(s_hint, dtype=float), (n,))
    if not np.all(np.isfinite(hint)):
        raise ValueError("s_hint must be finite")
    hint = np.minimum(np.maximum(hint, 0.0), length)
    return np.maximum(hint - window, 0.0), np.minimum(hint + window, length)


# ----------------------------------------------------------------------------- pieces
class _PieceCurve:
    """Straight lines and circular arcs. Piece j, local coordinate q = s - s0[j]:

    line:  point = O + q E1, tangent E1, normal N0
    arc:   ψ = q / R, point = O + R (cos ψ E1 + sin ψ E2),
           tangent = −sin ψ E1 + cos ψ E2, normal = N0 + V1 (cos ψ E1 + sin ψ E2)
    """

    def __init__(self, start, direction, up, pieces: list[PieceSpec]):
        p = np.asarray(start, dtype=float).copy()
        t = np.asarray(direction, dtype=float)
        t = t / np.linalg.norm(t)
        nz = _initial_normal(t, up)
        m = len(pieces)
        self.is_arc = np.zeros(m, bool)
        self.O = np.zeros((m, 3))
        self.E1 = np.zeros((m, 3))
        self.E2 = np.zeros((m, 3))
        self.N0 = np.zeros((m, 3))
        self.V1 = np.zeros(m)
        self.R = np.ones(m)
        self.s0 = np.zeros(m)
        s = 0.0
        for j, pc in enumerate(pieces):
            self.s0[j] = s
            if pc.kind == "straight":
                self.O[j], self.E1[j], self.N0[j] = p, t, nz
                p = p + pc.length * t
                s += pc.length
            else:
                R, th, beta = pc.radius, pc.angle, pc.bend_direction
                d = math.cos(beta) * nz + math.sin(beta) * np.cross(t, nz)
                c = p + R * d
                e1, e2 = -d, t.copy()
                b = np.cross(e1, e2)
                v1, v3 = float(np.dot(nz, e1)), float(np.dot(nz, b))
                self.is_arc[j] = True
                self.O[j], self.E1[j], self.E2[j], self.R[j] = c, e1, e2, R
                self.N0[j], self.V1[j] = v3 * b, v1
                ce, se = math.cos(th), math.sin(th)
                p = c + R * (ce * e1 + se * e2)
                t = -se * e1 + ce * e2
                nz = v3 * b + v1 * (ce * e1 + se * e2)
                t /= np.linalg.norm(t)
                nz /= np.linalg.norm(nz)
                s += R * th
        self.length = s
        self.s1 = np.append(self.s0[1:], s)
        self.radius_min = float(self.R[self.is_arc].min()) if self.is_arc.any() else math.inf
        self._prepare_projection()

    def _prepare_projection(self):
        """Per-piece tables of the nearest-point kernel, lines first, then arcs (the order
        in which ties are resolved). Local coordinates: lines q from O along E1; arcs psi
        from the arc's middle in the basis (e1m, e2m), psi in [-h, h], h half the angle."""
        line = np.flatnonzero(~self.is_arc)
        arc = np.flatnonzero(self.is_arc)
        col = np.concatenate([line, arc])
        m = len(col)
        self._kO = np.ascontiguousarray(self.O[col])
        self._kD1 = np.zeros((m, 3))   # lines: E1; arcs: e1m
        self._kD2 = np.zeros((m, 3))   # arcs: e2m
        self._kR = np.where(self.is_arc, self.R, 1.0)[col].astype(float)
        self._kH = np.zeros(m)
        self._kS0 = self.s0[col].astype(float)
        self._kL = (self.s1 - self.s0)[col].astype(float)
        self._kArc = self.is_arc[col].copy()
        for c, j in enumerate(col):
            E1, E2 = self.E1[j], self.E2[j]
            if not self.is_arc[j]:
                self._kD1[c] = E1
            else:
                h = 0.5 * (self.s1[j] - self.s0[j]) / self.R[j]
                self._kH[c] = h
                self._kD1[c] = math.cos(h) * E1 + math.sin(h) * E2
                self._kD2[c] = -math.sin(h) * E1 + math.cos(h) * E2
        # project1: the frame's piece tables in curve order
        self._frame_tables = (self.s0.astype(float), self.is_arc.astype(np.bool_), np.ascontiguousarray(self.E1, float),
                              np.ascontiguousarray(self.E2, float), np.ascontiguousarray(self.N0, float),
                              self.V1.astype(float), self.R.astype(float))
        # frame1: plain floats per piece (the projection's one-point path)
        self._s0_list = [float(v) for v in self.s0]
        self._frame_pieces = [(bool(self.is_arc[j]), tuple(map(float, self.E1[j])), tuple(map(float, self.E2[j])),
                               tuple(map(float, self.N0[j])), float(self.V1[j]), float(self.R[j]), float(self.s0[j]))
                              for j in range(len(self.s0))]

    def closest1(self, x, lo: float, hi: float):
        """:meth:`closest` for one point (3,) within the arc-length window [lo, hi] (the
        whole curve: [0, length]): (s, point) as (float, (3,) array)."""
        s, point, _, _ = self.closest(np.asarray(x, dtype=float).reshape(1, 3),
                                      (np.array([float(lo)]), np.array([float(hi)])))
        return float(s[0]), point[0]

    def project1(self, x: np.ndarray, lo: float, hi: float):
        """:func:`_project_kernel` for one validated point (3,) and the window [lo, hi]."""
        return _project_kernel(x, lo, hi, self._kO, self._kD1, self._kD2, self._kR, self._kH, self._kS0,
                               self._kL, self._kArc, self.length, *self._frame_tables)

    def plane_space1(self, W, d, lam, lo: float, hi: float, W2, d2):
        """:func:`_plane_space_kernel` for validated C-contiguous float arrays and the
        window [lo, hi]."""
        return _plane_space_kernel(W, d, lam, lo, hi, self._kO, self._kD1, self._kD2, self._kR, self._kH,
                                   self._kS0, self._kL, self._kArc, self.length, *self._frame_tables, W2, d2)

    def frame1(self, s: float) -> np.ndarray:
        """The frame (3, 3) at one arc length in [0, length]: the arithmetic of :meth:`_eval`
        for the tangent and normal in plain floats, the piece located once (by bisect, as
        :meth:`_locate`)."""
        j = min(max(bisect.bisect_right(self._s0_list, s) - 1, 0), len(self._s0_list) - 1)
        arc, E1, E2, N0, v, R, s0 = self._frame_pieces[j]
        psi = (s - s0) / R  # (lines: R = 1)
        c, sn = math.cos(psi), math.sin(psi)
        g1, g2 = (-sn, c) if arc else (1.0, 0.0)
        t = [g1 * E1[i] + g2 * E2[i] for i in range(3)]
        nz = [N0[i] + (v * c) * E1[i] + (v * sn) * E2[i] for i in range(3)]
        return np.array([[t[0], nz[1] * t[2] - nz[2] * t[1], nz[0]],      # ny = nz x t
                         [t[1], nz[2] * t[0] - nz[0] * t[2], nz[1]],
                         [t[2], nz[0] * t[1] - nz[1] * t[0], nz[2]]])

    # -- evaluation on a known piece
    def _locate(self, s):
        j = np.searchsorted(self.s0, s, side="right") - 1
        return np.minimum(np.maximum(j, 0), len(self.s0) - 1)

    def _eval(self, j, q, what):
        arc = self.is_arc[j]
        R = self.R[j]
        psi = q / R
        c, sn = np.cos(psi), np.sin(psi)
        E1, E2 = self.E1[j], self.E2[j]
        if what == "point":
            f1 = np.where(arc, R * c, q)
            f2 = np.where(arc, R * sn, 0.0)
            return self.O[j] + f1[:, None] * E1 + f2[:, None] * E2
        if what == "tangent":
            g1 = np.where(arc, -sn, 1.0)
            g2 = np.where(arc, c, 0.0)
            return g1[:, None] * E1 + g2[:, None] * E2
        if what == "kappa":  # curvature vector dt/ds
            h1 = np.where(arc, -c / R, 0.0)
            h2 = np.where(arc, -sn / R, 0.0)
            return h1[:, None] * E1 + h2[:, None] * E2
        if what == "normal":
            v = self.V1[j]
            return self.N0[j] + (v * c)[:, None] * E1 + (v * sn)[:, None] * E2
        raise AssertionError(what)

    def evaluate(self, s, what):
        j = self._locate(s)
        return self._eval(j, s - self.s0[j], what)

    def curvature(self, s):
        j = self._locate(s)
        return np.where(self.is_arc[j], 1.0 / self.R[j], 0.0)

    # -- projection
    def closest(self, x, bounds):
        """Exact nearest point over all pieces (see :func:`_closest_pieces`); ``bounds``:
        None or the arc-length window (lo, hi) of every point."""
        n = len(x)
        s, point, tangent, dist = np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        if bounds is None:
            lo = hi = _NO_BOUNDS
        else:
            lo = np.ascontiguousarray(bounds[0], dtype=float)
            hi = np.ascontiguousarray(bounds[1], dtype=float)
        _closest_pieces(np.ascontiguousarray(x, dtype=float), lo, hi, self._kO, self._kD1, self._kD2, self._kR,
                        self._kH, self._kS0, self._kL, self._kArc, self.length, s, point, tangent, dist, _NO_BOUNDS)
        return s, point, tangent, dist


_NO_BOUNDS = np.empty(0)


@njit
def _closest_pieces(x, lo, hi, O, D1, D2, R, H, S0, L, arc, length, s_out, p_out, t_out, d_out, near):
    """Nearest points on a curve of lines and circular arcs to the points ``x`` (n, 3).

    Lines: q = clip((x - O).E1, 0, L). Arcs, in the plane basis (e1m, e2m) centred on the
    arc's middle: phi = atan2(b, a), psi = clip(phi, -h, h) (exact: the squared distance
    |x - O|^2 + R^2 - 2 R r cos(phi - psi) is unimodal in psi on the circle); with a
    window [lo, hi] (``lo`` of length n, else none), the window's ends within the piece
    bound q or psi, an arc's nearer end on the circle taken when phi is outside. The first
    piece at the smallest distance wins; s is clamped to [0, length].

    An arc is skipped (no trigonometry) when its full circle, at squared distance
    (w . (D1 x D2))^2 + (|w_plane| - R)^2 <= that of any point of the arc, is farther than
    the best piece so far by more than round-off (relative 1e-8): a piece that could win or
    tie is always evaluated, so the result is the exhaustive search's, bit for bit.

    ``near`` (n,) m, or empty (none): the search of point i stops at the first piece found
    closer than near[i]; its distance (< near[i]) and s are then those of a point of the
    curve (an arc's, met inside its wedge without trigonometry and without a window: the
    arc's middle s), its point and tangent not meaningful. For the tube's candidates
    (:func:`~.environment._tube_rows`): a point nearer the centreline than near[i] cannot
    touch the wall, and its exact nearest point is not needed."""
    n = x.shape[0]
    m = O.shape[0]
    bounded = lo.shape[0] == n
    early = near.shape[0] == n
    D3 = np.empty((m, 3))   # the arcs' plane normals
    CH, SH = np.cos(H), np.sin(H)   # the arcs' half-angle (wedge test)
    for c in range(m):
        D3[c, 0] = D1[c, 1] * D2[c, 2] - D1[c, 2] * D2[c, 1]
        D3[c, 1] = D1[c, 2] * D2[c, 0] - D1[c, 0] * D2[c, 2]
        D3[c, 2] = D1[c, 0] * D2[c, 1] - D1[c, 1] * D2[c, 0]
    for i in range(n):
        x0, x1, x2 = x[i, 0], x[i, 1], x[i, 2]
        best = np.inf
        stop = near[i] * abs(near[i]) if early else -1.0   # (squared; a negative bound: never)
        bs = 0.0
        bp0 = bp1 = bp2 = bt0 = bt1 = bt2 = 0.0
        for c in range(m):
            qlo, qhi = 0.0, L[c]
            if bounded:
                qlo = max(lo[i] - S0[c], 0.0)
                qhi = min(hi[i] - S0[c], L[c])
                if qhi < qlo:
                    continue        # the window misses this piece
            w0, w1, w2 = x0 - O[c, 0], x1 - O[c, 1], x2 - O[c, 2]
            a = w0 * D1[c, 0] + w1 * D1[c, 1] + w2 * D1[c, 2]
            if not arc[c]:
                q = min(max(a, qlo), qhi)
                p0, p1, p2 = O[c, 0] + q * D1[c, 0], O[c, 1] + q * D1[c, 1], O[c, 2] + q * D1[c, 2]
                t0, t1, t2 = D1[c, 0], D1[c, 1], D1[c, 2]
                sq = S0[c] + q
            else:
                b = w0 * D2[c, 0] + w1 * D2[c, 1] + w2 * D2[c, 2]
                Rc, h = R[c], H[c]
                if best < np.inf or early:   # lower bound: the distance to the whole circle
                    z = w0 * D3[c, 0] + w1 * D3[c, 1] + w2 * D3[c, 2]
                    u = np.sqrt(a * a + b * b) - Rc
                    if z * z + u * u > best * (1.0 + 1e-8) + 1e-30:
                        continue
                    # within the arc's wedge (|phi| < h <= pi/2) the circle's distance is the arc's
                    if z * z + u * u < stop and not bounded and h <= 0.5 * np.pi and \
                            abs(b) * CH[c] < a * SH[c] * (1.0 - 1e-12):
                        best, bs = z * z + u * u, S0[c] + Rc * h
                        break
                phi = np.arctan2(b, a)
                plo, phi_hi = qlo / Rc - h, qhi / Rc - h
                if plo <= phi <= phi_hi:
                    psi = phi
                elif np.cos(plo - phi) >= np.cos(phi_hi - phi):
                    psi = plo
                else:
                    psi = phi_hi
                cs, sn = np.cos(psi), np.sin(psi)
                p0 = O[c, 0] + Rc * (cs * D1[c, 0] + sn * D2[c, 0])
                p1 = O[c, 1] + Rc * (cs * D1[c, 1] + sn * D2[c, 1])
                p2 = O[c, 2] + Rc * (cs * D1[c, 2] + sn * D2[c, 2])
                t0, t1, t2 = cs * D2[c, 0] - sn * D1[c, 0], cs * D2[c, 1] - sn * D1[c, 1], cs * D2[c, 2] - sn * D1[c, 2]
                sq = S0[c] + Rc * (psi + h)
            e0, e1, e2 = x0 - p0, x1 - p1, x2 - p2
            dd = e0 * e0 + e1 * e1 + e2 * e2
            if dd < best:
                best, bs = dd, sq
                bp0, bp1, bp2, bt0, bt1, bt2 = p0, p1, p2, t0, t1, t2
                if dd < stop:
                    break
        s_out[i] = min(max(bs, 0.0), length)
        p_out[i, 0], p_out[i, 1], p_out[i, 2] = bp0, bp1, bp2
        t_out[i, 0], t_out[i, 1], t_out[i, 2] = bt0, bt1, bt2
        d_out[i] = np.sqrt(best)


@njit
def _project_kernel(x, lo, hi, O, D1, D2, R, H, S0, L, arc, length, f_s0, f_arc, f_E1, f_E2, f_N0, f_V1, f_R):
    """One point's projection on a piece curve: its nearest point in the arc-length window
    [lo, hi] (m; :func:`_closest_pieces`), and the rotation-minimising frame there
    (:meth:`_PieceCurve.frame1`'s arithmetic on the piece tables ``f_*``, pieces in curve
    order), the 3D error x - P and its plane part [P_y, P_z]^T (x - P).
    Returns (s, P (3,), frame (3, 3), error (3,), plane error (2,))."""
    s, P, t, d = np.empty(1), np.empty((1, 3)), np.empty((1, 3)), np.empty(1)
    bl, bh = np.empty(1), np.empty(1)
    bl[0], bh[0] = lo, hi
    _closest_pieces(x.reshape(1, 3), bl, bh, O, D1, D2, R, H, S0, L, arc, length, s, P, t, d, np.empty(0))
    sv = min(max(s[0], 0.0), length)
    j = 0   # the last piece starting at or before sv (= bisect_right - 1, clipped to the pieces)
    for k in range(1, f_s0.shape[0]):
        if f_s0[k] <= sv:
            j = k
    psi = (sv - f_s0[j]) / f_R[j]  # (lines: R = 1)
    c, sn = np.cos(psi), np.sin(psi)
    g1, g2 = (-sn, c) if f_arc[j] else (1.0, 0.0)
    v = f_V1[j]
    tv = np.empty(3)
    nz = np.empty(3)
    for i in range(3):
        tv[i] = g1 * f_E1[j, i] + g2 * f_E2[j, i]
        nz[i] = f_N0[j, i] + (v * c) * f_E1[j, i] + (v * sn) * f_E2[j, i]
    F = np.empty((3, 3))
    for i in range(3):
        F[i, 0] = tv[i]
        F[i, 2] = nz[i]
    F[0, 1] = nz[1] * tv[2] - nz[2] * tv[1]     # ny = nz x t
    F[1, 1] = nz[2] * tv[0] - nz[0] * tv[2]
    F[2, 1] = nz[0] * tv[1] - nz[1] * tv[0]
    Pv = P[0].copy()
    e3 = np.empty(3)
    for i in range(3):
        e3[i] = x[i] - Pv[i]
    e2 = np.empty(2)
    for k in range(2):
        e2[k] = F[0, k + 1] * e3[0] + F[1, k + 1] * e3[1] + F[2, k + 1] * e3[2]
    return s[0], Pv, F, e3, e2


@njit
def _plane_rows(W, d, F, P, W2, d2):
    """Rows (m, n) ``W`` and values (m,) ``d`` whose first 3 are the world tip's, in the
    plane of the frame ``F`` (3, 3) at the trajectory point ``P`` (3,) (eqs. 5-7 in plane
    coordinates): W2 (m - 1, n) = [F[:, 1:3]^T W[:3]; W[3:]], d2 (m - 1,) = [F[:, 1:3]^T
    (d[:3] - P); d[3:]]. Returns (max |W2|, whether every entry of W2 and d2 is finite)."""
    m, n = W.shape
    wmax = 0.0
    ok = True
    for k in range(2):
        a, b, c = F[0, k + 1], F[1, k + 1], F[2, k + 1]
        for j in range(n):
            v = a * W[0, j] + b * W[1, j] + c * W[2, j]
            W2[k, j] = v
            u = abs(v)
            ok = ok and u < np.inf
            wmax = max(wmax, u)
        v = a * (d[0] - P[0]) + b * (d[1] - P[1]) + c * (d[2] - P[2])
        d2[k] = v
        ok = ok and abs(v) < np.inf
    for i in range(3, m):
        for j in range(n):
            v = W[i, j]
            W2[i - 1, j] = v
            u = abs(v)
            ok = ok and u < np.inf
            wmax = max(wmax, u)
        d2[i - 1] = d[i]
        ok = ok and abs(d[i]) < np.inf
    return wmax, ok


@njit
def _tip_rows(W, d, lam, x):
    """x (3,) = d[:3] + W[:3] @ lam: the tip the rows predict for the forces ``lam``."""
    for i in range(3):
        acc = 0.0
        for j in range(lam.shape[0]):
            acc += W[i, j] * lam[j]
        x[i] = d[i] + acc


@njit
def _plane_space_kernel(W, d, lam, lo, hi, O, D1, D2, R, H, S0, L, arc, length, f_s0, f_arc, f_E1, f_E2, f_N0,
                        f_V1, f_R, W2, d2):
    """:meth:`Projection.plane_space` on a piece curve: the predicted tip
    (:func:`_tip_rows`), its projection in [lo, hi] (:func:`_project_kernel`) and the rows
    in its plane (:func:`_plane_rows`). Returns (tip, s, P, frame, error, plane error,
    max |W2|, all finite)."""
    x = np.empty(3)
    _tip_rows(W, d, lam, x)
    s, P, F, e3, e2 = _project_kernel(x, lo, hi, O, D1, D2, R, H, S0, L, arc, length, f_s0, f_arc, f_E1, f_E2,
                                      f_N0, f_V1, f_R)
    wmax, ok = _plane_rows(W, d, F, P, W2, d2)
    return x, s, P, F, e3, e2, wmax, ok


# ----------------------------------------------------------------------------- spline
class _SplineCurve:
    """C2 cubic spline through points (chord-length parameter u), with a dense arc-length
    table s(u) and its inverse u(s) as cubic Hermite interpolants."""

    def __init__(self, points, direction, up, sample_spacing=2e-4):
        # (imported here: scipy.interpolate and scipy.spatial cost ~0.4 s of CPU to import,
        # which a run on piece centrelines, the shipped tubes, does not need)
        from scipy.interpolate import CubicHermiteSpline, CubicSpline
        from scipy.spatial import cKDTree
        pts = np.asarray(points, dtype=float)
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        if direction is not None:
            d0 = np.asarray(direction, float)
            d0 = d0 / np.linalg.norm(d0)
            bc = ((1, d0), (2, np.zeros(3)))
        else:
            bc = "natural"
        self.cs = CubicSpline(u, pts, bc_type=bc, axis=0)
        self.d1, self.d2 = self.cs.derivative(1), self.cs.derivative(2)
        # arc-length table: 32 sub-intervals per knot span, 5-point Gauss-Legendre on each
        nsub = 32
        ug = np.concatenate([np.linspace(u[i], u[i + 1], nsub + 1)[:-1] for i in range(len(u) - 1)]
                            + [u[-1:]])
        gx, gw = np.polynomial.legendre.leggauss(5)
        h = np.diff(ug)
        mid = 0.5 * (ug[:-1] + ug[1:])
        uq = mid[:, None] + 0.5 * h[:, None] * gx[None, :]
        speed_q = np.linalg.norm(self.d1(uq.ravel()), axis=1).reshape(uq.shape)
        ds = 0.5 * h * (speed_q @ gw)
        S = np.concatenate([[0.0], np.cumsum(ds)])
        speed = np.linalg.norm(self.d1(ug), axis=1)
        if speed_q.min() <= 1e-9 or speed.min() <= 1e-9:
            raise ValueError("spline through these points has a cusp (zero speed)")
        self.length = float(S[-1])
        self.u_of_s = CubicHermiteSpline(S, ug, 1.0 / speed)
        # dense samples for candidate search
        M = min(max(math.ceil(self.length / sample_spacing), 200), 50000) + 1
        self.h = self.length / (M - 1)
        self.s_samp = np.linspace(0.0, self.length, M)
        self.x_samp = self.cs(self.u_of_s(self.s_samp))
        self.tree = cKDTree(self.x_samp)
        kap = np.linalg.norm(self._derivs(self.s_samp)[2], axis=1)
        self.radius_min = float(1.0 / kap.max()) if kap.max() > 0 else math.inf
        # rotation-minimising frame by double reflection (Wang et al. 2008) on a grid
        Mf = min(M, 4001)
        self.s_fr = np.linspace(0.0, self.length, Mf)
        xs = self.cs(self.u_of_s(self.s_fr))
        ts = self._derivs(self.s_fr)[1]
        r = np.empty((Mf, 3))
        r[0] = _initial_normal(ts[0], up)
        for i in range(Mf - 1):
            v1 = xs[i + 1] - xs[i]
            c1 = v1 @ v1
            rL = r[i] - (2.0 / c1) * (v1 @ r[i]) * v1
            tL = ts[i] - (2.0 / c1) * (v1 @ ts[i]) * v1
            v2 = ts[i + 1] - tL
            c2 = v2 @ v2
            ri = rL - (2.0 / c2) * (v2 @ rL) * v2 if c2 > 1e-30 else rL
            ri = ri - (ri @ ts[i + 1]) * ts[i + 1]
            r[i + 1] = ri / np.linalg.norm(ri)
        self.r_fr = r

    def _derivs(self, s):
        uu = self.u_of_s(s)
        x, d1, d2 = self.cs(uu), self.d1(uu), self.d2(uu)
        sp = np.linalg.norm(d1, axis=1)
        t = d1 / sp[:, None]
        kv = (d2 - np.einsum("ij,ij->i", d2, t)[:, None] * t) / (sp * sp)[:, None]
        return x, t, kv

    def evaluate(self, s, what):
        if what == "normal":
            nrm = np.stack([np.interp(s, self.s_fr, self.r_fr[:, k]) for k in range(3)], axis=1)
            t = self._derivs(s)[1]
            nrm -= np.einsum("ij,ij->i", nrm, t)[:, None] * t
            return nrm / np.linalg.norm(nrm, axis=1)[:, None]
        x, t, kv = self._derivs(s)
        return {"point": x, "tangent": t, "kappa": kv}[what]

    def curvature(self, s):
        return np.linalg.norm(self._derivs(s)[2], axis=1)

    def closest(self, x, bounds):
        n = len(x)
        if bounds is None:
            _, k = self.tree.query(x)
            lo_b, hi_b = np.zeros(n), np.full(n, self.length)
        else:
            lo_b, hi_b = bounds
            ilo = np.ceil(lo_b / self.h - 1e-9).astype(int)
            ihi = np.floor(hi_b / self.h + 1e-9).astype(int)
            ihi = np.maximum(ihi, ilo)
            K = int((ihi - ilo).max()) + 1
            idx = np.minimum(ilo[:, None] + np.arange(K), ihi[:, None])
            idx = np.minimum(np.maximum(idx, 0), len(self.s_samp) - 1)
            d2 = np.sum((self.x_samp[idx] - x[:, None, :]) ** 2, axis=2)
            k = idx[np.arange(n), np.argmin(d2, axis=1)]
        s = np.minimum(np.maximum(self.s_samp[k], lo_b), hi_b)
        blo = np.maximum(s - self.h, lo_b)
        bhi = np.minimum(s + self.h, hi_b)
        for _ in range(8):  # safeguarded Newton on f(s) = (c(s) - x)·t(s)
            c, t, kv = self._derivs(s)
            w = c - x
            f = np.einsum("ij,ij->i", w, t)
            fp = 1.0 + np.einsum("ij,ij->i", w, kv)
            fp = np.where(fp > 0.1, fp, 1.0)
            s_new = np.minimum(np.maximum(s - f / fp, blo), bhi)
            if np.max(np.abs(s_new - s)) < 1e-13:
                s = s_new
                break
            s = s_new
        c, t, _ = self._derivs(s)
        return s, c, t, np.linalg.norm(x - c, axis=1)


# ----------------------------------------------------------------------------- public
class Centreline:
    """A smooth, arc-length parametrised 3D curve (world frame, m).

    Build with :meth:`from_spec`, :meth:`straight`, :meth:`from_pieces` or
    :meth:`from_points`. Arc-length arguments are clamped to ``[0, length]``; a scalar ``s``
    gives a (3,) vector, an array of shape S gives S + (3,).
    """

    def __init__(self, backend, spec: CentrelineSpec | None = None):
        self._b = backend
        self.spec = spec

    # constructors
    @classmethod
    def from_spec(cls, spec: CentrelineSpec) -> "Centreline":
        if spec.pieces is not None:
            return cls(_PieceCurve(spec.start, spec.direction, spec.up, spec.pieces), spec)
        return cls(_SplineCurve(spec.points, spec.direction, spec.up), spec)

    @classmethod
    def from_pieces(cls, start, direction, pieces: list[PieceSpec], up=None) -> "Centreline":
        spec = CentrelineSpec(start=list(map(float, start)), direction=list(map(float, direction)),
                              up=None if up is None else list(map(float, up)), pieces=list(pieces))
        spec.validate(Where("<Centreline.from_pieces>"))
        for i, p in enumerate(spec.pieces):
            p.validate(Where("<Centreline.from_pieces>", f"pieces[{i}]"))
        return cls.from_spec(spec)

    @classmethod
    def from_points(cls, points, direction=None, up=None) -> "Centreline":
        spec = CentrelineSpec(points=np.asarray(points, float).tolist(),
                              direction=None if direction is None else list(map(float, direction)),
                              up=None if up is None else list(map(float, up)))
        spec.validate(Where("<Centreline.from_points>"))
        return cls.from_spec(spec)

    @classmethod
    def straight(cls, start, direction, length: float, up=None) -> "Centreline":
        return cls.from_pieces(start, direction, [PieceSpec("straight", length=float(length))], up)

    # queries
    @property
    def length(self) -> float:
        """Total arc length (m)."""
        return self._b.length

    @property
    def min_radius_of_curvature(self) -> float:
        """Smallest radius of curvature (m; inf for a straight curve; sampled for splines)."""
        return self._b.radius_min

    def _vec(self, s, what):
        ss, shape = _as_s(s, self.length)
        return self._b.evaluate(ss, what).reshape(shape + (3,))

    def point(self, s) -> np.ndarray:
        """Position c(s) (m)."""
        return self._vec(s, "point")

    def tangent(self, s) -> np.ndarray:
        """Unit tangent dc/ds."""
        return self._vec(s, "tangent")

    def curvature_vector(self, s) -> np.ndarray:
        """dt/ds = κ N (1/m); zero on straight pieces."""
        return self._vec(s, "kappa")

    def curvature(self, s) -> np.ndarray:
        """Curvature κ(s) = |dt/ds| (1/m)."""
        ss, shape = _as_s(s, self.length)
        return self._b.curvature(ss).reshape(shape)

    def frames(self, s) -> np.ndarray:
        """Rotation-minimising frames, shape S + (3, 3), columns (P_x = tangent, P_y, P_z)."""
        ss, shape = _as_s(s, self.length)
        t = self._b.evaluate(ss, "tangent")
        nz = self._b.evaluate(ss, "normal")
        ny = np.cross(nz, t)
        return np.stack([t, ny, nz], axis=-1).reshape(shape + (3, 3))

    def _frame1(self, s: float) -> np.ndarray:
        """``frames(s)`` for one finite arc length (3, 3)."""
        if isinstance(self._b, _PieceCurve):
            return self._b.frame1(min(max(float(s), 0.0), self._b.length))  # (= _as_s)
        return np.asarray(self.frames(s), float)

    def _project1(self, x: np.ndarray, s_hint: float | None, window: float | None):
        """(s, P, frame, x - P, plane error) for one validated finite point (3,) and a
        finite ``s_hint`` (or None with window None): :meth:`_closest1` and
        :meth:`_frame1`, in one compiled call on a piece curve (:func:`_project_kernel`)."""
        if not isinstance(self._b, _PieceCurve):
            s, P = self._closest1(x, s_hint, window)
            frame = self._frame1(s)
            e3 = x - P
            return s, P, frame, e3, frame[:, 1:3].T @ e3
        return self._b.project1(x, *self._window1(s_hint, window))

    def _window1(self, s_hint: float | None, window: float | None) -> tuple[float, float]:
        """The arc-length search interval [lo, hi] (m) of one point: around a finite
        ``s_hint`` (clamped to the curve) by ``window``, or the whole curve (None)."""
        L = self.length
        if s_hint is None:
            return 0.0, L
        hint = min(max(s_hint, 0.0), L)
        return max(hint - window, 0.0), min(hint + window, L)

    def _plane_space1(self, W, d, lam, s_hint: float | None, window: float | None, W2, d2):
        """(tip, (s, P, frame, tip - P, plane error) or None, max |W2|, all finite) for
        C-contiguous float rows ``W`` (m, n), ``d`` (m,) whose first 3 are the world tip's
        and forces ``lam`` (n,): the tip they predict (:func:`_tip_rows`), its
        :meth:`_project1` and the rows in its plane written into W2 (m - 1, n), d2 (m - 1,)
        (:func:`_plane_rows`); one compiled call on a piece curve
        (:func:`_plane_space_kernel`). A non-finite tip (no projection) gives None."""
        if isinstance(self._b, _PieceCurve):
            x, s, P, F, e3, e2, wmax, ok = self._b.plane_space1(W, d, lam, *self._window1(s_hint, window), W2, d2)
            return x, (s, P, F, e3, e2), wmax, ok
        x = np.empty(3)
        _tip_rows(W, d, lam, x)
        if not np.isfinite(x).all():
            return x, None, np.nan, False
        out = self._project1(x, s_hint, window)
        wmax, ok = _plane_rows(W, d, np.ascontiguousarray(out[2], dtype=float), np.ascontiguousarray(out[1], dtype=float),
                               W2, d2)
        return x, out, wmax, ok

    def _closest1(self, x: np.ndarray, s_hint: float | None, window: float | None):
        """``closest(x, s_hint, window)`` for one validated finite point (3,) and a finite
        ``s_hint`` (or None with window None): (s, point) as (float, (3,) array)."""
        L = self.length
        if s_hint is None:
            lo, hi = 0.0, L
        else:
            hint = min(max(s_hint, 0.0), L)  # = np.clip (s_hint finite)
            lo, hi = max(hint - window, 0.0), min(hint + window, L)
        if isinstance(self._b, _PieceCurve):
            return self._b.closest1(x, lo, hi)
        bounds = None if s_hint is None else (np.array([lo]), np.array([hi]))
        s, p, _, _ = self._b.closest(x[None, :], bounds)
        return float(s[0]), p[0].copy()

    def kernel_tables(self):
        """The piece curve's tables as the contact kernels take them (see
        :func:`~.environment._tube_rows`): the nearest-point tables of
        :func:`_closest_pieces` (O, D1, D2, R, H, S0, L, arc; lines first) and the pieces in
        order (s0, is_arc, E1, E2, N0, V1, R); None for a spline."""
        b = self._b
        if not isinstance(b, _PieceCurve):
            return None
        return (b._kO, b._kD1, b._kD2, b._kR, b._kH, b._kS0, b._kL, b._kArc,
                b.s0, b.is_arc, b.E1, b.E2, b.N0, b.V1, b.R)

    def closest(self, x, s_hint=None, window: float | None = None) -> Closest:
        """Nearest points on the curve to query points ``x`` ((n, 3) or (3,), m).

        Exact for pieces (closed form on lines and circular arcs); for splines a dense
        candidate refined by safeguarded Newton iterations. With ``s_hint`` (scalar or (n,))
        and ``window`` (m), only ``[s_hint - window, s_hint + window]`` is searched: use the
        previous step's ``s`` to keep the nearest point continuous along the curve.
        """
        xq = _as_points(x)
        bounds = _window_bounds(len(xq), self.length, s_hint, window)
        s, p, t, d = self._b.closest(xq, bounds)
        return Closest(s=s, point=p, tangent=t, distance=d)


def load_centreline(path: str | Path) -> Centreline:
    """Load a :class:`CentrelineSpec` YAML file (e.g. a desired trajectory) into a Centreline."""
    return Centreline.from_spec(load_dataclass(CentrelineSpec, path))
