"""The compiled normal path of the exact inverse (method "modes",
``fem_controller._inverse_kernel``) against independent references: the global optimum over
all contact modes (method "enumerate": every mode's unreduced QP in (lam_a, lam_A) on
proxsuite, no mode descent, no reduction to lam_a) and the contact LCP checked directly
from W; and the hand-back to the general path when a contact system is singular."""
from __future__ import annotations

import numpy as np
import pytest

from catheter_drake.control import fem_controller as F
from catheter_drake.control.fem_controller import solve_inverse
from catheter_drake.fem.constraint_space import ConstraintSpace
from test_fem_controller import planted_instance, tracking


def lcp_violation(cs, lam_a, lam_c):
    """Relative violation of 0 <= lam_c ⊥ W_ca lam_a + W_cc lam_c + delta_c_free >= 0 (W_cc
    as given, not symmetrised: the instances' W_cc is symmetric to round-off)."""
    gap = cs.W_ca @ lam_a + cs.W_cc @ lam_c + cs.delta_c_free
    s_f = max(np.abs(lam_c).max(initial=0.0), 1e-300)
    s_g = max(np.abs(cs.delta_c_free).max(initial=0.0), np.abs(cs.W_cc @ lam_c).max(initial=0.0),
              np.abs(cs.W_ca @ lam_a).max(initial=0.0), 1e-300)
    return max(-lam_c.min(initial=0.0) / s_f, -gap.min(initial=0.0) / s_g,
               np.abs(lam_c * gap).max(initial=0.0) / (s_f * s_g))


def objective(cs, r, dd, w):
    """The minimised objective in the scaled units of solve_inverse (F0 = 1 N here, no finite
    contact cap below it; lengths / max|W|): tracking plus the effort weight's term."""
    return 0.5 * (tracking(cs, r.lam_a, r.lam_c, dd) / np.abs(cs.W).max()) ** 2 + 0.5 * w * float(r.lam_a @ r.lam_a)


@pytest.mark.parametrize("n_c, n_trials", [(2, 5), (4, 4), (6, 1)])   # (enumerate: 2^n_c proxsuite QPs)
def test_compiled_modes_reach_the_enumerated_optimum_with_exact_contact_forces(n_c, n_trials):
    rng = np.random.default_rng(300 + n_c)
    n_equal = n_total = 0
    for trial in range(n_trials):
        cs, dd, la, lc = planted_instance(rng, n_e=2, n_a=4, n_c=n_c)
        for far, w in ((0.0, 0.0), (1.5, 0.0), (1.5, 1e-6), (4.0, 1e-10)):
            tgt = dd + far * np.abs(dd).max() * np.array([1.0, -1.0])
            ws = np.concatenate([la * rng.random(4), lc]) if trial % 2 else None
            W, d = F._cs_arrays(cs)
            # the compiled path takes these solves (no hand-back to the general path)
            assert F._solve_modes_compiled(cs, W, d, None, tgt, 1.0, np.inf, 1.0, ws, None, w, True,
                                           1e-9, 0.0, 1e-9, 0.0) is not None
            r = solve_inverse(cs, tgt, 1.0, warm_start=ws, effort_weight=w, reach_abs=0.0)
            ref = solve_inverse(cs, tgt, 1.0, method="enumerate", effort_weight=w)
            assert r.ok and r.status == "solved", r.status
            assert lcp_violation(cs, r.lam_a, r.lam_c) <= 1e-12
            assert r.complementarity.rel <= 1e-12
            assert np.all(r.lam_a >= 0) and np.all(r.lam_a <= 1.0)
            assert r.tracking_error == pytest.approx(tracking(cs, r.lam_a, r.lam_c, tgt), abs=1e-15)
            f, f_ref = objective(cs, r, tgt, w), objective(cs, ref, tgt, w)
            # enumerate is the global optimum, to proxsuite's accuracy (seen: 2e-10 relative
            # above the exact mode solution's objective)
            assert f >= f_ref * (1 - 1e-9) - 1e-12
            n_total += 1
            n_equal += f <= f_ref * (1 + 1e-9) + 1e-12
    print(f"\nn_c = {n_c}: compiled modes at the global optimum in {n_equal}/{n_total} solves")
    assert n_equal == n_total


