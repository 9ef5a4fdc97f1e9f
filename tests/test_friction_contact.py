"""Coulomb contact friction (issue 15): environment key, tangential rows, forward solve.

References are closed forms derived here (stick/slip threshold of a rod on a plane, the
capstan ratio of a flexible rod through an arc) and the frictionless limit (mu = 0 must
give the frictionless path's arrays bit for bit, as the issue demands).
"""
from __future__ import annotations

import numpy as np
import pytest

from catheter_drake.geometry.environment import load_environment
from catheter_drake.yamlio import ConfigError

TUBE_ENV = """name: t
tube:
  centreline:
    start: [0, 0, 0]
    direction: [1, 0, 0]
    up: [0, 0, 1]
    pieces:
      - {kind: straight, length: 0.1}
  inner_radius: 0.014
  friction: TUBE_MU
obstacles:
  - {kind: plane, point: [0, 0, -0.01], normal: [0, 0, 1], friction: OB_MU}
"""


def _env_file(tmp_path, tube_mu="0.2", ob_mu="0.5"):
    f = tmp_path / "env.yaml"
    f.write_text(TUBE_ENV.replace("TUBE_MU", tube_mu).replace("OB_MU", ob_mu))
    return f


def test_friction_key_on_tube_and_obstacles(tmp_path):
    env = load_environment(_env_file(tmp_path))
    assert env.friction.tolist() == [0.2, 0.5] and env.frictional
    f = tmp_path / "nofric.yaml"
    f.write_text(TUBE_ENV.replace("  friction: TUBE_MU\n", "").replace(", friction: OB_MU", ""))
    env = load_environment(f)
    assert env.friction.tolist() == [0.0, 0.0] and not env.frictional


@pytest.mark.parametrize("where", ["tube", "obstacle"])
@pytest.mark.parametrize("value, shown", [(".nan", "nan"), (".inf", "inf"), ("-0.1", "-0.1"), ("3", "3"),
                                          ("rough", "rough")])
def test_bad_friction_names_file_field_and_value(tmp_path, where, value, shown):
    f = _env_file(tmp_path, *((value, "0.1") if where == "tube" else ("0.1", value)))
    field = "tube.friction" if where == "tube" else "obstacles[0].friction"
    with pytest.raises(ConfigError) as e:
        load_environment(f)
    msg = str(e.value)
    assert str(f) in msg and field in msg and shown in msg, msg


# ----------------------------------------------------------------------------- the solver
from catheter_drake.control.friction import SLIP, STICK, friction_residual, solve_friction  # noqa: E402


@pytest.mark.parametrize("qt, mode", [((0.03, -0.04), STICK), ((0.3, -0.4), SLIP)])
def test_single_contact_closed_form(qt, mode):
    """W = diag(a, b, b): lam_n = -q_n / a; sticking needs |lam_t| = |q_t| / b <= mu lam_n,
    else slip with lam_t = -mu lam_n q_t / |q_t| (opposite the free tangential motion)."""
    a, b, mu, qn = 2.0, 0.5, 0.4, -1.0
    q = np.array([qn, *qt])
    r = solve_friction(np.diag([a, b, b]), q, np.array([0, 3]), np.array([mu]))
    ln = -qn / a
    qt = np.array(qt)
    lt = -qt / b if mode == STICK else -mu * ln * qt / np.linalg.norm(qt)
    assert r.mode[0] == mode and r.status == "solved"
    assert np.allclose(r.lam, [ln, *lt], rtol=0, atol=1e-12)


def test_separated_contact_carries_no_force():
    r = solve_friction(np.diag([2.0, 0.5, 0.5]), np.array([1e-3, 1.0, 2.0]), np.array([0, 3]), np.array([0.5]))
    assert np.array_equal(r.lam, np.zeros(3)) and r.mode[0] == 0


