"""PD robot controller (eqs. 21-23) on linear plants delta_{k+1} = delta_k + J u_k whose
closed-loop error has the closed form e_{k+1} = (1 - K_P - K_D) e_k + K_D e_{k-1}
(J J^+ = I, fixed target), computed here independently."""
from __future__ import annotations

import numpy as np
import pytest

from catheter_drake.fem.constraint_space import ConstraintSpace
from catheter_drake.control.robot_controller import RobotController, actuator_jacobian, damped_pinv


def random_frame(rng):
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def pd_recurrence(e0, K_P, K_D, n):
    """e_1 = (1 - K_P) e_0 (e_{-1} := e_0), then the second-order recurrence."""
    es = [e0, (1 - K_P - K_D) * e0 + K_D * e0]
    for _ in range(n - 2):
        es.append((1 - K_P - K_D) * es[-1] + K_D * es[-2])
    return np.array(es)


def run_loop(ctl, J_true, J_model, P, frame, tip0, n, target=None, insertion=None):
    tip = tip0.copy()
    errs, cmds = [], []
    for k in range(n):
        errs.append(ctl.error(tip, P, frame, target))
        d_old = ctl.cable_displacement.copy()
        cmds.append(ctl.update(tip, P, frame, J_model, True, target))
        tip = tip + J_true @ (ctl.cable_displacement - d_old)
        if insertion is not None:
            tip = tip + insertion
    return np.array(errs), np.array(cmds)


@pytest.mark.parametrize("mode", ["decoupled", "coupled"])
@pytest.mark.parametrize("gains", [(0.2, 0.002), (0.5, 0.1)])
def test_closed_loop_error_matches_pd_recurrence(mode, gains):
    rng = np.random.default_rng(1)
    J = rng.standard_normal((3, 4)) * 0.5
    frame = random_frame(rng)
    P = rng.standard_normal(3) * 0.01
    tip0 = P + frame @ np.array([0.0, 2e-3, -1e-3])  # offset in the bending plane
    if mode == "coupled":
        tip0 = tip0 + frame[:, 0] * 1e-3
    ctl = RobotController(4, *gains, d_min=-1, d_max=1, max_step=1.0, mode=mode)
    errs, _ = run_loop(ctl, J, J, P, frame, tip0, 40)
    ref = pd_recurrence(errs[0], *gains, 40)
    assert np.allclose(errs, ref, atol=1e-12, rtol=0), np.abs(errs - ref).max()
    assert np.linalg.norm(errs[-1]) < 1e-3 * np.linalg.norm(errs[0])  # converges
    assert ctl.last_damping == 0.0


def test_limits_on_step_and_range_are_respected():
    rng = np.random.default_rng(2)
    J = rng.standard_normal((3, 4)) * 0.5
    frame = np.eye(3)
    ctl = RobotController(4, 0.9, 0.0, d_min=[-2e-3, -1e-3, 0.0, -3e-3], d_max=[2e-3, 1e-3, 3e-3, 0.0],
                          max_step=[2e-4, 1e-4, 5e-4, 3e-4])
    tip = np.array([0.0, 0.05, -0.05])  # 7 cm off: saturates everything
    prev = ctl.cable_displacement.copy()
    for _ in range(60):
        d = ctl.update(tip, np.zeros(3), frame, J)
        assert np.all(np.abs(d - prev) <= ctl.max_step * (1 + 1e-12))
        assert np.all(d >= ctl.d_min) and np.all(d <= ctl.d_max)
        prev = d
    assert np.any(np.isclose(d, ctl.d_min) | np.isclose(d, ctl.d_max))  # range reached


def test_invalid_tip_holds_command_and_derivative_memory():
    rng = np.random.default_rng(3)
    J = rng.standard_normal((3, 4))
    frame = random_frame(rng)
    ctl = RobotController(4, 0.2, 0.05)
    d1 = ctl.update(frame @ [0, 1e-3, 0], np.zeros(3), frame, J)
    e_prev = ctl.e_prev.copy()
    d2 = ctl.update(np.full(3, np.nan), np.zeros(3), frame, J, valid=False)
    assert np.array_equal(d1, d2) and np.array_equal(ctl.e_prev, e_prev)


