"""The compiled kernels of the FE core against independent references: dense linear
algebra (numpy) for the band kernels and the fused linearisation (FEModel._linearise,
built densely here from the model's parts: element tangents and forces, cable rows and
load tangent, contact rows), central differences for the element tangent and the tube
contacts' curvature blocks."""
from pathlib import Path

import numpy as np
import pytest

from catheter_drake.fem import so3
from catheter_drake.fem.banded import BandAssembler, BandedCholesky, NotPositiveDefinite
from catheter_drake.fem.beam import effective_shear, element_terms
from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.yamlio import from_dict

MODELS = Path(__file__).resolve().parents[1] / "models"


def _dense(Ke):
    ne = len(Ke)
    K = np.zeros((6 * ne + 6, 6 * ne + 6))
    for e in range(ne):
        K[6 * e:6 * e + 12, 6 * e:6 * e + 12] += Ke[e]
    return K


@pytest.fixture
def spd_chain():
    rng = np.random.default_rng(7)
    ne = 40
    A = rng.standard_normal((ne, 12, 12))
    return rng, np.einsum("eij,ekj->eik", A, A) + 0.1 * np.eye(12)


def test_band_assembly_equals_the_dense_sum(spd_chain):
    rng, Ke = spd_chain
    ab = BandAssembler(len(Ke) + 1).assemble(Ke)
    K = _dense(Ke)
    n = K.shape[0]
    for r in range(12):
        np.testing.assert_array_equal(ab[r, :n - r], np.diagonal(K, -r))
    ge = rng.standard_normal((len(Ke), 12))
    g = np.zeros(n)
    for e in range(len(Ke)):
        g[6 * e:6 * e + 12] += ge[e]
    np.testing.assert_allclose(BandAssembler(len(Ke) + 1).assemble_vector(ge), g, rtol=0, atol=1e-14)


def test_band_cholesky_solves_and_compliance_match_dense_algebra(spd_chain):
    rng, Ke = spd_chain
    ab = BandAssembler(len(Ke) + 1).assemble(Ke)[:, 6:]
    K = _dense(Ke)[6:, 6:]
    L = BandedCholesky(ab)
    b = rng.standard_normal(K.shape[0])
    x = np.linalg.solve(K, b)
    assert np.abs(L.solve(b) - x).max() <= 1e-12 * np.abs(x).max()
    B = rng.standard_normal((K.shape[0], 3))
    X = np.linalg.solve(K, B)
    assert np.abs(L.solve(B) - X).max() <= 1e-12 * np.abs(X).max()
    m = 9
    H = rng.standard_normal((m, K.shape[0]))
    first = rng.integers(0, K.shape[0], m)
    first[0] = 0
    first[1] = K.shape[0] - 1
    for i in range(m):
        H[i, :first[i]] = 0.0
    W = H @ np.linalg.solve(K, H.T)
    got = L.projected(H, first)
    assert np.abs(got - W).max() <= 1e-12 * np.abs(W).max()
    np.testing.assert_array_equal(got, got.T)


def test_band_cholesky_reports_the_first_bad_pivot():
    Ke = np.tile(np.eye(12), (3, 1, 1))
    ab = BandAssembler(4).assemble(Ke)
    ab[0, 9] = -1.0                       # DOF 9 loses its diagonal
    with pytest.raises(NotPositiveDefinite, match="DOF 9"):
        BandedCholesky(ab)


def _chain(rng, N, deform):
    L0 = np.full(N - 1, 0.05)
    s = np.concatenate([[0.0], np.cumsum(L0)])
    Q = so3.exp(rng.standard_normal((1, 3)))[0]   # a rigid placement
    p = (s[:, None] * Q[:, 0]) + rng.standard_normal(3)
    R = np.repeat(Q[None], N, axis=0)
    if deform:
        p = p + deform * 0.05 * rng.standard_normal((N, 3))
        R = so3.exp(deform * rng.standard_normal((N, 3))) @ R
    Ck = np.tile([1.0, 2.0, 3.0], (N - 1, 1))
    Cg = effective_shear(np.tile([300.0, 100.0, 80.0], (N - 1, 1)), Ck, L0)
    return p, R, L0, Cg, Ck