def test_random_coupled_instances_meet_the_residual_bound():
    """Coupled PSD instances (cables as one-row blocks and up to 20 contacts): the residual of
    the returned forces, re-evaluated from its definition here, is <= 1e-8, and each
    contact's force and motion satisfy the law it reports."""
    rng = np.random.default_rng(1)
    for _ in range(40):
        nc, na = int(rng.integers(1, 21)), int(rng.integers(0, 3))
        n = na + 3 * nc
        B = rng.standard_normal((n, n + 3))
        W = B @ B.T / n + 1e-6 * np.eye(n)
        q = rng.standard_normal(n)
        ptr = np.concatenate([np.arange(na), na + 3 * np.arange(nc + 1)])
        mu = np.concatenate([np.zeros(na), rng.uniform(0.0, 1.0, nc)])
        r = solve_friction(W, q, ptr, mu)
        assert r.status == "solved", r.status
        lam, w = r.lam, W @ r.lam + q
        s_l = np.abs(lam).max() or 1.0
        s_w = max(np.abs(q).max(), np.abs(W @ lam).max()) or 1.0
        for k in range(len(ptr) - 1):
            i = ptr[k]
            assert lam[i] >= -1e-8 * s_l and w[i] >= -1e-8 * s_w and abs(lam[i] * w[i]) <= 1e-8 * s_l * s_w
            if ptr[k + 1] - i == 3:
                lt, wt = lam[i + 1:i + 3], w[i + 1:i + 3]
                assert np.linalg.norm(lt) <= mu[k] * lam[i] + 1e-8 * s_l
                assert mu[k] * lam[i] * np.linalg.norm(wt) + lt @ wt <= 1e-8 * s_l * s_w
        assert friction_residual(W, q, ptr, mu, lam) <= 1e-8


# ----------------------------------------------------------------------------- tangential rows
from catheter_drake.fem import so3  # noqa: E402
from catheter_drake.fem.catheter import Sections  # noqa: E402
from catheter_drake.fem.contacts import ContactSampler  # noqa: E402
from catheter_drake.geometry.environment import Environment, EnvironmentSpec, ObstacleSpec  # noqa: E402
from catheter_drake.yamlio import from_dict  # noqa: E402


def _material_point(c, j, p, R, L0):
    """The axis point of contact j at fixed (element, xi), written out here: the chord
    (1 - xi) p_a + xi p_b, or the Hermite curve through the nodes with tangents L0 t."""
    a, b, xi = c.element[j], c.element[j] + 1, c.xi[j]
    if c.curve is not None and c.curve[j]:
        h00, h10, h01, h11 = 2 * xi**3 - 3 * xi**2 + 1, xi**3 - 2 * xi**2 + xi, 3 * xi**2 - 2 * xi**3, xi**3 - xi**2
        ell = L0[a]
        return h00 * p[a] + h10 * ell * R[a][:, 0] + h01 * p[b] + h11 * ell * R[b][:, 0]
    return (1 - xi) * p[a] + xi * p[b]


