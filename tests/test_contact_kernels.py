"""The compiled contact detection (ContactSampler.detect, Environment.query_segments):
gaps, normals and contact points against closed forms derived here, and the H_c rows
against central differences of the gaps."""
import math

import numpy as np
import pytest

from catheter_drake.fem import so3
from catheter_drake.fem.contacts import ContactSampler
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.yamlio import from_dict

RAD = 0.002       # catheter radius (m)
R_TUBE = 0.01     # tube inner radius (m)


def environment(**spec) -> Environment:
    return Environment.from_spec(from_dict(EnvironmentSpec, {"name": "test", **spec}))


def sampler(n_nodes, length, m=3, margin=1.0):
    ne = n_nodes - 1
    return ContactSampler(n_nodes, np.full(ne, RAD), np.full(ne, length / ne), m, margin)


def arc_frames(n_nodes, radius, angle, wobble=0.0, seed=0):
    """Nodes on a circular arc of ``radius`` in the xz plane from the origin along +x,
    bending towards -z, each frame's axis along the arc tangent; ``wobble`` (m) moves the
    nodes off the arc at random (the frames kept)."""
    psi = np.linspace(0.0, angle, n_nodes)
    p = np.column_stack([radius * np.sin(psi), np.zeros(n_nodes), -radius * (1 - np.cos(psi))])
    t = np.column_stack([np.cos(psi), np.zeros(n_nodes), -np.sin(psi)])
    y = np.tile([0.0, 1.0, 0.0], (n_nodes, 1))
    R = np.stack([t, y, np.cross(t, y)], axis=-1)
    p += wobble * np.random.default_rng(seed).standard_normal(p.shape)
    return p, R