def test_actuator_jacobian_is_W_ea_W_aa_inverse():
    rng = np.random.default_rng(4)
    n = 20
    B = rng.standard_normal((n, n))
    K = B @ B.T + n * np.eye(n)
    H = rng.standard_normal((3 + 4 + 2, n))
    W = H @ np.linalg.solve(K, H[3:].T)
    cs = ConstraintSpace(W, np.zeros(9), 3, 4, 2)
    Ja = actuator_jacobian(cs)
    # cable displacement change dd -> cable forces W_aa^-1 dd -> tip change W_ea W_aa^-1 dd
    dd = rng.standard_normal(4)
    lam = np.linalg.lstsq(cs.W_aa, dd, rcond=None)[0]
    assert np.allclose(Ja @ dd, cs.W_ea @ lam, atol=1e-12)


def test_damped_pinv_near_singular():
    J = np.array([[1.0, 0, 0, 0], [0, 1e-6, 0, 0]])
    Jp, mu = damped_pinv(J, 1e-3, 1e-2)
    assert mu > 0 and np.abs(Jp).max() < 1e3  # bounded gain where the exact J^+ has 1e6
    Jp0, mu0 = damped_pinv(np.array([[1.0, 0, 0, 0], [0, 0.5, 0, 0]]), 1e-3, 1e-2)
    assert mu0 == 0.0 and np.allclose(Jp0, np.linalg.pinv([[1.0, 0, 0, 0], [0, 0.5, 0, 0]]))


def _rot_about(axis, theta):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


@pytest.mark.parametrize("theta_deg, converges", [(30, True), (80, True), (120, False), (180, False)])
def test_jacobian_rotated_beyond_90_degrees_inverts_the_mapping(theta_deg, converges):
    """True tip motion rotated in the bending plane w.r.t. the model: the PD loop
    contracts iff cos(theta) > 0 (small gains), i.e. an inverted mapping diverges."""
    rng = np.random.default_rng(5)
    frame = np.eye(3)
    J_model = rng.standard_normal((3, 4))
    J_true = _rot_about(frame[:, 0], np.radians(theta_deg)) @ J_model
    ctl = RobotController(4, 0.2, 0.002, d_min=-10, d_max=10, max_step=10)
    errs, _ = run_loop(ctl, J_true, J_model, np.zeros(3), frame, np.array([0, 1e-3, 5e-4]), 300)
    ratio = np.linalg.norm(errs[-1]) / np.linalg.norm(errs[0])
    # closed form (J J^+ = I, K_D ~ 0): |e| scales by |1 - K_P e^{i theta}| per step
    rate = abs(1 - 0.2 * np.exp(1j * np.radians(theta_deg)))
    assert (rate < 1) == converges
    assert (ratio < 0.05) if converges else (ratio > 20), (ratio, rate ** 300)


def test_decoupled_reaches_goal_where_coupled_fails_with_contact_coupling():
    """Synthetic contact: the model's insertion row of J_a is inverted (contact turns
    cable pull into tip motion along -x where the free model predicts +x). The coupled
    3D law servoes the insertion error through that wrong row and diverges; the
    decoupled law ignores the insertion axis and converges in the bending plane."""
    rng = np.random.default_rng(6)
    frame = np.eye(3)
    J_true = rng.standard_normal((3, 4))
    J_true[0] = 2.0 * np.abs(J_true[0]) + 1.0  # pulling any cable pushes the tip along +x
    J_model = J_true.copy()
    J_model[0] *= -1.0  # model believes the opposite (contact not in the robot model)
    tip0 = np.array([2e-3, 1e-3, -1e-3])
    goal = np.zeros(3)
    dec = RobotController(4, 0.2, 0.002, d_min=-10, d_max=10, max_step=10, mode="decoupled")
    cpl = RobotController(4, 0.2, 0.002, d_min=-10, d_max=10, max_step=10, mode="coupled")
    e_dec, _ = run_loop(dec, J_true, J_model, goal, frame, tip0, 200)
    e_cpl, _ = run_loop(cpl, J_true, J_model, goal, frame, tip0, 200, target=goal)
    assert np.linalg.norm(e_dec[-1]) < 1e-6 * np.linalg.norm(e_dec[0])
    assert np.linalg.norm(e_cpl[-1]) > np.linalg.norm(e_cpl[0])


def test_invalid_arguments():
    ctl = RobotController(4)
    with pytest.raises(ValueError, match="J_a_3d"):
        ctl.update(np.zeros(3), np.zeros(3), np.eye(3), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="tip_measured"):
        ctl.update(np.array([np.nan, 0, 0]), np.zeros(3), np.eye(3), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="mode"):
        RobotController(4, mode="x")