def test_tangential_rows_are_the_derivative_of_the_surface_point_displacement():
    """H_t dq = d/dh of t . (X(x + h dq) - X0) - r psi(h) . (n x t) (central differences),
    psi the rotation since the anchor, X the material point at fixed (element, xi), for tube
    (chord) and capsule (Hermite curve) contacts of a bent catheter."""
    env = Environment.from_spec(from_dict(EnvironmentSpec, {
        "name": "fd",
        "tube": {"centreline": {"start": [0, 0, 0], "direction": [1, 0, 0], "up": [0, 0, 1],
                                "pieces": [{"kind": "straight", "length": 0.2}]},
                 "inner_radius": 0.004, "friction": 0.3},
        "obstacles": [{"kind": "capsule", "a": [0.05, -0.01, 0.0025], "b": [0.05, 0.01, 0.0025],
                       "radius": 0.001, "friction": 0.3}]}))
    ne, L = 10, 0.1
    sec = Sections.uniform(L, ne, EA=1e3, GA=1e3, EI=1e-3, GJ=1e-3, radius=0.001)
    rng = np.random.default_rng(3)
    s = np.linspace(0, L, ne + 1)
    p = np.column_stack([s, 1e-3 * np.sin(40 * s), 2.2e-3 * s / L])
    R = so3.exp(0.05 * rng.standard_normal((ne + 1, 3)))
    sampler = ContactSampler(ne + 1, sec.radius, sec.L0, 3, margin=5e-3)
    c = sampler.detect(p, env, R)
    assert c.count and np.any(c.curve) and np.any(~c.curve)
    sel = np.arange(c.count)
    T = c.tangent_basis(p)
    p0 = p - 1e-4 * rng.standard_normal(p.shape)
    H = np.zeros((2 * c.count, 6 * (ne + 1)))
    d = c.tangential_rows_into(H, sel, T, p, R, p0, R, sec.L0, surface=True)
    dq = rng.standard_normal((ne + 1, 6))

    def value(h):
        ph, Rh = p + h * dq[:, :3], so3.rotate(h * dq[:, 3:], R)
        psi = so3.log(np.einsum("kij,klj->kil", Rh, R))
        out = []
        for j in range(c.count):
            X = _material_point(c, j, ph, Rh, sec.L0)
            X0 = _material_point(c, j, p0, R, sec.L0)
            wb = c.xi[j] if c.weight is None else c.weight[j]
            ps = (1 - wb) * psi[c.element[j]] + wb * psi[c.element[j] + 1]
            for t in T[j]:
                out.append(t @ (X - X0) - c.radius[j] * ps @ np.cross(c.normal[j], t))
        return np.array(out)

    assert np.allclose(value(0.0), d, rtol=0, atol=1e-15)
    h = 1e-6
    fd = (value(h) - value(-h)) / (2 * h)
    assert np.allclose(H @ dq.ravel(), fd, rtol=0, atol=1e-8 * np.abs(fd).max())


# ----------------------------------------------------------------------------- frictionless limit
from pathlib import Path  # noqa: E402
import copy  # noqa: E402

from catheter_drake.fem.model import BeamState, FEModel, Inputs  # noqa: E402

MODELS = Path(__file__).resolve().parents[1] / "models"


def _s_tube_solve(env):
    m = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml")
    m.environment = env
    return m.solve(m.rest_state(0.06), Inputs(insertion=0.06, cable_tensions=[0, 0, 0, 2.5]), tol=1e-9)


def test_zero_friction_is_the_frictionless_path_bit_for_bit():
    """The S-tube with friction: 0 written out, and with mu > 0 only on an obstacle that the
    catheter never touches, give the shipped frictionless file's arrays exactly (the issue
    demands the paper's case unchanged, bitwise)."""
    shipped = load_environment(MODELS / "environments" / "paper_rigid_tube.yaml")
    ref = _s_tube_solve(shipped)
    assert ref.converged and (ref.lam_c > 1e-6).any()
    zero = copy.deepcopy(shipped.spec)
    zero.tube.friction = 0.0
    far = copy.deepcopy(shipped.spec)
    far.obstacles = [from_dict(ObstacleSpec, {"kind": "sphere", "center": [1.0, 1.0, 1.0], "radius": 0.01,
                                              "friction": 0.5})]
    for spec in (zero, far):
        env = Environment.from_spec(spec)
        r = _s_tube_solve(env)
        assert r.iterations == ref.iterations and r.status == ref.status
        for a, b in [(r.state.p, ref.state.p), (r.state.R, ref.state.R), (r.lam_c, ref.lam_c),
                     (r.constraint_space.W, ref.constraint_space.W), (r.tip, ref.tip)]:
            assert np.array_equal(a, b)
        assert r.lam_t.size == 0 and np.all(r.contact_mode == -1) and r.friction_residual == 0.0


