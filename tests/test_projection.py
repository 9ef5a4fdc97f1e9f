"""Algorithm 1 (catheter_drake.control.projection) against independent references: brute-force
nearest points on a dense sampling of the curve, finite-difference tangents, hand-made
curves whose branches come close (hairpin), and the definition of the projected rows."""
from __future__ import annotations

import math

import numpy as np
import pytest

from catheter_drake.geometry.centreline import Centreline, PieceSpec
from catheter_drake.fem.constraint_space import ConstraintSpace
from catheter_drake.geometry.environment import load_environment
from catheter_drake.control.projection import Projection, ProjectionFrame

TUBE = "models/environments/paper_rigid_tube.yaml"


@pytest.fixture(scope="module")
def s_curve() -> Centreline:
    return load_environment(TUBE).centreline


def brute_nearest(curve: Centreline, x: np.ndarray, lo: float = 0.0, hi: float | None = None,
                  n: int = 200_001):
    """Nearest point by dense sampling (spacing <= 1 um on the S-tube) then a golden-section
    refinement on the best sample's neighbourhood: independent of Centreline.closest."""
    hi = curve.length if hi is None else hi
    s = np.linspace(lo, hi, n)
    d = np.linalg.norm(curve.point(s) - x, axis=1)
    k = int(np.argmin(d))
    a, b = s[max(k - 1, 0)], s[min(k + 1, n - 1)]
    g = (math.sqrt(5) - 1) / 2
    f = lambda u: float(np.linalg.norm(curve.point(u) - x))
    for _ in range(60):
        c, e = b - g * (b - a), a + g * (b - a)
        if f(c) < f(e):
            b = e
        else:
            a = c
    u = 0.5 * (a + b)
    return u, f(u)


def test_nearest_point_matches_brute_force_on_the_whole_s_curve(s_curve):
    rng = np.random.default_rng(0)
    proj = Projection(s_curve)
    L = s_curve.length
    for s0 in np.linspace(0.0, L, 25):
        # a point inside the 28 mm tube around c(s0), in a random normal direction
        F = s_curve.frames(s0)
        r = 0.012 * rng.random()
        phi = rng.uniform(0, 2 * np.pi)
        x = s_curve.point(s0) + r * (np.cos(phi) * F[:, 1] + np.sin(phi) * F[:, 2])
        x = x + rng.uniform(-2e-3, 2e-3) * F[:, 0]
        s_ref, d_ref = brute_nearest(s_curve, x)
        for hint in (None, s0):
            pf = proj.project(x, hint)
            assert np.linalg.norm(pf.error_3d) == pytest.approx(d_ref, abs=1e-9)
            assert pf.s == pytest.approx(s_ref, abs=1e-6)
            assert np.allclose(pf.P, s_curve.point(pf.s), atol=1e-12)
            assert np.allclose(pf.error_3d, x - pf.P, atol=1e-15)


def test_frame_is_orthonormal_tangent_from_finite_differences_and_error_in_plane(s_curve):
    proj = Projection(s_curve)
    h = 1e-6
    for s0 in np.linspace(0.003, s_curve.length - 0.003, 40):
        F = s_curve.frames(s0)
        x = s_curve.point(s0) + 0.004 * F[:, 1] - 0.007 * F[:, 2]
        pf = proj.project(x, s0)
        R = pf.frame
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
        t_fd = (s_curve.point(pf.s + h) - s_curve.point(pf.s - h)) / (2 * h)
        assert np.allclose(R[:, 0], t_fd / np.linalg.norm(t_fd), atol=1e-8)
        # the nearest point of an interior point: the error is normal to the tangent
        assert abs(R[:, 0] @ pf.error_3d) <= 1e-10
        assert np.allclose(pf.plane, R[:, 1:3].T)
        assert np.allclose(pf.error_2d, [0.004, -0.007], atol=1e-9)
        assert np.allclose(pf.plane.T @ pf.error_2d, pf.error_3d, atol=1e-10)


def test_continuity_along_the_s_curve_and_frames_never_flip(s_curve):
    """A tip wandering inside the tube while advancing 24 um per step (2.4 mm/s at 100 Hz):
    with the previous s as hint, s advances smoothly and consecutive frames stay close."""
    rng = np.random.default_rng(1)
    proj = Projection(s_curve)
    s_true = np.arange(0.0, s_curve.length, 24e-6)
    F = s_curve.frames(s_true)
    wob = 0.01 * np.column_stack([np.sin(40 * s_true), np.cos(25 * s_true)])
    tips = s_curve.point(s_true) + wob[:, :1] * F[:, :, 1] + wob[:, 1:] * F[:, :, 2]
    pf = proj.project(tips[0], None)
    prev = pf
    for k in range(1, len(tips), 7):
        pf = proj.project(tips[k], prev.s)
        assert abs(pf.s - s_true[k]) <= 1e-9 + 0.01 * 0.012 * 40  # |offset| x curvature bound
        assert 0 <= pf.s - prev.s <= 7 * 24e-6 * 2
        # no flips: each column of the frame moves by less than the tangent's rotation
        # over the arc length advanced (curvature <= 1/60 mm)
        dcol = np.linalg.norm(pf.frame - prev.frame, axis=0)
        assert np.all(dcol <= (pf.s - prev.s) / 0.060 * 1.001 + 1e-12)
        prev = pf
    del rng


