"""The FE beam against closed-form and published references (no self-comparison)."""
import numpy as np
import pytest

from catheter_drake.fem import so3
from catheter_drake.fem.beam import effective_shear, element_terms
from catheter_drake.fem.cables import Cables
from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs

EI = 1.0
L = 1.0
STIFF = 1e8  # EA, GA >> EI/L^2: inextensible, shear-rigid (Euler-Bernoulli / elastica)


def cantilever(ne, EA=STIFF, GA=STIFF, length=L, ei=EI):
    return FEModel(Sections.uniform(length, ne, EA=EA, GA=GA, EI=ei, GJ=ei / 1.3))


def tip_angle_xz(model, state):
    """Angle of the tip tangent below the x axis, in the XZ plane (rad)."""
    t = state.R[-1][:, 0]
    return float(np.arctan2(-t[2], t[0]))


# ---------------------------------------------------------------- small deflections
@pytest.mark.parametrize("ne", [4, 20])
def test_small_tip_load_matches_euler_bernoulli(ne):
    P = 1e-4  # k = P L^2 / EI = 1e-4: linear regime
    m = cantilever(ne)
    r = m.solve(m.rest_state(), Inputs(tip_force=[0, 0, -P]), tol=1e-12)
    assert r.converged
    w = -m.tip_position(r.state)[2]
    w_eb = P * L ** 3 / (3 * EI) + P * L / STIFF  # bending + (negligible) shear
    assert w == pytest.approx(w_eb, rel=1e-3)
    assert tip_angle_xz(m, r.state) == pytest.approx(P * L ** 2 / (2 * EI), rel=1e-3)


def test_small_tip_moment_matches_euler_bernoulli():
    M = 1e-4
    m = cantilever(10)
    # A moment about -y bends the beam towards -z.
    r = m.solve(m.rest_state(), Inputs(tip_moment=[0, M, 0]), tol=1e-12)
    w = -m.tip_position(r.state)[2]
    assert w == pytest.approx(M * L ** 2 / (2 * EI), rel=1e-3)
    assert tip_angle_xz(m, r.state) == pytest.approx(M * L / EI, rel=1e-3)


def test_timoshenko_shear_deflection_is_exact_per_element():
    """Short thick beam: w = PL^3/3EI + PL/kGA exactly, even with 2 elements (RBF shear)."""
    P, GA = 1e-5, 10.0
    m = cantilever(2, GA=GA)
    r = m.solve(m.rest_state(), Inputs(tip_force=[0, 0, -P]), tol=1e-13)
    w = -m.tip_position(r.state)[2]
    assert w == pytest.approx(P * L ** 3 / (3 * EI) + P * L / GA, rel=1e-4)


@pytest.mark.parametrize("GA", [STIFF, 10.0], ids=["shear-rigid", "shear-soft"])
def test_tip_compliance_W_ee_is_L3_over_3EI(GA):
    """W_ee = H_e K^-1 H_e^T at the straight rest state: the cantilever's tip compliance.

    Lateral entries L^3/3EI + L/GA (Timoshenko: the shear term is exact per element with
    the residual-bending-flexibility correction; with GA = 1e8 it is 3e-8 of the bending
    term, with GA = 10 it is 30 %), axial L/EA, no coupling between the three.
    """
    m = cantilever(10, GA=GA)
    lin = m.linearise(m.rest_state())
    assert lin.constraint_space.W.shape == (3, 0)  # no actuator or contact columns
    W_ee = lin._lin.Wfull[:3, :3]  # the effector rows' own block (ConstraintSpace keeps only a, c columns)
    lateral = L ** 3 / (3 * EI) + L / GA
    assert W_ee[1, 1] == pytest.approx(lateral, rel=1e-6)
    assert W_ee[2, 2] == pytest.approx(lateral, rel=1e-6)
    assert W_ee[0, 0] == pytest.approx(L / STIFF, rel=1e-6)
    off = W_ee - np.diag(np.diag(W_ee))
    assert np.abs(off).max() <= 1e-9 * lateral
    # The same compliance seen through a prescribed tip displacement: its reaction is
    # the push divided by W_zz.
    r = m.solve(m.rest_state(), Inputs(prescribed_tip=([[0, 0, 1.0]], [-1e-4])), tol=1e-12)
    assert r.lam_tip[0] == pytest.approx(-1e-4 / lateral, rel=1e-3)