# ----------------------------------------------------------------------------- references
def _plane_env(r, d0, mu):
    ob = {"kind": "plane", "point": [0, 0, -r - d0], "normal": [0, 0, 1], "friction": mu}
    return Environment.from_spec(from_dict(EnvironmentSpec, {"name": "plane", "obstacles": [ob]}))


def test_cantilever_tip_on_a_frictional_plane_sticks_then_slides_at_mu_n():
    """A cantilever (EI, GJ, length L, radius r) along +x whose tip rests on the plane
    z = -r - d0 under a tip load -P z, then is pushed along the plane by F_y.

    Normal load: the plane holds the tip at deflection d0, the beam carries k d0 (k = 3EI/L^3),
    so N = P - k d0 (P = 2 k d0 here: N = k d0), set up frictionless, then the push is a
    second step from that state (the step's start is the anchor of the tangential rows).
    Sticking: the friction force f (along y, at the surface point (0, 0, -r) below the tip
    node) twists the tip by phi = r f L / GJ and the tip node moves by v = (F_y + f) c_v,
    c_v = L^3 / 3EI; the surface point moves by v + r phi, which sticking holds at 0:
    f = -F_y c_v / (c_v + r^2 c_t), c_t = L / GJ (the push less a 3EI r^2/(GJ L^2) share
    taken by the twist). It slides once |f| would exceed mu N, at F* = mu N (c_v + r^2 c_t)
    / c_v; then f = -mu N and the tip node moves by (F_y - mu N) c_v.
    """
    EI, GJ, L, r, mu, d0 = 1.0, 1.0 / 1.3, 1.0, 0.01, 0.3, 1e-4
    sec = Sections.uniform(L, 20, EA=1e8, GA=1e8, EI=EI, GJ=GJ, radius=r)
    k = 3 * EI / L ** 3
    P, N = 2 * k * d0, k * d0
    m0 = FEModel(sec, environment=_plane_env(r, d0, 0.0))
    start = m0.solve(m0.rest_state(), Inputs(tip_force=[0, 0, -P]), tol=1e-12)
    assert start.converged and start.lam_c.max() == pytest.approx(N, rel=1e-6)
    m = FEModel(sec, environment=_plane_env(r, d0, mu), friction_on_surface=True)
    cv, ct = L ** 3 / (3 * EI), L / GJ
    F_star = mu * N * (cv + r * r * ct) / cv
    for frac in (0.5, 0.995, 1.005, 1.5):
        Fy = frac * F_star
        res = m.solve(start.state, Inputs(tip_force=[0, Fy, -P]), tol=1e-12)
        assert res.converged and res.status == "ok", res.status
        assert res.friction_residual <= 1e-8
        i = int(np.argmax(res.lam_c))
        assert res.lam_c[i] == pytest.approx(N, rel=1e-6)
        f = res.contact_tangential[i]
        assert abs(f[0]) <= 1e-4 * mu * N and abs(f[2]) <= 1e-12 * N  # axial: the bent beam shortens
        if frac < 1:
            assert res.contact_mode[i] == 1
            assert f[1] == pytest.approx(-Fy * cv / (cv + r * r * ct), rel=1e-5)
        else:
            assert res.contact_mode[i] == 2
            assert f[1] == pytest.approx(-mu * N, rel=1e-6)
            assert res.state.p[-1, 1] == pytest.approx((Fy - mu * N) * cv, rel=1e-3)