def hairpin() -> Centreline:
    """Straight 50 mm along +x, a 180-degree arc of radius 8 mm, straight 50 mm back: the
    two legs are 16 mm apart."""
    return Centreline.from_pieces([0, 0, 0], [1, 0, 0], [
        PieceSpec("straight", length=0.05), PieceSpec("arc", radius=0.008, angle=math.pi),
        PieceSpec("straight", length=0.05)], up=[0, 0, 1])


def test_windowed_projection_never_jumps_to_the_other_branch():
    curve = hairpin()
    proj = Projection(curve, window=0.01)
    # the bend goes towards +z (bend_direction 0 = towards P_z = +z): second leg at z = 16 mm
    far_leg_s0 = 0.05 + math.pi * 0.008
    prev = proj.project(np.array([0.0, 0.0, 0.009]), 0.0)  # the tip starts at s = 0
    assert prev.s < 1e-12
    jumped_globally = False
    for x in np.linspace(0.0, 0.04, 400):
        tip = np.array([x, 0.0, 0.009])  # 9 mm from leg 1, 7 mm from leg 2
        pf = proj.project(tip, prev.s)
        s_ref, d_ref = brute_nearest(curve, tip, 0.0, 0.05, 20001)  # restricted to leg 1
        assert pf.s == pytest.approx(s_ref, abs=1e-6)
        assert np.linalg.norm(pf.error_3d) == pytest.approx(0.009, abs=1e-9)
        g = proj.project(tip, None)
        jumped_globally |= g.s > far_leg_s0  # the global search picks the other leg
        prev = pf
    assert jumped_globally


def test_project_kernel_in_a_window_against_brute_force_and_differences(s_curve):
    """The piece curve's one-point kernel (nearest point in [lo, hi] and its frame, one
    compiled call): s and the distance against a dense search restricted to the window,
    P on the curve, P_x the central-difference tangent, an orthonormal right-handed
    frame, the plane error its (P_y, P_z) components of x - P."""
    from catheter_drake.geometry.centreline import _PieceCurve
    b = s_curve._b
    assert isinstance(b, _PieceCurve)
    rng = np.random.default_rng(5)
    L = s_curve.length
    for _ in range(12):
        s0 = rng.uniform(0.0, L)
        x = s_curve.point(s0) + rng.normal(scale=0.006, size=3)
        lo, hi = max(s0 - rng.uniform(0.0, 0.01), 0.0), min(s0 + rng.uniform(0.0, 0.01), L)
        s, P, F, e3, e2 = b.project1(np.ascontiguousarray(x), lo, hi)
        s_ref, d_ref = brute_nearest(s_curve, x, lo, hi, 20001)
        assert s == pytest.approx(s_ref, abs=1e-6) and lo <= s <= hi
        assert np.linalg.norm(x - P) == pytest.approx(d_ref, abs=1e-9)
        assert np.abs(P - s_curve.point(s)).max() <= 1e-12
        h = 1e-6
        a, c = max(s - h, 0.0), min(s + h, L)
        t = (s_curve.point(c) - s_curve.point(a)) / (c - a)
        assert np.abs(F[:, 0] - t / np.linalg.norm(t)).max() <= 1e-6
        assert np.abs(F.T @ F - np.eye(3)).max() <= 1e-12 and np.linalg.det(F) == pytest.approx(1.0)
        np.testing.assert_array_equal(e3, x - P)
        assert np.abs(e2 - [F[:, 1] @ (x - P), F[:, 2] @ (x - P)]).max() <= 1e-17


def test_project_constraint_space_is_the_plane_projection_of_the_effector_rows():
    rng = np.random.default_rng(2)
    W = rng.standard_normal((3 + 4 + 2, 6))
    d = rng.standard_normal(9)
    cs = ConstraintSpace(W, d, 3, 4, 2, rng.standard_normal((2, 3)), np.eye(3)[:2])
    curve = Centreline.straight([0, 0, 0], [0, 1, 0], 0.1)
    pf = Projection(curve).project(np.array([0.01, 0.05, -0.02]), None)
    cs2 = Projection.project_constraint_space(cs, pf)
    Py, Pz = pf.frame[:, 1], pf.frame[:, 2]
    assert cs2.n_e == 2 and (cs2.n_a, cs2.n_c) == (4, 2)
    assert np.allclose(cs2.W[0], Py @ W[:3]) and np.allclose(cs2.W[1], Pz @ W[:3])
    assert np.allclose(cs2.delta_free[:2], [Py @ (d[:3] - pf.P), Pz @ (d[:3] - pf.P)])
    assert np.array_equal(cs2.W[2:], W[3:]) and np.array_equal(cs2.delta_free[2:], d[3:])
    # the projected free rows of a tip at the free position equal its plane error
    tip_free = d[:3]
    assert np.allclose(cs2.delta_free[:2], Projection(curve).project(tip_free, None).plane @ (tip_free - pf.P))
    with pytest.raises(ValueError, match="n_e"):
        Projection.project_constraint_space(cs2, pf)


