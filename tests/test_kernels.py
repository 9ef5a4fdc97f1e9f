"""The compiled kernels of the FE core against independent references: dense linear
algebra (numpy) for the band kernels, central differences for the element tangent."""
import numpy as np
import pytest

from catheter_drake.fem import so3
from catheter_drake.fem.banded import BandAssembler, BandedCholesky, NotPositiveDefinite
from catheter_drake.fem.beam import effective_shear, element_terms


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
