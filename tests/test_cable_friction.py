"""Tendon-sheath friction (capstan law with a stick band) against closed forms derived here."""
import math

import numpy as np
import pytest

from catheter_drake.fem import so3
from catheter_drake.fem.cables import CableFriction, Cables, tangent_into_band
from catheter_drake.fem.catheter import Sections, load_catheter
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.yamlio import ConfigError

from pathlib import Path

PAPER = Path(__file__).resolve().parents[1] / "models" / "catheters" / "paper_catheter.yaml"
LB, EI, R_OFF, EA = 0.05, 8e-5, 0.0025, 1e5


def tendon_model(ne=100, mu=0.0):
    """A uniform catheter along x with one tip-terminated cable at z = -r (bends it towards -z)."""
    cab = Cables(ne + 1, [(0, ne)], np.array([[0.0, 0.0, -R_OFF]]), friction=[mu])
    return FEModel(Sections.uniform(LB, ne, EA=EA, GA=EA, EI=EI, GJ=EI / 1.3), cab)


def arc(n, phi, length=LB):
    """Nodes on a constant-curvature arc of total angle phi in the x-z plane (bending
    towards -z), frames R_y(phi_i) so the local z = -r offset points to the centre."""
    rho = length / phi
    ang = np.linspace(0.0, phi, n + 1)
    p = np.column_stack([rho * np.sin(ang), np.zeros(n + 1), -rho * (1 - np.cos(ang))])
    R = np.array([[[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]]
                  for a in ang])
    return p, R


def profile_on_arc(n, phi, mu, T0, held=None):
    cab = Cables(n + 1, [(0, n)], np.array([[0.0, 0.0, -R_OFF]]), friction=[mu])
    p, R = arc(n, phi)
    fr = CableFriction()
    cab.evaluate(p, R, np.array([T0]), held, fr)
    return cab, fr


# ---------------------------------------------------------------- the file key
def _cable_file(tmp_path, value: str) -> Path:
    p = tmp_path / "fric.yaml"
    p.write_text(PAPER.read_text().replace("angle: 0.0,       max_tension: 3.0}",
                                           f"angle: 0.0,       max_tension: 3.0, friction: {value}}}"))
    return p