def _fd_hessian(p, R, L0, Cg, Ck, h=1e-6):
    N = len(p)

    def grad(q):
        q = q.reshape(N, 6)
        t = element_terms(p + q[:, :3], so3.exp(q[:, 3:]) @ R, L0, Cg, Ck, tangent=False)
        g = np.zeros((N, 6))
        g[:-1] += t.grad[:, :6]
        g[1:] += t.grad[:, 6:]
        return g.ravel()
    return np.array([(grad(h * e) - grad(-h * e)) / (2 * h) for e in np.eye(6 * N)]).T


def test_element_tangent_is_the_derivative_of_the_forces_when_unstressed():
    # a rigidly placed straight chain carries no stress: the tangent is exactly dF/dx there
    p, R, L0, Cg, Ck = _chain(np.random.default_rng(2), 5, 0.0)
    t = element_terms(p, R, L0, Cg, Ck)
    K = _dense(t.K)
    fd = _fd_hessian(p, R, L0, Cg, Ck)
    assert np.abs(K - fd).max() <= 1e-6 * np.abs(fd).max()
    assert np.abs(t.grad).max() < 1e-12 * np.abs(Cg).max()


@pytest.mark.parametrize("deform", [1e-3, 1e-2])
def test_element_tangent_matches_the_derivative_to_leading_order(deform):
    # stressed: the tangent is exact in its material part and leading-order in the geometric
    # part (DESIGN.md section 3: it only sets the Newton rate), so its error against the
    # symmetric part of dF/dx shrinks with the stress; and the geometric part is what
    # brings it from O(stress) to that
    p, R, L0, Cg, Ck = _chain(np.random.default_rng(3), 5, deform)
    t = element_terms(p, R, L0, Cg, Ck)
    fd = _fd_hessian(p, R, L0, Cg, Ck)
    sym = 0.5 * (fd + fd.T)
    scale = np.abs(fd).max()
    err = np.abs(_dense(t.K) - sym).max() / scale
    err_material = np.abs(_dense(t.K_material) - sym).max() / scale
    assert err < 5 * deform ** 2 + 1e-7
    assert err < 0.5 * err_material
    np.testing.assert_allclose(t.K, np.swapaxes(t.K, 1, 2), rtol=0, atol=1e-13 * scale)


@pytest.mark.parametrize("geometric", [False, True])
def test_element_kernel_band_output_is_the_dense_sum_of_its_element_tangents(geometric):
    # the fused linearisation takes the element kernel's band output (each element's tangent
    # added straight into the band); its values are those of the per-element tangents (checked
    # against central differences above), summed densely here
    from catheter_drake.fem.beam import _element_kernel, rotation_terms
    p, R, L0, Cg, Ck = _chain(np.random.default_rng(4), 6, 1e-2)
    t = element_terms(p, R, L0, Cg, Ck, geometric=geometric)
    ne, N = len(L0), len(p)
    band = np.zeros((6 * N, 12))
    no_k = np.empty((0, 12, 12))
    _element_kernel(p, R, L0, Cg, Ck, np.zeros((ne, 3)), *rotation_terms(R), True, geometric, np.empty((ne, 12)),
                    no_k, no_k, band, np.empty((ne, 3, 3)), *[np.empty((ne, 3)) for _ in range(4)])
    K = _dense(t.K)
    assert np.abs(K).max() > 0
    for r in range(12):
        np.testing.assert_allclose(band[:6 * N - r, r], np.diagonal(K, -r), rtol=0, atol=1e-12 * np.abs(K).max())


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-5, 1e-3, 0.5, 3.0])
def test_exp_and_rotate_match_scipy(scale):
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(int(scale * 1e9) % 1000 + 1)
    phi = scale * rng.standard_normal((30, 3))
    ref = Rotation.from_rotvec(phi).as_matrix()
    assert np.abs(so3.exp(phi) - ref).max() < 2e-15
    R = Rotation.random(30, random_state=3).as_matrix()
    assert np.abs(so3.rotate(phi, R) - ref @ R).max() < 1e-15
    assert so3.exp(phi[0]).shape == (3, 3) and so3.exp(phi.reshape(5, 6, 3)).shape == (5, 6, 3, 3)


