"""Position-controlled (unilateral) cables: the forward problem as an LCP in W."""
import numpy as np
import pytest

from catheter_drake.fem.cables import Cables
from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs

LB, EI, R_OFF, EA = 0.05, 8e-5, 0.0025, 1e5


def tendon_model(ne=25):
    cab = Cables(ne + 1, [(0, ne), (0, ne)], np.array([[0.0, 0.0, -R_OFF], [0.0, 0.0, R_OFF]]))
    return FEModel(Sections.uniform(LB, ne, EA=EA, GA=EA, EI=EI, GJ=EI / 1.3), cab)


def test_pulled_cable_gives_the_closed_form_tension():
    """Pull cable 1 by u: a circular arc of angle theta with u = theta r + T L / EA and
    T = theta EI / (r L). The opposite cable's path grows by theta r on the outside of the
    bend; paid out by more than that it stays slack (held at 0, it would stop the bend)."""
    m = tendon_model()
    theta = np.pi / 3
    T = theta * EI / (R_OFF * LB)
    u = theta * R_OFF + T * LB / EA
    u2 = -1.2 * theta * R_OFF
    r = m.solve(m.rest_state(), Inputs(cable_displacements=[u, u2]), tol=1e-11)
    assert r.converged
    assert r.lam_a[0] == pytest.approx(T, rel=1e-2)
    assert r.lam_a[1] == 0.0  # slack
    d = m.cable_displacements(r.state)
    assert d[0] == pytest.approx(u, abs=1e-9)
    # Its path is shorter than the cable paid out (delta_2 > u2): slack, complementary.
    assert d[1] == pytest.approx(-theta * R_OFF + T * LB / EA, rel=2e-2)
    assert d[1] > u2
    assert r.complementarity_rel <= 1e-9
    t = r.state.R[-1][:, 0]
    assert np.arctan2(-t[2], t[0]) == pytest.approx(theta, rel=1e-2)


def test_paid_out_cables_do_nothing():
    m = tendon_model()
    r = m.solve(m.rest_state(), Inputs(cable_displacements=[-1e-3, -2e-3]), tol=1e-11)
    assert r.converged
    assert np.all(r.lam_a == 0.0)
    assert np.abs(r.state.p[:, 2]).max() < 1e-12


def test_cable_held_at_zero_stops_the_bend():
    """Held at 0, the antagonist is inextensible: pulling cable 1 mostly compresses the
    catheter: with W_aa = [[a+b, a-b], [a-b, a+b]] (a = L/EA axial, b = r^2 L/EI bending),
    delta_1 = u and delta_2 = 0 give T_1 + T_2 = u / (2a) and T_1 - T_2 = u / (2b)."""
    m = tendon_model()
    u = 1e-5
    r = m.solve(m.rest_state(), Inputs(cable_displacements=[u, 0.0]), tol=1e-12)
    assert r.converged
    a, b = LB / EA, R_OFF ** 2 * LB / EI
    assert r.lam_a.sum() == pytest.approx(u / (2 * a), rel=1e-3)
    assert r.lam_a[0] - r.lam_a[1] == pytest.approx(u / (2 * b), rel=1e-2)
    # The small difference bends it: kappa = (T_1 - T_2) r / EI = u / (2 r L), w = kappa L^2 / 2.
    assert -m.tip_position(r.state)[2] == pytest.approx(u * LB / (4 * R_OFF), rel=1e-2)


def test_antagonistic_pair_pulled_equally_only_compresses():
    """Both cables pulled by the compression they cause: T = u EA / L each, no bending."""
    m = tendon_model()
    u = 1e-5
    r = m.solve(m.rest_state(), Inputs(cable_displacements=[u, u]), tol=1e-12)
    assert r.converged
    assert r.lam_a == pytest.approx([u * EA / (2 * LB)] * 2, rel=1e-3)
    assert np.abs(r.state.p[:, 2]).max() < 1e-9


