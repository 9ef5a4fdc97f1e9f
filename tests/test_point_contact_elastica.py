"""Point obstacles at large deflection: a frictionless support pushes along the rod's normal.

Reference (independent of the code under test): the inextensible elastica of a cantilever
clamped at the origin along +x, its tip pushed down to z = -delta (a vertical tip force P,
the tip free to slide along x), resting on a frictionless circle of radius R + r (obstacle
radius R, rod radius r) centred at (a, -(R + r)), touching the straight rod at rest. In the
bending plane, with theta the tangent's angle and m = EI theta' the moment:

    x' = cos theta, z' = sin theta, theta' = m / EI, m' = -(cos theta n_z - sin theta n_x),

n the internal force: (0, -P) beyond the contact point s_c, (0, -P) + lam nu before it,
nu = (-sin theta_c, cos theta_c) the rod's normal at s_c (the reaction of a frictionless
support). Unknowns m(0), P, lam, s_c, theta_c; conditions theta(s_c) = theta_c, the contact
point on the circle and the rod tangent to it there, m(L) = 0, z(L) = -delta. Solved by
shooting (scipy solve_ivp + root), continued in delta from the small-deflection closed form
(which it reproduces at delta = 1e-4 L, checked below).

A sphere and a capsule whose axis crosses the bending plane both make that support.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import root

from catheter_drake.fem import so3
from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.yamlio import from_dict

L, EI, RROD = 0.1, 1e-3, 1e-3   # m, N m^2, m
A = 0.5 * L                      # support position (m)
DELTA = 0.3 * L                  # tip pushed down by 30 mm: the rod turns by ~17 deg at the support
RADII = [0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3]


# ------------------------------------------------------------------ the reference
def _shoot(u, Rc, z_tip, dense=False):
    m0, P, lam, sc, thc = u
    nu = np.array([-np.sin(thc), np.cos(thc)])
    before, after = np.array([0.0, -P]) + lam * nu, np.array([0.0, -P])

    def f(s, y, n):
        c, sn = np.cos(y[2]), np.sin(y[2])
        return [c, sn, y[3] / EI, -(c * n[1] - sn * n[0])]
    kw = dict(rtol=1e-11, atol=1e-13, method="DOP853", dense_output=dense)
    sc = min(max(sc, 1e-9), L - 1e-9)
    r1 = solve_ivp(f, (0.0, sc), [0.0, 0.0, 0.0, m0], args=(before,), **kw)
    r2 = solve_ivp(f, (sc, L), r1.y[:, -1], args=(after,), **kw)
    y1, y2 = r1.y[:, -1], r2.y[:, -1]
    d = y1[:2] - np.array([A, -Rc])
    res = np.array([y1[2] - thc, (np.hypot(*d) - Rc) / L, (d[0] * np.cos(y1[2]) + d[1] * np.sin(y1[2])) / L,
                    y2[3] * L / EI, (y2[1] - z_tip) / L])
    return (res, r1, r2) if dense else res


def _small_deflection(delta):
    """Euler-Bernoulli: clamped at 0, simply supported at a, tip load P at L (b = L - a):
    support moment M = P b, carried over to the clamp as M / 2; rotation at the support
    M a / 4EI; tip deflection delta = P b^2 (a/4 + b/3) / EI."""
    b = L - A
    P = delta * EI / (b * b * (A / 4 + b / 3))
    return np.array([0.5 * P * b, P, P + 1.5 * P * b / A, A, -P * b * A / (4 * EI)])


def contact_elastica(Rc, delta, steps=6):
    """(m0, P, lam, s_c, theta_c), tip (x, z) and contact point (x, z) of the reference."""
    u = _small_deflection(delta / steps)
    for k in range(1, steps + 1):
        sol = root(_shoot, u, args=(Rc, -delta * k / steps), method="hybr", tol=1e-12)
        assert sol.success, sol.message
        u = sol.x
    res, r1, r2 = _shoot(u, Rc, -delta, dense=True)
    assert np.abs(res).max() < 1e-9
    # single-point contact: the rest of the rod stays off the circle
    s = np.linspace(0.0, L, 2001)
    xz = np.where(s <= u[3], r1.sol(np.minimum(s, u[3]))[:2], r2.sol(np.maximum(s, u[3]))[:2])
    assert np.hypot(xz[0] - A, xz[1] + Rc).min() > Rc - 1e-9 * L
    assert u[2] > 0
    return u, r2.y[:2, -1], r1.y[:2, -1]


def test_reference_reproduces_the_small_deflection_closed_form():
    delta = 1e-4 * L
    u, tip, _ = contact_elastica(1e-3 + RROD, delta, steps=1)
    ref = _small_deflection(delta)
    assert u[1] == pytest.approx(ref[1], rel=1e-3)   # tip force
    assert u[2] == pytest.approx(ref[2], rel=1e-3)   # support reaction
    assert u[4] == pytest.approx(ref[4], rel=1e-3)   # slope at the support


# ------------------------------------------------------------------ the FE model on it
def obstacle(kind, R):
    zc = -(R + RROD)
    if kind == "sphere":
        return {"kind": "sphere", "center": [A, 0.0, zc], "radius": R}
    return {"kind": "capsule", "a": [A, -0.02, zc], "b": [A, 0.02, zc], "radius": R}


def supported_rod(kind, R, ne=50):
    env = Environment.from_spec(from_dict(EnvironmentSpec, {"name": "support", "obstacles": [obstacle(kind, R)]}))
    # EA, GA: extension and shear ~1e-5 of the bending deflection (the reference is inextensible)
    return FEModel(Sections.uniform(L, ne, EA=1e5, GA=1e5, EI=EI, GJ=EI / 1.3, radius=RROD), environment=env)


@pytest.fixture(scope="module", params=RADII, ids=[f"R={r * 1e3:g}mm" for r in RADII])
def reference(request):
    R = request.param
    return R, contact_elastica(R + RROD, DELTA)


@pytest.mark.parametrize("kind", ["sphere", "capsule"])
def test_large_deflection_on_a_frictionless_point_support(reference, kind):
    R, (u, tip_ref, contact_ref) = reference
    m0, P, lam, sc, thc = u
    m = supported_rod(kind, R)
    s = m.rest_state()
    steps = 12
    for k in range(1, steps + 1):  # displacement continuation
        r = m.solve(s, Inputs(prescribed_tip=([[0, 0, 1.0]], [-DELTA * k / steps])), tol=1e-10)
        assert r.converged, (k, r.status)
        s = r.state
    act = r.lam_c > 0
    assert act.any()
    F = (r.lam_c[act, None] * r.contacts.normal[act]).sum(axis=0)   # support reaction on the rod
    nu = np.array([-np.sin(thc), 0.0, np.cos(thc)])
    assert -r.lam_tip[0] == pytest.approx(P, rel=5e-3)
    assert np.linalg.norm(F) == pytest.approx(lam, rel=5e-3)
    # frictionless: the reaction is along the rod's normal (a fixed sample tilted it by degrees)
    assert np.degrees(np.arccos(min(1.0, F @ nu / np.linalg.norm(F)))) < 0.1
    point = (r.lam_c[act] @ r.contacts.point[act]) / r.lam_c[act].sum()
    assert np.hypot(point[0] - contact_ref[0], point[2] - contact_ref[1]) < 1e-3 * L
    tip = m.tip_position(r.state)
    assert abs(tip[0] - tip_ref[0]) < 1e-3 * L


# ------------------------------------------------------------------ H_c is the gap's derivative
def _bent_state(m, curvature=8.0):
    """A rod bent downwards into an arc in the xz plane (curvature 1/m), frames along it."""
    s = np.concatenate([[0.0], np.cumsum(m.L0)])
    p = np.column_stack([np.sin(curvature * s) / curvature, np.zeros_like(s), (np.cos(curvature * s) - 1) / curvature])
    R = so3.exp(np.column_stack([np.zeros_like(s), curvature * s, np.zeros_like(s)]))  # about +y: x -> (c, 0, -s)
    return p, R


def _hermite_distance(pa, pb, ta, tb, ell, centre, axis=None, n=200001):
    """Brute force: smallest distance from the Hermite curve (written here) to a point or a line."""
    xi = np.linspace(0.0, 1.0, n)[:, None]
    x = ((2 * xi ** 3 - 3 * xi ** 2 + 1) * pa + (xi ** 3 - 2 * xi ** 2 + xi) * ell * ta
         + (3 * xi ** 2 - 2 * xi ** 3) * pb + (xi ** 3 - xi ** 2) * ell * tb)
    w = x - centre
    if axis is not None:
        w = w - (w @ axis)[:, None] * axis
    return np.sqrt((w * w).sum(axis=1)).min()


@pytest.mark.parametrize("kind", ["sphere", "capsule"])
def test_contact_row_is_the_gap_derivative_and_the_gap_the_centreline_distance(kind):
    ne = 10
    m = FEModel(Sections.uniform(L, ne, EA=1e5, GA=1e5, EI=EI, GJ=EI / 1.3, radius=RROD))
    p, R = _bent_state(m)
    e = 6  # put the obstacle under element e, off its middle, touching the curve within the margin
    xi0 = 0.3
    t = R[:, :, 0]
    x0 = p[e] + xi0 * (p[e + 1] - p[e])
    nrm = np.cross(t[e], [0.0, 1.0, 0.0])
    Rob = 2e-3
    centre = x0 - (Rob + RROD + 1e-4) * nrm
    spec = ({"kind": "sphere", "center": centre.tolist(), "radius": Rob} if kind == "sphere" else
            {"kind": "capsule", "a": (centre - [0, 0.03, 0]).tolist(), "b": (centre + [0, 0.03, 0]).tolist(),
             "radius": Rob})
    m = FEModel(Sections.uniform(L, ne, EA=1e5, GA=1e5, EI=EI, GJ=EI / 1.3, radius=RROD),
                environment=Environment.from_spec(from_dict(EnvironmentSpec, {"name": "t", "obstacles": [spec]})),
                contact_margin=2e-3)

    def row(pp, RR):
        c = m.sampler.detect(pp, m.environment, RR)
        i = np.flatnonzero(c.element == e)
        assert len(i) == 1
        return c, i[0]

    c, i = row(p, R)
    H = c.jacobian(m.n_nodes)[i]
    axis = None if kind == "sphere" else np.array([0.0, 1.0, 0.0])
    d = _hermite_distance(p[e], p[e + 1], t[e], t[e + 1], m.L0[e], centre, axis)
    assert c.gap[i] == pytest.approx(d - Rob - RROD, abs=1e-10)
    assert 0.0 < c.xi[i] < 1.0
    h = 1e-7
    fd = np.zeros(6 * m.n_nodes)
    for node in (e, e + 1):
        for k in range(6):
            g = []
            for sgn in (1.0, -1.0):
                pp, RR = p.copy(), R.copy()
                if k < 3:
                    pp[node, k] += sgn * h
                else:
                    RR[node] = so3.exp((sgn * h * np.eye(3)[k - 3])[None])[0] @ R[node]
                cc, j = row(pp, RR)
                g.append(cc.gap[j])
            fd[6 * node + k] = (g[0] - g[1]) / (2 * h)
    assert np.abs(H[6 * e:6 * e + 12]).max() > 0.1
    np.testing.assert_allclose(H, fd, atol=1e-7)


def test_point_obstacle_rows_beside_sampled_ones():
    """A plane (queried at the samples) and a sphere (on the centreline) together: each
    row is what it is alone, the plane's the sample rows n^T [(1 - xi) I, xi I]."""
    ne = 10
    m0 = FEModel(Sections.uniform(L, ne, EA=1e5, GA=1e5, EI=EI, GJ=EI / 1.3, radius=RROD))
    p, R = _bent_state(m0)
    sphere = {"kind": "sphere", "center": (p[4] + [0.0, 0.0, -(2e-3 + RROD + 1e-4)]).tolist(), "radius": 2e-3}
    plane = {"kind": "plane", "point": (p[-1] + [0.0, 0.0, -RROD - 1e-4]).tolist(), "normal": [0.0, 0.0, 1.0]}

    def detect(*obstacles):
        env = Environment.from_spec(from_dict(EnvironmentSpec, {"name": "t", "obstacles": list(obstacles)}))
        m = FEModel(Sections.uniform(L, ne, EA=1e5, GA=1e5, EI=EI, GJ=EI / 1.3, radius=RROD), environment=env,
                    contact_margin=1e-3)
        c = m.sampler.detect(p, env, R)
        return c, c.jacobian(m.n_nodes)

    both, Hb = detect(plane, sphere)
    only_plane, Hp = detect(plane)
    only_sphere, Hs = detect(sphere)
    assert only_plane.count >= 1 and only_sphere.count == 1
    assert both.count == only_plane.count + 1
    np.testing.assert_array_equal(Hb[:only_plane.count], Hp)
    np.testing.assert_array_equal(Hb[only_plane.count:], Hs)
    for i in range(only_plane.count):  # plane rows: translations only, weights (1 - xi, xi)
        e, xi = only_plane.element[i], only_plane.xi[i]
        row = np.zeros(6 * (ne + 1))
        row[6 * e:6 * e + 3] += (1 - xi) * np.array([0.0, 0.0, 1.0])
        row[6 * min(e + 1, ne):6 * min(e + 1, ne) + 3] += xi * np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(Hp[i], row, atol=1e-15)