def test_projected_compliance_keeps_the_forward_substitution_for_the_update(spd_chain):
    """_projected_compliance with a right-hand side b: hb = H K^-1 b, and its Z gives
    K^-1 (b + H^T lam) by one backward substitution (:func:`_increment_kernel`), both
    against dense solves."""
    from catheter_drake.fem.banded import _projected_compliance
    from catheter_drake.fem.model import _increment_kernel
    rng, Ke = spd_chain
    ab = BandAssembler(len(Ke) + 1).assemble(Ke)[:, 6:]
    K = _dense(Ke)[6:, 6:]
    n, m = K.shape[0], 7
    L = BandedCholesky(ab)
    H = rng.standard_normal((m, n))
    first = np.sort(rng.integers(0, n, m))[::-1].copy()
    for i in range(m):
        H[i, :first[i]] = 0.0
    b, lam = rng.standard_normal(n), rng.standard_normal(m)
    W, Z, order, hb = np.empty((m, m)), np.empty((n, m + 1)), np.empty(m, np.int64), np.empty(m)
    Z[:, 0] = b
    _projected_compliance(L._c, H, first, W, Z, order, hb)
    ref_hb = H @ np.linalg.solve(K, b)
    assert np.abs(hb - ref_hb).max() <= 1e-12 * np.abs(ref_hb).max()
    dx = np.linalg.solve(K, b + H.T @ lam)
    got = _increment_kernel(L._c, Z, order, lam)
    assert np.abs(got - dx).max() <= 1e-12 * np.abs(dx).max()
    np.testing.assert_array_equal(np.sort(first[order]), first[order])   # columns by first row


@pytest.mark.parametrize("env", ["paper_soft_tube", "spheres"])
def test_linearisation_equals_dense_algebra(env):
    """W = H K^-1 H^T + compliance, delta_free = delta + H K^-1 f and the update's
    dx = K^-1 (f + H^T lam), with K, f and H assembled densely from the parts."""
    cath = MODELS / "catheters" / "paper_catheter.yaml"
    if env == "spheres":
        obs = [{"kind": "sphere", "center": [0.03 + 0.01 * i, 0.0, -0.0047], "radius": 0.001,
                "stiffness": 1e6 if i % 2 else None} for i in range(4)]
        m0 = FEModel.from_files(cath)
        model = FEModel(m0.sections, m0.cables, Environment.from_spec(
            from_dict(EnvironmentSpec, {"name": "s", "obstacles": obs})), tip_offset=0.002, spec=m0.spec)
        state = model.rest_state(0.02)
    else:
        model = FEModel.from_files(cath, MODELS / "environments" / f"{env}.yaml")
        state = model.rest_state(0.12)
    rng = np.random.default_rng(4)
    state.p[1:] += rng.normal(scale=2e-6, size=state.p[1:].shape)   # (small: K stays positive definite)
    state.lam_a = np.array([0.0, 0.3, 0.0, 0.8])
    state.lam_c_sample = np.where(rng.random(model.sampler.n_samples) < 0.5, rng.random(model.sampler.n_samples), 0)
    inputs = Inputs(insertion=state.insertion, tip_force=[0.0, 0.01, -0.02],
                    prescribed_tip=([[0.0, 1.0, 0.0]], [0.0]))
    lin = model._linearise(state, inputs)
    c = lin.contacts
    assert c.count >= 2
    p, R = state.p, state.R
    t = element_terms(p, R, model.L0, model.C_gamma, model.C_kappa)
    da, Ha, Kc = model.cables.evaluate(p, R, state.lam_a)
    Ke = t.K + Kc
    el, blocks = c.curvature_blocks(model.environment, state.lam_c_sample)
    np.add.at(Ke, el, blocks)
    K = _dense(Ke)[6:, 6:]
    f = (model._external(state, inputs) - model._assembler.assemble_vector(t.grad))[6:]
    N = model.n_nodes
    tip = p[-1] + R[-1][:, 0] * model.tip_offset
    He = np.zeros((3, 6 * N))
    He[:, -6:-3] = np.eye(3)
    w = R[-1][:, 0] * model.tip_offset
    He[:, -3:] = -np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    H = np.vstack([He, Ha, c.jacobian(N), np.array([[0.0, 1.0, 0.0]]) @ He])[:, 6:]
    delta = np.concatenate([tip, da, c.gap, [tip[1]]])
    W = H @ np.linalg.solve(K, H.T)
    W[np.arange(7, 7 + c.count), np.arange(7, 7 + c.count)] += c.compliance
    scale = np.abs(W).max()
    assert np.abs(lin.Wfull - W).max() <= 1e-9 * scale
    dfree = delta + H @ np.linalg.solve(K, f)
    assert np.abs(lin.dfree - dfree).max() <= 1e-9 * np.abs(dfree).max()
    np.testing.assert_allclose(lin.H, H, rtol=0, atol=1e-15)
    lam = np.concatenate([np.zeros(3), rng.random(len(delta) - 3)])
    dx = np.linalg.solve(K, f + H.T @ lam)
    assert np.abs(lin.increment(lam) - dx).max() <= 1e-9 * np.abs(dx).max()


