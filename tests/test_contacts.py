"""Contacts in the FE model: closed forms, Signorini conditions, W's structure."""
from pathlib import Path

import numpy as np
import pytest

from catheter_drake.fem.catheter import Sections
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.yamlio import from_dict

MODELS = Path(__file__).resolve().parents[1] / "models"
EI, L, RB = 1.0, 1.0, 0.01  # beam bending stiffness (N m^2), length (m), radius (m)


def environment(**spec) -> Environment:
    return Environment.from_spec(from_dict(EnvironmentSpec, {"name": "test", **spec}))


def supported_cantilever(a, ne=20, stiffness=None):
    """Cantilever along +x with a rod across it at x = a, touching its underside."""
    r_rod = 0.005
    z = -(RB + r_rod)
    rod = {"kind": "capsule", "a": [a, -0.1, z], "b": [a, 0.1, z], "radius": r_rod, "stiffness": stiffness}
    return FEModel(Sections.uniform(L, ne, EA=1e8, GA=1e8, EI=EI, GJ=EI / 1.3, radius=RB),
                   environment=environment(obstacles=[rod]), contact_margin=1e-3)


@pytest.mark.parametrize("a", [0.5, 0.75])
def test_cantilever_on_point_support_pushed_at_tip(a):
    """Tip pushed down by w; Euler-Bernoulli superposition with the support at x = a.

    Tip load P at L: w(a) = P a^2 (3L - a) / 6EI, w(L) = P L^3 / 3EI.
    Support force R at a: w(a) = R a^3 / 3EI, w(L) = R a^2 (3L - a) / 6EI.
    Zero deflection at the support: R = P (3L - a) / (2a); then
    w(L) = P (L^3/3 - a (3L - a)^2 / 12) / EI.
    """
    w_tip = 1e-4 * L
    P = w_tip * EI / (L ** 3 / 3 - a * (3 * L - a) ** 2 / 12)
    R = P * (3 * L - a) / (2 * a)
    m = supported_cantilever(a)
    r = m.solve(m.rest_state(), Inputs(prescribed_tip=([[0, 0, 1.0]], [-w_tip])), tol=1e-12)
    assert r.converged
    assert -r.lam_tip[0] == pytest.approx(P, rel=1e-2)
    active = r.lam_c > 1e-9 * P
    assert active.sum() >= 1
    assert r.lam_c.sum() == pytest.approx(R, rel=1e-2)
    x_contact = r.contacts.point[active][:, 0]
    assert np.all(np.abs(x_contact - a) < L / 20 + 1e-12)


def test_signorini_and_no_penetration_in_the_rigid_tube():
    """A catheter bent by its cables into the paper's rigid S-tube, at equilibrium."""
    m = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml",
                           MODELS / "environments" / "paper_rigid_tube.yaml")
    state = m.rest_state(0.06)  # tip 65 mm into the tube
    r = m.solve(state, Inputs(insertion=0.06, cable_tensions=[0, 0, 0, 2.5]), tol=1e-9)
    assert r.converged, r.status
    assert (r.lam_c > 1e-6).sum() >= 1, "the test needs an active contact"
    cs = r.constraint_space
    # Complementarity of the final linear solve.
    assert r.complementarity_rel <= 1e-9
    # At the equilibrium: no penetration at any contact sample, forces only push.
    gaps = m.sampler.detect(r.state.p, m.environment).gap
    assert gaps.min() > -1e-6
    assert r.lam_c.min() >= 0
    # Nothing penetrates anywhere along the chord either (dense resampling).
    from catheter_drake.fem.contacts import ContactSampler
    dense = ContactSampler(m.n_nodes, m.sections.radius, m.L0, samples_per_element=20, margin=1e-3)
    assert dense.detect(r.state.p, m.environment).gap.min() > -1e-6
    # W is symmetric positive semi-definite over actuators and contacts.
    Wac = cs.W[cs.n_e:]
    assert np.allclose(Wac, Wac.T, rtol=0, atol=1e-12 * np.abs(Wac).max())
    assert np.linalg.eigvalsh(0.5 * (Wac + Wac.T)).min() > -1e-12 * np.abs(Wac).max()


def test_soft_wall_adds_its_compliance():
    """A soft rod: penetration = contact force / (k_w * tributary length)."""
    k_w = 1e4  # N/m^2
    a = 0.75
    stiff = supported_cantilever(a)
    soft = supported_cantilever(a, stiffness=k_w)
    s0 = stiff.rest_state()
    push = Inputs(tip_force=[0, 0, -1e-3])
    rs = stiff.solve(s0, push, tol=1e-12)
    rf = soft.solve(s0, push, tol=1e-12)
    assert rf.converged and rs.converged
    i = np.argmax(rf.lam_c)
    comp = rf.contacts.compliance[i]
    assert comp == pytest.approx(1.0 / (k_w * L / 20 / soft.sampler.m), rel=1e-12)  # chord per sample
    # The soft support lets the beam sink into it by lambda * compliance.
    assert rf.contacts.gap.min() < -1e-7
    gap_after = soft.sampler.detect(rf.state.p, soft.environment).gap
    j = np.argmin(gap_after)
    assert -gap_after[j] == pytest.approx(rf.lam_c.sum() * comp, rel=0.05)
    # And carries less than the rigid one (the tip load is shared differently).
    assert rf.lam_c.sum() < rs.lam_c.sum()


def test_catheter_pushed_through_the_s_tube_follows_it_without_penetrating():
    """Insertion alone (no cable tension) through the paper's S-tube: the walls guide the
    catheter round both bends; every equilibrium is complementary and penetration-free."""
    m = FEModel.from_files(MODELS / "catheters" / "paper_catheter.yaml",
                           MODELS / "environments" / "paper_rigid_tube.yaml")
    s = m.rest_state(0.0)
    cl = m.environment.centreline
    worst_gap, max_active = np.inf, 0
    for ins in np.arange(0.004, 0.1201, 0.004):
        r = m.solve(s, Inputs(insertion=float(ins)), tol=1e-9)
        assert r.converged, (ins, r.status)
        s = r.state
        gaps = m.sampler.detect(s.p, m.environment).gap
        worst_gap = min(worst_gap, gaps.min() if len(gaps) else np.inf)
        max_active = max(max_active, int((r.lam_c > 1e-6).sum()))
        assert r.complementarity_rel <= 1e-9
    assert worst_gap > -1e-6
    assert max_active >= 2
    # The tip went round both bends: it is inside the tube near its exit, 40 mm lower.
    tip = m.tip_position(s)
    c = cl.closest(tip[None])
    assert c.s[0] > 0.11 and c.distance[0] < 0.014 - 0.0035 + 1e-6
    assert tip[2] < -0.03