def test_friction_key_is_read_and_defaults_to_zero(tmp_path):
    assert [c.friction for c in load_catheter(PAPER).cables] == [0.0] * 4
    spec = load_catheter(_cable_file(tmp_path, "0.15"))
    assert [c.friction for c in spec.cables] == [0.15, 0.0, 0.0, 0.0]
    assert FEModel.from_spec(spec).cables.friction.tolist() == [0.15, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("value, rule", [(".nan", "must be a finite number"), (".inf", "must be a finite number"),
                                         ("-0.1", r"must be in \[0, 2\]"), ("2.5", r"must be in \[0, 2\]"),
                                         ("lots", "must be a number")])
def test_bad_friction_is_rejected_naming_file_field_value(tmp_path, value, rule):
    path = _cable_file(tmp_path, value)
    with pytest.raises(ConfigError, match=rf"fric\.yaml: cables\[0\]\.friction = .*: {rule}") as e:
        load_catheter(path)
    assert str(path) in str(e.value)


# ---------------------------------------------------------------- capstan on a bent routing
@pytest.mark.parametrize("phi", [np.pi / 2, np.pi])
@pytest.mark.parametrize("mu", [0.1, 0.3])
def test_tension_ratio_around_a_constant_curvature_bend_is_the_capstan_law(phi, mu):
    """The guides of a cable on the inside of a constant-curvature bend (angle phi over n
    elements) lie on a circle of radius rho - r, one every phi / n: a regular polygon whose
    spans turn by phi / n at each of its n - 1 interior vertices, so the total wrap angle is
    theta = (n - 1) phi / n. Pulled (sliding towards the actuator) the tension at the
    termination is T0 exp(-mu theta); released, T0 exp(+mu theta). With n = 200 the polygon's
    theta is within mu phi / n of the bend's: the continuous e^(mu phi) within 0.5 %."""
    n, T0 = 200, 0.8
    theta = (n - 1) * phi / n
    _, pulled = profile_on_arc(n, phi, mu, T0)                      # no held profile: pulled
    assert pulled.theta[1:n, 0].sum() == pytest.approx(theta, rel=1e-12)
    assert T0 / pulled.profile[-1, 0] == pytest.approx(math.exp(mu * theta), rel=1e-12)
    assert T0 / pulled.profile[-1, 0] == pytest.approx(math.exp(mu * phi), rel=5e-3)
    # Released from a high pulled profile: every guide slips the other way.
    _, released = profile_on_arc(n, phi, mu, T0, held=np.full((n, 1), 10.0))
    assert released.profile[-1, 0] / T0 == pytest.approx(math.exp(mu * theta), rel=1e-12)
    assert released.profile[-1, 0] / T0 == pytest.approx(math.exp(mu * phi), rel=5e-3)
    # The decay is exponential in the wrap angle accumulated up to each span.
    acc = np.concatenate([[0.0], np.cumsum(pulled.theta[1:n, 0])])
    assert pulled.profile[:, 0] == pytest.approx(T0 * np.exp(-mu * acc), rel=1e-12)


def test_stick_band_holds_the_profile_until_the_guides_slip():
    """Pulled to T1 (profile T1 e^(-mu a_e), a_e the wrap angle accumulated to span e), then
    released to T0 < T1: from the actuator end the spans slip back (upper exponential
    T0 e^(mu a_e)) as long as that is below what they hold; beyond, they keep T1 e^(-mu a_e)
    (inside the band): the profile is min(T0 e^(mu a_e), T1 e^(-mu a_e)). The band opens
    from the actuator end, as in the classic tendon-sheath loop."""
    n, phi, mu, T1 = 100, np.pi / 2, 0.3, 1.0
    _, pulled = profile_on_arc(n, phi, mu, T1)
    acc = np.concatenate([[0.0], np.cumsum(pulled.theta[1:n, 0])])
    for T0 in (0.99, 0.8, 0.6):
        _, rel = profile_on_arc(n, phi, mu, T0, held=pulled.profile)
        up, held = T0 * np.exp(mu * acc), T1 * np.exp(-mu * acc)
        expected = np.minimum(up, held)  # slipping (released) proximally, holding distally
        assert rel.profile[:, 0] == pytest.approx(expected, rel=1e-12)
    # A small release changes nothing but the first span: the bend is held.
    _, small = profile_on_arc(n, phi, mu, 0.999, held=pulled.profile)
    assert small.profile[1:, 0] == pytest.approx(pulled.profile[1:, 0], rel=1e-15)
    # mu = 0: no band, the tension is the actuator's everywhere.
    _, none = profile_on_arc(n, phi, 0.0, 0.7, held=pulled.profile)
    assert np.all(none.profile[:, 0] == 0.7)


# ---------------------------------------------------------------- bends produced by the model
@pytest.mark.parametrize("mu", [0.1, 0.3])
def test_tip_angle_of_a_pulled_frictional_tendon_follows_the_local_tension(mu):
    """A tip-terminated tendon at offset r in a uniform catheter: the section at s carries
    the moment T(s) r of the cable cut there (friction is internal to the distal free body),
    so kappa = T(s) r / EI with T(s) = T0 exp(-mu theta(s)) (pulled; theta: the wrap angle
    so far, the bend angle). d theta / ds = c exp(-mu theta), c = T0 r / EI, integrates to
    theta(L) = ln(1 + mu c L) / mu (-> c L as mu -> 0). Released from above: T0 exp(+mu
    theta), theta(L) = -ln(1 - mu c L) / mu."""
    T0 = 1.0
    c = T0 * R_OFF / EI
    m = tendon_model(100, mu)
    r = m.solve(m.rest_state(), Inputs(cable_tensions=[T0]), tol=1e-10)
    assert r.converged
    t = r.state.R[-1][:, 0]
    pulled = math.atan2(-t[2], t[0])
    assert pulled == pytest.approx(math.log(1 + mu * c * LB) / mu, rel=5e-3)
    # Released from 3 T_r (pulled) to T_r = T0 / 2: every guide slips back where
    # T_r e^(mu a) <= 3 T_r e^(-mu a_high) (a: wrap angle so far; true here at every span).
    Tr = 0.5 * T0
    high = m.solve(m.rest_state(), Inputs(cable_tensions=[3 * Tr]), tol=1e-10)
    assert high.converged
    rel = m.solve(high.state, Inputs(cable_tensions=[Tr]), tol=1e-10)
    assert rel.converged
    t = rel.state.R[-1][:, 0]
    released = math.atan2(-t[2], t[0])
    assert released == pytest.approx(-math.log(1 - mu * c * LB / 2) / mu, rel=5e-3)
    assert rel.state.cable_profile[-1, 0] == pytest.approx(Tr * math.exp(mu * released), rel=5e-3)
    pulled_r = m.solve(m.rest_state(), Inputs(cable_tensions=[Tr]), tol=1e-10).state.R[-1][:, 0]
    pulled = math.atan2(-pulled_r[2], pulled_r[0])
    assert released > c * LB / 2 > pulled   # the loop: the same tension bends more on the way back


def test_position_controlled_frictional_tendon_reaches_its_displacement_and_tension():
    """Pulled by u (position control, the LCP with the work-conjugate row): at equilibrium
    delta_a = u exactly, and the actuator tension is the one whose pulled capstan bend is
    the bend reached, T0 = EI (exp(mu theta) - 1) / (mu r L) (previous test's closed form)."""
    mu, u = 0.2, 3e-3
    m = tendon_model(100, mu)
    r = m.solve(m.rest_state(), Inputs(cable_displacements=[u]), tol=1e-10)
    assert r.converged
    assert m.cable_displacements(r.state)[0] == pytest.approx(u, abs=1e-10)
    t = r.state.R[-1][:, 0]
    theta = math.atan2(-t[2], t[0])
    assert r.lam_a[0] == pytest.approx(EI * (math.exp(mu * theta) - 1) / (mu * R_OFF * LB), rel=5e-3)
    # The state keeps the pulled profile: the termination's tension is the capstan one.
    assert r.state.cable_profile[-1, 0] == pytest.approx(r.lam_a[0] * math.exp(-mu * theta), rel=5e-3)


def _steps(m, s, u_from, u_to, n, hold=40):
    for k in range(1, n + hold + 1):
        s = m.step(s, Inputs(cable_displacements=[u_from + (u_to - u_from) * min(1.0, k / n)])).state
    return s


def test_stepping_a_slow_pull_reaches_the_solved_pulled_equilibrium():
    """The real-time scheme (one Newton step per call) pulled slowly by its drive ends at the
    pulled equilibrium that solve finds in one go (the direction comes from the commands,
    so the step-to-step zigzag of the solved tension is not read as reversals)."""
    mu, u = 0.3, 2e-3
    m = tendon_model(50, mu)
    ref = m.solve(m.rest_state(), Inputs(cable_displacements=[u]), tol=1e-11)
    s = _steps(m, m.rest_state(), 0.0, u, 150)
    assert m.cable_displacements(s)[0] == pytest.approx(u, abs=1e-10)
    assert np.abs(s.p - ref.state.p).max() < 1e-9
    assert s.lam_a[0] == pytest.approx(ref.lam_a[0], rel=1e-8)
    assert s.cable_motion[0, 0] == 1.0


def test_reversing_the_drive_crosses_the_stick_band_at_constant_displacement():
    """Pulled to u then paid out by one drive quantum (0.1 um): the cable slides back, so
    its profile turns from T_p exp(-mu a) to T_r exp(+mu a) at (almost) the same bend theta.
    For a uniform tendon (kappa = T(s) r / EI) the same tip angle needs, pulled,
    mu c_p L = e^(mu theta) - 1 and, released, mu c_r L = 1 - e^(-mu theta) (c = T r / EI):
    the actuator's tension drops by T_r / T_p = e^(-mu theta), the width of the band."""
    mu, u = 0.3, 2e-3
    m = tendon_model(50, mu)
    pulled = _steps(m, m.rest_state(), 0.0, u, 150)
    back = _steps(m, pulled, u, u - 1e-7, 1)
    assert back.cable_motion[0, 0] == -1.0
    t = back.R[-1][:, 0]
    theta = math.atan2(-t[2], t[0])
    assert back.lam_a[0] / pulled.lam_a[0] == pytest.approx(math.exp(-mu * theta), rel=1e-2)
    # Pulled again by the same quantum: back on the lower exponential and the first tension.
    again = _steps(m, back, u - 1e-7, u, 1)
    assert again.lam_a[0] == pytest.approx(pulled.lam_a[0], rel=1e-6)


def test_a_reversal_shorter_than_the_play_leaves_the_guides_stuck():
    """With friction_play p, paying the drive out by less than p from the furthest pull
    keeps the pulled profile (the tension stays on its branch); beyond p it slips back."""
    mu, u, play = 0.3, 2e-3, 5e-6
    m = tendon_model(50, mu)
    m.cables.friction_play = np.array([play])
    pulled = _steps(m, m.rest_state(), 0.0, u, 150)
    inside = _steps(m, pulled, u, u - 0.5 * play, 1)
    assert inside.cable_motion[:, 0].tolist() == [1.0, u]
    out = _steps(m, inside, u - 0.5 * play, u - 2 * play, 1)
    assert out.cable_motion[:, 0].tolist() == [-1.0, u - 2 * play]
    t = out.R[-1][:, 0]
    assert out.lam_a[0] / inside.lam_a[0] == pytest.approx(math.exp(-mu * math.atan2(-t[2], t[0])), rel=2e-2)


@pytest.mark.parametrize("value, rule", [(".nan", "must be a finite number"), ("-1.0e-5", "must be in"),
                                         ("2", "lengths are in metres"), ("some", "must be a number")])
def test_bad_friction_play_is_rejected(tmp_path, value, rule):
    p = tmp_path / "fric.yaml"
    p.write_text(PAPER.read_text().replace("angle: 0.0,       max_tension: 3.0}",
                                           f"angle: 0.0,       max_tension: 3.0, friction_play: {value}}}"))
    with pytest.raises(ConfigError, match=rf"fric\.yaml: cables\[0\]\.friction_play = .*{rule}"):
        load_catheter(p)


# ---------------------------------------------------------------- tangent and the frictionless limit
def test_loads_and_tangent_with_a_held_profile_derive_from_its_potential():
    """In the stick band the span tensions T_e are held (independent of x): the loads derive
    from V(q) = sum_e T_e l_e(q), l_e the span lengths between the guides p_i + R_i r. The
    loads lambda_a Ht_a^T must be -dV/dq and the tangent d^2 V / dq^2 (the symmetric Hessian,
    rotations varied as R <- exp([dtheta]) R): central differences of V, from the guide
    points alone."""
    n, phi, mu, T0 = 8, 1.2, 0.3, 0.9
    p, R = arc(n, phi, 0.08)
    cab = Cables(n + 1, [(0, n)], np.array([[0.0, 0.0, -R_OFF]]), friction=[mu])
    fr = CableFriction()
    cab.evaluate(p, R, np.array([T0]), None, fr)
    acc = np.concatenate([[0.0], np.cumsum(fr.theta[1:n, 0])])
    held = (T0 * np.exp(-0.5 * mu * acc))[:, None]      # half the slope: strictly inside the band
    _, _, Ke = cab.evaluate(p, R, np.array([T0]), held, fr)
    assert fr.profile[:, 0] == pytest.approx(held[:, 0], rel=1e-14)   # sticking: held as it was
    N = n + 1

    def V(q):
        q = q.reshape(N, 6)
        g = cab.guide_points(p + q[:, :3], so3.exp(q[:, 3:]) @ R)[0]
        return float(held[:, 0] @ np.linalg.norm(np.diff(g, axis=0), axis=1))

    n6 = 6 * N
    E = np.eye(n6)
    h = 1e-6
    grad = np.array([(V(h * E[i]) - V(-h * E[i])) / (2 * h) for i in range(n6)])
    loads = fr.secant.T @ np.array([T0])
    assert np.abs(loads + grad).max() < 1e-7 * np.abs(grad).max()
    K = np.zeros((n6, n6))
    for e in range(N - 1):
        K[6 * e:6 * e + 12, 6 * e:6 * e + 12] += Ke[e]
    hh = 1e-5
    fd = np.empty((n6, n6))
    for i in range(n6):
        for j in range(i, n6):
            fd[i, j] = fd[j, i] = (V(hh * (E[i] + E[j])) - V(hh * (E[i] - E[j]))
                                   - V(hh * (E[j] - E[i])) + V(-hh * (E[i] + E[j]))) / (4 * hh * hh)
    assert np.abs(K - fd).max() < 1e-5 * np.abs(fd).max()
    rot = (np.arange(n6) % 6) >= 3
    assert np.abs(K[np.ix_(rot, rot)] - fd[np.ix_(rot, rot)]).max() < 1e-4 * np.abs(fd[np.ix_(rot, rot)]).max()
    band = np.zeros((n6, 12))   # the linearisation's path: the span tensions' tangent into the band
    tangent_into_band(cab.evaluate(p, R, np.array([T0]), held, CableFriction(), into_band=True)[2], band)
    for r in range(12):
        assert np.abs(band[:n6 - r, r] - np.diagonal(fd, -r)).max() < 1e-5 * np.abs(fd).max()


def test_zero_friction_is_the_frictionless_model_exactly():
    """A model whose cables go through the friction path with mu = 0 (one other cable has
    friction but no tension) gives bit for bit the frictionless model's states, forces and
    constraint space (the mu = 0 cable's column), and mu = 0 keeps kappa = T r / EI (a circular arc)."""
    ne = 40
    offs = np.array([[0.0, 0.0, -R_OFF], [0.0, 0.0, R_OFF]])
    sec = Sections.uniform(LB, ne, EA=EA, GA=EA, EI=EI, GJ=EI / 1.3)
    plain = FEModel(sec, Cables(ne + 1, [(0, ne), (0, ne)], offs))
    mixed = FEModel(sec, Cables(ne + 1, [(0, ne), (0, ne)], offs, friction=[0.0, 0.5]))
    assert mixed.cables.has_friction and not plain.cables.has_friction
    for inputs in (Inputs(cable_tensions=[0.6, 0.0]), Inputs(cable_displacements=[2e-3, -3e-3])):
        a, b = plain.rest_state(), mixed.rest_state()
        for _ in range(5):
            ra, rb = plain.step(a, inputs), mixed.step(b, inputs)
            a, b = ra.state, rb.state
            assert np.array_equal(a.p, b.p) and np.array_equal(a.R, b.R)
            assert np.array_equal(ra.lam_a, rb.lam_a)
            # the mu = 0 cable's column (the other's is its work-conjugate row, bent here)
            assert np.array_equal(ra.constraint_space.W[:4, 0], rb.constraint_space.W[:4, 0])
    r = mixed.solve(mixed.rest_state(), Inputs(cable_tensions=[0.6, 0.0]), tol=1e-11)
    t = r.state.R[-1][:, 0]
    assert math.atan2(-t[2], t[0]) == pytest.approx(0.6 * R_OFF * LB / EI, rel=1e-3)


def test_profile_survives_the_flat_state_vector():
    m = tendon_model(10, 0.2)
    r = m.solve(m.rest_state(), Inputs(cable_tensions=[0.5]))
    v = m.state_vector(r.state)
    r = m.step(r.state, Inputs(cable_tensions=[0.4]))      # a time step records the motion
    v = m.state_vector(r.state)
    assert v.size == m.state_vector_size == 1 + 12 * 11 + 1 + m.sampler.n_samples + 10 + 2
    back = m.state_from_vector(v)
    assert np.array_equal(back.cable_profile, r.state.cable_profile)
    assert back.cable_motion.tolist() == [[-1.0], [0.4]]
    assert tendon_model(10).state_vector_size == 1 + 12 * 11 + 1 + m.sampler.n_samples


# ---------------------------------------------------------------- hysteresis
def _cycle(mu, pull=3e-3, n=30):
    """Quasi-static pull-release cycle of the uniform tendon (an equilibrium per sample,
    each solved from the last, so the stick band acts on the reversal): (tension, bend
    angle) of the pull branch and of the release branch."""
    m = tendon_model(50, mu)
    s = m.rest_state()
    out = []
    for u in np.concatenate([np.linspace(0, pull, n + 1)[1:], np.linspace(pull, 0, n + 1)[1:]]):
        r = m.solve(s, Inputs(cable_displacements=[u]), tol=1e-10)
        assert r.converged
        s = r.state
        t = s.R[-1][:, 0]
        out.append((r.lam_a[0], math.atan2(-t[2], t[0])))
    out = np.array(out)
    return out[:n], out[n:]


def test_pull_release_loop_width_grows_with_friction_and_matches_the_capstan_branches():
    """Pulled, each guide slides as pulled: theta_p(T) = ln(1 + mu c L) / mu; released, as
    paid out: theta_r(T) = -ln(1 - mu c L) / mu (c = T r / EI, closed forms of the tip-angle
    test), once the tension has dropped through the stick band (by e^(-mu theta); in the
    first decrements after the reversal the distal spans still hold). At equal tension T the release branch bends more by
    -ln(1 - (mu c L)^2) / mu: checked at half the release branch's highest tension. The
    width is zero at mu = 0 and grows with mu."""
    widths = []
    for mu in (0.0, 0.05, 0.1, 0.2, 0.3):
        (Tp, ap), (Tr, ar) = (b.T for b in _cycle(mu))
        T = 0.5 * Tr.max()
        w = float(np.interp(T, Tr[::-1], ar[::-1]) - np.interp(T, Tp, ap))
        widths.append(w)
        if mu > 0:
            x = mu * T * R_OFF * LB / EI
            assert w == pytest.approx(-math.log(1 - x * x) / mu, rel=3e-2)
            # every sample on its branch's closed form, tension for the bend reached
            assert Tp == pytest.approx(EI * (np.exp(mu * ap) - 1) / (mu * R_OFF * LB), rel=2e-2)
            released = EI * (1 - np.exp(-mu * ar)) / (mu * R_OFF * LB)
            low = Tr <= 0.6 * Tr.max()   # well below the band
            assert Tr[low] == pytest.approx(released[low], rel=2e-2)
            # within the band (the first decrements after the reversal) between the branches
            assert np.all(Tr >= 0.98 * released)
            assert np.all(Tr <= 1.02 * EI * (np.exp(mu * ar) - 1) / (mu * R_OFF * LB))
    assert abs(widths[0]) < 1e-9
    assert np.all(np.diff(widths) > 0)