# ---------------------------------------------------------------- large deflections
ELASTICA = {  # k = PL^2/EI: (u/L, w/L, tip angle), DESIGN.md section 9 (Mattiasson 1981)
    1: (0.056433, 0.30172, 0.46135),
    2: (0.16064, 0.49346, 0.78175),
    3: (0.25442, 0.60325, 0.98602),
}


def elastica_error(ne, k):
    m = cantilever(ne)
    r = m.solve(m.rest_state(), Inputs(tip_force=[0, 0, -k * EI / L ** 2]), tol=1e-10)
    assert r.converged, r.status
    tip = m.tip_position(r.state)
    u, w = L - tip[0], -tip[2]
    uu, ww, aa = ELASTICA[k]
    return abs(u - uu * L), abs(w - ww * L), abs(tip_angle_xz(m, r.state) - aa)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_elastica_tip_load_50_elements(k):
    du, dw, da = elastica_error(50, k)
    assert du < 1e-4 * L and dw < 1e-4 * L
    assert da < 1e-4


def test_elastica_error_falls_with_refinement():
    errs = [max(elastica_error(ne, 2)[:2]) for ne in (8, 16, 32)]
    assert errs[0] > errs[1] > errs[2]
    # Second-order convergence: halving h divides the error by about 4.
    assert errs[0] / errs[1] > 3 and errs[1] / errs[2] > 3


@pytest.mark.parametrize("theta", [np.pi / 4, np.pi / 2, np.pi])
def test_pure_tip_moment_gives_circular_arc(theta):
    """M = theta EI / L bends the beam into an arc of angle theta.

    The one-point element keeps its chord at L0 under pure bending (Gamma = 0), so the
    discrete solution is the regular polygon with N chords of length L0 inscribed in a
    circle of radius L0 / (2 sin(theta / 2N)); it tends to the continuum arc at O(h^2).
    """
    ne = 40
    m = cantilever(ne)
    M = theta * EI / L
    r = m.solve(m.rest_state(), Inputs(tip_moment=[0, M, 0]), tol=1e-11)
    assert r.converged
    t = r.state.R[-1][:, 0]  # tip tangent (cos theta, 0, -sin theta), compared without wrapping
    assert np.allclose(t, [np.cos(theta), 0.0, -np.sin(theta)], atol=1e-9)
    rho_poly = (L / ne) / (2 * np.sin(theta / (2 * ne)))
    dist = np.linalg.norm(r.state.p - [0, 0, -rho_poly], axis=1)
    assert np.abs(dist - rho_poly).max() < 1e-9
    # And the continuum arc, to the polygon's O((theta/N)^2) chord error.
    tip = m.tip_position(r.state)
    expect = np.array([L * np.sin(theta) / theta, 0.0, -L * (1 - np.cos(theta)) / theta])
    assert np.abs(tip - expect).max() < L * (theta / ne) ** 2 / 10