def test_tube_curvature_blocks_are_minus_lambda_times_the_gap_hessian():
    """In a straight tube the gap of a sample point x = (1 - xi) p_a + xi p_b is R - rho - r,
    so -lambda d^2 gap / dp^2 over the two nodes' positions is the curvature block; its
    derivative is that of the contact row (normal weighted by 1 - xi, xi), by central
    differences."""
    env = Environment.from_spec(from_dict(EnvironmentSpec, {"name": "t", "tube": {
        "centreline": {"start": [0, 0, 0], "direction": [1, 0, 0],
                       "pieces": [{"kind": "straight", "length": 0.3}]}, "inner_radius": 0.01}}))
    model = FEModel(Sections.uniform(0.2, 6, EA=1e5, GA=1e5, EI=1.0, GJ=1.0, radius=0.002), environment=env,
                    contact_margin=1.0)
    state = model.rest_state(0.01)
    state.p[:, 1:] += np.random.default_rng(2).uniform(-4e-3, 4e-3, (model.n_nodes, 2))   # all off the axis
    lam = np.random.default_rng(3).random(model.sampler.n_samples) + 0.1
    c = model.detect_contacts(state)
    el, blocks = c.curvature_blocks(env, lam)
    assert len(el) == c.count == model.sampler.n_samples
    h = 1e-7
    for r in range(c.count):
        e, k = c.element[r], c.sample[r]
        Bp = blocks[r][np.ix_([0, 1, 2, 6, 7, 8], [0, 1, 2, 6, 7, 8])]
        fd = np.empty((6, 6))
        for j in range(6):
            node, d = e + j // 3, j % 3
            rows = []
            for sgn in (1, -1):
                s = state.copy()
                s.p[node, d] += sgn * h
                cc = model.detect_contacts(s)
                i = np.flatnonzero(cc.sample == k)[0]
                rows.append(cc.jacobian(model.n_nodes)[i].reshape(-1, 6)[[e, e + 1], :3].ravel())
            fd[:, j] = (rows[0] - rows[1]) / (2 * h)
        assert np.abs(Bp + lam[k] * fd).max() <= 1e-5 * np.abs(Bp).max()
        assert np.all(blocks[r][3:6] == 0) and np.all(blocks[r][9:] == 0)


