"""Environment contact queries against closed forms and finite differences; YAML validation."""
import math
from pathlib import Path

import numpy as np
import pytest

from catheter_drake.geometry.centreline import CentrelineSpec, PieceSpec
from catheter_drake.geometry.environment import (Environment, EnvironmentSpec, ObstacleSpec, TubeSpec,
                                        load_environment)
from catheter_drake.yamlio import ConfigError

MODELS = Path(__file__).resolve().parents[1] / "models" / "environments"
RAD = 0.0035   # catheter radius (7 mm diameter)


def obstacles_env(*obs) -> Environment:
    return Environment.from_spec(EnvironmentSpec(name="t", obstacles=list(obs)))


def gap_of(env, x, radius=RAD, source=None):
    """The gap of a single point (from a query with a huge margin)."""
    q = env.query(np.atleast_2d(x), radius, 1.0)
    sel = np.ones(q.count, bool) if source is None else q.source == source
    assert sel.sum() == 1
    return q.gap[sel][0], q.normal[sel][0]


def check_fd_gradient(env, points, source, h=1e-7, atol=1e-6):
    for x in points:
        g0, n0 = gap_of(env, x, source=source)
        fd = np.array([(gap_of(env, x + h * e, source=source)[0]
                        - gap_of(env, x - h * e, source=source)[0]) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(fd, n0, atol=atol)
        assert abs(np.linalg.norm(n0) - 1) < 1e-12


# ------------------------------------------------------------------ closed forms
def test_sphere_capsule_plane_closed_forms():
    env = obstacles_env(
        ObstacleSpec("sphere", center=[0.1, 0, 0], radius=0.01),
        ObstacleSpec("capsule", a=[0, 0.1, 0], b=[0, 0.1, 0.1], radius=0.005, stiffness=2e5),
        ObstacleSpec("plane", point=[0, 0, -0.05], normal=[0, 0, 2]))
    x = np.array([[0.1, 0.03, 0.04],      # sphere: distance 0.05
                  [0.0, 0.13, 0.05],      # capsule: beside the axis, distance 0.03
                  [0.0, 0.1, 0.14],       # capsule: beyond end b, distance 0.04
                  [0.3, 0.3, -0.04]])     # plane: height 0.01
    q = env.query(x, RAD, 0.1)
    got = {(i, s): (g, n, p, k) for i, s, g, n, p, k in
           zip(q.index, q.source, q.gap, q.normal, q.surface_point, q.stiffness)}
    g, n, p, k = got[(0, 1)]
    assert g == pytest.approx(0.05 - 0.01 - RAD, abs=1e-15)
    np.testing.assert_allclose(n, [0, 0.6, 0.8], atol=1e-15)
    np.testing.assert_allclose(p, [0.1, 0.006, 0.008], atol=1e-15)
    assert k == math.inf
    g, n, p, k = got[(1, 2)]
    assert g == pytest.approx(0.03 - 0.005 - RAD, abs=1e-15)
    np.testing.assert_allclose(n, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(p, [0, 0.105, 0.05], atol=1e-15)
    assert k == 2e5
    g, n, _, _ = got[(2, 2)]
    assert g == pytest.approx(0.04 - 0.005 - RAD, abs=1e-15)
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-15)
    g, n, p, _ = got[(3, 3)]
    assert g == pytest.approx(0.01 - RAD, abs=1e-15)
    np.testing.assert_allclose(n, [0, 0, 1])
    np.testing.assert_allclose(p, [0.3, 0.3, -0.05], atol=1e-15)
    assert np.all(np.isnan(q.s))
    # the margin filters: only gaps below it come back
    q2 = env.query(x, RAD, 0.02)
    assert np.all(q2.gap < 0.02) and q2.count == np.sum(q.gap < 0.02)


def test_straight_tube_gap_normal_surface_point_and_open_ends():
    env = load_environment(MODELS / "straight_tube.yaml")
    x = np.array([[0.1, 0.005, 0.0], [0.05, 0.0, -0.012], [-0.01, 0.01, 0.0], [0.21, 0.0, 0.0]])
    q = env.query(x, RAD, 0.01)
    assert list(q.index) == [0, 1]             # beyond the open ends: no tube contact
    np.testing.assert_allclose(q.gap, [0.014 - 0.005 - RAD, 0.014 - 0.012 - RAD], atol=1e-15)
    np.testing.assert_allclose(q.normal, [[0, -1, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(q.surface_point, [[0.1, 0.014, 0], [0.05, 0, -0.014]], atol=1e-15)
    np.testing.assert_allclose(q.s, [0.1, 0.05], atol=1e-15)
    assert np.all(q.source == 0) and np.all(q.stiffness == math.inf)
    assert q.gap[1] < 0                         # 1.5 mm... penetrating: 14 - 12 - 3.5 < 0


def test_closed_tube_ends_are_walls():
    spec = EnvironmentSpec(name="closed", tube=TubeSpec(
        centreline=CentrelineSpec(start=[0, 0, 0], direction=[1, 0, 0], pieces=[PieceSpec("straight", length=0.2)]),
        inner_radius=0.014, open_ends=False))
    env = Environment.from_spec(spec)
    q = env.query(np.array([[-0.002, 0.01, 0.0]]), RAD, 0.01)
    cap = q.s == 0.0
    assert cap.sum() == 2                       # lateral wall (extended) and the cap at s = 0
    i = np.flatnonzero(np.all(np.isclose(q.normal, [1, 0, 0]), axis=1))
    assert len(i) == 1 and q.gap[i[0]] == pytest.approx(-0.002 - RAD, abs=1e-15)
    j = np.flatnonzero(np.all(np.isclose(q.normal, [0, -1, 0]), axis=1))
    assert len(j) == 1 and q.gap[j[0]] == pytest.approx(0.014 - 0.01 - RAD, abs=1e-15)


def test_point_on_the_centreline_gets_a_deterministic_perpendicular_normal():
    env = load_environment(MODELS / "paper_rigid_tube.yaml")
    c = env.centreline
    s = np.array([0.01, 0.05, 0.13])
    q1 = env.query(c.point(s), 0.011, 0.005)
    q2 = env.query(c.point(s), 0.011, 0.005)
    assert q1.count == 3
    np.testing.assert_allclose(q1.gap, 0.014 - 0.011, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q1.normal, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", q1.normal, c.tangent(s)), 0, atol=1e-12)
    np.testing.assert_array_equal(q1.normal, q2.normal)


def test_s_tube_gap_from_radial_offset():
    env = load_environment(MODELS / "paper_rigid_tube.yaml")
    c = env.centreline
    s = np.linspace(0.001, c.length - 0.001, 50)
    F = c.frames(s)
    ang = np.linspace(0, 2 * math.pi, 50)
    u = np.cos(ang)[:, None] * F[:, :, 1] + np.sin(ang)[:, None] * F[:, :, 2]
    rho = np.linspace(0.0005, 0.013, 50)
    q = env.query(c.point(s) + rho[:, None] * u, RAD, 1.0)
    np.testing.assert_allclose(q.gap, 0.014 - rho - RAD, atol=1e-12)
    np.testing.assert_allclose(q.normal, -u, atol=1e-9)
    np.testing.assert_allclose(q.s, s, atol=1e-12)


def test_s_tube_candidates_with_a_small_margin_are_the_points_near_the_wall():
    """With a margin of 1 mm the nearest-point search stops early for points nearer the
    centreline than the wall allows (on lines and arcs, no exact nearest point needed):
    the candidates must still be exactly the points whose closed-form gap 0.014 - rho -
    RAD is below the margin, with that gap, normal and arc length."""
    env = load_environment(MODELS / "paper_rigid_tube.yaml")
    c = env.centreline
    rng = np.random.default_rng(3)
    s = rng.uniform(0.001, c.length - 0.001, 2000)
    F = c.frames(s)
    ang = rng.uniform(0, 2 * math.pi, len(s))
    u = np.cos(ang)[:, None] * F[:, :, 1] + np.sin(ang)[:, None] * F[:, :, 2]
    rho = rng.uniform(0.0, 0.0104, len(s))   # the wall's margin band starts at rho = 0.0095
    margin = 1e-3
    q = env.query(c.point(s) + rho[:, None] * u, RAD, margin)
    gap = 0.014 - rho - RAD
    np.testing.assert_array_equal(q.index, np.flatnonzero(gap < margin))
    assert 0 < q.count < 0.2 * len(s)
    np.testing.assert_allclose(q.gap, gap[q.index], atol=1e-12)
    np.testing.assert_allclose(q.normal, -u[q.index], atol=1e-9)
    np.testing.assert_allclose(q.s, s[q.index], atol=1e-12)


def test_soft_tube_reports_its_winkler_modulus():
    env = load_environment(MODELS / "paper_soft_tube.yaml")
    q = env.query(np.array([[0.01, 0.0, 0.012]]), RAD, 0.01)
    assert q.count == 1 and q.stiffness[0] == 1e5


# ------------------------------------------------------------------ gradients
def test_gap_gradient_equals_finite_differences_tube_constant_radius():
    env = load_environment(MODELS / "paper_rigid_tube.yaml")
    rng = np.random.default_rng(3)
    c = env.centreline
    s = rng.uniform(0.002, c.length - 0.002, 12)
    off = rng.normal(size=(12, 3))
    off -= np.einsum("ij,ij->i", off, c.tangent(s))[:, None] * c.tangent(s)
    off *= (rng.uniform(0.002, 0.013, 12) / np.linalg.norm(off, axis=1))[:, None]
    check_fd_gradient(env, c.point(s) + off, source=0)


def test_gap_gradient_equals_finite_differences_tube_varying_radius():
    prof = [[0.0, 0.010], [0.05, 0.014], [0.10, 0.012], [0.15, 0.016]]
    tube = TubeSpec(centreline=load_environment(MODELS / "paper_rigid_tube.yaml").tube.centreline.spec,
                    radius_profile=prof)
    env = Environment.from_spec(EnvironmentSpec(name="cone", tube=tube))
    c = env.centreline
    rng = np.random.default_rng(4)
    s0 = np.array([0.01, 0.03, 0.045, 0.07, 0.09, 0.12, 0.135])   # straights and arcs
    t = c.tangent(s0)
    u = rng.normal(size=(len(s0), 3))
    u -= np.einsum("ij,ij->i", u, t)[:, None] * t
    u /= np.linalg.norm(u, axis=1)[:, None]
    r = np.interp(s0, *np.array(prof).T)
    x = c.point(s0) + (r - RAD)[:, None] * u       # on the contact surface: gap = 0
    q = env.query(x, RAD, 1.0)
    np.testing.assert_allclose(q.gap, 0.0, atol=1e-12)
    check_fd_gradient(env, x, source=0)
    # the slope term matters: the normal is not radial where the radius changes
    assert np.max(np.abs(np.einsum("ij,ij->i", q.normal, t))) > 0.02


def test_gap_gradient_equals_finite_differences_obstacles():
    env = obstacles_env(ObstacleSpec("sphere", center=[0.1, 0, 0], radius=0.01),
                        ObstacleSpec("capsule", a=[0, 0.1, 0], b=[0.03, 0.1, 0.1], radius=0.005),
                        ObstacleSpec("plane", point=[0, 0, -0.05], normal=[0.3, -0.2, 1]))
    rng = np.random.default_rng(5)
    for src, centre in ((1, [0.1, 0, 0]), (2, [0.015, 0.1, 0.05]), (3, [0, 0, -0.04])):
        pts = np.asarray(centre) + rng.uniform(-0.04, 0.04, (6, 3))
        check_fd_gradient(env, pts, source=src)


# ------------------------------------------------------------------ YAML
@pytest.mark.parametrize("name", ["paper_rigid_tube", "paper_soft_tube", "soft_rod", "straight_tube"])
def test_shipped_files_load(name):
    env = load_environment(MODELS / f"{name}.yaml")
    assert env.name == name


GOOD = """\
name: bad
tube:
  centreline:
    start: [0, 0, 0]
    direction: [1, 0, 0]
    pieces:
      - {kind: straight, length: 0.1}
  inner_radius: 0.014
"""


@pytest.mark.parametrize("old,new,field,value,rule", [
    ("  inner_radius: 0.014", "  inner_radius: 0.014\n  colour: red", "tube.colour", "red", "unknown key"),
    ("inner_radius: 0.014", "inner_radius: -0.014", "tube.inner_radius", "-0.014", "must be > 0"),
    ("direction: [1, 0, 0]", "direction: [0, 0, 0]", "tube.centreline.direction", "[0.0, 0.0, 0.0]", "non-zero"),
    ("length: 0.1", "length: .nan", "tube.centreline.pieces[0].length", "nan", "finite"),
    ("  inner_radius: 0.014", "  inner_radius: 0.014\n  wall: soft", "tube.wall_stiffness", "None",
     "needs a wall_stiffness"),
    ("angle: 1.0}", "angle: 1.0}\n    points: [[0, 0, 0], [1, 0, 0]]",
     "tube.centreline.pieces", "both given", "exactly one of 'pieces' and 'points'"),
    ("inner_radius: 0.014", "inner_radius: 0.07", "tube.inner_radius", "0.07", "radius of curvature"),
])
def test_bad_files_name_file_field_value_and_rule(tmp_path, old, new, field, value, rule):
    text = GOOD.replace("pieces:\n      - {kind: straight, length: 0.1}",
                        "pieces:\n      - {kind: straight, length: 0.1}\n      - {kind: arc, radius: 0.05, angle: 1.0}")
    assert old in text
    f = tmp_path / "bad_env.yaml"
    f.write_text(text.replace(old, new))
    load_environment_ok = tmp_path / "good.yaml"
    load_environment_ok.write_text(text)
    load_environment(load_environment_ok)               # the unmodified file is fine
    with pytest.raises(ConfigError) as e:
        load_environment(f)
    msg = str(e.value)
    assert str(f) in msg and field in msg and value in msg and rule in msg, msg


def test_bad_obstacles(tmp_path):
    cases = [("{kind: capsule, a: [0, 0, 0], b: [0, 0, 0], radius: 0.01}", "obstacles[0].b", "must differ"),
             ("{kind: plane, point: [0, 0, 0], normal: [0, 0, 0]}", "obstacles[0].normal", "non-zero"),
             ("{kind: sphere, center: [0, 0, 0], radius: 0.01, normal: [0, 0, 1]}", "obstacles[0].normal",
              "not a field of a sphere"),
             ("{kind: sphere, center: [0, 0], radius: 0.01}", "obstacles[0].center", "3 components"),
             ("{kind: sphere, center: [0, 0, 0], radius: 0.01, stiffness: -1}", "obstacles[0].stiffness", "> 0")]
    for i, (ob, field, rule) in enumerate(cases):
        f = tmp_path / f"ob{i}.yaml"
        f.write_text(f"name: x\nobstacles:\n  - {ob}\n")
        with pytest.raises(ConfigError) as e:
            load_environment(f)
        assert str(f) in str(e.value) and field in str(e.value) and rule in str(e.value), str(e.value)


def test_bad_radius_profile_and_points(tmp_path):
    base = GOOD.replace("  inner_radius: 0.014", "  radius_profile: [[0, 0.01], [0.05, 0.012], [0.04, 0.013]]")
    f = tmp_path / "p.yaml"
    f.write_text(base)
    with pytest.raises(ConfigError, match=r"radius_profile\[2\]\[0\] = 0.04: s must be strictly increasing"):
        load_environment(f)
    pts = GOOD.replace("pieces:\n      - {kind: straight, length: 0.1}",
                       "points: [[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]]").replace("    start: [0, 0, 0]\n", "")
    f.write_text(pts)
    with pytest.raises(ConfigError, match=r"points\[2\] = \[0.1, 0.0, 0.0\]: must differ"):
        load_environment(f)
    f.write_text(pts.replace("points: [[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]]", "points: [[0, 0, 0]]"))
    with pytest.raises(ConfigError, match="at least 2 points"):
        load_environment(f)


def test_tapered_tube_candidates_are_every_point_whose_gap_is_below_the_margin():
    """On a tube whose radius changes (slope 0.4) the gap is g / |grad g| < g: every point
    whose gap (from a query with a large margin) is below the margin must be a candidate,
    including those whose g is above it."""
    prof = [[0.0, 0.010], [0.02, 0.018], [0.07, 0.014], [0.15, 0.016]]   # slopes 0.4, -0.08, 0.025
    tube = TubeSpec(centreline=load_environment(MODELS / "paper_rigid_tube.yaml").tube.centreline.spec,
                    radius_profile=prof)
    env = Environment.from_spec(EnvironmentSpec(name="cone", tube=tube))
    c = env.centreline
    rng = np.random.default_rng(8)
    s0 = rng.uniform(0.001, 0.019, 400)                          # on the steep piece
    t = c.tangent(s0)
    u = rng.normal(size=(len(s0), 3))
    u -= np.einsum("ij,ij->i", u, t)[:, None] * t
    u /= np.linalg.norm(u, axis=1)[:, None]
    margin = 1e-3
    g = rng.uniform(0.9 * margin, 1.2 * margin, len(s0))         # r - rho - RAD around the margin
    r = np.interp(s0, *np.array(prof).T)
    x = c.point(s0) + (r - RAD - g)[:, None] * u
    ref = env.query(x, RAD, 1.0)                                  # every point, exact gaps
    want = set(ref.index[ref.gap < margin].tolist())
    got = env.query(x, RAD, margin)
    assert set(got.index.tolist()) == want
    assert any(g[i] >= margin for i in want)                      # the case the g-filter missed