def test_singular_contact_system_is_handed_back_to_the_general_path():
    """Two contacts on the same constraint row (W_cc singular, both pressed at lam_a = 0):
    block pivoting cannot factor the contact LCP's free set at the start, the LCP needs
    Lemke, so the compiled call hands the solve back; the result is still the enumerated
    optimum (a target out of reach: a non-zero objective) with complementary contact forces."""
    rng = np.random.default_rng(41)
    n_dof, n_e, n_a = 30, 2, 4
    B = rng.standard_normal((n_dof, n_dof))
    K = B @ B.T / n_dof + np.eye(n_dof)
    H = rng.standard_normal((n_e + n_a + 3, n_dof))
    H = np.vstack([H, H[n_e + n_a]])          # contact 3 = contact 0
    W = H @ np.linalg.solve(K, H[n_e:].T)
    d = rng.standard_normal(n_e + n_a + 4)
    d[n_e + n_a + 1:n_e + n_a + 3] = np.abs(d[n_e + n_a + 1:n_e + n_a + 3]) + 0.5   # contacts 1, 2 open
    d[n_e + n_a] = d[-1] = -0.5                                                  # 0 and 3 pressed
    cs = ConstraintSpace(W, d, n_e, n_a, 4, np.zeros((4, 3)), np.tile([0.0, 0.0, 1.0], (4, 1)))
    tgt = d[:n_e] + 3.0 * W[:n_e, :n_a] @ np.ones(n_a)
    Wc, dc = F._cs_arrays(cs)
    assert F._solve_modes_compiled(cs, Wc, dc, None, tgt, 1.0, np.inf, 1.0, None, None, 0.0, True,
                                   1e-9, 0.0, 1e-9, 0.0) is None
    r = solve_inverse(cs, tgt, 1.0, effort_weight=0.0)
    ref = solve_inverse(cs, tgt, 1.0, method="enumerate", effort_weight=0.0)
    assert r.ok, r.status
    assert lcp_violation(cs, r.lam_a, r.lam_c) <= 1e-9
    assert r.lam_c[0] + r.lam_c[3] > 0   # the doubled contact carries load
    f, f_ref = objective(cs, r, tgt, 0.0), objective(cs, ref, tgt, 0.0)
    assert f_ref > 1e-6
    assert f_ref * (1 - 1e-9) - 1e-12 <= f <= f_ref * (1 + 1e-9) + 1e-12


@pytest.mark.parametrize("what, message", [
    ("W", "cs.W contains non-finite entries"), ("delta_free", "cs.delta_free contains non-finite"),
    ("lam_a_max", "lam_a_max must be finite"), ("lam_c_max", "lam_c_max must be finite"),
    ("warm_start", "warm_start must be finite"), ("last_safe", "last_safe must be finite"),
])
def test_non_finite_arguments_found_by_the_compiled_call_raise_the_general_messages(what, message):
    """The compiled call checks finiteness itself and hands a bad argument back; the general
    path raises its ValueError naming the argument."""
    rng = np.random.default_rng(2)
    cs, dd, _, _ = planted_instance(rng, n_e=2, n_c=3)
    W, d = cs.W.copy(), cs.delta_free.copy()
    if what == "W":
        W[4, 2] = np.inf
    if what == "delta_free":
        d[-1] = np.nan
    cs = ConstraintSpace(W, d, 2, 4, 3, cs.contact_points, cs.contact_normals)
    kw = dict(lam_a_max=np.ones(4), lam_c_max=np.full(3, 2.0), warm_start=np.full(7, 0.1),
              last_safe=np.zeros(4))
    if what in kw:
        kw[what][-1] = np.nan
    with pytest.raises(ValueError, match=message):
        solve_inverse(cs, dd, kw.pop("lam_a_max"), kw.pop("lam_c_max"), **kw)


def test_read_only_and_fortran_arguments_take_the_one_compiled_specialisation():
    """Arrays the compiled call would type differently (Fortran order, read-only) are
    copied to C-contiguous writeable ones: same result, no second specialisation (each
    costs a compilation of ~40 s on this machine)."""
    rng = np.random.default_rng(9)
    cs, dd, la, lc = planted_instance(rng, n_e=2, n_c=4)
    ws = np.concatenate([la, lc])
    r = solve_inverse(cs, dd, 1.0, warm_start=ws)
    n_sig = len(F._inverse_kernel.signatures)
    W = np.asfortranarray(cs.W)
    W.flags.writeable = False
    d = cs.delta_free.copy()
    d.flags.writeable = False
    cs2 = ConstraintSpace(W, d, 2, 4, 4, cs.contact_points, cs.contact_normals)
    r2 = solve_inverse(cs2, np.broadcast_to(dd, (2,)), np.broadcast_to(1.0, (4,)),
                       warm_start=np.broadcast_to(ws, ws.shape))
    assert len(F._inverse_kernel.signatures) == n_sig
    assert np.array_equal(r2.lam_a, r.lam_a) and np.array_equal(r2.lam_c, r.lam_c)