def test_straight_tube_gap_normal_point_closed_form():
    """Samples of a catheter inside a straight tube along +x: gap R - rho - r, normal
    -(radial unit), surface point on the wall, s = x."""
    env = environment(tube={"centreline": {"start": [0, 0, 0], "direction": [1, 0, 0],
                                           "pieces": [{"kind": "straight", "length": 0.2}]},
                            "inner_radius": R_TUBE})
    n = 11
    rng = np.random.default_rng(1)
    p = np.column_stack([np.linspace(0.01, 0.15, n), rng.uniform(-6e-3, 6e-3, n), rng.uniform(-6e-3, 6e-3, n)])
    smp = sampler(n, 0.14)
    c = smp.detect(p, env)
    x = smp.points(p)
    assert c.count == smp.n_samples
    yz = x[c.sample, 1:]
    rho = np.hypot(yz[:, 0], yz[:, 1])
    np.testing.assert_allclose(c.gap, R_TUBE - rho - RAD, atol=1e-15)
    np.testing.assert_allclose(c.normal[:, 1:], -yz / rho[:, None], atol=1e-14)
    np.testing.assert_allclose(c.normal[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(c.surface_point[:, 1:], R_TUBE * yz / rho[:, None], atol=1e-15)
    np.testing.assert_allclose(c.s, x[c.sample, 0], atol=1e-15)
    np.testing.assert_array_equal(c.point, x[c.sample])
    assert np.all(c.source == 0) and np.all(c.compliance == 0.0)


def test_curved_tube_gap_is_the_torus_distance():
    """A tube bent on an arc of radius Rc about the axis through (0, 0, -Rc) along y: a
    point at (x, y, z) is rho = sqrt((sqrt(x^2 + (z + Rc)^2) - Rc)^2 + y^2) from the
    centreline; gap R - rho - r, normal towards the centreline circle."""
    Rc = 0.05
    env = environment(tube={"centreline": {"start": [0, 0, 0], "direction": [1, 0, 0], "up": [0, 0, 1],
                                           "pieces": [{"kind": "arc", "radius": Rc, "angle": 1.2,
                                                       "bend_direction": math.pi}]},
                            "inner_radius": R_TUBE, "wall": "soft", "wall_stiffness": 2e5})
    p, _ = arc_frames(15, Rc, 1.0, wobble=2.5e-3)
    smp = sampler(15, 1.0 * Rc)
    c = smp.detect(p, env)
    x = smp.points(p)[c.sample]
    assert c.count == smp.n_samples
    rxz = np.hypot(x[:, 0], x[:, 2] + Rc)
    rho = np.hypot(rxz - Rc, x[:, 1])
    np.testing.assert_allclose(c.gap, R_TUBE - rho - RAD, atol=1e-14)
    nearest = np.column_stack([x[:, 0] * Rc / rxz, np.zeros(len(x)), (x[:, 2] + Rc) * Rc / rxz - Rc])
    np.testing.assert_allclose(c.normal, (nearest - x) / rho[:, None], atol=1e-12)
    np.testing.assert_allclose(c.s, Rc * np.arctan2(x[:, 0], x[:, 2] + Rc), atol=1e-14)
    np.testing.assert_allclose(c.compliance, 1.0 / (2e5 * smp.tributary[c.sample]), rtol=1e-15)


def test_sphere_on_a_straight_element_closed_form():
    """A sphere below a straight catheter: the closest point is the foot of the
    perpendicular from the centre, gap = distance - R - r, normal straight up."""
    env = environment(obstacles=[{"kind": "sphere", "center": [0.0123, 0.0, -0.004], "radius": 0.001}])
    p = np.column_stack([np.linspace(0.0, 0.05, 6), np.zeros(6), np.zeros(6)])
    R = np.repeat(np.eye(3)[None], 6, axis=0)
    smp = sampler(6, 0.05, margin=2e-3)
    c = smp.detect(p, env, R)
    assert c.count == 1
    assert c.element[0] == 1 and c.xi[0] == pytest.approx(0.23, abs=1e-12)
    assert c.gap[0] == pytest.approx(0.004 - 0.001 - RAD, abs=1e-15)
    np.testing.assert_allclose(c.normal[0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(c.point[0], [0.0123, 0, 0], atol=1e-15)
    np.testing.assert_allclose(c.surface_point[0], [0.0123, 0, -0.003], atol=1e-15)
    assert c.sample[0] == 1 * 3 + 1   # the sample nearest xi = 0.23 of element 1


def _gaps(smp, env, p, R):
    c = smp.detect(p, env, R)
    return {(int(e), int(s), int(k)): g for e, s, k, g in zip(c.element, c.source, c.sample, c.gap)}, c


@pytest.mark.parametrize("obstacles", [
    [{"kind": "sphere", "center": [0.03, 0.002, -0.016], "radius": 0.004},
     {"kind": "sphere", "center": [0.012, -0.001, 0.0035], "radius": 0.0015}],
    [{"kind": "capsule", "a": [0.03, -0.02, -0.0175], "b": [0.028, 0.02, -0.0165], "radius": 0.003}],
])
def test_point_obstacle_rows_are_the_gap_derivatives(obstacles):
    """H_c of point-obstacle contacts on the Hermite centreline (positions and rotations of
    both nodes of the element) against central differences of the gap, perturbing node
    positions and spinning node frames, R <- exp([h e_k]) R."""
    env = environment(obstacles=obstacles)
    N = 8
    p, R = arc_frames(N, 0.05, 1.0, wobble=3e-4, seed=2)
    smp = sampler(N, 0.05, margin=2e-3)
    g0, c = _gaps(smp, env, p, R)
    assert c.count >= 1 and np.all(c.xi > 0) and np.all(c.xi < 1)
    H = c.jacobian(N)
    h = 1e-7
    for node in range(N):
        for k in range(6):
            gp, gm = [], []
            for sign, out in ((1, gp), (-1, gm)):
                pp, RR = p.copy(), R.copy()
                if k < 3:
                    pp[node, k] += sign * h
                else:
                    RR[node] = so3.rotate((sign * h * np.eye(3)[k - 3])[None], R[node][None])[0]
                out.append(_gaps(smp, env, pp, RR)[0])
            for r, key in enumerate(g0):
                fd = (gp[0][key] - gm[0][key]) / (2 * h)
                assert fd == pytest.approx(H[r, 6 * node + k], abs=1e-7), (key, node, k)


def test_tube_sample_rows_are_the_gap_derivatives():
    """H_c of tube contacts (sample points on the chords, curved soft tube) against central
    differences of the gap with respect to the node positions (constant radius: the gap is
    the distance to the wall everywhere, not only on it)."""
    Rc = 0.05
    env = environment(tube={"centreline": {"start": [0, 0, 0], "direction": [1, 0, 0], "up": [0, 0, 1],
                                           "pieces": [{"kind": "arc", "radius": Rc, "angle": 1.2,
                                                       "bend_direction": math.pi}]},
                            "inner_radius": R_TUBE})
    N = 6
    p, R = arc_frames(N, Rc, 1.0, wobble=2e-3, seed=3)
    smp = sampler(N, Rc)
    g0, c = _gaps(smp, env, p, R)
    H = c.jacobian(N)
    h = 1e-8
    for node in range(N):
        for k in range(3):
            pp, pm = p.copy(), p.copy()
            pp[node, k] += h
            pm[node, k] -= h
            gp, gm = _gaps(smp, env, pp, R)[0], _gaps(smp, env, pm, R)[0]
            for r, key in enumerate(g0):
                assert (gp[key] - gm[key]) / (2 * h) == pytest.approx(H[r, 6 * node + k], abs=1e-6)
    assert np.all(H.reshape(c.count, N, 6)[:, :, 3:] == 0)


@pytest.mark.parametrize("field", ["a", "tangents", "lengths"])
def test_query_segments_rejects_non_finite_input(field):
    env = environment(obstacles=[{"kind": "sphere", "center": [0.0, 0.0, -0.004], "radius": 0.001}])
    a, b = np.zeros((2, 3)), np.tile([0.01, 0.0, 0.0], (2, 1))
    t = np.tile([1.0, 0.0, 0.0], (2, 1))
    ell = np.full(2, 0.01)
    if field == "a":
        a[1, 2] = np.nan
    elif field == "tangents":
        t[0, 1] = np.inf
    else:
        ell[1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        env.query_segments(a, b, RAD, 1e-3, (t, t), ell)