def _arc_rope(theta, mu, EI, T, EA=1e3, r_rod=1e-4, r_tube=2e-3, rho=0.1, h=4e-3, straight=0.03):
    """A rod of bending stiffness EI through a rigid tube: straight 30 mm, an arc turning by
    theta whose inner wall holds the rod's axis on radius rho, straight 30 mm; the base is
    clamped on the entry's inner wall line, the tip pulled by T along the exit's (the rod
    lies on the inner walls, its entry and exit lines the arc's tangents). The rod is laid
    along that path, brought to equilibrium frictionless under 0.3 T, then loaded by T with
    friction from there (every contact then slides towards the exit: the tension rises
    everywhere, so every point moves forwards). One contact sample per node: the rod's axis
    then meets the wall at the nodes only (three per element on a taut rod wrapped on a wall
    make the contact rows nearly dependent). Returns the solve and the entry tension (EA
    times the first element's axial strain)."""
    Rc = rho + r_tube - r_rod
    tube = {"centreline": {"start": [0, 0, 0], "direction": [1, 0, 0], "up": [0, 0, 1], "pieces": [
        {"kind": "straight", "length": straight}, {"kind": "arc", "radius": Rc, "angle": theta, "bend_direction": 0.0},
        {"kind": "straight", "length": straight}]}, "inner_radius": r_tube}
    z0 = r_tube - r_rod
    length = 2 * straight + rho * theta - 0.01
    ne = int(round(length / h))
    sec = Sections.uniform(length, ne, EA=EA, GA=EA, EI=EI, GJ=EI / 1.3, radius=r_rod)
    models = [FEModel(sec, environment=Environment.from_spec(from_dict(EnvironmentSpec, {
        "name": "arc", "tube": {**tube, "friction": f}})), base_position=(0, 0, z0), contact_samples_per_element=1)
        for f in (0.0, mu)]
    centre = np.array([straight, 0.0, z0 + rho])
    p, R = np.zeros((ne + 1, 3)), np.zeros((ne + 1, 3, 3))
    for i, s in enumerate(np.linspace(0, length, ne + 1)):
        phi = min(max((s - straight) / rho, 0.0), theta)
        t = np.array([np.cos(phi), 0.0, np.sin(phi)])
        p[i] = centre + rho * np.array([np.sin(phi), 0.0, -np.cos(phi)]) + (s - straight - rho * phi) * t
        if s < straight:
            p[i] = [s, 0.0, z0]
        R[i] = np.column_stack([t, [0.0, 1.0, 0.0], [-np.sin(phi), 0.0, np.cos(phi)]])
    exit_dir = np.array([np.cos(theta), 0.0, np.sin(theta)])
    pre = models[0].solve(BeamState(p, R, 0.0), Inputs(tip_force=0.3 * T * exit_dir), tol=1e-10)
    assert pre.converged, pre.status
    res = models[1].solve(pre.state, Inputs(tip_force=T * exit_dir), tol=1e-10, max_iterations=60)
    return res, EA * models[1].strains(res.state)[0, 0]


@pytest.mark.parametrize("theta, EI, T, h", [
    (np.pi / 2, 1e-5, 1.0, 4e-3), (np.pi, 1e-5, 1.0, 4e-3),
    (np.pi / 2, 1e-7, 1.0, 1e-3),                                # very flexible, its mesh refined
    (np.pi / 2, 1e-7, 0.02, 4e-3), (np.pi, 1e-7, 0.02, 4e-3),    # very flexible, light tension
    (np.pi / 2, 1e-8, 3e-3, 4e-3), (np.pi, 1e-8, 3e-3, 4e-3)])