# ---------------------------------------------------------------- cables
@pytest.mark.parametrize("theta", [np.pi / 6, np.pi / 2])
def test_tip_terminated_cable_gives_constant_curvature(theta):
    """kappa = T r / EI for a straight tendon at offset r, no friction."""
    Lb, ei, r_off, EA = 0.05, 8e-5, 0.0025, 1e4
    ne = 25
    cab = Cables(ne + 1, [(0, ne)], np.array([[0.0, 0.0, -r_off]]))
    m = FEModel(Sections.uniform(Lb, ne, EA=EA, GA=EA, EI=ei, GJ=ei / 1.3), cab)
    T = theta * ei / (r_off * Lb)
    res = m.solve(m.rest_state(), Inputs(cable_tensions=[T]), tol=1e-10)
    assert res.converged
    s_len = Lb * (1 - T / EA)  # the tendon also compresses the beam by T/EA
    kappa = tip_angle_xz(m, res.state) / s_len
    assert kappa == pytest.approx(T * r_off / ei, rel=5e-3)
    # The shape is a circle: all nodes equidistant from the centre of curvature.
    rho = 1 / kappa
    dist = np.linalg.norm(res.state.p - [0, 0, -rho], axis=1)
    assert np.abs(dist - rho).max() < 5e-3 * rho
    # The cable is shortened by the arc's geometry: delta_a = theta * r (+ compression).
    da = m.cable_displacements(res.state)[0]
    assert da == pytest.approx(theta * r_off + T / EA * Lb, rel=2e-2)


# ---------------------------------------------------------------- element exactness
def test_internal_forces_are_the_exact_energy_gradient():
    rng = np.random.default_rng(3)
    N = 5
    p = np.cumsum(np.tile([0.1, 0, 0], (N, 1)), 0) + 0.01 * rng.standard_normal((N, 3))
    R = so3.exp(0.4 * rng.standard_normal((N, 3)))
    L0 = np.full(N - 1, 0.1)
    Cg = effective_shear(np.tile([100.0, 30, 20], (N - 1, 1)), np.tile([1.0, 2, 3], (N - 1, 1)), L0)
    Ck = np.tile([1.0, 2, 3], (N - 1, 1))

    def energy(q):
        q = q.reshape(N, 6)
        return element_terms(p + q[:, :3], so3.exp(q[:, 3:]) @ R, L0, Cg, Ck, tangent=False).energy.sum()

    t = element_terms(p, R, L0, Cg, Ck, tangent=False)
    g = np.zeros((N, 6))
    g[:-1] += t.grad[:, :6]
    g[1:] += t.grad[:, 6:]
    h = 1e-6
    fd = np.array([(energy(h * e) - energy(-h * e)) / (2 * h) for e in np.eye(6 * N)])
    assert np.abs(g.ravel() - fd).max() < 1e-7 * np.abs(fd).max()


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 0.03, 0.5, 0.999999, 1.000001, 1.7, 2.9])
def test_relative_rotation_terms_match_closed_forms(angle):
    """The element's rotation terms (series in t^2 below 1 rad, closed forms above) against
    scipy's log/exp and the Rodrigues forms of the right Jacobian and its inverse."""
    from scipy.spatial.transform import Rotation

    from catheter_drake.fem.beam import rotation_terms
    rng = np.random.default_rng(int(angle * 1e6) + 1)
    axes = rng.standard_normal((7, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    phi = np.vstack([np.zeros(3), axes * angle])            # relative rotations node -> node
    R = Rotation.from_rotvec(0.3 * rng.standard_normal(3)).as_matrix()
    frames = [R]
    for ph in phi:
        frames.append(frames[-1] @ Rotation.from_rotvec(ph).as_matrix())
    got_phi, half, JM = rotation_terms(np.array(frames))
    assert np.abs(got_phi - phi).max() <= 1e-15 * max(angle, 1.0) * 4
    assert np.abs(half - Rotation.from_rotvec(phi / 2).as_matrix()).max() < 1e-15 * 4
    big = angle > 1e-3  # so3's closed-form Jacobians lose digits below (their own series start at 1e-4)
    Jinv = so3.right_jacobian_inv(phi)
    M = 0.5 * so3.right_jacobian(phi / 2) @ Jinv
    tol = 1e-14 if big else 1e-10
    assert np.abs(JM[:, :3] - Jinv).max() < tol
    assert np.abs(JM[:, 3:] - M).max() < tol
