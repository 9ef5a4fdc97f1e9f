"""The inverse problem with Coulomb friction at the contacts.

Unknowns: the cable forces ``lam_a`` in ``[0, lam_a_max]``. For each ``lam_a`` the contact
forces are those of the forward frictional contact problem (:mod:`.friction`: normal
Signorini, circular Coulomb cone, maximum dissipation) with
``q = W_ca lam_a + delta_c_free``, so every candidate's contact forces obey the friction
law to the forward solver's residual. The objective, as the frictionless inverse's (paper
eq. 10 with its least-tension tie-break), in scaled units (forces / F0, lengths / L0)::

    f(lam_a) = 1/2 ||W_ea lam_a + W_ec lam_c(lam_a) + delta_e_free - delta_d||^2
               + effort/2 ||lam_a||^2

Method: Gauss-Newton descent on the piecewise-smooth map ``lam_c(lam_a)``. At the current
``lam_a`` the forward solution's mode per contact gives the local sensitivity
``A = d lam_c / d lam_a`` from the mode's equations, differentiated:

* separated: ``lam_c = 0``; stick: ``w = 0`` (all three rows);
* slip: ``w_n = 0`` and ``lam_t = mu lam_n d`` with ``d = -w_t / |w_t|``, whose derivative
  is ``dd = -(I - d d^T) dw_t / |w_t|``; a contact on the cone with no slip (``|w_t|`` ~0,
  stick and slip both fit) is taken as stuck;

so ``M dlam_c = -B dlam_a`` (on the rows of the closed contacts: one compiled kernel) and
the effector Jacobian is ``J = W_ea + W_ec A``. The step is the box QP
``min 1/2 ||e + J (x - lam_a)||^2 + effort/2 ||x||^2, 0 <= x <= lam_a_max`` (solved exactly
by the project's primal active-set method, :func:`.mode_qp._active_set_kernel`, in its
least-squares form), and a backtracking line search on the true objective (one forward solve
per trial, warm from the current contact forces) keeps every accepted step a descent. The
descent stops when the target is reached (``reach``), when no trial step decreases the
objective or the model's predicted decrease is below ``_STATIONARY`` f (a stationary point
of the nonsmooth problem: for an unreachable target, the least-error solution that still
obeys the friction law) or after ``max_iterations``.

Layout of the arrays: rows ``[e (n_e) | a (n_a) | contact blocks]``, columns
``[a | contact blocks]``; a contact block is one row (frictionless contact) or three
``[n, t1, t2]`` (normal gap, tangential displacement increments along two orthonormal
tangents), as :func:`.friction.solve_friction` takes them (``ptr``, ``mu``).
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .friction import SEPARATED, STICK, _project_cones, _solve_kernel
from ..fem._jit import ensure_compiled, njit
from ..fem.constraint_space import ConstraintSpace
from .fem_controller import LEAST_TENSION_WEIGHT, REACH_ABS, solve_inverse
from .mode_qp import _active_set_kernel

__all__ = ["FrictionInverseResult", "block_layout", "solve_inverse_friction", "solve_inverse_friction_blocks"]

_ARMIJO = 1e-4
_NONE = np.zeros(0)   # no warm start (lam_c0 None); read-only use
_HALVINGS = 12
_QUADRATIC_RISE = 3.5  # a line search ends when f's rise over x falls this much per halving, twice
_STATIONARY = 1e-10  # a step whose model decrease is below this fraction of f ends the descent
_SWEEPS = 0        # Gauss-Seidel sweeps per round of the warm forward solves (Newton first)


@dataclass
class FrictionInverseResult:
    """lam_a (n_a,) N; lam_c N: in block layout (m,) from
    :func:`solve_inverse_friction_blocks`, the normal forces (n_c,) from
    :func:`solve_inverse_friction`, whose lam_t (n_t,) N holds the tangential ones (the
    ConstraintSpace's tangential rows); mode per block / per contact: SEPARATED, STICK, SLIP;
    friction_residual of the contact forces (:func:`.friction.friction_residual`); delta_e
    (n_e,) the effector rows predicted with them; tracking_error ||delta_e - delta_d|| (m);
    status ``"solved"`` (target reached), ``"least_error"`` (a stationary point short of
    the target) or ``"failed: ...; kept last safe actuation"``; iterations (Gauss-Newton
    steps of all starts), forward_solves (exact friction solves)."""

    lam_a: np.ndarray
    lam_c: np.ndarray
    mode: np.ndarray
    friction_residual: float
    delta_e: np.ndarray
    tracking_error: float
    status: str
    iterations: int
    forward_solves: int
    solve_time_s: float
    lam_t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def ok(self) -> bool:
        return not self.status.startswith("failed")


class _Problem:
    """The scaled problem: lam~ = lam / F0, delta~ = delta / L0, W~ = W F0 / L0, on the rows
    ``rows`` and columns ``cols`` of W (block layout, module doc)."""

    def __init__(self, W, delta_free, rows, cols, n_e, n_a, ptr, mu, delta_d, amax, effort, tol, lam_c0):
        self.ne, self.na = n_e, n_a
        self.ptr, self.mu, self.tol = ptr, mu, tol
        (bad, self.F0, self.L0, self.Wea, self.Wec, self.Wca, self.Wcc, self.r, self.dc, self.dc_scale, self.amax,
         self.lam0) = _scaled_problem(W, delta_free, rows, cols, n_e, n_a, delta_d, mu, amax, lam_c0)
        if bad:
            what = ("W", "delta_free", "delta_d", "mu", "lam_a_max", "lam_c0")[bad - 1]
            rule = "must be finite and > 0" if what == "lam_a_max" else "has non-finite values"
            raise ValueError(f"solve_inverse_friction: {what} {rule}" + (f", got {amax}" if bad == 5 else ""))
        self.effort = effort
        self.forward_solves = 0


@njit
def _evaluate_kernel(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, x, lam0, tol, effort, mode):
    """The forward friction solve at scaled cable forces x (:func:`.friction.solve_friction`
    from lam0: Newton first, _SWEEPS Gauss-Seidel sweeps per round; if short of tol, again
    with the default 200) and the objective: (lam, w, residual, sweeps, Newton iterations,
    e, f); ``mode`` (blocks,) filled."""
    q = Wca @ x + dc
    lam = lam0.copy()
    _project_cones(lam, ptr, mu)
    rounds, newton_it = np.int64(6), np.int64(300)   # (not literals: one _solve_kernel specialisation)
    w, res, sweeps, newton = _solve_kernel(Wcc, q, ptr, mu, lam, rounds, np.int64(_SWEEPS), newton_it, tol, mode)
    if not res <= tol:
        lam = lam0.copy()
        _project_cones(lam, ptr, mu)
        w, res, s2, n2 = _solve_kernel(Wcc, q, ptr, mu, lam, rounds, np.int64(200), newton_it, tol, mode)
        sweeps += s2
        newton += n2
    e = Wea @ x + Wec @ lam + r
    return lam, w, res, sweeps, newton, e, 0.5 * (e @ e) + 0.5 * effort * (x @ x)


@njit
def _scaled_problem(W, d, rows, cols, ne, na, delta_d, mu, amax, lam_c0):
    """The scaled blocks of W[rows][:, cols], d[rows] (:class:`_Problem`), and the input
    checks: (bad: 1 if those W entries, 2 if those d entries, 3 if delta_d, 4 if mu, 6 if
    lam_c0 (N, block layout, or empty: none) are not all finite, 5 if lam_a_max (amax, N)
    is not finite and > 0, else 0; F0 = max amax; L0; W_ea, W_ec, W_ca, the symmetrised
    W_cc; r = (d_e - delta_d) / L0; d_c / L0; max |d_c| / L0; amax / F0; lam_c0 / F0)."""
    bad = 0
    F0 = 0.0
    for v in amax:
        if not (v > 0.0 and v < np.inf):
            bad = 5
        F0 = max(F0, v)
    if bad or F0 == 0.0:   # (no cables: F0 only scales)
        F0 = 1.0
    for v in lam_c0:
        if not np.isfinite(v):
            bad = 6
    for v in mu:
        if not np.isfinite(v):
            bad = 4
    for v in delta_d:
        if not np.isfinite(v):
            bad = 3
    nr, nc = rows.shape[0], cols.shape[0]
    wmax = 0.0
    dmax = 0.0
    G = np.empty((nr, nc))   # W[rows][:, cols], gathered once
    for i in range(nr):
        v = abs(d[rows[i]])
        if not v < np.inf:   # (NaN fails too)
            bad = 2
        dmax = max(dmax, v)
        Wi = W[rows[i]]
        for j in range(nc):
            v = Wi[cols[j]]
            G[i, j] = v
            v = abs(v)
            if not v < np.inf:
                bad = 1
            wmax = max(wmax, v)
    L0 = wmax * F0 if wmax > 0 else max(dmax, 1.0)
    s = F0 / L0
    c0 = ne + na
    m = nr - c0
    Wea = np.empty((ne, na))
    Wec = np.empty((ne, nc - na))
    Wca = np.empty((m, na))
    Wcc = np.empty((m, nc - na))
    for i in range(ne):
        for j in range(na):
            Wea[i, j] = G[i, j] * s
        for j in range(na, nc):
            Wec[i, j - na] = G[i, j] * s
    h = 0.5 * s
    for i in range(m):
        for j in range(na):
            Wca[i, j] = G[c0 + i, j] * s
        for j in range(i, m):
            v = (G[c0 + i, na + j] + G[c0 + j, na + i]) * h
            Wcc[i, j] = v
            Wcc[j, i] = v
    r = np.empty(ne)
    for i in range(ne):
        r[i] = (d[rows[i]] - delta_d[i]) / L0
    dc = np.empty(m)
    dc_scale = 0.0
    for i in range(m):
        dc[i] = d[rows[c0 + i]] / L0
        dc_scale = max(dc_scale, abs(dc[i]))
    return bad, F0, L0, Wea, Wec, Wca, Wcc, r, dc, dc_scale, amax / F0, lam_c0 / F0


@njit
def _mode_system(Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick):
    """The modes' linearised equations M dlam_c = -B dlam_a (module doc) on the rows of the
    contacts that carry force: (M (k, k), B (k, n_a), rows (k,)); the other rows have
    dlam_c = 0. ``cone_stick``: a SLIP contact whose tangential increment is below 1e-9
    of the displacement scale is taken as stuck (as :func:`_descend_kernel` plans its steps)."""
    m = Wcc.shape[0]
    na = Wca.shape[1]
    lmax = 0.0
    wmax = 0.0
    for i in range(m):
        lmax = max(lmax, abs(lam[i]))
        wmax = max(wmax, abs(w[i]))
    tiny = 1e-12 * max(lmax, 1e-300)
    scale = max(wmax, dc_scale, 1e-300)
    nb = ptr.shape[0] - 1
    closed = np.zeros(nb, np.bool_)
    pos = np.full(m, -1)
    k = 0
    for b in range(nb):
        i = ptr[b]
        closed[b] = not (mode[b] == SEPARATED or (open_touching and lam[i] <= tiny))
        if closed[b]:
            for r in range(i, ptr[b + 1]):
                pos[r] = k
                k += 1
    rows = np.empty(k, np.int64)
    for r in range(m):
        if pos[r] >= 0:
            rows[pos[r]] = r
    M = np.zeros((k, k))
    B = np.zeros((k, na))
    for b in range(nb):
        if not closed[b]:
            continue
        i, j = ptr[b], ptr[b + 1]
        if j - i == 1 or mode[b] == STICK or (cone_stick and np.hypot(w[i + 1], w[i + 2]) <= 1e-9 * scale):
            for r in range(i, j):
                for c in range(k):
                    M[pos[r], c] = Wcc[r, rows[c]]
                for c in range(na):
                    B[pos[r], c] = Wca[r, c]
            continue
        # slip: the normal row closed, lam_t = mu lam_n d(w_t), d = -w_t / |w_t|
        p0, p1, p2 = pos[i], pos[i + 1], pos[i + 2]
        for c in range(k):
            M[p0, c] = Wcc[i, rows[c]]
        for c in range(na):
            B[p0, c] = Wca[i, c]
        s = np.hypot(w[i + 1], w[i + 2])
        lt = max(np.hypot(lam[i + 1], lam[i + 2]), 1e-300)
        d1, d2 = lam[i + 1] / lt, lam[i + 2] / lt
        M[p1, p1] = 1.0
        M[p2, p2] = 1.0
        M[p1, p0] -= mu[b] * d1
        M[p2, p0] -= mu[b] * d2
        if s > 1e-9 * scale:
            g = mu[b] * lam[i] / s
            g11, g12, g22 = g * (1.0 - d1 * d1), -g * d1 * d2, g * (1.0 - d2 * d2)
            for c in range(k):
                M[p1, c] += g11 * Wcc[i + 1, rows[c]] + g12 * Wcc[i + 2, rows[c]]
                M[p2, c] += g12 * Wcc[i + 1, rows[c]] + g22 * Wcc[i + 2, rows[c]]
            for c in range(na):
                B[p1, c] = g11 * Wca[i + 1, c] + g12 * Wca[i + 2, c]
                B[p2, c] = g12 * Wca[i + 1, c] + g22 * Wca[i + 2, c]
    return M, B, rows


@njit
def _jacobian_from(Wea, Wec, A, rows):
    J = Wea.copy()
    for a in range(J.shape[0]):
        for r in range(rows.shape[0]):
            v = Wec[a, rows[r]]
            for c in range(J.shape[1]):
                J[a, c] += v * A[r, c]
    return J


@njit
def _mode_jacobian(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick):
    """(J = W_ea + W_ec A, A = d lam_c / d lam_a on the contact rows ``rows`` in the modes
    (module doc), rows, ok): ok False when the mode system is singular (J, A then undefined)."""
    M, B, rows = _mode_system(Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick)
    try:
        A = np.ascontiguousarray(np.linalg.solve(M, -B))   # (C order, as lstsq's: one _jacobian_from)
    except Exception:
        return Wea.copy(), B, rows, False
    return _jacobian_from(Wea, Wec, A, rows), A, rows, True


@njit
def _mode_jacobian_lstsq(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick):
    """:func:`_mode_jacobian` with the least-squares (min-norm) sensitivity."""
    M, B, rows = _mode_system(Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick)
    A = np.linalg.lstsq(M, -B)[0]
    return _jacobian_from(Wea, Wec, A, rows), A, rows


@njit
def _plan(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick, e, x, effort, amax):
    """:func:`_gn_step` with J of :func:`_mode_jacobian` (its least-squares sensitivity if
    the mode system is singular): (y, the model's decrease)."""
    J, A, rows, ok = _mode_jacobian(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick)
    if not ok:
        J, A, rows = _mode_jacobian_lstsq(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching,
                                          cone_stick)
    return _gn_step(J, e, x, effort, amax)


@njit
def _gn_step(J, e, x, effort, amax):
    """The Gauss-Newton step's box QP ``min 1/2 ||e + J (y - x)||^2 + effort/2 ||y||^2,
    0 <= y <= amax`` from x (in the box): the least-squares form
    ``min 1/2 ||[J; sqrt(effort) I] y + [e - J x; 0]||^2, [I; -I] y >= [0; -amax]`` solved
    by :func:`.mode_qp._active_set_kernel` (a semidefinite Hessian, effort 0, included):
    (y in the box, the model's decrease)."""
    ne, na = J.shape
    r = e - J @ x
    Ja = np.zeros((ne + na, na))
    ba = np.zeros(ne + na)
    G = np.zeros((2 * na, na))
    h = np.zeros(2 * na)
    se = np.sqrt(effort)
    for i in range(ne):
        for j in range(na):
            Ja[i, j] = J[i, j]
        ba[i] = r[i]
    x0 = np.empty(na)
    for j in range(na):
        Ja[ne + j, j] = se
        G[j, j] = 1.0
        G[na + j, j] = -1.0
        h[na + j] = -amax[j]
        x0[j] = min(max(x[j], 0.0), amax[j])
    work = np.zeros(2 * na, np.int64)
    no_rows = np.int64(0)   # (an empty working set to start; not a literal: one specialisation)
    y = _active_set_kernel(Ja, ba, G, h, x0, 10 * na + 20, work, no_rows)[0]
    for j in range(na):   # feasible up to round-off: onto the box
        y[j] = min(max(y[j], 0.0), amax[j])
    ep = r + J @ y
    pred = 0.5 * (e @ e) + 0.5 * effort * (x @ x) - 0.5 * (ep @ ep) - 0.5 * effort * (y @ y)
    return y, pred


def solve_inverse_friction_blocks(W, delta_free, n_e: int, n_a: int, ptr, mu, delta_d, lam_a_max, *,
                                  starts=(), lam_c0=None, effort_weight: float = 1e-10, reach_abs: float = 1e-7,
                                  friction_tol: float = 1e-8, max_iterations: int = 50) -> FrictionInverseResult:
    """Solve the inverse with friction (module doc) on arrays in block layout.

    Args:
        W: (n_e + n_a + m, n_a + m) compliance (m/N); delta_free: (n_e + n_a + m,) (m).
        ptr: (n_blocks + 1,) block starts within the m contact rows; mu: (n_blocks,).
        delta_d: (n_e,) target (m); lam_a_max: (n_a,) cable-force limits (N, > 0).
        starts: cable-force vectors (N) to descend from (e.g. the last step's and the
            frictionless inverse's), in order, each until one reaches the target; an entry
            may be a callable giving the vector or None, called only when its turn comes;
            then the zero vector and the restarts; the best end wins.
        lam_c0: (m,) N contact forces in block layout (e.g. the last step's) that
            warm-start the first start's forward solve.
        effort_weight: the least-tension weight in scaled units (as the frictionless inverse).
        reach_abs: tracking error (m) at which the target counts as reached ("solved").
        friction_tol: residual bound of every forward solve.
    """
    W = np.ascontiguousarray(W, float)
    delta_free = np.ascontiguousarray(delta_free, float)
    if W.ndim != 2 or delta_free.shape != (W.shape[0],):
        raise ValueError(f"solve_inverse_friction: W {W.shape} and delta_free {delta_free.shape} do not match")
    return _solve_blocks(W, delta_free, np.arange(W.shape[0]), np.arange(W.shape[1]), n_e, n_a,
                         ptr, mu, delta_d, lam_a_max, starts, lam_c0, effort_weight, reach_abs, friction_tol,
                         max_iterations)


def _solve_blocks(W, delta_free, rows, cols, n_e, n_a, ptr, mu, delta_d, lam_a_max, starts, lam_c0, effort_weight,
                  reach_abs, friction_tol, max_iterations) -> FrictionInverseResult:
    """:func:`solve_inverse_friction_blocks` on W[rows][:, cols], delta_free[rows] (W, delta_free
    float, C-contiguous; rows, cols int arrays)."""
    ensure_compiled(kernel_set="friction")   # (the friction kernels ahead, at the first use)
    t0 = time.perf_counter()
    amax = np.empty(n_a)
    amax[:] = lam_a_max
    ptr = np.ascontiguousarray(ptr, np.int64)
    mu = np.ascontiguousarray(mu, float)
    delta_d = np.ascontiguousarray(delta_d, float).reshape(-1)
    if delta_d.shape != (n_e,):
        raise ValueError(f"solve_inverse_friction: delta_d must have shape ({n_e},), got {delta_d.shape}")
    m = rows.shape[0] - n_e - n_a
    lam_c = _NONE if lam_c0 is None else np.ascontiguousarray(lam_c0, float).reshape(-1)
    if lam_c0 is not None and lam_c.shape != (m,):
        raise ValueError(f"solve_inverse_friction: lam_c0 must be finite with shape ({m},), got {np.shape(lam_c0)}")
    P = _Problem(W, delta_free, rows, cols, n_e, n_a, ptr, mu, delta_d, amax, float(effort_weight), friction_tol,
                 lam_c)
    reach = reach_abs / P.L0
    lam0 = None if lam_c0 is None else P.lam0
    best, iters, reached = None, 0, False
    seen = []
    for s in itertools.chain(starts, (np.zeros(n_a),), _restarts(amax)):
        if callable(s):
            s = s()
            if s is None:
                continue
        x = np.minimum(np.maximum(np.asarray(s, float) / P.F0, 0.0), P.amax)   # (np.clip's wrapper costs more)
        if any(np.array_equal(x, y) for y in seen):
            continue
        seen.append(x)
        end, k = _descend(P, x, reach, max_iterations, lam0)
        lam0 = None
        iters += k
        if end is not None and (best is None or end[1] < best[1]):
            best = end
        if best is not None and math.sqrt(float(best[2] @ best[2])) <= reach:
            reached = True
            break
    dt = time.perf_counter() - t0
    if best is None:
        nb = len(ptr) - 1
        return FrictionInverseResult(np.zeros(n_a), np.zeros(cols.shape[0] - n_a), np.zeros(nb, np.int64), np.inf,
                                     np.full(n_e, np.nan), np.inf, "failed: no forward friction solve converged",
                                     iters, P.forward_solves, dt)
    x, f, e, lam, mode, res = best
    err = math.sqrt(float(e @ e)) * P.L0
    status = "solved" if reached else "least_error"
    return FrictionInverseResult(x * P.F0, lam * P.F0, mode, res,
                                 (e + P.r) * P.L0 + delta_d, err, status, iters, P.forward_solves, dt)


def _restarts(amax):
    """The restarts, as the frictionless inverse's: the box's centre, corner and edges."""
    yield 0.5 * amax
    yield amax
    for i in range(amax.shape[0]):
        yield amax * np.eye(amax.shape[0])[i]


def _descend(P: _Problem, x, reach, max_iterations, lam0=None):
    """Gauss-Newton from x (the first forward solve warm from the scaled contact forces
    lam0; :func:`_descend_kernel`): ((x, f, e, lam, mode, residual), iterations) or
    (None, 0) when the first forward solve fails."""
    m = P.Wcc.shape[0]
    ok, x, f, e, lam, mode, res, k, n = _descend_kernel(
        P.Wea, P.Wec, P.Wca, P.Wcc, P.r, P.dc, P.ptr, P.mu, P.dc_scale, x,
        np.zeros(m) if lam0 is None else lam0, P.tol, P.effort, P.amax, reach, max_iterations)
    P.forward_solves += n
    return ((x, f, e, lam, mode, res), k) if ok else (None, 0)


@njit
def _forward(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, x, lam0, tol, effort):
    """:func:`_evaluate_kernel` at x from lam0, no contact rows included: (solved, f, e,
    lam, w, mode, residual)."""
    mode = np.zeros(ptr.shape[0] - 1, np.int64)
    if Wcc.shape[0] == 0:
        e = Wea @ x + r
        return True, 0.5 * (e @ e) + 0.5 * effort * (x @ x), e, lam0.copy(), lam0.copy(), mode, 0.0
    lam, w, res, _, _, e, f = _evaluate_kernel(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, x, lam0, tol, effort, mode)
    return res <= tol, f, e, lam, w, mode, res


@njit
def _touching(lam, mode, ptr):
    """Whether a contact labelled closed carries no force (``open_touching`` of :func:`_plan`)."""
    lmax = 0.0
    for v in lam:
        lmax = max(lmax, abs(v))
    tiny = 1e-12 * max(lmax, 1e-300)
    for k in range(ptr.shape[0] - 1):
        if mode[k] != SEPARATED and lam[ptr[k]] <= tiny:
            return True
    return False


@njit
def _step(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick, e, x, effort, amax):
    """The box-QP point of the Gauss-Newton model at x and the model's decrease
    (:func:`_plan`; :func:`_gn_step` on W_ea with no contact rows)."""
    if Wcc.shape[0] == 0:
        return _gn_step(Wea, e, x, effort, amax)
    return _plan(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, open_touching, cone_stick, e, x, effort, amax)


@njit
def _descend_kernel(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, dc_scale, x, lam0, tol, effort, amax, reach,
                    max_iterations):
    """Gauss-Newton from scaled cable forces x (scaled units of :class:`_Problem`; the first
    forward solve warm from lam0): (first forward solved, x, f, e, lam, mode, residual,
    iterations, forward solves).

    A step is kept when it decreases f enough (Armijo). When the full step does not, the
    trial point usually lies in another contact mode: the step is re-planned with the
    touching contacts opened (if any), then from the trial point with its own modes (the
    map is piecewise smooth, so the next mode's model is the one that holds near the
    solution), and kept if it improves on x; failing that, a backtracking line search along
    the first step, which also ends when f rises as t^2 along it (no first-order decrease
    at x in that direction: the model's is from another mode)."""
    yes = ptr.shape[0] > 0   # plain (non-literal) flags: one specialisation of _plan
    no = not yes
    nfwd = 1
    ok, f, e, lam, w, mode, res = _forward(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, x, lam0, tol, effort)
    if not ok:
        return False, x, f, e, lam, mode, res, 0, nfwd
    k = 0
    while k < max_iterations and np.sqrt(e @ e) > reach:
        k += 1
        xs, pred = _step(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, no, yes, e, x, effort, amax)
        if not pred > _STATIONARY * max(f, 1e-300):
            break
        nfwd += 1
        ok1, f1, e1, lam1, w1, mode1, res1 = _forward(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, xs, lam, tol, effort)
        if ok1 and f1 <= f - _ARMIJO * pred:
            x, f, e, lam, w, mode, res = xs, f1, e1, lam1, w1, mode1, res1
            continue
        moved = False
        for plan in range(2):
            if plan == 0:   # x with the touching contacts opened
                if not _touching(lam, mode, ptr):
                    continue
                x2, pred2 = _step(Wea, Wec, Wcc, Wca, ptr, mu, lam, w, mode, dc_scale, yes, no, e, x, effort, amax)
                start = lam
            else:           # the trial point in its own modes
                if not ok1:
                    continue
                x2, pred2 = _step(Wea, Wec, Wcc, Wca, ptr, mu, lam1, w1, mode1, dc_scale, no, no, e1, xs, effort,
                                  amax)
                start = lam1
            if not pred2 > 0:
                continue
            nfwd += 1
            ok2, f2, e2, lam2, w2, mode2, res2 = _forward(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, x2, start, tol, effort)
            if ok2 and f2 < f * (1 - 1e-12):
                x, f, e, lam, w, mode, res = x2, f2, e2, lam2, w2, mode2, res2
                moved = True
                break
        if moved:
            continue
        t = 0.5
        accepted = False
        r1 = r2 = r3 = np.inf   # the last three rises of f, newest first
        n_rises = 0
        for _ in range(_HALVINGS):
            xt = x + t * (xs - x)
            nfwd += 1
            okt, ft, et, lamt, wt, modet, rest = _forward(Wea, Wec, Wca, Wcc, r, dc, ptr, mu, xt, lam, tol, effort)
            if okt and ft <= f - _ARMIJO * t * pred:
                x, f, e, lam, w, mode, res = xt, ft, et, lamt, wt, modet, rest
                accepted = True
                break
            r3, r2, r1 = r2, r1, (ft - f if okt else np.inf)
            n_rises += 1
            if (n_rises >= 3 and 0.0 < r1 * _QUADRATIC_RISE <= r2 and 0.0 < r2 * _QUADRATIC_RISE <= r3):
                break
            t *= 0.5
        if not accepted:
            break
    return True, x, f, e, lam, mode, res, k, nfwd


def solve_inverse_friction(cs: ConstraintSpace, delta_d, lam_a_max, mu, *, warm_start=None, last_safe=None,
                           effort_weight: float | None = None, reach_abs: float | None = None,
                           friction_tol: float = 1e-8, max_iterations: int = 50) -> FrictionInverseResult:
    """The inverse with friction on a ConstraintSpace with tangential rows (``cs.n_t``).

    ``mu`` (n_t / 2,): the Coulomb coefficient of each frictional contact
    (``cs.friction_contacts``). The descent starts from ``warm_start`` (lam_a (n_a,) N, or
    [lam_a | lam_c (n_c,) | lam_t (n_t,)] N, a result's forces, whose contact forces then
    warm-start its first forward solve) and, if that does not reach the target, from the
    frictionless exact inverse on the normal rows (:func:`.fem_controller.solve_inverse`).
    Defaults as the frictionless inverse's (least-tension weight, ``REACH_ABS``). A failed
    solve returns ``last_safe`` (default: the warm start, else zero) with status
    ``"failed: ...; kept last safe actuation"`` and no contact forces.
    """
    ensure_compiled(kernel_set="friction")   # (the friction kernels ahead, at the first use)
    effort = LEAST_TENSION_WEIGHT if effort_weight is None else float(effort_weight)
    reach = (REACH_ABS if effort > 0 else 0.0) if reach_abs is None else float(reach_abs)
    ne, na, nc, nt = cs.n_e, cs.n_a, cs.n_c, cs.n_t
    rows, ptr, mus, pair = _checked_layout(cs, mu)
    cols = rows[ne:] - ne
    starts, lam_c0 = [], None
    if warm_start is not None:
        ws = np.asarray(warm_start, float).reshape(-1)
        starts.append(ws[:na])
        if ws.size == na + nc + nt:   # with the contact forces [lam_c | lam_t]: in block layout
            lam_c0 = ws[cols[na:]]
    warm = starts[0] if starts else None

    def frictionless():   # a start, solved only if the warm start does not reach the target
        m = ne + na + nc
        normal = ConstraintSpace(cs.W[:m, :na + nc], cs.delta_free[:m], ne, na, nc, cs.contact_points,
                                 cs.contact_normals, cs.contact_surface_points, cs.contact_sources)
        r0 = solve_inverse(normal, delta_d, lam_a_max, warm_start=warm, effort_weight=effort, reach_abs=reach)
        return r0.lam_a if r0.ok else None
    starts.append(frictionless)
    why = ""
    try:
        r = _solve_blocks(np.ascontiguousarray(cs.W, float), np.ascontiguousarray(cs.delta_free, float), rows, cols, ne, na,
                          ptr, mus, delta_d, lam_a_max, starts, lam_c0, effort, reach, friction_tol, max_iterations)
    except (ValueError, np.linalg.LinAlgError) as e:
        r, why = None, f"failed: {type(e).__name__}: {e}"
    if r is None or not r.ok:
        keep = last_safe if last_safe is not None else warm_start
        safe = np.zeros(na) if keep is None else np.asarray(keep, float).reshape(-1)[:na]
        return FrictionInverseResult(np.clip(safe, 0.0, lam_a_max), np.zeros(nc), np.full(nc, SEPARATED), np.inf,
                                     np.full(ne, np.nan), np.inf, (why or r.status) + "; kept last safe actuation",
                                     0 if r is None else r.iterations, 0 if r is None else r.forward_solves,
                                     0.0, np.zeros(nt))
    forces = np.empty(nc + nt)
    forces[cols[na:] - na] = r.lam_c   # every tangential row is one of a pair's
    r.lam_c, r.lam_t = forces[:nc], forces[nc:]
    return r


def block_layout(cs: ConstraintSpace, mu):
    """The contact rows of ``cs`` in block layout: (rows of cs per block, concatenated;
    ptr (n_c + 1,) block starts; mu per block (0 for a frictionless contact); pair (n_c,)
    the tangential pair of each contact, -1 for none). ``mu``: (n_t / 2,) per pair."""
    ensure_compiled(kernel_set="friction")   # (the friction kernels ahead, at the first use)
    rows, ptr, mus, pair = _checked_layout(cs, mu)
    return rows[cs.n_e + cs.n_a:], ptr, mus, pair


def _checked_layout(cs: ConstraintSpace, mu):
    """:func:`_layout_kernel` of cs, with rows [0, n_e + n_a) first; ValueError unless mu is
    (n_t / 2,) finite in [0, 2]."""
    mu = np.ascontiguousarray(mu, float).reshape(-1)
    fc = cs.friction_contacts
    fc = fc if isinstance(fc, np.ndarray) and fc.dtype == np.int64 else np.asarray(fc, np.int64)
    ok = mu.shape == fc.shape   # (the kernel reads mu per frictional contact)
    if ok:
        rows, ptr, mus, pair, ok = _layout_kernel(cs.n_e, cs.n_a, cs.n_c, fc, mu)
    if not ok:
        raise ValueError(f"solve_inverse_friction: mu must be ({cs.n_t // 2},) finite in [0, 2], got {mu}")
    return rows, ptr, mus, pair


@njit
def _layout_kernel(ne, na, nc, fc, mu):
    """(rows: [0, ne + na) then the contact rows per block, ptr, mu per block, pair, whether
    every mu is in [0, 2] (NaN is not)) of :func:`block_layout` for the frictional contacts
    fc (n_t / 2,), mu per pair."""
    ok = True
    for v in mu:
        if not (v >= 0.0 and v <= 2.0):
            ok = False
    pair = np.full(nc, -1, np.int64)
    for p in range(fc.shape[0]):
        pair[fc[p]] = p
    ptr = np.zeros(nc + 1, np.int64)
    for j in range(nc):
        ptr[j + 1] = ptr[j] + (3 if pair[j] >= 0 else 1)
    c0 = ne + na
    rows = np.empty(c0 + ptr[nc], np.int64)
    mus = np.zeros(nc)
    for i in range(c0):
        rows[i] = i
    for j in range(nc):
        rows[c0 + ptr[j]] = c0 + j
        if pair[j] >= 0:
            rows[c0 + ptr[j] + 1] = c0 + nc + 2 * pair[j]
            rows[c0 + ptr[j] + 2] = c0 + nc + 2 * pair[j] + 1
            mus[j] = mu[pair[j]]
    return rows, ptr, mus, pair, ok