def test_capstan_ratio_of_a_flexible_rod_pulled_through_an_arc(theta, EI, T, h):
    """Exit / entry tension of a rod sliding on the inner wall of an arc: e^{mu theta}.

    A string (EI = 0) on a wall of radius rho, sliding: normal force per length n = T / rho,
    friction mu n opposes the slide, so dT/dphi = mu T and T_exit / T_entry = e^{mu theta}.

    Bending stiffness, to first order in l / rho, l = sqrt(EI / T): the rod cannot follow
    the jump of wall curvature (1 / rho to 0) at the arc's ends. Near each end its free
    span is w = (l^2 / rho)(e^{-s/l} - 1 + s/l) (EI w'''' = T w'', curvature 1 / rho and
    tangent continuous at lift-off), which carries the shear EI w''' = sqrt(EI T) / rho:
    a concentrated reaction P = sqrt(EI T) / rho at each lift-off, whose friction mu P adds
    the often-quoted 2 mu l / rho to the ratio. But the span's far line is turned by
    P / T = l / rho from the lift-off tangent, and the far lines are the walls' (entry and
    exit fixed), so the distributed contact covers only theta - 2 l / rho: its friction
    loses exactly mu T 2 l / rho. The two cancel: the correction is
    e^{mu theta} (1 + 2 mu l / rho - 2 mu l / rho) = e^{mu theta}, to first order, the
    rest O(mu (l / rho)^2) (here l / rho <= 0.032: <= 2e-4) plus the discrete contacts'
    kinks (angle h / rho <= 0.04 each, relative mu^3 theta (h / rho)^2 / 12 <= 1e-6) and the
    rod's offset from the wall (none: friction acts at its axis). Within 1 %.

    The very flexible rods (EI = 1e-7 and 1e-8 N m^2): the discretisation is stable only
    where the axial force stays below the elements' effective shear stiffness 12 EI / h^2
    (FEModel._shear_instability; the next test): 12 EI / (T h^2) = 1.2 (EI 1e-7, T 1 N,
    h 1 mm), 3.75 (EI 1e-7, T 0.02 N, h 4 mm) and 2.5 (EI 1e-8, T 3 mN, h 4 mm); the ratio
    does not depend on T.
    """
    mu = 0.2
    assert 12 * EI / (T * h ** 2) > 1.0
    res, T_entry = _arc_rope(theta, mu, EI, T, h=h)
    assert res.converged and res.status == "ok", res.status
    assert res.friction_residual <= 1e-8
    loaded = res.lam_c > 1e-9 * T
    assert loaded.sum() >= 10 and np.all(res.contact_mode[loaded] == 2)  # sliding everywhere
    assert T / T_entry == pytest.approx(np.exp(mu * theta), rel=1e-2)


def test_a_rod_in_tension_above_its_effective_shear_stiffness_is_reported_unstable():
    """EI = 1e-7 N m^2 on 4 mm elements: effective shear stiffness 12 EI / h^2 = 0.075 N
    (closed form, beam.effective_shear with GA >> it), below the 0.3 N tip pull of the
    frictionless start through the arc: shearing an element by gamma releases
    (N - 12 EI / h^2) h gamma^2 / 2 > 0, so the discrete rod has no stable equilibrium
    near the smooth one. The solve must say so, not only "not converged"."""
    EI, h = 1e-7, 4e-3
    assert 12 * EI / h ** 2 < 0.3
    with pytest.raises(AssertionError, match="not converged: .* above their effective shear stiffness"):
        _arc_rope(np.pi / 2, 0.2, EI, 1.0, h=h)