def test_cable_load_tangent_is_the_derivative_of_the_cable_forces():
    """T d^2 L/dq^2 (used in the tangent) is -d/dq of the cable forces H_a(x)^T T (central differences)."""
    from catheter_drake.fem import so3
    m = FEModel.from_files(__import__("pathlib").Path(__file__).resolve().parents[1]
                           / "models" / "catheters" / "paper_catheter.yaml")
    s = m.solve(m.rest_state(), Inputs(cable_tensions=[0.2, 0, 0.1, 0.5])).state
    T = np.array([0.2, 0.3, 0.1, 0.5])
    K = m.cables.evaluate(s.p, s.R, T)[2]
    N = m.n_nodes

    def force(q):
        q = q.reshape(N, 6)
        return m.cables.displacement_and_jacobian(s.p + q[:, :3], so3.exp(q[:, 3:]) @ s.R)[1].T @ T

    Kfull = np.zeros((6 * N, 6 * N))
    for e in range(N - 1):
        Kfull[6 * e:6 * e + 12, 6 * e:6 * e + 12] += K[e]
    h = 1e-7
    for node in (10, 60, 95):  # shaft, bending section, near the tip
        for j in range(6):
            e = np.zeros(6 * N)
            e[6 * node + j] = h
            col = -(force(e) - force(-e)) / (2 * h)
            assert np.abs(Kfull[:, 6 * node + j] - col).max() <= 1e-4 * np.abs(col).max()


def test_cable_rows_and_load_tangent_match_finite_differences_of_the_path_length():
    """H_a = -dL/dq and the load tangent K = sum_k T_k d^2 L_k / dq^2 (the symmetric
    Hessian, rotations varied as R <- exp([dtheta]) R) against central differences of the
    path lengths themselves, on a bent chain with partial routings and one slack cable."""
    from catheter_drake.fem import so3
    rng = np.random.default_rng(7)
    N = 6
    offs = np.array([[0.0, 0.003, 0.0], [0.0, 0.0, -0.002], [0.0, -0.0025, 0.001]])
    cab = Cables(N, [(0, 5), (1, 4), (2, 5)], offs)
    p = np.cumsum(np.tile([0.01, 0.0, 0.0], (N, 1)), 0) + 1e-3 * rng.standard_normal((N, 3))
    R = so3.exp(0.2 * rng.standard_normal((N, 3)))
    cab.set_reference(p, R)
    T = np.array([0.7, 0.0, 1.3])

    def lengths(q):
        q = q.reshape(N, 6)
        return cab.lengths(p + q[:, :3], so3.exp(q[:, 3:]) @ R)

    delta, H, Ke = cab.evaluate(p, R, T)
    n = 6 * N
    h = 1e-5
    E = np.eye(n)
    grad = np.array([(lengths(h * E[i]) - lengths(-h * E[i])) / (2 * h) for i in range(n)]).T
    assert np.abs(H + grad).max() < 1e-6 * np.abs(grad).max()   # O(h^2 / l^2) truncation
    assert np.allclose(delta, 0.0, atol=1e-15)
    # assemble the element blocks
    K = np.zeros((n, n))
    for e in range(N - 1):
        K[6 * e:6 * e + 12, 6 * e:6 * e + 12] += Ke[e]
    hh = 1e-5
    phi = lambda q: T @ lengths(q)  # noqa: E731
    fd = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            fd[i, j] = fd[j, i] = (phi(hh * (E[i] + E[j])) - phi(hh * (E[i] - E[j]))
                                   - phi(hh * (E[j] - E[i])) + phi(-hh * (E[i] + E[j]))) / (4 * hh * hh)
    assert np.abs(K - fd).max() < 1e-5 * np.abs(fd).max()   # O(hh^2 / l^2) truncation
    # the same tangent added straight into the lower band (the linearisation's path, no blocks)
    from catheter_drake.fem.cables import tangent_into_band
    band = np.zeros((n, 12))
    tangent_into_band(cab.evaluate(p, R, T, into_band=True)[2], band)
    for r in range(12):
        assert np.abs(band[:n - r, r] - np.diagonal(fd, -r)).max() < 1e-5 * np.abs(fd).max()
    # The rotation-rotation part (guide terms of the offsets' second-order rotation, far
    # smaller than the span stiffness) on its own scale.
    rot = (np.arange(n) % 6) >= 3
    Kr, fr = K[np.ix_(rot, rot)], fd[np.ix_(rot, rot)]
    assert np.abs(Kr - fr).max() < 1e-4 * np.abs(fr).max()
