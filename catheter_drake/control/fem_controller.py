"""FEM controller: the inverse problem of Section IV.B (eqs. 9-17).

Given the FE model linearised in constraint space (``ConstraintSpace``, effector rows
already projected on the bending plane, n_e = 2, or the 3D coupled variant, n_e = 3),
find cable forces lam_a (N) and contact forces lam_c (N) solving QP (10)-(12)::

    min 1/2 || W_e lam + delta_e_free - delta_d ||^2
    s.t. 0 <= lam_a <= lam_a_max,  0 <= lam_c (<= lam_c_max),
         0 <= delta_c = W_c lam + delta_c_free  ⊥  lam_c >= 0            (12)

Derivation of (14)-(16) (checked here, the code follows it): with lam_c = [0 I] lam the
LCP merit f = lam_c^T delta_c = lam_c^T (W_c lam + delta_c_free) = lam^T Q_lcc lam +
c_lcc^T lam with Q_lcc = [[0, 0], [W_ca, W_cc]] (rows a then c) and c_lcc = [0; delta_c_free].
As a quadratic form lam^T Q_lcc lam = 1/2 lam^T (Q_lcc + Q_lcc^T) lam, so Q2 = [[0, W_ca^T],
[W_ca, 2 W_cc]] and c2 = [0; delta_c_free]: 1/2 lam^T Q2 lam + c2^T lam = lam_c^T delta_c,
which is >= 0 on the feasible set of (16) and 0 exactly when (12) holds. Likewise
1/2 lam^T Q1 lam + c1^T lam = Gamma(lam) - 1/2 ||delta_e_free - delta_d||^2 (eq. 9).

Methods (``solve_inverse(..., method=...)``):

* ``"converted"``: the paper's QP (17), Q = Q1 + eps Q2, c = c1 + eps c2, with the box and
  W_c lam + delta_c_free >= 0, on proxsuite's dense QP given the smallest eigenvalue of Q
  (non-convex mode; Q is indefinite whenever W_ca != 0), warm-started. A local solution;
  complementarity is only a penalty, so for unreachable targets it trades tracking
  against complementarity (DESIGN.md section 4).
* ``"modes"`` (exact, the default): a descent over contact modes. With the active set A
  fixed (delta_A = 0, lam_I = 0), (10)-(12) restricted to that mode is the convex QP in
  z = (lam_a, lam_A): min 1/2 ||W_ea lam_a + W_eA lam_A + delta_e_free - delta_d||^2 s.t.
  W_Aa lam_a + W_AA lam_A + delta_A_free = 0, delta_I = W_Ia lam_a + W_IA lam_A +
  delta_I_free >= 0, box bounds on lam_a and lam_A. Its solution satisfies
  complementarity by construction. The mode QP is solved reduced to lam_a alone
  (lam_A = M_A lam_a + m_A from W_AA, see :mod:`.mode_qp`) by a compiled primal active-set
  method with least-change steps (no drift along the redundant co-contraction
  directions of 4 cables for 2 plane rows); a singular W_AA falls back to the unreduced
  QP in z on proxsuite (``_mode_search_proxsuite``). The proxsuite version reached its
  iteration limit on an S-tube configuration (15 contacts, cond(W_cc) ~ 1e8) where the
  active-set method solves it in one mode. The start mode is that of the exact contact LCP at the warm start. A
  mode QP whose optimum sits on a mode boundary with a non-zero multiplier (lam_A,i = 0
  pushing to go negative: the contact wants to open; delta_I,j = 0 pushing to go
  negative: the contact wants to close) is continued in the neighbouring mode with that
  contact flipped; the current point is feasible there, so the objective never
  increases; the search stops when no flip decreases it. This finds a local minimum
  over the piecewise-quadratic landscape (B-stationary w.r.t. single flips). The
  landscape is non-convex (measured: a random reachable instance where the search from
  lam_a = 0 stalls at 7.6e-5 m), so when the target is not reached the search restarts
  from a few fixed actuations and keeps the best (``restarts``).
  The whole normal path (checks, scaling, searches, restarts, the final contact forces)
  is one compiled call (``_inverse_kernel``); it hands the rare cases (a singular mode
  system, a contact LCP that needs Lemke, a bad argument) back to the general Python path.
* ``"enumerate"``: the global minimum over all 2^n_c modes (same mode QP), for n_c <= 12;
  a reference and a fallback for very few contacts.

Every method ends by re-solving the contact LCP exactly for the chosen lam_a
(:func:`catheter_drake.control.lcp.solve_lcp`): the returned lam_c, delta_e_pred and
tracking_error are those physical forces, never the method's internal lam_c (which, for
"converted", may violate complementarity; it is kept as ``method_lam_c`` with its
residual ``method_complementarity``).

Why "modes" is the default (measured, see tests/test_fem_controller.py and
BENCHMARKS_controller.md): on reachable targets both reach the target when (17)
converges, but proxsuite's non-convex mode needs hundreds to thousands of iterations on
(17) (10-50 ms at 10-20 contacts vs 0.1-0.25 ms for the mode method, and a few percent
of random instances stop at the iteration limit); on unreachable targets (17) with small eps returns contact forces that violate
complementarity (relative residuals of order 1e-2..1, i.e. its predicted tip position is
not what the FE model would do), while the mode search keeps complementarity at machine
precision and its tracking error is that of the true constrained problem. Contact forces
that are only physical when complementarity holds decide it: the mode method is exact,
(17) is an approximation whose error is not bounded by eps.

Contact-force caps: lam_c <= lam_c_max is a constraint of the inverse problem (the
controller avoids actuations that would press harder). When no such actuation is found
from the start point, the cap is dropped, the physical force is returned and flagged
(``over_limit``, ``over_limit_values``): never clipped into an unphysical state.

Units: forces N, compliances m/N, effector/gap values m. Internally the problem is
scaled (forces by F0 = the largest finite force bound, lengths by max|W| F0).
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..fem._jit import njit
from ..fem.constraint_space import ConstraintSpace
from .lcp import _F as _LF
from .lcp import _L as _LL
from .lcp import (LcpResidual, _first_stage, _lcp_residual_free, _max_iter, _no_bounds, _pivot,
                  _residual_free_kernel, _solve_checked, solve_lcp)
from .mode_qp import _INSIDE as _QP_INSIDE
from .mode_qp import _NOT_PD as _QP_NOT_PD
from .mode_qp import _OUTSIDE as _QP_OUTSIDE
from .mode_qp import _descent

__all__ = ["FemControlResult", "FemController", "solve_inverse", "estimate_contact_forces",
           "ContactForces", "METHODS", "LEAST_TENSION_WEIGHT", "REACH_ABS"]

METHODS = ("modes", "converted", "enumerate")
# Default effort weight (scaled units): the least-tension tie-break. With 4 cables and a 2D
# error the paper's objective alone leaves antagonist co-contraction free, and a solve may
# return all cables pulling near their limits (the target met to first order, the soft
# section compressed, the nonlinear tip millimetres off); the tip bias of the weight is
# ~weight x max|W| x force (below 1e-9 m).
LEAST_TENSION_WEIGHT = 1e-10
# Default reached-target tolerance (m) with an effort weight: the least-tension solution
# stops 1-13 nm short of a reachable target, so with a zero tolerance every call would run
# the restarts (7 more mode searches) for nothing.
REACH_ABS = 1e-7
_START_TOL = 1e-9  # (scaled) a start farther outside its mode's region is not in the mode
_COMPLEMENTARITY_TOL = 1e-9  # solve_inverse's complementarity_tol and reach_tol defaults
_REACH_TOL = 1e-9
_BIG = 1e20


@dataclass
class ContactForces:
    """Contact forces on the catheter (world frame): points (n_c,3) m, normals (n_c,3)
    unit, magnitudes (n_c,) N, forces (n_c,3) N = magnitude * normal, gaps (n_c,) m
    (delta_c after the forces), residual of the contact LCP, LCP status."""

    points: np.ndarray
    normals: np.ndarray
    magnitudes: np.ndarray
    forces: np.ndarray
    gaps: np.ndarray
    residual: LcpResidual
    status: str


@dataclass
class FemControlResult:
    """Result of one inverse solve.

    lam_a (n_a,) N: the cable forces to apply. lam_c (n_c,) N: the physical contact forces
    for lam_a (exact contact LCP). delta_e_pred (n_e,): effector rows predicted with
    (lam_a, lam_c) (m, projected frame). tracking_error: ||delta_e_pred - delta_d|| (m).
    complementarity: LCP residual (abs in N m, rel dimensionless, see lcp.py) of the
    returned lam_c. contact_points/normals (n_c,3) world, contact_forces_world (n_c,3) N.
    status: "solved" | "solved_contact_over_limit" | "solved_complementarity_violated"
    (converted QP whose own lam_c is unphysical) | "failed: ...; kept last safe
    actuation". over_limit (n_c,) bool, over_limit_values (n_c,) N above lam_c_max.
    method_lam_c / method_complementarity / method_tracking_error: what the method itself
    computed. iterations: mode QPs solved (modes visited) or proxsuite QP iterations.
    """

    lam_a: np.ndarray
    lam_c: np.ndarray
    delta_e_pred: np.ndarray
    tracking_error: float
    complementarity: LcpResidual
    contact_points: np.ndarray
    contact_normals: np.ndarray
    contact_forces_world: np.ndarray
    status: str
    solve_time_s: float
    method: str
    over_limit: np.ndarray
    over_limit_values: np.ndarray
    method_lam_c: np.ndarray = field(default_factory=lambda: np.zeros(0))
    method_complementarity: LcpResidual | None = None
    method_tracking_error: float = float("nan")
    iterations: int = 0
    active_set: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def ok(self) -> bool:
        return not self.status.startswith("failed")


# ------------------------------------------------------------------ validation
def _vec(x, n, name, allow_inf=False):
    if type(x) is float:  # a Python float (the usual scalar bound): no 0-d array
        a = np.empty(n)
        a.fill(x)
    else:
        a = np.asarray(x, float)
        if a.ndim == 0:
            a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) (or be a scalar), got {a.shape}")
    # one test: without allow_inf "no NaN and all finite" is "all finite"
    if (np.isnan(a).any() if allow_inf else not np.isfinite(a).all()):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _finite_scalar(x) -> bool:
    """np.isfinite(x) for a scalar argument (math.isfinite on Python numbers)."""
    if type(x) is float or type(x) is int:
        return math.isfinite(x)
    return bool(np.isfinite(x))


def _cs_arrays(cs: ConstraintSpace):
    """(W, delta_free) of ``cs`` as float arrays, their types and shapes checked (not their
    values: :func:`_check_cs`)."""
    if not isinstance(cs, ConstraintSpace):
        raise ValueError(f"cs must be a ConstraintSpace, got {type(cs).__name__}")
    m = cs.n_e + cs.n_a + cs.n_c
    W = np.asarray(cs.W, float)
    if W.shape != (m, cs.n_a + cs.n_c):
        raise ValueError(f"cs.W must have shape ({m}, {cs.n_a + cs.n_c}), got {W.shape}")
    d = np.asarray(cs.delta_free, float)
    if d.shape != (m,):
        raise ValueError(f"cs.delta_free must have shape ({m},), got {np.shape(cs.delta_free)}")
    return W, d


def _check_cs(cs: ConstraintSpace, W=None, d=None):
    """Validate ``cs`` (``W``, ``d``: its :func:`_cs_arrays` when already taken); returns
    (W, delta_free) as float arrays and max|W| (0 if empty)."""
    if W is None:
        W, d = _cs_arrays(cs)
    # max|W| is finite exactly when every entry is (a NaN or inf propagates into it)
    wmax = float(np.abs(W).max()) if W.size else 0.0
    if not math.isfinite(wmax):
        raise ValueError("cs.W contains non-finite entries")
    if not np.isfinite(d).all():
        raise ValueError("cs.delta_free contains non-finite entries")
    return W, d, wmax


def _check_projected(cs2: ConstraintSpace, cs: ConstraintSpace):
    """:func:`_check_cs` for ``cs2`` = ``cs.project_effector(...)`` with ``cs`` validated:
    its actuator and contact rows are those of ``cs``, so only the new effector rows'
    values are checked. Same return values."""
    k, na, nc = cs2.n_e, cs.n_a, cs.n_c
    W = np.asarray(cs2.W, float)
    d = np.asarray(cs2.delta_free, float)
    if (cs2.n_a, cs2.n_c) != (na, nc) or W.shape != (k + na + nc, na + nc) or d.shape != (k + na + nc,):
        raise ValueError(f"projected constraint space: W {W.shape}, delta_free {d.shape} do not extend "
                         f"the {na} actuator and {nc} contact rows of the validated one")
    wmax = float(np.abs(W).max()) if W.size else 0.0  # as in _check_cs (finite iff every entry is)
    if not math.isfinite(wmax) or not np.isfinite(d[:k]).all():
        raise ValueError("projected effector rows contain non-finite entries")
    return W, d, wmax


def _contact_geometry(cs):
    n_c = cs.n_c
    P = np.asarray(cs.contact_points, float)
    N = np.asarray(cs.contact_normals, float)
    if P.shape != (n_c, 3):
        P = np.full((n_c, 3), np.nan) if n_c else np.zeros((0, 3))
    if N.shape != (n_c, 3):
        N = np.full((n_c, 3), np.nan) if n_c else np.zeros((0, 3))
    return P, N


_NO_CONTACT_RESIDUAL = LcpResidual(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class _Contacts:
    """Per-call constants of the contact LCP of ``cs`` (validated W, delta_free): W_ca,
    the symmetrised W_cc, delta_c_free and the contact geometry, computed once and
    shared by every contact-force evaluation of one solve."""

    __slots__ = ("n_c", "Wca", "Wcc", "dcf", "P", "N", "u")

    def __init__(self, cs, W, d):
        ne, na, nc = cs.n_e, cs.n_a, cs.n_c
        self.n_c = nc
        c0 = ne + na
        self.Wca = W[c0:, :na]
        # (the compiled symmetrisation the inverse's kernel uses, on its argument type)
        self.Wcc = _sym_contact_block(_kernel_array(W), c0, na, nc)
        self.dcf = d[c0:]
        self.P, self.N = _contact_geometry(cs)
        self.u = _no_bounds(nc)   # no upper bounds (solve_lcp's array for none; read only)

    def solve(self, lam_a, lam_c0=None, tol: float = 1e-12, full=True):
        """:func:`estimate_contact_forces` (validated ``lam_a``): the LCP solved exactly.
        ``full=False``: only the magnitudes."""
        if not self.n_c:  # what solve_lcp returns for n = 0
            z = np.zeros(0)
            if not full:
                return z
            return ContactForces(self.P, self.N, z, z[:, None] * self.N, np.zeros(0),
                                 _NO_CONTACT_RESIDUAL, "solved")
        q = self.Wca @ lam_a + self.dcf
        # solve_lcp's first stage without its argument checks: W_cc and delta_c are those
        # of a validated constraint space, or non-finite entries make the residual NaN (not
        # accepted) and solve_lcp below raises on them, as it would have
        lam0 = None if lam_c0 is None else np.asarray(lam_c0, float)
        r = None
        if lam0 is None or (lam0.shape == q.shape and np.isfinite(lam0).all()):
            t0 = time.perf_counter()
            first = _first_stage(self.Wcc, q, self.u, None, lam0, _max_iter(self.n_c))
            lam, w, _, _, res = first
            if res is not None and res.rel <= tol:   # = solve_lcp's "solved"
                if not full:
                    return lam
                return ContactForces(self.P, self.N, lam, lam[:, None] * self.N, w, res, "solved")
            if np.isfinite(q).all():   # (solve_lcp's checks passed: on from its stage 2)
                r = _solve_checked(self.Wcc, q, self.u, None, tol, lam0, _max_iter(self.n_c), t0, first)
        if r is None:
            r = solve_lcp(self.Wcc, q, tol=tol, lam0=lam_c0)
        lam_c = r.lam if r.ok else np.maximum(r.lam, 0.0)
        if not full:
            return lam_c
        return ContactForces(self.P, self.N, lam_c, lam_c[:, None] * self.N, r.w, r.residual, r.status)

    def forces(self, lam_a, lam_c_candidate=None, tol: float = 1e-12, full=True):
        """:func:`_contact_forces` (validated ``lam_a``). ``full=False``: only the
        magnitudes."""
        if lam_c_candidate is not None and self.n_c:
            lc = np.asarray(lam_c_candidate, float)
            q = self.Wca @ lam_a + self.dcf
            Wl = self.Wcc @ lc
            w = Wl + q
            res = _lcp_residual_free(lc, w, q, Wl)  # = lcp_residual(Wcc, q, lc, w=w)
            if res.rel <= tol:
                if not full:
                    return lc
                return ContactForces(self.P, self.N, lc, lc[:, None] * self.N, w, res, "solved")
        return self.solve(lam_a, lam_c_candidate, tol, full)

    def residual(self, lam_a, lam_c) -> LcpResidual:
        """lcp_residual(W_cc (sym.), W_ca lam_a + delta_c_free, lam_c)."""
        if not self.n_c:
            return _NO_CONTACT_RESIDUAL
        q = self.Wca @ lam_a + self.dcf
        Wl = self.Wcc @ lam_c
        return _lcp_residual_free(lam_c, Wl + q, q, Wl)


# ------------------------------------------------------------------ contact forces
def estimate_contact_forces(cs: ConstraintSpace, lam_a: np.ndarray, lam_c0=None,
                            tol: float = 1e-12) -> ContactForces:
    """Contact forces along the catheter for the actuation ``lam_a`` (N): the contact LCP
    0 <= delta_c = W_cc lam_c + (W_ca lam_a + delta_c_free) ⊥ lam_c >= 0 solved exactly.
    Returned as world-frame (point, normal, magnitude); see :class:`ContactForces`."""
    W, d, _ = _check_cs(cs)
    lam_a = _vec(lam_a, cs.n_a, "lam_a")
    return _Contacts(cs, W, d).solve(lam_a, lam_c0, tol)


def _contact_forces(cs: ConstraintSpace, lam_a, lam_c_candidate=None, tol: float = 1e-12) -> ContactForces:
    """Exact contact forces for ``lam_a``: ``lam_c_candidate`` when it verifies as the
    contact LCP's solution to relative residual ``tol`` (W_cc positive definite: the
    solution is unique, so a verified candidate *is* the LCP solution), otherwise
    :func:`estimate_contact_forces` (the LCP solved, warm-started from the candidate)."""
    W, d, _ = _check_cs(cs)
    return _Contacts(cs, W, d).forces(_vec(lam_a, cs.n_a, "lam_a"), lam_c_candidate, tol)


# ------------------------------------------------------------------ scaled problem
class _Scaled:
    """The problem in scaled units: lam~ = lam / F0, delta~ = delta / L0, W~ = W F0 / L0
    (:func:`_scale`, compiled).

    Besides the blocks (We, Wc = [W_ca | sym W_cc], r, dc, amax, cmax) it holds the
    per-call constants of the reduced mode QPs: the augmented blocks Wc_aug = [W_ca | -dc],
    We_aug = [W_ea | -r], the contact columns of the effector rows WeC, and the box rows of
    the mode constraints (normalised).

    Built by :func:`solve_inverse` from what it has validated: ``W``, ``d``, ``wmax`` of
    :func:`_check_cs`, amax finite and > 0, cmax > 0 and ``Wcc_sym`` the symmetric part of
    W_cc (unscaled, from :class:`_Contacts`)."""

    def __init__(self, cs, delta_d, amax, cmax, W, d, wmax, Wcc_sym):
        self.ne, self.na, self.nc = cs.n_e, cs.n_a, cs.n_c
        (self.F0, self.L0, self.any_cap, self.We, self.Wca, self.Wcc, self.r, self.dc, self.amax, self.cmax,
         *mode) = _scale(W, d, cs.n_e, cs.n_a, cs.n_c, delta_d, amax, cmax, float(wmax), Wcc_sym)
        self._mode = tuple(mode)
        self._Wc = None

    @property
    def Wc(self):
        """[W_ca | sym W_cc] (scaled)."""
        if self._Wc is None:
            self._Wc = np.hstack([self.Wca, self.Wcc])
        return self._Wc

    def mode_constants(self):
        """(Wc_aug, We_aug, WeC, box rows) of the mode QPs (:func:`.mode_qp._descent`)."""
        return self._mode

    def objective(self, lam_s):
        e = self.We @ lam_s + self.r
        return 0.5 * float(e @ e)


# ------------------------------------------------------------------ compiled core
@njit
def _scale(W, d, ne, na, nc, delta_d, amax, cmax, wmax, Wcc_sym):
    """The scaled problem of :class:`_Scaled` (validated, finite W, d, delta_d, amax > 0;
    cmax > 0, inf allowed; ``Wcc_sym`` the symmetric part of W_cc, unscaled). Returns
    (F0, L0, any_cap, We, Wca, Wcc, r, dc, amax, cmax, Wc_aug, We_aug, WeC, box): F0 = the
    largest finite force bound (1 when none), L0 = max|W| F0 (else max(max|d|, 1)), the
    blocks in scaled units, the augmented blocks [W_ca | -dc], [W_ea | -r], the contact
    columns of the effector rows and the box rows [G | h] of lam_a >= 0, -lam_a >= -amax
    (unit rows, left unchanged by the normalisation of the mode rows)."""
    F0 = 0.0
    for i in range(na):
        F0 = amax[i] if i == 0 else max(F0, amax[i])
    any_cap = False
    for i in range(nc):
        if np.isfinite(cmax[i]):
            F0 = max(F0, cmax[i])
            any_cap = True
    if F0 <= 0.0:
        F0 = 1.0
    if wmax > 0:
        L0 = wmax * F0
    else:
        L0 = 1.0
        for v in d:
            L0 = max(L0, abs(v))
    s = F0 / L0
    c0 = ne + na
    n = na + nc
    We = np.empty((ne, n))
    for i in range(ne):
        for j in range(n):
            We[i, j] = W[i, j] * s
    Wca = np.empty((nc, na))
    Wcc = np.empty((nc, nc))
    for i in range(nc):
        for j in range(na):
            Wca[i, j] = W[c0 + i, j] * s
        for j in range(nc):
            Wcc[i, j] = Wcc_sym[i, j] * s
    r = np.empty(ne)
    for i in range(ne):
        r[i] = d[i] / L0 - delta_d[i] / L0
    dc = np.empty(nc)
    for i in range(nc):
        dc[i] = d[c0 + i] / L0
    amax_s = np.empty(na)
    for i in range(na):
        amax_s[i] = amax[i] / F0
    cmax_s = np.empty(nc)
    for i in range(nc):
        cmax_s[i] = cmax[i] / F0 if any_cap else cmax[i]
    Wc_aug = np.empty((nc, na + 1))
    for i in range(nc):
        for j in range(na):
            Wc_aug[i, j] = Wca[i, j]
        Wc_aug[i, na] = -dc[i]
    We_aug = np.empty((ne, na + 1))
    WeC = np.empty((ne, nc))
    for i in range(ne):
        for j in range(na):
            We_aug[i, j] = We[i, j]
        We_aug[i, na] = -r[i]
        for j in range(nc):
            WeC[i, j] = We[i, na + j]
    nfin = 0
    for i in range(na):
        if np.isfinite(amax_s[i]) and amax_s[i] < _BIG:
            nfin += 1
    box = np.zeros((na + nfin, na + 1))
    q = na
    for i in range(na):
        box[i, i] = 1.0
        if np.isfinite(amax_s[i]) and amax_s[i] < _BIG:
            box[q, i] = -1.0
            box[q, na] = -amax_s[i]
            q += 1
    return F0, L0, any_cap, We, Wca, Wcc, r, dc, amax_s, cmax_s, Wc_aug, We_aug, WeC, box


@njit
def _sym_contact_block(W, c0, na, nc):
    """1/2 (W_cc + W_cc^T) of the contact rows c0: and columns na: of W."""
    S = np.empty((nc, nc))
    for i in range(nc):
        for j in range(nc):
            S[i, j] = 0.5 * (W[c0 + i, na + j] + W[c0 + j, na + i])
    return S


@njit
def _contact_q(W, d, c0, na, nc, lam_a):
    """W_ca lam_a + delta_c_free (unscaled)."""
    q = np.empty(nc)
    for i in range(nc):
        acc = 0.0
        for j in range(na):
            acc += W[c0 + i, j] * lam_a[j]
        q[i] = acc + d[c0 + i]
    return q


@njit
def _verified(Wcc, q, lam, tol, w):
    """(residual of the candidate ``lam`` for the contact LCP (Wcc, q) as the 7 figures of
    :class:`LcpResidual`, whether its rel <= tol); n > 0. ``w``: W lam + q when known,
    else empty."""
    n = q.shape[0]
    Wl = np.empty(n)
    known = w.shape[0] == n
    if not known:
        w = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += Wcc[i, j] * lam[j]
        Wl[i] = acc
        if not known:
            w[i] = acc + q[i]
    res = np.array(_residual_free_kernel(lam, w, q, Wl))
    return res, res[6] <= tol


@njit
def _contact_lcp(Wcc, q, lam0, warm, tol):
    """The contact LCP solved as :func:`.lcp.solve_lcp`'s first stage does (block pivoting
    from the support of ``lam0`` when ``warm``, else from q < 0); (lam, residual, ok):
    ok when pivoting ended and the result verifies to ``tol`` (else the caller takes the
    general path, which continues with Lemke)."""
    n = q.shape[0]
    labels = np.empty(n, dtype=np.int64)
    for i in range(n):
        labels[i] = _LF if (lam0[i] > 0 if warm else q[i] < 0) else _LL
    # (allow_lstsq, p_max as plain values, the types of solve_lcp's call: one _pivot compiled)
    lam, w, _, code = _pivot(Wcc, q, np.full(n, np.inf), labels, 10 * n + 20, n < 0, n - n + 3)
    if code != 0:
        return lam, np.zeros(7), False
    res, ok = _verified(Wcc, q, lam, tol, w)
    return lam, res, ok


@njit
def _forces_if_capped_ok(lam, cmax, any_cap):
    """not any_cap or no lam_i > cmax_i."""
    if any_cap:
        for i in range(lam.shape[0]):
            if lam[i] > cmax[i]:
                return False
    return True


_DONE, _GENERAL = 0, 1   # _inverse_kernel: finished; take the general (Python) path


@njit
def _inverse_kernel(W, d, ne, na, nc, delta_d, amax, cmax, warm, safe, effort, restarts, reach_tol,
                    reach_abs, lcp_tol, start_tol, big, max_modes):
    """The normal path of :func:`solve_inverse` with method "modes" in one call (module
    doc): the finiteness checks, the scaled problem, the warm-started search (``warm``
    of n_a + n_c entries: its contact set, checked), else the search from the contact
    LCP's mode at the warm start's cable forces (``warm`` of n_a entries, or none), capped
    then uncapped, the restarts, the contact forces verified for the result (the LCP
    re-solved when they do not verify), the prediction and the over-limit flags.

    Units: those of the arguments (N, m, m/N); scaled internally as :class:`_Scaled`.
    Returns (code, lam_a, lam_c, method lam_c, delta_e_pred, tracking error, method
    tracking error, residual (7,), method residual (7,), over (n_c,), their number, over
    values, active set, QPs solved, lam_c is the method's). code _DONE, or _GENERAL: an
    argument is not finite or not > 0, a start mode's W_AA is singular (proxsuite
    fallback), a contact LCP needs Lemke, or the actuation is not finite; the general path
    then repeats the solve (and raises or handles the case)."""
    c0 = ne + na
    # True / False as plain bools for the callees' flags (literal ones would compile another
    # specialisation of _descent, _mode_kernel and _contact_lcp each)
    on = ne >= 0
    off = not on
    e0 = np.zeros(0)
    fail = (_GENERAL, e0, e0, e0, e0, 0.0, 0.0, e0, e0, np.zeros(0, dtype=np.bool_), 0, e0,
            np.zeros(0, dtype=np.bool_), 0, False)
    wmax = 0.0
    for v in W.ravel():
        if not np.isfinite(v):
            return fail
        wmax = max(wmax, abs(v))
    for a in (d, delta_d, amax, warm, safe):
        for v in a:
            if not np.isfinite(v):
                return fail
    for v in amax:
        if not v > 0:
            return fail
    for v in cmax:
        if not v > 0:   # (NaN too)
            return fail
    ws_a = np.empty(na)
    for i in range(na):
        ws_a[i] = min(max(warm[i], 0.0), amax[i]) if warm.shape[0] else 0.0
    has_c = nc > 0 and warm.shape[0] == na + nc
    ws_c = warm[na:].copy() if has_c else np.zeros(nc)
    Wcc_u = _sym_contact_block(W, c0, na, nc)
    F0, L0, any_cap, We, Wca, Wcc, r, dc, amax_s, cmax_s, Wc_aug, We_aug, WeC, box = _scale(
        W, d, ne, na, nc, delta_d, amax, cmax, wmax, Wcc_u)
    x0 = np.empty(na)
    for i in range(na):
        x0[i] = ws_a[i] / F0
    its = 0
    code = _QP_OUTSIDE
    x, lc, f, act, trk = x0, np.zeros(nc), 0.0, np.zeros(nc, dtype=np.bool_), 0.0
    if has_c:
        code, x, lc, f, act, n, trk = _descent(Wcc, Wc_aug, We_aug, WeC, box, cmax_s, any_cap, ws_c > 0, x0,
                                               effort, on, start_tol, big, max_modes)
        if code == _QP_INSIDE:
            its = n
    if code != _QP_INSIDE:
        mag0 = np.zeros(nc)
        if nc:
            q = _contact_q(W, d, c0, na, nc, ws_a)
            ok = False
            if has_c:
                _, ok = _verified(Wcc_u, q, ws_c, lcp_tol, np.zeros(0))
                if ok:
                    mag0 = ws_c
            if not ok:
                mag0, _, ok = _contact_lcp(Wcc_u, q, ws_c, has_c, lcp_tol)
                if not ok:
                    return fail
        act0 = mag0 > 0
        if _forces_if_capped_ok(mag0, cmax, any_cap):
            code, x, lc, f, act, n, trk = _descent(Wcc, Wc_aug, We_aug, WeC, box, cmax_s, any_cap, act0, x0,
                                                   effort, off, start_tol, big, max_modes)
            if code == _QP_NOT_PD:
                return fail
            its = n
        else:
            code, x, lc, f, act, n, trk = _descent(Wcc, Wc_aug, We_aug, WeC, box, cmax_s, off, act0, x0,
                                                   effort, off, start_tol, big, max_modes)
            if code == _QP_NOT_PD:
                return fail
            its += n
    reach = max(reach_tol, reach_abs / L0) if reach_abs > 0 else reach_tol
    if restarts and trk > reach:
        for p in range(3 + na):   # lam_a = 0, lam_a,max / 2, lam_a,max, each cable at its limit
            a0 = np.zeros(na)
            for i in range(na):
                if p == 1:
                    a0[i] = 0.5 * amax[i]
                elif p == 2 or p - 3 == i:
                    a0[i] = amax[i]
            magr = np.zeros(nc)
            if nc:
                magr, _, ok = _contact_lcp(Wcc_u, _contact_q(W, d, c0, na, nc, a0), magr, off, lcp_tol)
                if not ok:
                    return fail
            capped = any_cap and _forces_if_capped_ok(magr, cmax, any_cap)
            for i in range(na):
                a0[i] /= F0
            c2, x2, l2, f2, act2, n, trk2 = _descent(Wcc, Wc_aug, We_aug, WeC, box, cmax_s, capped, magr > 0, a0,
                                                     effort, off, start_tol, big, max_modes)
            if c2 == _QP_NOT_PD:
                return fail
            its += n
            if (f2 < f - 1e-12 * max(abs(f), 1e-300)) if effort else (trk2 < trk - 1e-12):
                x, lc, f, act, trk = x2, l2, f2, act2, trk2
            if trk <= reach:
                break
    lam_a = np.empty(na)
    for i in range(na):
        v = x[i] * F0
        if not np.isfinite(v):
            return fail
        lam_a[i] = v
    for i in range(na):
        lam_a[i] = min(max(lam_a[i], 0.0), amax[i])
    m_lam_c = np.empty(nc)
    for i in range(nc):
        m_lam_c[i] = lc[i] * F0
    lam_c = m_lam_c
    same = True
    res = np.zeros(7)   # the contact forces' residual, and that of the method's (the same when verified)
    m_res = res
    if nc:
        q = _contact_q(W, d, c0, na, nc, lam_a)
        m_res, ok = _verified(Wcc_u, q, m_lam_c, lcp_tol, np.zeros(0))
        res = m_res
        if not ok:
            lam_c, res, ok = _contact_lcp(Wcc_u, q, m_lam_c, on, lcp_tol)
            if not ok:
                return fail
            same = False
    over = np.zeros(nc, dtype=np.bool_)
    n_over = 0
    over_vals = np.zeros(nc)
    if any_cap:
        for i in range(nc):
            if lam_c[i] > cmax[i] * (1 + 1e-9):
                over[i] = True
                n_over += 1
                over_vals[i] = lam_c[i] - (cmax[i] if np.isfinite(cmax[i]) else 0.0)
    # the prediction and tracking errors with BLAS products (np.dot), as the general path's
    # numpy expressions: the same round-off
    Wea = np.ascontiguousarray(W[:ne, :na])
    Wec = np.ascontiguousarray(W[:ne, na:])
    pa = np.dot(Wea, lam_a)
    pred = pa + np.dot(Wec, lam_c) + d[:ne]
    e = pred - delta_d
    err = m_err = np.sqrt(np.dot(e, e))
    if not same:
        e = pa + np.dot(Wec, m_lam_c) + d[:ne] - delta_d
        m_err = np.sqrt(np.dot(e, e))
    return _DONE, lam_a, lam_c, m_lam_c, pred, err, m_err, res, m_res, over, n_over, over_vals, act, its, same


def _proxsuite_qp(n, H, g, A, b, C, l, lb, ub, x0=None, eps=1e-10, max_iter=1000, min_eig=None):
    from proxsuite import proxqp

    n_eq = 0 if A is None else A.shape[0]
    n_in = 0 if C is None else C.shape[0]
    qp = proxqp.dense.QP(n, n_eq, n_in, True)
    s = qp.settings
    s.eps_abs = eps
    s.eps_rel = 0.0
    s.max_iter = max_iter
    s.verbose = False
    u = None if C is None else np.full(n_in, _BIG)
    kw = {} if min_eig is None else {"manual_minimal_H_eigenvalue": float(min_eig)}
    qp.init(H, g, A, b, C, l, u, lb, ub, **kw)
    if x0 is not None:
        s.initial_guess = proxqp.InitialGuess.WARM_START
        qp.solve(np.clip(x0, lb, ub), None, None)
    else:
        qp.solve()
    st = qp.results.info.status
    ok = st == proxqp.PROXQP_SOLVED and np.all(np.isfinite(qp.results.x))
    return (np.asarray(qp.results.x, float).copy(), np.asarray(qp.results.z, float).copy(),
            ok, str(st).split(".")[-1], int(qp.results.info.iter))


# ------------------------------------------------------------------ (17)
def _solve_converted(S: _Scaled, eps_w, x0, effort):
    na, nc = S.na, S.nc
    n = na + nc
    Q1 = S.We.T @ S.We
    c1 = S.We.T @ S.r
    Q2 = np.zeros((n, n))
    Q2[na:, :na] = S.Wc[:, :na]
    Q2[:na, na:] = S.Wc[:, :na].T
    Q2[na:, na:] = 2.0 * S.Wc[:, na:]
    c2 = np.concatenate([np.zeros(na), S.dc])
    Q = Q1 + eps_w * Q2
    if effort:
        Q[:na, :na] += effort * np.eye(na)
    c = c1 + eps_w * c2
    lb = np.zeros(n)
    ub = np.minimum(np.concatenate([S.amax, S.cmax]), _BIG)
    min_eig = float(np.linalg.eigvalsh(Q)[0]) if n else 0.0
    C = S.Wc if nc else None
    l = -S.dc if nc else None
    x, _, ok, st, its = _proxsuite_qp(n, Q, c, None, None, C, l, lb, ub, x0=x0, eps=1e-9,
                                      max_iter=3000,
                                      min_eig=min(min_eig, 0.0) if min_eig < 0 else None)
    return x, ok, st, its


# ------------------------------------------------------------------ mode QPs
def _mode_qp(S: _Scaled, act, x0_a, x0_A, effort, capped):
    """Convex QP of mode ``act`` (bool n_c); returns dict or None on failure."""
    na = S.na
    A_idx = np.flatnonzero(act)
    I_idx = np.flatnonzero(~act)
    k = A_idx.size
    E = np.hstack([S.We[:, :na], S.We[:, na + A_idx]])
    H = E.T @ E
    if effort:
        H[:na, :na] += effort * np.eye(na)
    g = E.T @ S.r
    cols = np.concatenate([np.arange(na), na + A_idx])
    Aeq = S.Wc[np.ix_(A_idx, cols)] if k else None
    beq = -S.dc[A_idx] if k else None
    Cin = S.Wc[np.ix_(I_idx, cols)] if I_idx.size else None
    lin = -S.dc[I_idx] if I_idx.size else None
    lb = np.zeros(na + k)
    cmaxA = np.minimum(S.cmax[A_idx], _BIG) if capped else np.full(k, _BIG)
    ub = np.concatenate([np.minimum(S.amax, _BIG), cmaxA])
    x0 = np.concatenate([x0_a, x0_A])
    x, z, ok, st, its = _proxsuite_qp(na + k, H, g, Aeq, beq, Cin, lin, lb, ub, x0=x0, eps=1e-12)
    if not ok:
        return None, st
    n_in = I_idx.size
    z_in = z[:n_in]
    z_box = z[n_in:]
    f = 0.5 * float(x @ H @ x) + float(g @ x)
    # flip candidates: lam_A,i at its lower bound with a negative multiplier (wants < 0)
    # -> open contact; gap of I at 0 with a negative multiplier -> close contact.
    cand = []
    for j, i in enumerate(A_idx):
        if z_box[na + j] < 0:
            cand.append((-z_box[na + j], int(i)))
    for j, i in enumerate(I_idx):
        if z_in[j] < 0:
            cand.append((-z_in[j], int(i)))
    cand.sort(reverse=True)
    lam_c = np.zeros(S.nc)
    lam_c[A_idx] = x[na:]
    return dict(lam_a=x[:na], lam_c=lam_c, f=f, cand=cand, its=its), st



_OUTSIDE = "start outside its mode"


def _mode_search(S: _Scaled, act0, lam_a0, lam_c0, effort, capped, max_modes=200, check_start=False):
    """Descent over contact modes with the reduced active-set mode QPs (see module doc;
    :func:`.mode_qp._descent`, one compiled call). From the contact LCP's mode at lam_a0 (a
    feasible point of that mode); a flip is tried for every boundary whose multiplier
    pushes out of the mode, best first, and kept when it strictly decreases the
    objective. ``lam_c0``: the start's contact forces (used by the proxsuite fallback,
    taken when the start mode's W_AA is singular). ``check_start``: ``act0`` is only a
    guess (the warm start's contact set); when lam_a0 is not in its region (a row
    violated by more than ``_START_TOL`` in the normalised rows), returns (None, _OUTSIDE, 0)."""
    # lam_a0 is a point of the box: every caller passes the clipped warm start or a
    # restart point, divided by F0 > 0
    code, x, lam_c, f, act, n_qp, trk = _descent(
        S.Wcc, *S.mode_constants(), S.cmax, bool(capped and S.any_cap), act0, lam_a0, float(effort),
        bool(check_start), _START_TOL, _BIG, max_modes)
    if code == _QP_NOT_PD and not check_start:
        return _mode_search_proxsuite(S, act0, lam_a0, lam_c0, effort, capped, max_modes)
    if code != _QP_INSIDE:
        return None, _OUTSIDE, 0
    return dict(lam_a=x, lam_c=lam_c, f=f, act=act, trk=trk), "", n_qp


def _mode_search_proxsuite(S: _Scaled, act0, lam_a0, lam_c0, effort, capped, max_modes=200, tol_mult=1e-9):
    """:func:`_mode_search` with proxsuite's QP for each mode (the fallback when a mode's
    reduced system is singular); candidates with a multiplier <= ``tol_mult`` are not tried."""
    act = act0.copy()
    sol, st = _mode_qp(S, act, lam_a0, lam_c0[act], effort, capped)
    if sol is None:
        return None, f"mode QP {st}", 1
    return _descend(act, sol, lambda new, sol: (_mode_qp(S, new, sol["lam_a"], sol["lam_c"][new], effort,
                                                         capped)[0], 1), max_modes, tol_mult)


def _descend(act, sol, neighbour, max_modes, min_mult=None):
    """The mode descent from ``act`` (bool per contact) and its solution ``sol``: flip the
    boundaries of ``sol["cand"]`` (multiplier, contact) best first, move to the first mode
    whose solution strictly lowers the objective, stop when none does or ``max_modes`` QPs
    are spent. ``neighbour(new_act, sol) -> (solution or None, QPs spent)``. The proxsuite
    fallback's descent; the reduced QPs' is :func:`.mode_qp._descent` (compiled; proxsuite
    cannot be called from there)."""
    visited = {act.tobytes()}
    n_qp = 1
    while n_qp < max_modes:
        improved = False
        for mult, i in sol["cand"]:
            if min_mult is not None and mult <= min_mult:
                break
            new = act.copy()
            new[i] = not new[i]
            key = new.tobytes()
            if key in visited:
                continue
            visited.add(key)
            s2, spent = neighbour(new, sol)
            n_qp += spent
            if s2 is not None and s2["f"] < sol["f"] - 1e-13 * max(1.0, abs(sol["f"])):
                act, sol = new, s2
                visited = {act.tobytes()}
                improved = True
                break
            if n_qp >= max_modes:
                break
        if not improved:
            break
    sol["act"] = act
    return sol, "", n_qp


def _enumerate(S: _Scaled, effort, capped):
    best, n_qp = None, 0
    for bits in itertools.product((False, True), repeat=S.nc):
        act = np.array(bits, bool)
        sol, _ = _mode_qp(S, act, np.zeros(S.na), np.zeros(int(act.sum())), effort, capped)
        n_qp += 1
        if sol is not None:
            e = S.objective(np.concatenate([sol["lam_a"], sol["lam_c"]]))
            sol["f_true"] = e
            sol["act"] = act
            if best is None or e < best["f_true"]:
                best = sol
    return best, n_qp


def _better(S: _Scaled, new, old, effort) -> bool:
    """Whether a restart's solution beats the current one. Without an effort weight:
    a smaller tracking error. With one, the objective the mode QPs minimise (tracking +
    effort): comparing the tracking error alone picked, at a target just out of reach, a
    restart from lam_a_max with all four cables near 3 N for a 1e-10 smaller error."""
    if effort:
        return new["f"] < old["f"] - 1e-12 * max(abs(old["f"]), 1e-300)
    return _tracking(S, new) < _tracking(S, old) - 1e-12


def _tracking(S: _Scaled, sol):
    """||We lam + r|| (scaled) of a mode solution, computed once per solution."""
    t = sol.get("trk")
    if t is None:
        v = S.We @ np.concatenate([sol["lam_a"], sol["lam_c"]]) + S.r
        t = sol["trk"] = math.sqrt(float(v.dot(v)))  # = np.linalg.norm(v)
    return t


def _restart_points(amax):
    n = amax.size
    pts = [np.zeros(n), 0.5 * amax, amax.copy()]
    for i in range(n):
        e = np.zeros(n)
        e[i] = amax[i]
        pts.append(e)
    return pts


# ------------------------------------------------------------------ public core
def solve_inverse(cs: ConstraintSpace, delta_d, lam_a_max, lam_c_max=np.inf, *,
                  method: str = "modes", eps: float = 1.0, warm_start=None,
                  last_safe=None, effort_weight: float = LEAST_TENSION_WEIGHT,
                  complementarity_tol: float = _COMPLEMENTARITY_TOL, restarts: bool = True,
                  reach_tol: float = _REACH_TOL, reach_abs: float | None = None) -> FemControlResult:
    """Solve the inverse problem (10)-(12) for one step (see module doc).

    Args:
        cs: ConstraintSpace with projected effector rows (n_e = 2 or 3).
        delta_d: (n_e,) desired effector value (m, same frame as the effector rows).
        lam_a_max: (n_a,) or scalar cable-force limit (N, > 0, finite).
        lam_c_max: (n_c,) or scalar contact-force limit (N, inf allowed).
        method: "modes" (exact, default), "converted" (paper's (17)), "enumerate".
        eps: weight of the LCP merit in (17) (dimensionless in the scaled problem:
            forces / F0, lengths / (max|W| F0)).
        warm_start: previous lam_a (n_a,) or full [lam_a, lam_c] (n_a + n_c,) (N).
        last_safe: actuation kept if this solve fails (default: warm start, else 0).
        effort_weight: Tikhonov weight on lam_a (scaled units); the default
            ``LEAST_TENSION_WEIGHT`` picks the least-tension actuation among those the
            paper's objective cannot tell apart; 0 = the paper's objective alone.
        complementarity_tol: relative residual above which the method's own contact
            forces are declared complementarity-violating in ``status``.
        restarts: ("modes") when the search from the warm start ends without reaching
            the target (scaled tracking error > reach_tol), restart it from lam_a = 0,
            lam_a_max / 2, lam_a_max and each single cable at its limit; keep the best.
        reach_tol: scaled tracking error (|error| / (max|W| F0)) counted as "reached".
        reach_abs: tracking error (m) counted as "reached" too (the larger of the two
            applies): with an effort weight the least-tension solution stops a few nm
            short of the target, and restarts cannot do better. Default (None):
            ``REACH_ABS`` (0.1 um) with an effort weight, 0 without.

    Raises:
        ValueError: invalid arguments (shapes, non-finite values, unknown method).
    """
    t0 = time.perf_counter()
    W, dfree = _cs_arrays(cs)   # the values are checked by _solve_inverse (wmax None)
    if reach_abs is None:
        reach_abs = REACH_ABS if effort_weight > 0 else 0.0
    return _solve_inverse(cs, W, dfree, None, None, delta_d, lam_a_max, lam_c_max, method=method,
                          eps=eps, warm_start=warm_start, last_safe=last_safe,
                          effort_weight=effort_weight, complementarity_tol=complementarity_tol,
                          restarts=restarts, reach_tol=reach_tol, reach_abs=reach_abs, t0=t0)


def _solve_inverse(cs, W, dfree, wmax, C, delta_d, lam_a_max, lam_c_max, *, method, eps,
                   warm_start, last_safe, effort_weight, restarts, reach_abs, t0,
                   complementarity_tol=_COMPLEMENTARITY_TOL, reach_tol=_REACH_TOL):
    """:func:`solve_inverse` on ``cs``'s arrays ``W``, ``dfree``: validated, with ``wmax``
    from :func:`_check_cs` or :func:`_check_projected`, or (``wmax`` None) of checked
    shapes only (:func:`_cs_arrays`); and, when not None, ``C`` = the :class:`_Contacts` of
    its contact rows (shared with an earlier contact-force estimate on the same rows, e.g.
    the FE loop's predict step). ``t0``: start of the solve's clock.

    Method "modes" takes the compiled path (:func:`_solve_modes_compiled`); the general
    path below serves the other methods and whatever the compiled one hands back (bad
    arguments, which it raises on; a singular mode system, solved by proxsuite; a contact
    LCP that needs Lemke), with the same results where both apply."""
    if method == "modes":
        r = _solve_modes_compiled(cs, W, dfree, C, delta_d, lam_a_max, lam_c_max, eps, warm_start, last_safe,
                                  effort_weight, restarts, reach_tol, reach_abs, complementarity_tol, t0)
        if r is not None:
            return r
    if wmax is None:
        W, dfree, wmax = _check_cs(cs, W, dfree)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    ne, na, nc = cs.n_e, cs.n_a, cs.n_c
    delta_d = _vec(delta_d, ne, "delta_d")
    amax = _vec(lam_a_max, na, "lam_a_max")
    if not (amax > 0).all():  # (amax is finite here)
        raise ValueError(f"lam_a_max must be > 0, got {amax}")
    cmax = _vec(lam_c_max, nc, "lam_c_max", allow_inf=True)
    if not (cmax > 0).all():  # (no NaN here)
        raise ValueError(f"lam_c_max must be > 0, got {cmax}")
    cfin = np.isfinite(cmax)
    any_cap = bool(cfin.any())
    if not _finite_scalar(eps) or eps < 0:
        raise ValueError(f"eps must be finite and >= 0, got {eps}")
    if not _finite_scalar(effort_weight) or effort_weight < 0:
        raise ValueError(f"effort_weight must be finite and >= 0, got {effort_weight}")
    ws_a, ws_c = None, None
    if warm_start is not None:
        w = np.asarray(warm_start, float)
        if w.shape == (na,):
            ws_a = w
        elif w.shape == (na + nc,):
            ws_a, ws_c = w[:na], w[na:].copy()
        else:
            raise ValueError(f"warm_start must have shape ({na},) or ({na + nc},), got {w.shape}")
        if not np.isfinite(w).all():
            raise ValueError("warm_start must be finite")
        ws_a = np.minimum(np.maximum(ws_a, 0.0), amax)  # = np.clip(ws_a, 0, amax) (a new array)
    else:
        ws_a = np.zeros(na)
    safe = ws_a if last_safe is None else _vec(last_safe, na, "last_safe")  # (copied when used)

    if method == "enumerate" and nc > 12:
        raise ValueError(f"method 'enumerate' supports n_c <= 12, got n_c = {nc}")
    if C is None:
        C = _Contacts(cs, W, dfree)  # the contact LCP's constants, shared by every evaluation
    S = _Scaled(cs, delta_d, amax, cmax, W, dfree, wmax, C.Wcc)
    status, its, m_lam_c, lam_a, act_out = "", 0, None, None, np.zeros(nc, bool)
    try:
        if method == "converted":
            x0 = None
            if warm_start is not None:
                lc0 = ws_c if ws_c is not None else C.solve(ws_a, full=False)
                x0 = np.concatenate([ws_a, lc0]) / S.F0
            x, ok, st, its = _solve_converted(S, eps, x0, effort_weight)
            if ok:
                lam_a, m_lam_c = x[:na] * S.F0, x[na:] * S.F0
            else:
                status = f"failed: proxsuite {st}"
        else:
            sol = None
            started = False
            if method == "modes" and ws_c is not None and nc:
                # The warm start's contact set is the contact LCP's mode at ws_a exactly
                # when ws_a lies in that mode's region (its forces >= 0, its gaps >= 0:
                # complementary, so the LCP solution, unique for W_cc > 0): checked on the
                # mode's own constraint rows instead of verifying ws_c against the LCP.
                act0, la0, lc0 = ws_c > 0, ws_a / S.F0, ws_c / S.F0
                sol, st, its = _mode_search(S, act0, la0, lc0, effort_weight, True, check_start=True)
                started = st != _OUTSIDE
            if not started:
                mag0 = C.forces(ws_a, ws_c, full=False)
                act0 = mag0 > 0
                capped_ok = not any_cap or not (mag0 > cmax).any()  # (lam_c > inf: never)
            if method == "modes":
                if not started:
                    la0, lc0 = ws_a / S.F0, mag0 / S.F0
                    if capped_ok:
                        sol, st, its = _mode_search(S, act0, la0, lc0, effort_weight, True)
                if sol is None:
                    sol, st, its2 = _mode_search(S, act0, la0, lc0, effort_weight, False)
                    its += its2
                reach = max(reach_tol, reach_abs / S.L0) if reach_abs > 0 else reach_tol
                if sol is not None and restarts and _tracking(S, sol) > reach:
                    # target not reached: the landscape is non-convex, try other starts
                    for a0 in _restart_points(amax):
                        magr = C.solve(a0, full=False)
                        capped = not any_cap or not (magr > cmax).any()
                        s2, _, its2 = _mode_search(S, magr > 0, a0 / S.F0,
                                                   magr / S.F0, effort_weight, capped)
                        its += its2
                        if s2 is not None and _better(S, s2, sol, effort_weight):
                            sol = s2
                        if _tracking(S, sol) <= reach:
                            break
            else:
                sol, its = _enumerate(S, effort_weight, True)
                if sol is None:
                    sol, its2 = _enumerate(S, effort_weight, False)
                    its += its2
                st = "no feasible mode"
            if sol is None:
                status = f"failed: {st}"
            else:
                lam_a, m_lam_c, act_out = sol["lam_a"] * S.F0, sol["lam_c"] * S.F0, sol["act"]
    except Exception as exc:  # solver crash: keep the last safe actuation
        status = f"failed: {type(exc).__name__}: {exc}"
    if lam_a is not None and not np.isfinite(lam_a).all():
        status, lam_a = "failed: non-finite actuation", None
    if lam_a is None:
        lam_a = safe.copy()
        status += "; kept last safe actuation"
    lam_a = np.minimum(np.maximum(lam_a, 0.0), amax)  # solver tolerance only (<= eps_abs F0)

    cf = C.forces(lam_a, m_lam_c)
    lam_c = cf.magnitudes
    if not cf.status.startswith("solved"):
        status = (status + "; " if status else "") + f"contact LCP {cf.status}"
        if not status.startswith("failed"):
            status = "failed: " + status
    We = W[:ne]
    pred = We[:, :na] @ lam_a + We[:, na:] @ lam_c + dfree[:ne]
    e = pred - delta_d
    err = math.sqrt(float(e.dot(e)))  # = np.linalg.norm(e)
    if any_cap:
        over = lam_c > cmax * (1 + 1e-9)
        over_vals = np.where(over, lam_c - np.where(cfin, cmax, 0.0), 0.0)
    else:  # no finite cap: lam_c (finite) is never above it
        over = np.zeros(nc, bool)
        over_vals = np.zeros(nc)
    m_res, m_err = None, float("nan")
    if m_lam_c is not None:
        if lam_c is m_lam_c or not nc:
            # the method's forces verified as the LCP solution (or no contacts): the
            # residual and the tracking error just computed are those of m_lam_c (the
            # same operations on the same arrays)
            m_res, m_err = cf.residual, err
        else:
            m_res = C.residual(lam_a, m_lam_c)
            e = We[:, :na] @ lam_a + We[:, na:] @ m_lam_c + dfree[:ne] - delta_d
            m_err = math.sqrt(float(e.dot(e)))
    if not status:
        status = "solved"
        if m_res is not None and m_res.rel > complementarity_tol:
            status = "solved_complementarity_violated"
        if over.any():
            status = "solved_contact_over_limit" if status == "solved" else status + "+contact_over_limit"
    return FemControlResult(
        lam_a=lam_a, lam_c=lam_c, delta_e_pred=pred, tracking_error=err,
        complementarity=cf.residual, contact_points=cf.points, contact_normals=cf.normals,
        contact_forces_world=cf.forces, status=status, solve_time_s=time.perf_counter() - t0,
        method=method, over_limit=over, over_limit_values=over_vals,
        method_lam_c=np.zeros(nc) if m_lam_c is None else m_lam_c,
        method_complementarity=m_res, method_tracking_error=m_err, iterations=its,
        active_set=act_out if method != "converted" else (lam_c > 0))


def _kernel_array(a):
    """``a`` (a float array) as the compiled call takes every array: C-contiguous and
    writeable (a copy otherwise), so that one specialisation of it is ever compiled."""
    f = a.flags
    return a if f.c_contiguous and f.writeable else np.array(a, order="C")


def _as_vec(x, n):
    """``x`` (a Python float, a 0-d or an (n,) array-like) as a :func:`_kernel_array` of
    shape (n,), or None when it is none of these (the general path then raises)."""
    if type(x) is float:
        a = np.empty(n)
        a.fill(x)
        return a
    a = np.asarray(x, float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    return _kernel_array(a) if a.shape == (n,) else None


def _solve_modes_compiled(cs, W, dfree, C, delta_d, lam_a_max, lam_c_max, eps, warm_start, last_safe,
                          effort_weight, restarts, reach_tol, reach_abs, complementarity_tol, t0):
    """Method "modes" of :func:`_solve_inverse` in one compiled call
    (:func:`_inverse_kernel`), or None when that call hands the solve back (see there) or
    an argument has an unexpected shape or type: the general path then takes over."""
    ne, na, nc = cs.n_e, cs.n_a, cs.n_c
    dd, amax = _as_vec(delta_d, ne), _as_vec(lam_a_max, na)
    # (no cap, the FE loop's case: the shared all-inf bounds, which the kernel only reads)
    cmax = _no_bounds(nc) if type(lam_c_max) is float and lam_c_max == math.inf else _as_vec(lam_c_max, nc)
    if dd is None or amax is None or cmax is None:
        return None
    if not (_finite_scalar(eps) and eps >= 0 and _finite_scalar(effort_weight) and effort_weight >= 0):
        return None
    warm = np.zeros(0)
    if warm_start is not None:
        warm = np.asarray(warm_start, float)
        if warm.shape != (na,) and warm.shape != (na + nc,):
            return None
        warm = _kernel_array(warm)
    safe = np.zeros(0)
    if last_safe is not None:
        safe = _as_vec(last_safe, na)
        if safe is None:
            return None
    W, dfree = _kernel_array(W), _kernel_array(dfree)
    (code, lam_a, lam_c, m_lam_c, pred, err, m_err, res, m_res, over, n_over, over_vals, act, its,
     same) = _inverse_kernel(
        W, dfree, ne, na, nc, dd, amax, cmax, warm, safe, float(effort_weight), bool(restarts),
        float(reach_tol), float(reach_abs), 1e-12, _START_TOL, _BIG, 200)
    if code != _DONE:
        return None
    if nc:
        res = LcpResidual(*res.tolist())
        m_res = res if same else LcpResidual(*m_res.tolist())
    else:
        res = m_res = _NO_CONTACT_RESIDUAL
    status = "solved"
    if m_res.rel > complementarity_tol:
        status = "solved_complementarity_violated"
    if n_over:
        status = "solved_contact_over_limit" if status == "solved" else status + "+contact_over_limit"
    P, N = (C.P, C.N) if C is not None else _contact_geometry(cs)
    return FemControlResult(
        lam_a=lam_a, lam_c=lam_c, delta_e_pred=pred, tracking_error=err, complementarity=res,
        contact_points=P, contact_normals=N, contact_forces_world=lam_c[:, None] * N, status=status,
        solve_time_s=time.perf_counter() - t0, method="modes", over_limit=over, over_limit_values=over_vals,
        method_lam_c=m_lam_c, method_complementarity=m_res, method_tracking_error=m_err, iterations=its,
        active_set=act)


class FemController:
    """Stateful wrapper: holds the parameters, the warm start and the last safe actuation.

    ``step(cs, delta_d)`` solves one inverse problem, warm-started from the previous
    solution; a failed solve keeps the last safe actuation (reported in the status).
    """

    def __init__(self, lam_a_max, lam_c_max=np.inf, method: str = "modes", eps: float = 1.0,
                 effort_weight: float = LEAST_TENSION_WEIGHT):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.lam_a_max = np.asarray(lam_a_max, float)
        self.lam_c_max = lam_c_max
        self.method = method
        self.eps = eps
        self.effort_weight = effort_weight
        self.last_safe: np.ndarray | None = None
        self._warm: np.ndarray | None = None
        self.last_result: FemControlResult | None = None

    def reset(self):
        self.last_safe = None
        self._warm = None
        self.last_result = None

    def step(self, cs: ConstraintSpace, delta_d) -> FemControlResult:
        warm = self._warm
        if warm is not None and warm.shape != (cs.n_a + cs.n_c,):
            warm = warm[: cs.n_a]  # the contact set changed: keep the cable forces only
        r = solve_inverse(cs, delta_d, self.lam_a_max, self.lam_c_max, method=self.method,
                          eps=self.eps, warm_start=warm, last_safe=self.last_safe,
                          effort_weight=self.effort_weight)
        if r.ok:
            self.last_safe = r.lam_a.copy()
            self._warm = np.concatenate([r.lam_a, r.lam_c])
        self.last_result = r
        return r
