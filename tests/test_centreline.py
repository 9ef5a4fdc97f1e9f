"""Centreline geometry against closed forms and brute force (SI units, world frame)."""
import math
from pathlib import Path

import numpy as np
import pytest

from catheter_drake.geometry.centreline import Centreline, CentrelineSpec, PieceSpec, load_centreline
from catheter_drake.geometry.environment import EnvironmentSpec
from catheter_drake.yamlio import load_dataclass

MODELS = Path(__file__).resolve().parents[1] / "models" / "environments"
TH = math.radians(40.0)
R = 0.060
L_MID = 0.018553


def s_tube() -> Centreline:
    spec = load_dataclass(EnvironmentSpec, MODELS / "paper_rigid_tube.yaml")
    return Centreline.from_spec(spec.tube.centreline)


def brute_closest(curve: Centreline, x: np.ndarray, n: int = 100_001):
    ss = np.linspace(0.0, curve.length, n)
    pts = curve.point(ss)
    d = np.sqrt(((x[:, None, :] - pts[None]) ** 2).sum(-1))
    return d.min(axis=1), ss[d.argmin(axis=1)]


# ------------------------------------------------------------------ closed forms
def test_s_tube_drop_extent_and_length_from_trigonometry():
    c = s_tube()
    x_end = 0.020 + R * math.sin(TH) + L_MID * math.cos(TH) + R * math.sin(TH) + 0.020
    z_end = -(R * (1 - math.cos(TH)) + L_MID * math.sin(TH) + R * (1 - math.cos(TH)))
    np.testing.assert_allclose(c.point(c.length), [x_end, 0.0, z_end], atol=1e-12)
    assert abs(z_end + 0.040) < 1e-5          # drops 40 mm ...
    assert 0.120 < x_end < 0.132              # ... over about 120-130 mm of x
    assert c.length == pytest.approx(0.040 + L_MID + 2 * R * TH, abs=1e-15)
    np.testing.assert_allclose(c.tangent(c.length), [1, 0, 0], atol=1e-12)
    # end of the first arc: 40 deg downwards
    s1 = 0.020 + R * TH
    np.testing.assert_allclose(c.point(s1), [0.020 + R * math.sin(TH), 0, -R * (1 - math.cos(TH))],
                               atol=1e-12)
    np.testing.assert_allclose(c.tangent(s1 + 1e-6), [math.cos(TH), 0, -math.sin(TH)], atol=1e-9)


def test_curvature_on_arcs_and_straights():
    c = s_tube()
    s_arc1 = 0.020 + 0.5 * R * TH
    s_arc2 = 0.020 + R * TH + L_MID + 0.5 * R * TH
    s_str = [0.010, 0.020 + R * TH + 0.5 * L_MID, c.length - 0.010]
    np.testing.assert_allclose(c.curvature([s_arc1, s_arc2]), 1 / R, rtol=1e-12)
    np.testing.assert_allclose(c.curvature(s_str), 0.0, atol=1e-15)
    kv = c.curvature_vector(s_arc1)     # points to the centre of the first arc (below)
    assert kv[2] < 0 and np.linalg.norm(kv) == pytest.approx(1 / R)