# ----------------------------------------------------------------------------- Meshcat
def test_meshcat_draws_the_friction_parts_as_their_own_arrows():
    """A contact set with a friction part: its arrow is shown along the friction force (its
    frame's z axis), in the friction colour, beside the normal arrow; a contact without
    friction shows no friction arrow; the legend names the friction colour."""
    msgpack = pytest.importorskip("msgpack")
    from pydrake.geometry import Meshcat
    from catheter_drake.control.projection import ProjectionFrame
    from catheter_drake.systems.ports import ContactSet, Shape
    from catheter_drake.systems.visualizer import FRICTION_RGBA, LEGEND, CatheterVisualizer, arrow_rgba

    mc = Meshcat()
    vis = CatheterVisualizer(mc, with_plant_shape=False, max_arrows=2)
    ctx = vis.CreateDefaultContext()
    p = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]])
    vis.GetInputPort("fe_shape").FixValue(ctx, Shape(p, np.repeat(np.eye(3)[None], 3, 0), p[-1]))
    ft = np.array([[0.0, 0.02, -0.02], [0.0, 0.0, 0.0]])
    vis.GetInputPort("contact_forces").FixValue(ctx, ContactSet(p[1:], np.array([[0, 0, 1.0], [0, 0, 1.0]]),
                                                                np.array([0.1, 0.05]), ft))
    vis.GetInputPort("projection").FixValue(ctx, ProjectionFrame(0.0, np.zeros(3), np.eye(3), np.zeros(3), np.zeros(2)))
    vis.GetInputPort("tip_position").FixValue(ctx, p[-1])
    vis.GetInputPort("tip_valid").FixValue(ctx, [1.0])
    vis._publish(ctx)

    def visible(path):
        return msgpack.unpackb(mc._GetPackedProperty(path, "visible"))["value"]

    assert visible("/catheter_drake/friction/a0") and visible("/catheter_drake/contacts/a0")
    assert not visible("/catheter_drake/friction/a1") and visible("/catheter_drake/contacts/a1")
    M = np.array(msgpack.unpackb(mc._GetPackedTransform("/catheter_drake/friction/a0"))["matrix"]).reshape(4, 4).T
    assert np.allclose(M[:3, 2], ft[0] / np.linalg.norm(ft[0]), atol=1e-12)
    colour = np.array([FRICTION_RGBA.r(), FRICTION_RGBA.g(), FRICTION_RGBA.b()])
    for f in (0.0, 0.05, 0.1):  # never one of the normal arrows' colours
        assert np.abs(colour - np.array(arrow_rgba(f, 0.1)[:3])).max() >= 0.5
    assert any("friction" in label for label, _ in LEGEND)


@pytest.mark.parametrize("step", [+0.002, -0.002])
def test_s_tube_insertion_and_retraction_slide_against_the_motion(step):
    """The paper's catheter bent by cable 4 (2.5 N) in the S-tube with wall mu = 0.2, from
    its frictionless equilibrium at 60 mm inserted or retracted by 2 mm: each loaded
    contact slides with |f_t| = mu lam_n and its friction's axial part opposes the motion."""
    shipped = load_environment(MODELS / "environments" / "paper_rigid_tube.yaml")
    rough = copy.deepcopy(shipped.spec)
    rough.tube.friction = 0.2
    T = [0, 0, 0, 2.5]
    start = _s_tube_solve(shipped).state
    m = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml")
    m.environment = Environment.from_spec(rough)
    r = m.solve(start, Inputs(insertion=0.06 + step, cable_tensions=T), tol=1e-9)
    assert r.converged and r.status == "ok" and r.friction_residual <= 1e-8
    loaded = r.lam_c > 1e-9
    assert loaded.any() and np.all(r.contact_mode[loaded] == 2)
    ft = r.contact_tangential[loaded]
    assert np.allclose(np.linalg.norm(ft, axis=1), 0.2 * r.lam_c[loaded], rtol=1e-7)
    assert np.all(np.sign(ft @ m.axis) == -np.sign(step))


def _stage_force(m, r, inputs):
    """Axial force (N) the insertion stage applies to the catheter's base at the solved state
    ``r``, from the FE model's own internal forces: the first element's elastic force on the
    clamped base node and the cables' loads there (the cables' actuator rides on the stage),
    with the base's external load; independent of the contact forces."""
    from catheter_drake.fem.beam import element_terms
    s = r.state
    t = element_terms(s.p, s.R, m.L0, m.C_gamma, m.C_kappa, tangent=False)
    f = m._external(s, inputs) - m._assembler.assemble_vector(t.grad)
    f += m.cables.displacement_and_jacobian(s.p, s.R)[1].T @ r.lam_a
    assert not np.any(r.contacts.element == 0)          # (no contact row acts on the base node)
    return -float(f[:3] @ m.axis)                        # the stage balances what acts on the base