@pytest.mark.parametrize("kind", ["pieces", "spline"])
def test_plane_space_is_the_projection_of_the_predicted_tip_and_its_rows(s_curve, kind):
    """Projection.plane_space (one compiled call on a piece curve) against its definition:
    the tip d[:3] + W[:3] lam, its nearest point by brute force (windowed), the tangent by
    finite differences, and the rows projected on the plane normal to it."""
    curve = s_curve if kind == "pieces" else Centreline.from_points(s_curve.point(np.linspace(0, s_curve.length, 60)))
    rng = np.random.default_rng(5)
    n_a, n_c, n_t = 4, 3, 2
    W = rng.standard_normal((3 + n_a + n_c + n_t, n_a + n_c + n_t)) * 1e-3
    d = np.concatenate([curve.point(0.07) + [0.0, 0.002, -0.003], rng.standard_normal(n_a + n_c + n_t) * 1e-3])
    cs = ConstraintSpace(W, d, 3, n_a, n_c, rng.standard_normal((n_c, 3)), np.eye(3), n_t=n_t,
                         friction_contacts=np.array([1]), contact_tangents=np.zeros((1, 2, 3)))
    lam = rng.random(n_a + n_c + n_t)
    proj = Projection(curve, window=0.01)
    for hint in (None, 0.068):
        pf, cs2, wmax = proj.plane_space(cs, lam, hint)
        tip = d[:3] + W[:3] @ lam
        lo, hi = (0.0, curve.length) if hint is None else (hint - 0.01, hint + 0.01)
        s_ref, dist = brute_nearest(curve, tip, lo, hi)
        assert abs(pf.s - s_ref) <= 1e-7 and abs(np.linalg.norm(tip - pf.P) - dist) <= 1e-12
        t = (curve.point(pf.s + 1e-6) - curve.point(pf.s - 1e-6)) / 2e-6
        assert np.abs(pf.frame[:, 0] - t / np.linalg.norm(t)).max() <= 1e-6
        Py, Pz = pf.frame[:, 1], pf.frame[:, 2]
        assert abs(Py @ t) <= 1e-6 and abs(Pz @ t) <= 1e-6 and abs(Py @ Pz) <= 1e-12
        assert np.abs(pf.error_3d - (tip - pf.P)).max() <= 1e-15
        assert np.abs(pf.error_2d - [Py @ (tip - pf.P), Pz @ (tip - pf.P)]).max() <= 1e-15
        assert (cs2.n_e, cs2.n_a, cs2.n_c, cs2.n_t) == (2, n_a, n_c, n_t)
        assert np.abs(cs2.W[0] - Py @ W[:3]).max() <= 1e-15 and np.abs(cs2.W[1] - Pz @ W[:3]).max() <= 1e-15
        assert np.abs(cs2.delta_free[:2] - [Py @ (d[:3] - pf.P), Pz @ (d[:3] - pf.P)]).max() <= 1e-15
        assert np.array_equal(cs2.W[2:], W[3:]) and np.array_equal(cs2.delta_free[2:], d[3:])
        assert wmax == np.abs(cs2.W).max()
        assert np.array_equal(cs2.friction_contacts, [1])
    for bad in (np.nan, np.inf):
        for where in ("W", "d"):
            W1, d1 = W.copy(), d.copy()
            if where == "W":
                W1[5, 0] = bad
            else:
                d1[5] = bad
            cs1 = ConstraintSpace(W1, d1, 3, n_a, n_c + n_t, np.zeros((n_c + n_t, 3)), np.zeros((n_c + n_t, 3)))
            with pytest.raises(ValueError, match="non-finite"):
                proj.plane_space(cs1, lam, 0.068)
    with pytest.raises(ValueError, match="lam"):
        proj.plane_space(cs, lam[:-1], None)
    with pytest.raises(ValueError, match="s_hint"):
        proj.plane_space(cs, lam, np.nan)


def test_invalid_inputs(s_curve):
    with pytest.raises(ValueError, match="window"):
        Projection(s_curve, window=0.0)
    with pytest.raises(TypeError, match="Centreline"):
        Projection(np.zeros(3))
    p = Projection(s_curve)
    with pytest.raises(ValueError, match="tip"):
        p.project(np.zeros(2), None)
    with pytest.raises(ValueError, match="tip"):
        p.project(np.array([0, np.nan, 0]), None)
    with pytest.raises(ValueError, match="s_hint"):
        p.project(np.zeros(3), float("inf"))
    assert isinstance(p.project(np.zeros(3), 0.0), ProjectionFrame)