def test_arc_length_of_pieces_and_clamping():
    arc = Centreline.from_pieces([0, 0, 0], [1, 0, 0], [PieceSpec("arc", radius=0.1, angle=math.pi / 2)],
                                 up=[0, 0, 1])
    assert arc.length == pytest.approx(0.1 * math.pi / 2, rel=1e-15)
    # bends towards up = +z: centre (0, 0, 0.1), ends at (0.1, 0, 0.1) going +z
    np.testing.assert_allclose(arc.point(arc.length), [0.1, 0, 0.1], atol=1e-15)
    np.testing.assert_allclose(arc.tangent(arc.length), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(arc.point(-1.0), [0, 0, 0], atol=1e-15)          # clamped
    np.testing.assert_allclose(arc.point(5.0), [0.1, 0, 0.1], atol=1e-15)
    st = Centreline.straight([1, 2, 3], [0, 2, 0], 0.5)
    assert st.length == 0.5
    np.testing.assert_allclose(st.point([0.25]), [[1, 2.25, 3]])


def test_closest_on_a_line_hand_computed():
    c = Centreline.straight([0, 0, 0], [1, 0, 0], 0.2)
    r = c.closest(np.array([[0.05, 0.03, 0.04], [0.25, 0.0, 0.01], [-0.1, 0.0, 0.0]]))
    np.testing.assert_allclose(r.s, [0.05, 0.2, 0.0], atol=1e-15)
    np.testing.assert_allclose(r.distance, [0.05, math.hypot(0.05, 0.01), 0.1], atol=1e-15)
    np.testing.assert_allclose(r.point[0], [0.05, 0, 0], atol=1e-15)
    np.testing.assert_allclose(r.tangent, np.tile([1, 0, 0], (3, 1)), atol=1e-15)


def test_closest_on_a_circular_arc_hand_computed():
    Rc = 0.1
    arc = Centreline.from_pieces([0, 0, 0], [1, 0, 0], [PieceSpec("arc", radius=Rc, angle=math.pi / 2)],
                                 up=[0, 0, 1])
    centre = np.array([0, 0, Rc])

    def on_circle(phi, rad):  # phi measured from the start point, about the centre
        return centre + rad * np.array([math.sin(phi), 0.0, -math.cos(phi)])

    phi = math.radians(30)
    x = np.array([on_circle(phi, 0.05), on_circle(phi, 0.05) + [0, 0.03, 0],
                  on_circle(math.radians(120), 0.15), on_circle(math.radians(-60), 0.12)])
    r = arc.closest(x)
    np.testing.assert_allclose(r.s[:2], Rc * phi, atol=1e-15)
    np.testing.assert_allclose(r.distance[:2], [0.05, math.hypot(0.05, 0.03)], atol=1e-15)
    np.testing.assert_allclose(r.point[0], on_circle(phi, Rc), atol=1e-15)
    np.testing.assert_allclose(r.tangent[0], [math.cos(phi), 0, math.sin(phi)], atol=1e-15)
    # beyond the end (120 deg): the end point; behind the start (-60 deg): the start point
    np.testing.assert_allclose(r.s[2:], [arc.length, 0.0], atol=1e-15)
    np.testing.assert_allclose(r.distance[2], np.linalg.norm(x[2] - [Rc, 0, Rc]), atol=1e-15)
    np.testing.assert_allclose(r.distance[3], np.linalg.norm(x[3]), atol=1e-15)


# ------------------------------------------------------------------ brute force
def test_closest_matches_brute_force_on_the_whole_s_curve():
    c = s_tube()
    rng = np.random.default_rng(1)
    x = rng.uniform([-0.02, -0.02, -0.07], [0.15, 0.02, 0.03], (200, 3))
    r = c.closest(x)
    d_ref, s_ref = brute_closest(c, x)
    np.testing.assert_allclose(r.distance, d_ref, atol=1e-9)       # dense-sampling error ~1e-11
    np.testing.assert_allclose(np.linalg.norm(x - r.point, axis=1), r.distance, atol=1e-15)
    np.testing.assert_allclose(c.point(r.s), r.point, atol=1e-12)
    np.testing.assert_allclose(c.tangent(r.s), r.tangent, atol=1e-9)
    assert np.median(np.abs(r.s - s_ref)) < 2e-6


def test_spline_closest_matches_brute_force():
    # a non-planar curve through points (part of a helix)
    u = np.linspace(0, 1.5 * math.pi, 15)
    pts = np.stack([0.03 * np.cos(u), 0.03 * np.sin(u), 0.02 * u], axis=1)
    c = Centreline.from_points(pts)
    rng = np.random.default_rng(2)
    x = rng.uniform([-0.05, -0.05, -0.01], [0.05, 0.05, 0.11], (60, 3))
    r = c.closest(x)
    d_ref, _ = brute_closest(c, x)
    np.testing.assert_allclose(r.distance, d_ref, atol=1e-9)
    np.testing.assert_allclose(c.point(r.s), r.point, atol=1e-12)


def test_spline_through_circle_points_has_circle_length_and_curvature():
    Rc = 0.05
    phi = np.linspace(0, math.pi / 2, 40)
    pts = np.stack([Rc * np.sin(phi), np.zeros_like(phi), Rc * (1 - np.cos(phi))], axis=1)
    c = Centreline.from_points(pts, direction=[1, 0, 0], up=[0, 0, 1])
    assert c.length == pytest.approx(Rc * math.pi / 2, rel=1e-6)
    s_mid = np.linspace(0.2, 0.8, 7) * c.length
    np.testing.assert_allclose(c.curvature(s_mid), 1 / Rc, rtol=2e-3)
    np.testing.assert_allclose(c.point(c.length), pts[-1], atol=1e-12)
    line = Centreline.from_points([[0, 0, 0], [0.1, 0, 0], [0.3, 0, 0]])
    assert line.length == pytest.approx(0.3, rel=1e-12)


# ------------------------------------------------------------------ windowed search
def snake() -> Centreline:
    """Three parallel 40 mm straights 16 mm apart joined by U-turns of radius 8 mm."""
    return Centreline.from_pieces([0, 0, 0], [1, 0, 0], [
        PieceSpec("straight", length=0.04), PieceSpec("arc", radius=0.008, angle=math.pi),
        PieceSpec("straight", length=0.04),
        PieceSpec("arc", radius=0.008, angle=math.pi, bend_direction=math.pi),
        PieceSpec("straight", length=0.04)], up=[0, 0, 1])


def test_windowed_search_stays_continuous_where_global_search_jumps():
    c = snake()
    s_true = np.arange(0.0, 0.04 + 0.008 * math.pi + 0.03, 0.0005)   # stop before the 2nd U-turn
    # 10 mm sideways, away from the first U-turn's centre: along the middle straight this is
    # only 6 mm from the third straight
    x = c.point(s_true) - 0.010 * c.frames(s_true)[:, :, 2]
    s_prev, s_win = 0.0, []
    for xi in x:
        r = c.closest(xi, s_hint=s_prev, window=0.003)
        s_prev = r.s[0]
        s_win.append(s_prev)
    s_win = np.array(s_win)
    assert np.all(np.diff(s_win) >= -1e-12)
    np.testing.assert_allclose(s_win, s_true, atol=1e-9)
    s_glob = c.closest(x).s
    assert np.max(np.abs(np.diff(s_glob))) > 0.05       # the unwindowed search jumps branch


def test_window_limits_the_search_interval():
    c = Centreline.straight([0, 0, 0], [1, 0, 0], 0.2)
    r = c.closest([[0.15, 0.01, 0], [0.01, 0, 0]], s_hint=[0.05, 0.1], window=0.02)
    np.testing.assert_allclose(r.s, [0.07, 0.08], atol=1e-15)
    with pytest.raises(ValueError, match="s_hint and window"):
        c.closest([0, 0, 0], s_hint=0.1)


# ------------------------------------------------------------------ frames
def check_frames(c: Centreline, n: int = 4001):
    s = np.linspace(0, c.length, n)
    F = c.frames(s)
    eye = np.broadcast_to(np.eye(3), F.shape)
    np.testing.assert_allclose(np.swapaxes(F, 1, 2) @ F, eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(F), 1.0, atol=1e-12)
    np.testing.assert_allclose(F[:, :, 0], c.tangent(s), atol=1e-12)
    ds = s[1] - s[0]
    jump = np.linalg.norm(np.diff(F, axis=0), axis=(1, 2))
    kmax = np.max(c.curvature(s))
    assert jump.max() < 3 * kmax * ds + 1e-9                      # continuous, no flip
    assert np.min(np.einsum("ij,ij->i", F[1:, :, 2], F[:-1, :, 2])) > 0.99
    # rotation-minimising: dP_z/ds has no component along P_y (central differences)
    i = np.arange(1, n - 1)
    dPz = (F[i + 1, :, 2] - F[i - 1, :, 2]) / (2 * ds)
    assert np.max(np.abs(np.einsum("ij,ij->i", dPz, F[i, :, 1]))) < 1e-3 * max(kmax, 1.0)
    return F


def test_frames_of_the_s_tube():
    c = s_tube()
    F = check_frames(c)
    np.testing.assert_allclose(F[0], np.eye(3), atol=1e-15)       # up = +z -> P_z = +z
    np.testing.assert_allclose(F[-1], np.eye(3), atol=1e-12)      # planar S: back to +z
    assert np.all(np.abs(F[:, 1, 2]) < 1e-12)                     # P_z stays in the XZ plane


def test_frames_of_a_helix_spline_are_rotation_minimising():
    u = np.linspace(0, 2 * math.pi, 40)
    pts = np.stack([0.03 * np.cos(u), 0.03 * np.sin(u), 0.01 * u], axis=1)
    c = Centreline.from_points(pts, up=[0, 0, 1])
    check_frames(c)


def test_load_centreline_file(tmp_path):
    f = tmp_path / "traj.yaml"
    f.write_text("points: [[0, 0, 0], [0.05, 0.01, 0], [0.1, 0, 0.01]]\nup: [0, 0, 1]\n")
    c = load_centreline(f)
    np.testing.assert_allclose(c.point(c.length), [0.1, 0, 0.01], atol=1e-12)
    assert isinstance(c.spec, CentrelineSpec)


def test_single_point_closest_matches_brute_force_in_windows():
    """The one-point path of the projection (plain floats per piece) against dense sampling
    of the window it is given, on the S-tube: global and windowed searches, points on
    both sides of the curve and beyond its ends."""
    c = s_tube()
    rng = np.random.default_rng(5)
    for k in range(300):
        x = c.point(rng.uniform(0, c.length)) + rng.normal(0, 0.01, 3)
        if k % 3 == 0:
            hint, win, lo, hi = None, None, 0.0, c.length
        else:
            hint, win = float(rng.uniform(0, c.length)), float(rng.uniform(0.001, 0.04))
            lo, hi = max(hint - win, 0.0), min(hint + win, c.length)
        s, P = c._closest1(x, hint, win)
        d = np.linalg.norm(c.point(np.linspace(lo, hi, 40001)) - x, axis=1)   # window ends exact
        j = int(np.argmin(d))
        assert np.linalg.norm(x - P) <= d[j] + 1e-12
        assert np.linalg.norm(x - P) >= d[j] - 1e-9            # dense-sampling error
        np.testing.assert_allclose(c.point(s), P, atol=1e-12)
        if hint is not None:
            assert lo - 1e-12 <= s <= hi + 1e-12