@pytest.mark.parametrize("mu", [0.0, 0.2])
def test_stage_force_is_the_axial_sum_of_the_contact_and_friction_forces(mu):
    """Insertion and retraction by 2 mm in the S-tube: the stage's axial force from the
    model's internal forces equals the axial sum of the contact forces it reports, normal
    plus friction, to 1e-6 relative (global equilibrium: the elastic and cable forces are
    internal); with mu = 0.2 the friction's part, each contact sliding at mu lam_n against
    the motion, makes insertion push harder than retraction by exactly its axial sum."""
    shipped = load_environment(MODELS / "environments" / "paper_rigid_tube.yaml")
    rough = copy.deepcopy(shipped.spec)
    rough.tube.friction = mu
    start = _s_tube_solve(shipped).state
    m = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml")
    m.environment = Environment.from_spec(rough)
    stage, friction = {}, {}
    for step in (+0.002, -0.002):
        inputs = Inputs(insertion=0.06 + step, cable_tensions=[0, 0, 0, 2.5])
        r = m.solve(start, inputs, tol=1e-10)
        assert r.converged and r.status == "ok"
        normal = r.contacts.normal * r.lam_c[:, None]
        axial_contacts = float(np.sum((normal + r.contact_tangential) @ m.axis))
        stage[step] = _stage_force(m, r, inputs)
        friction[step] = float(np.sum(r.contact_tangential @ m.axis))
        scale = float(np.sum(np.abs(normal)) + np.sum(np.abs(r.contact_tangential)))
        assert abs(stage[step] + axial_contacts) <= 1e-6 * scale, (stage[step], axial_contacts)
        if mu == 0.0:
            assert friction[step] == 0.0
        else:
            loaded = r.lam_c > 1e-9
            assert np.allclose(np.linalg.norm(r.contact_tangential[loaded], axis=1), mu * r.lam_c[loaded], rtol=1e-7)
            assert np.sign(friction[step]) == -np.sign(step)
    if mu > 0.0:
        assert stage[+0.002] > 0.0 > friction[+0.002] and friction[-0.002] > 0.0


@pytest.mark.parametrize("insertion, tension", [(0.10, 2.0), (0.12, 1.5)])
def test_s_tube_redundant_contacts_solve_to_the_cone_residual(insertion, tension):
    """The paper's catheter in the S-tube with wall mu = 0.3, bent by cable 4: the
    linearisation at the frictionless solve's end has 10-20 contacts whose rows are
    dependent (neighbouring samples on one rigid wall: W singular, the forces not unique).
    The forward friction solve, cold and warm-started, must reach the Coulomb conditions
    (module doc of control.friction) to 1e-8, and the two solutions must give the same
    gaps and tangential displacements w (unique where the forces are not: here to 1e-6 of
    the largest |w|)."""
    m = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml",
                           MODELS / "environments" / "paper_rigid_tube_mu0p3.yaml")
    m0 = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml",
                            MODELS / "environments" / "paper_rigid_tube.yaml")
    inp = Inputs(insertion=insertion, cable_tensions=[0, 0, 0, tension])
    state = m0.solve(m0.rest_state(insertion), inp, tol=1e-9).state
    lin = m._linearise(m._with_insertion(state, inp), inp, anchor=state)
    e = lin.n_e
    idx = np.arange(e, e + lin.n_a + lin.n_c + lin.n_t)
    W = lin.Wfull[np.ix_(idx, idx)]
    rows = np.arange(lin.n_a, len(idx))
    assert lin.n_c >= 10 and np.linalg.matrix_rank(W[np.ix_(rows, rows)]) <= len(rows) // 2
    ws = []
    for warm in (m._warm_start(state, lin), None):
        lam, _, residual, status = m._forces(lin, inp, warm)
        assert status == "ok" and residual <= 1e-8
        ws.append(W @ lam + lin.dfree[idx])
    # both ends satisfy the residual bound 1e-8, which is relative to the problem's scale
    # (|W| |lam| + |q|), not to |w|: seen up to 4e-7 of the largest |w| (0.10 m, 2.0 N)
    assert np.allclose(ws[0][rows], ws[1][rows], rtol=0, atol=1e-6 * np.abs(ws[0][rows]).max())