@pytest.mark.parametrize("max_rotation", [np.inf, 1e-4])
def test_update_kernel_is_the_increment_with_exp_frames(spd_chain, max_rotation):
    """_update_kernel: dx = K^-1 (f + H^T lam) (dense solve), scaled so that no node turns
    by more than max_rotation; positions add, frames become exp([dtheta]x) R (scipy's
    rotation vectors), node 0 unchanged; the contact forces summed per sample point, the
    largest |dp_i - shift| and max |dx| from the same dense dx."""
    from scipy.spatial.transform import Rotation
    from catheter_drake.fem.banded import _projected_compliance
    from catheter_drake.fem.model import _update_kernel
    rng, Ke = spd_chain
    ab = BandAssembler(len(Ke) + 1).assemble(Ke)[:, 6:]
    K = _dense(Ke)[6:, 6:]
    n, n_e, n_a, n_c = K.shape[0], 3, 2, 4
    m = n_e + n_a + n_c
    L = BandedCholesky(ab)
    H = rng.standard_normal((m, n))
    first = np.zeros(m, np.int64)
    f, lam = 1e-3 * rng.standard_normal(n), 1e-3 * rng.random(n_a + n_c)
    W, Z, order, hb = np.empty((m, m)), np.empty((n, m + 1)), np.empty(m, np.int64), np.empty(m)
    Z[:, 0] = f
    _projected_compliance(L._c, H, first, W, Z, order, hb)
    N = len(Ke) + 1
    p = rng.standard_normal((N, 3))
    R = Rotation.random(N, random_state=5).as_matrix()
    sample = np.array([3, 0, 3, 7])
    shift = np.array([1e-4, 0.0, -2e-4])
    got = _update_kernel(L._c, Z, order, n_e, lam, n_a, n_c, max_rotation, p, R, sample, 9, shift)
    pn, Rn, dx, rot, corr, lc, d_max = got
    ref = np.linalg.solve(K, f + H[n_e:].T @ lam).reshape(-1, 6)
    ref_rot = np.linalg.norm(ref[:, 3:], axis=1).max()
    assert rot == pytest.approx(ref_rot, rel=1e-10)
    assert (ref_rot > max_rotation) == np.isfinite(max_rotation)   # the damped case is exercised
    if ref_rot > max_rotation:
        ref = ref * (max_rotation / ref_rot)
    tol = 1e-10 * np.abs(ref).max()
    assert np.abs(dx.reshape(-1, 6) - ref).max() <= tol
    assert np.abs(pn[1:] - (p[1:] + ref[:, :3])).max() <= tol
    np.testing.assert_array_equal(pn[0], p[0])
    np.testing.assert_array_equal(Rn[0], R[0])
    assert np.abs(Rn[1:] - Rotation.from_rotvec(ref[:, 3:]).as_matrix() @ R[1:]).max() <= 1e-12
    assert corr == pytest.approx(np.abs(ref).max(), rel=1e-10)
    assert d_max == pytest.approx(np.linalg.norm(ref[:, :3] - shift, axis=1).max(), rel=1e-10)
    np.testing.assert_allclose(lc, [lam[n_a + 1], 0, 0, lam[n_a] + lam[n_a + 2], 0, 0, 0, lam[n_a + 3], 0],
                               rtol=1e-15, atol=0)
    assert _update_kernel(L._c, Z, order, n_e, lam, n_a, n_c, max_rotation, p, R, sample, 9,
                          np.zeros(0))[-1] == 0.0