# ------------------------------------------------------------------ on the real FE model
@pytest.fixture(scope="module")
def wall_contact():
    """The paper catheter 20 mm into the rigid S-tube, cable 2 at 0.6 N: its bent tip
    presses on the tube wall (one active contact)."""
    from catheter_drake.fem.model import FEModel, Inputs
    from catheter_drake.control.projection import Projection

    m = FEModel.from_files("models/catheters/paper_catheter.yaml", "models/environments/paper_rigid_tube.yaml")
    ins = 0.02
    b = m.solve(m.rest_state(ins), Inputs(insertion=ins, cable_tensions=[0.0, 0.6, 0.0, 0.0]), load_steps=3)
    assert b.converged and np.any(b.lam_c > 0)
    d0 = m.cable_displacements(b.state)
    r0 = m.solve(b.state, Inputs(insertion=ins, cable_displacements=d0))  # position-controlled robot
    assert r0.converged and np.any(r0.lam_c > 0)
    return m, ins, r0.state, d0, Projection(m.environment.centreline)


def test_fe_contact_inverts_the_coupled_mapping_not_the_decoupled_one(wall_contact):
    """Paper Fig. 10 on the FE model: the true cable-to-tip map (finite differences of the
    FE forward model with position-controlled cables, contacts included) against the
    controller's J_a = W_ea W_aa^-1 (contacts ignored). The coupled loop gain J_true J_a^+
    (3D) has an eigenvalue < 0 (the contact inverts the mapping: positive feedback);
    the decoupled gain (projected on the bending plane) has none."""
    from catheter_drake.fem.model import Inputs

    m, ins, st, d0, proj = wall_contact
    tip0 = m.tip_position(st)
    h = 2e-6
    Jt = np.zeros((3, 4))
    for i in range(4):
        d = d0.copy()
        d[i] += h
        r = m.solve(st, Inputs(insertion=ins, cable_displacements=d))
        assert r.converged
        Jt[:, i] = (m.tip_position(r.state) - tip0) / h
    Ja = actuator_jacobian(m.linearise(st, Inputs(insertion=ins)).constraint_space)
    Pl = proj.project(tip0, None).plane
    g3 = np.linalg.eigvals(Jt @ damped_pinv(Ja, 1e-3, 1e-2)[0])
    g2 = np.linalg.eigvals((Pl @ Jt) @ damped_pinv(Pl @ Ja, 1e-3, 1e-2)[0])
    print("\nloop gain eigenvalues: coupled", np.round(g3, 3), "decoupled", np.round(g2, 3))
    assert g3.real.min() < -0.5
    assert g2.real.min() > -1e-2 and g2.real.max() == pytest.approx(1.0, abs=0.05)


def test_fe_coupled_control_stalls_where_decoupled_reaches_the_goal(wall_contact):
    """Closed loop on the FE model as the robot (position-controlled cables, contacts by
    its LCP), J_a from its linearisation each step, goal = the centreline point nearest
    the initial tip (off the wall): decoupled control brings the tip onto the centreline,
    coupled control (3D error, unprojected J_a) stays stuck against the wall."""
    from catheter_drake.fem.model import Inputs

    m, ins, st0, d0, proj = wall_contact
    pf0 = proj.project(m.tip_position(st0), None)
    G = pf0.P
    e0 = np.linalg.norm(m.tip_position(st0) - G)
    assert e0 > 5e-3
    final = {}
    for mode in ("decoupled", "coupled"):
        st, s = st0, pf0.s
        ctl = RobotController(4, K_P=0.5, K_D=0.0, d_min=-0.02, d_max=0.02, max_step=2e-4, mode=mode, d0=d0)
        for _ in range(15):
            J = actuator_jacobian(m.linearise(st, Inputs(insertion=ins)).constraint_space)
            tip = m.tip_position(st)
            pf = proj.project(tip, s)
            s = pf.s
            d = ctl.update(tip, pf.P, pf.frame, J, target=G if mode == "coupled" else None)
            r = m.solve(st, Inputs(insertion=ins, cable_displacements=d), max_iterations=60)
            assert r.converged, (mode, r.status)
            st = r.state
        tip = m.tip_position(st)
        final[mode] = (np.linalg.norm(proj.project(tip, s).error_2d), np.linalg.norm(tip - G))
    print("\nafter 15 steps: decoupled plane error %.3g mm, coupled 3D error %.3g mm (initial %.3g mm)"
          % (1e3 * final["decoupled"][0], 1e3 * final["coupled"][1], 1e3 * e0))
    assert final["decoupled"][0] <= 1e-4
    assert final["coupled"][1] >= 0.8 * e0