def test_linearisation_falls_back_to_the_material_tangent_when_the_geometric_one_is_indefinite():
    """A straight rod squeezed to half its length (axial force ~EA/2, far above the Euler
    load): K_material + K_geometric is indefinite, so the fused kernel factors the material
    tangent alone. W of the tip rows and delta_free against dense algebra on
    element_terms(geometric=False), and against that a dense Cholesky of the full tangent
    fails (the case is the fallback's)."""
    model = FEModel(Sections.uniform(0.2, 12, EA=1e3, GA=1e3, EI=1e-3, GJ=1e-3))
    state = model.rest_state(0.0)
    state.p[:, 0] *= 0.5
    state.p[1:, 1] += 1e-4 * np.sin(np.arange(1, len(state.p)))   # off the straight line
    full = element_terms(state.p, state.R, model.L0, model.C_gamma, model.C_kappa)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(_dense(full.K)[6:, 6:])
    lin = model._linearise(state, Inputs())
    t = element_terms(state.p, state.R, model.L0, model.C_gamma, model.C_kappa, geometric=False)
    K = _dense(t.K)[6:, 6:]
    f = (model._external(state, Inputs()) - model._assembler.assemble_vector(t.grad))[6:]
    He = np.zeros((3, K.shape[0]))
    He[:, -6:-3] = np.eye(3)
    W = He @ np.linalg.solve(K, He.T)
    assert np.abs(lin.Wfull - W).max() <= 1e-9 * np.abs(W).max()
    dfree = state.p[-1] + He @ np.linalg.solve(K, f)
    assert np.abs(lin.dfree - dfree).max() <= 1e-9 * np.abs(dfree).max()


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-4, 3e-3, 0.02, 0.1, 0.4, 0.9, 0.99, 1.2, 2.5])
def test_rotation_terms_match_closed_forms(angle):
    """rotation_terms (series summed to the degree the angle needs, closed forms above
    1 rad) against scipy's log and the closed forms of exp(phi/2), J_r(phi)^-1 and
    M = J_r(phi/2) J_r(phi)^-1 / 2 (J_r's coefficients from their Taylor series in t)."""
    from scipy.spatial.transform import Rotation
    from catheter_drake.fem.beam import rotation_terms
    rng = np.random.default_rng(int(angle * 1e4) + 5)
    ne = 12
    axes = rng.standard_normal((ne, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    phi_ref = angle * rng.uniform(0.5, 1.0, ne)[:, None] * axes
    Ra = Rotation.random(ne, random_state=4).as_matrix()
    R = np.empty((ne + 1, 3, 3))
    R[0] = Ra[0]
    for e in range(ne):                         # R_b = R_a exp(phi_e)
        R[e + 1] = R[e] @ Rotation.from_rotvec(phi_ref[e]).as_matrix()
    phi, Eh, JM = rotation_terms(R)
    assert np.abs(phi - phi_ref).max() <= 1e-15 + 1e-13 * angle

    from math import factorial

    def jr(v):   # I - (1 - cos t)/t^2 [v] + (t - sin t)/t^3 [v]^2, both coefficients by their series
        q = float(v @ v)
        S = so3.hat(v)
        a = sum((-q) ** k / factorial(2 * k + 2) for k in range(16))
        b = sum((-q) ** k / factorial(2 * k + 3) for k in range(16))
        return np.eye(3) - a * S + b * S @ S

    for e in range(ne):
        v = phi[e]
        np.testing.assert_allclose(Eh[e], Rotation.from_rotvec(v / 2).as_matrix(), rtol=0, atol=3e-15)
        Jinv = np.linalg.inv(jr(v))
        np.testing.assert_allclose(JM[e, :3], Jinv, rtol=0, atol=1e-14)
        np.testing.assert_allclose(JM[e, 3:], 0.5 * jr(v / 2) @ Jinv, rtol=0, atol=1e-14)


def test_stored_series_tables_are_their_exact_derivations():
    """The rotation kernel's stored constants (beam._SERIES, beam._TERMS_BELOW) are bit for
    bit what their derivations give: the Taylor coefficients from exact rationals
    (Bernoulli numbers, Fractions) and the degree each angle needs; and the first column,
    t / sin t, against its closed form at small angles."""
    from catheter_drake.fem import beam
    exact = beam._series_coefficients(beam._SERIES.shape[0] - 1)
    assert beam._SERIES.shape == (19, 10)
    assert np.array_equal(beam._SERIES, exact)
    assert np.array_equal(beam._TERMS_BELOW, beam._terms_needed(exact))
    t = np.array([0.05, 0.3, 0.8])
    series = np.polyval(beam._SERIES[::-1, 0], t * t)
    np.testing.assert_allclose(series, t / np.sin(t), rtol=2e-16, atol=0)


def test_energy_kernel_matches_closed_forms_and_the_gradient():
    """_energy_kernel: a uniformly stretched, a uniformly twisted and a uniformly bent
    chain (nodes on a circular arc, frames along it) against L/2 (EA eps^2), L/2 GJ tau^2
    and L/2 (EI kappa^2 + EA (chord / L0 - 1)^2); and on a deformed chain its directional
    derivative (central differences, world-frame spins) against the element gradient."""
    from catheter_drake.fem.beam import _energy_kernel, rotation_terms
    ne, L = 20, 0.4
    L0 = np.full(ne, L / ne)
    Ck = np.tile([0.7, 1.3, 1.1], (ne, 1))          # GJ, EI_y, EI_z (N m^2)
    Cg = np.tile([2e3, 9e2, 8e2], (ne, 1))          # EA, shear (N)
    k0 = np.zeros((ne, 3))
    s = np.concatenate([[0.0], np.cumsum(L0)])

    def U(p, R):
        rot = rotation_terms(R)
        return _energy_kernel(p, R, L0, Cg, Ck, k0, rot[0], rot[1])

    eps = 1e-3
    p = np.zeros((ne + 1, 3))
    p[:, 0] = (1 + eps) * s
    I = np.repeat(np.eye(3)[None], ne + 1, axis=0)
    assert U(p, I) == pytest.approx(0.5 * L * Cg[0, 0] * eps ** 2, rel=1e-12)
    tau = 0.8
    Rt = so3.exp(np.outer(tau * s, [1.0, 0.0, 0.0]))
    p[:, 0] = s
    assert U(p, Rt) == pytest.approx(0.5 * L * Ck[0, 0] * tau ** 2, rel=1e-12)
    kappa = 2.0                                     # arc in the x-y plane, bending about z
    a = kappa * s
    p = np.stack([np.sin(a) / kappa, (1 - np.cos(a)) / kappa, 0 * a], axis=1)
    Rb = so3.exp(np.outer(a, [0.0, 0.0, 1.0]))
    chord = 2 * np.sin(kappa * L0[0] / 2) / kappa
    ref = 0.5 * L * (Ck[0, 2] * kappa ** 2 + Cg[0, 0] * (chord / L0[0] - 1) ** 2)
    assert U(p, Rb) == pytest.approx(ref, rel=1e-12)

    p, R, L0d, Cgd, Ckd = _chain(np.random.default_rng(11), 7, 1e-2)
    t = element_terms(p, R, L0d, Cgd, Ckd, tangent=False)
    g = np.zeros((7, 6))
    g[:-1] += t.grad[:, :6]
    g[1:] += t.grad[:, 6:]
    v = np.random.default_rng(12).standard_normal((7, 6))
    h = 1e-6

    def Ud(x):
        q = x * v
        Rq = so3.exp(q[:, 3:]) @ R
        rot = rotation_terms(Rq)
        return _energy_kernel(p + q[:, :3], Rq, L0d, Cgd, Ckd, np.zeros((6, 3)), rot[0], rot[1])
    fd = (Ud(h) - Ud(-h)) / (2 * h)
    assert fd == pytest.approx(float((g * v).sum()), rel=1e-6)


@pytest.mark.parametrize("strain", [-1e-3, 1e-3, 1e-2])
def test_axially_stressed_element_has_no_stiffness_against_a_spin_about_its_axis(strain):
    # A straight element stretched (or compressed) along its axis: spinning both nodes by
    # the same angle about that axis is a rigid motion that leaves the axial force on the
    # axis, so dF = 0 exactly (closed form), in the tangent as in the central differences.
    rng = np.random.default_rng(11)
    Q = so3.exp(rng.standard_normal((1, 3)))[0]
    L0 = np.full(1, 0.05)
    p = np.array([np.zeros(3), 0.05 * (1 + strain) * Q[:, 0]]) + rng.standard_normal(3)
    R = np.repeat(Q[None], 2, axis=0)
    Ck = np.array([[1.0, 2.0, 3.0]])
    Cg = effective_shear(np.array([[300.0, 100.0, 80.0]]), Ck, L0)
    t = element_terms(p, R, L0, Cg, Ck)
    axial = t.grad[0, 6:9] @ Q[:, 0]
    assert abs(axial - Cg[0, 0] * strain) <= 1e-9 * abs(Cg[0, 0] * strain)   # EA strain, the pre-stress
    spin = np.concatenate([np.zeros(3), Q[:, 0], np.zeros(3), Q[:, 0]])
    scale = np.abs(_dense(t.K)).max()
    assert np.abs(_dense(t.K) @ spin).max() <= 1e-12 * scale
    assert np.abs(_fd_hessian(p, R, L0, Cg, Ck) @ spin).max() <= 1e-6 * scale
