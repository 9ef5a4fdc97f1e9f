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
  is ``dd = -(I - d d^T) dw_t / |w_t|`` (the direction is frozen when ``|w_t|`` is ~0);

so ``M dlam_c = -B dlam_a`` and the effector Jacobian is ``J = W_ea + W_ec A``. The step is
the box QP ``min 1/2 ||e + J (x - lam_a)||^2 + effort/2 ||x||^2, 0 <= x <= lam_a_max``
(solved exactly as a box-LCP, :func:`.lcp.solve_lcp`), and a backtracking line search on the
true objective (one forward solve per trial) keeps every accepted step a descent. The
descent stops when the target is reached (``reach``), when no trial step decreases the
objective (a stationary point of the nonsmooth problem: for an unreachable target, the
least-error solution that still obeys the friction law) or after ``max_iterations``.

Layout of the arrays: rows ``[e (n_e) | a (n_a) | contact blocks]``, columns
``[a | contact blocks]``; a contact block is one row (frictionless contact) or three
``[n, t1, t2]`` (normal gap, tangential displacement increments along two orthonormal
tangents), as :func:`.friction.solve_friction` takes them (``ptr``, ``mu``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .friction import SEPARATED, STICK, FrictionResult, solve_friction
from ..fem.constraint_space import ConstraintSpace
from .lcp import solve_lcp

__all__ = ["FrictionInverseResult", "block_layout", "solve_inverse_friction", "solve_inverse_friction_blocks"]

_ARMIJO = 1e-4
_HALVINGS = 12
_SWEEPS = 8        # Gauss-Seidel sweeps per round of the warm forward solves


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
    """The scaled problem: lam~ = lam / F0, delta~ = delta / L0, W~ = W F0 / L0."""

    def __init__(self, W, delta_free, n_e, n_a, ptr, mu, delta_d, amax, effort, tol):
        self.ne, self.na = n_e, n_a
        self.ptr, self.mu, self.tol = ptr, mu, tol
        self.F0 = float(amax.max())
        wmax = float(np.abs(W).max())
        self.L0 = wmax * self.F0 if wmax > 0 else max(float(np.abs(delta_free).max()), 1.0)
        Ws = W * (self.F0 / self.L0)
        c0 = n_e + n_a
        self.Wea = np.ascontiguousarray(Ws[:n_e, :n_a])
        self.Wec = np.ascontiguousarray(Ws[:n_e, n_a:])
        self.Wca = np.ascontiguousarray(Ws[c0:, :n_a])
        Wcc = Ws[c0:, n_a:]
        self.Wcc = np.ascontiguousarray(0.5 * (Wcc + Wcc.T))
        self.r = (delta_free[:n_e] - delta_d) / self.L0
        self.dc = delta_free[c0:] / self.L0
        self.amax = amax / self.F0
        self.effort = effort
        self.forward_solves = 0

    def evaluate(self, x, lam0):
        """(f, e, forward result) at scaled cable forces x; None if the forward solve fails."""
        self.forward_solves += 1
        if self.Wcc.shape[0] == 0:
            fr = FrictionResult(np.zeros(0), np.zeros(0), np.zeros(0, np.int64), 0.0, 0, 0, "solved")
        else:
            q = self.Wca @ x + self.dc
            # near the last solution a few Gauss-Seidel sweeps give Newton a start in its basin
            fr = solve_friction(self.Wcc, q, self.ptr, self.mu, lam0, tol=self.tol, sweeps=_SWEEPS)
            if fr.status != "solved":
                fr = solve_friction(self.Wcc, q, self.ptr, self.mu, lam0, tol=self.tol)
        if not fr.status == "solved":
            return None
        e = self.Wea @ x + self.Wec @ fr.lam + self.r
        return 0.5 * float(e @ e) + 0.5 * self.effort * float(x @ x), e, fr

    def jacobian(self, fr, open_touching=False):
        """J = W_ea + W_ec A, A = d lam_c / d lam_a in the modes of ``fr`` (module doc).
        ``open_touching``: contacts touching with no force (gap and force both ~0, whose
        label is arbitrary) are taken as open instead of as labelled."""
        m = self.Wcc.shape[0]
        if m == 0:
            return self.Wea
        M = np.zeros((m, m))
        B = np.zeros((m, self.na))
        lam, w = fr.lam, fr.w
        tiny = 1e-12 * max(float(np.abs(lam).max(initial=0.0)), 1e-300)
        for k in range(len(self.ptr) - 1):
            i, j = int(self.ptr[k]), int(self.ptr[k + 1])
            mode = fr.mode[k]
            if mode == SEPARATED or (open_touching and lam[i] <= tiny):
                M[i:j, i:j] = np.eye(j - i)
                continue
            if j - i == 1 or mode == STICK:
                M[i:j] = self.Wcc[i:j]
                B[i:j] = self.Wca[i:j]
                continue
            # slip: the normal row closed, lam_t = mu lam_n d(w_t)
            M[i] = self.Wcc[i]
            B[i] = self.Wca[i]
            mu = float(self.mu[k])
            wt = w[i + 1:j]
            s = float(np.hypot(wt[0], wt[1]))
            lt = lam[i + 1:j]
            d = lt / max(float(np.hypot(lt[0], lt[1])), 1e-300)      # = -w_t / |w_t| at a slip
            M[i + 1:j, i + 1:j] = np.eye(2)
            M[i + 1:j, i] = -mu * d
            scale = max(float(np.abs(w).max()), float(np.abs(self.dc).max()), 1e-300)
            if s > 1e-9 * scale:
                g = (mu * lam[i] / s) * (np.eye(2) - np.outer(d, d))
                M[i + 1:j] += g @ self.Wcc[i + 1:j]
                B[i + 1:j] = g @ self.Wca[i + 1:j]
        try:
            A = -np.linalg.solve(M, B)
        except np.linalg.LinAlgError:
            A = -np.linalg.lstsq(M, B, rcond=None)[0]
        return self.Wea + self.Wec @ A

    def touching(self, fr) -> bool:
        """Whether a contact labelled closed carries no force (see :meth:`jacobian`)."""
        lam = fr.lam
        if lam.size == 0:
            return False
        tiny = 1e-12 * max(float(np.abs(lam).max()), 1e-300)
        return any(fr.mode[k] != SEPARATED and lam[self.ptr[k]] <= tiny for k in range(len(self.ptr) - 1))

    def step(self, x, e, J, effort=None):
        """The box-QP point x* of the Gauss-Newton model and the model's decrease."""
        effort = self.effort if effort is None else effort
        Q = J.T @ J + effort * np.eye(self.na)
        c = J.T @ (e - J @ x)
        res = solve_lcp(Q, c, upper=self.amax, lam0=x)
        xs = np.clip(res.lam, 0.0, self.amax)
        ep = e + J @ (xs - x)
        pred = (0.5 * float(e @ e) + 0.5 * effort * float(x @ x)
                - 0.5 * float(ep @ ep) - 0.5 * effort * float(xs @ xs))
        return xs, pred


def solve_inverse_friction_blocks(W, delta_free, n_e: int, n_a: int, ptr, mu, delta_d, lam_a_max, *,
                                  starts=(), effort_weight: float = 1e-10, reach_abs: float = 1e-7,
                                  friction_tol: float = 1e-8, max_iterations: int = 50) -> FrictionInverseResult:
    """Solve the inverse with friction (module doc) on arrays in block layout.

    Args:
        W: (n_e + n_a + m, n_a + m) compliance (m/N); delta_free: (n_e + n_a + m,) (m).
        ptr: (n_blocks + 1,) block starts within the m contact rows; mu: (n_blocks,).
        delta_d: (n_e,) target (m); lam_a_max: (n_a,) cable-force limits (N, > 0).
        starts: cable-force vectors (N) to descend from (e.g. the last step's and the
            frictionless inverse's); the zero vector is always tried; the best end wins.
        effort_weight: the least-tension weight in scaled units (as the frictionless inverse).
        reach_abs: tracking error (m) at which the target counts as reached ("solved").
        friction_tol: residual bound of every forward solve.
    """
    t0 = time.perf_counter()
    W = np.asarray(W, float)
    delta_free = np.asarray(delta_free, float)
    amax = np.broadcast_to(np.asarray(lam_a_max, float), (n_a,)).copy()
    ptr = np.ascontiguousarray(ptr, np.int64)
    mu = np.ascontiguousarray(mu, float)
    delta_d = np.asarray(delta_d, float)
    for name, v in (("W", W), ("delta_free", delta_free), ("delta_d", delta_d), ("mu", mu)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"solve_inverse_friction: {name} has non-finite values")
    if not np.all((amax > 0) & np.isfinite(amax)):
        raise ValueError(f"solve_inverse_friction: lam_a_max must be finite and > 0, got {amax}")
    P = _Problem(W, delta_free, n_e, n_a, ptr, mu, delta_d, amax, float(effort_weight), friction_tol)
    reach = reach_abs / P.L0
    best, iters, reached = None, 0, False
    seen = []
    # restarts as the frictionless inverse's: the box's centre, corner and edges
    restarts = [0.5 * amax, amax] + [amax * np.eye(n_a)[i] for i in range(n_a)]
    for s in [*starts, np.zeros(n_a), *restarts]:
        x = np.clip(np.asarray(s, float) / P.F0, 0.0, P.amax)
        if any(np.array_equal(x, y) for y in seen):
            continue
        seen.append(x)
        end, k = _descend(P, x, reach, max_iterations)
        iters += k
        if end is not None and (best is None or end[1] < best[1]):
            best = end
        if best is not None and float(np.linalg.norm(best[2])) <= reach:
            reached = True
            break
    dt = time.perf_counter() - t0
    if best is None:
        nb = len(ptr) - 1
        return FrictionInverseResult(np.zeros(n_a), np.zeros(W.shape[1] - n_a), np.zeros(nb, np.int64), np.inf,
                                     np.full(n_e, np.nan), np.inf, "failed: no forward friction solve converged",
                                     iters, P.forward_solves, dt)
    x, f, e, fr = best
    err = float(np.linalg.norm(e)) * P.L0
    status = "solved" if reached else "least_error"
    return FrictionInverseResult(x * P.F0, fr.lam * P.F0, fr.mode.copy(), fr.residual,
                                 (e + P.r) * P.L0 + delta_d, err, status, iters, P.forward_solves, dt)


def _descend(P: _Problem, x, reach, max_iterations):
    """Gauss-Newton from x: ((x, f, e, forward), iterations) or (None, 0).

    A step is kept when it decreases f enough (Armijo). When the full step does not, the
    trial point usually lies in another contact mode: the step is re-planned from there
    with that mode's Jacobian (the map is piecewise smooth, so the next mode's model is the
    one that holds near the solution) and kept if it improves on x; failing that, a
    backtracking line search along the first step."""
    ev = P.evaluate(x, None)
    if ev is None:
        return None, 0
    f, e, fr = ev
    k = 0
    while k < max_iterations and float(np.linalg.norm(e)) > reach:
        k += 1
        xs, pred = P.step(x, e, P.jacobian(fr))
        if not pred > 1e-15 * max(f, 1e-300):
            break
        ev = P.evaluate(xs, fr.lam)
        if ev is not None and ev[0] <= f - _ARMIJO * pred:
            x, (f, e, fr) = xs, ev
            continue
        # the step left the model's region: re-plan with the touching contacts opened,
        # then from the trial point with its own modes (the map is piecewise smooth)
        plans = [(x, e, fr, True)] if P.touching(fr) else []
        if ev is not None:
            plans.append((xs, ev[1], ev[2], False))
        moved = False
        for x1, e1, fr1, opened in plans:
            x2, pred2 = P.step(x1, e1, P.jacobian(fr1, open_touching=opened))
            ev2 = P.evaluate(x2, fr1.lam) if pred2 > 0 else None
            if ev2 is not None and ev2[0] < f * (1 - 1e-12):
                x, (f, e, fr), moved = x2, ev2, True
                break
        if moved:
            continue
        t, accepted = 0.5, None
        for _ in range(_HALVINGS):
            xt = x + t * (xs - x)
            ev = P.evaluate(xt, fr.lam)
            if ev is not None and ev[0] <= f - _ARMIJO * t * pred:
                accepted = (xt, ev)
                break
            t *= 0.5
        if accepted is None:
            break
        x, (f, e, fr) = accepted[0], accepted[1]
    return (x, f, e, fr), k


def solve_inverse_friction(cs: ConstraintSpace, delta_d, lam_a_max, mu, *, warm_start=None, last_safe=None,
                           effort_weight: float | None = None, reach_abs: float | None = None,
                           friction_tol: float = 1e-8, max_iterations: int = 50) -> FrictionInverseResult:
    """The inverse with friction on a ConstraintSpace with tangential rows (``cs.n_t``).

    ``mu`` (n_t / 2,): the Coulomb coefficient of each frictional contact
    (``cs.friction_contacts``). The descent starts from ``warm_start`` (lam_a, N) and from
    the frictionless exact inverse on the normal rows (:func:`.fem_controller.solve_inverse`).
    Defaults as the frictionless inverse's (least-tension weight, ``REACH_ABS``). A failed
    solve returns ``last_safe`` (default: the warm start, else zero) with status
    ``"failed: ...; kept last safe actuation"`` and no contact forces.
    """
    from .fem_controller import LEAST_TENSION_WEIGHT, REACH_ABS, solve_inverse
    effort = LEAST_TENSION_WEIGHT if effort_weight is None else float(effort_weight)
    reach = (REACH_ABS if effort > 0 else 0.0) if reach_abs is None else float(reach_abs)
    ne, na, nc, nt = cs.n_e, cs.n_a, cs.n_c, cs.n_t
    mu = np.asarray(mu, float).reshape(-1)
    if mu.shape != (nt // 2,) or not np.all(np.isfinite(mu)) or np.any(mu < 0) or np.any(mu > 2):
        raise ValueError(f"solve_inverse_friction: mu must be ({nt // 2},) finite in [0, 2], got {mu}")
    order, ptr, mus, pair = block_layout(cs, mu)
    rows = np.concatenate([np.arange(ne + na), order])
    cols = rows[ne:] - ne
    W = cs.W[np.ix_(rows, cols)]
    d = cs.delta_free[rows]
    starts = []
    if warm_start is not None:
        starts.append(np.asarray(warm_start, float).reshape(-1)[:na])
    m = ne + na + nc
    normal = ConstraintSpace(cs.W[:m, :na + nc], cs.delta_free[:m], ne, na, nc, cs.contact_points,
                             cs.contact_normals, cs.contact_surface_points, cs.contact_sources)
    r0 = solve_inverse(normal, delta_d, lam_a_max, warm_start=starts[0] if starts else None,
                       effort_weight=effort, reach_abs=reach)
    if r0.ok:
        starts.append(r0.lam_a)
    why = ""
    try:
        r = solve_inverse_friction_blocks(W, d, ne, na, np.asarray(ptr), np.asarray(mus), delta_d, lam_a_max,
                                          starts=starts, effort_weight=effort, reach_abs=reach,
                                          friction_tol=friction_tol, max_iterations=max_iterations)
    except (ValueError, np.linalg.LinAlgError) as e:
        r, why = None, f"failed: {type(e).__name__}: {e}"
    if r is None or not r.ok:
        keep = last_safe if last_safe is not None else warm_start
        safe = np.zeros(na) if keep is None else np.asarray(keep, float).reshape(-1)[:na]
        return FrictionInverseResult(np.clip(safe, 0.0, lam_a_max), np.zeros(nc), np.full(nc, SEPARATED), np.inf,
                                     np.full(ne, np.nan), np.inf, (why or r.status) + "; kept last safe actuation",
                                     0 if r is None else r.iterations, 0 if r is None else r.forward_solves,
                                     0.0, np.zeros(nt))
    lam_c = np.empty(nc)
    lam_t = np.zeros(nt)
    for j in range(nc):
        i = ptr[j]
        lam_c[j] = r.lam_c[i]
        if pair[j] >= 0:
            lam_t[2 * pair[j]:2 * pair[j] + 2] = r.lam_c[i + 1:i + 3]
    r.lam_c, r.lam_t = lam_c, lam_t
    return r


def block_layout(cs: ConstraintSpace, mu):
    """The contact rows of ``cs`` in block layout: (rows of cs per block, concatenated;
    ptr (n_c + 1,) block starts; mu per block (0 for a frictionless contact); pair (n_c,)
    the tangential pair of each contact, -1 for none). ``mu``: (n_t / 2,) per pair."""
    ne, na, nc, nt = cs.n_e, cs.n_a, cs.n_c, cs.n_t
    pair = np.full(nc, -1)
    pair[np.asarray(cs.friction_contacts, int)] = np.arange(nt // 2)
    order, ptr, mus = [], [0], []
    for j in range(nc):
        order.append(ne + na + j)
        if pair[j] >= 0:
            order += [ne + na + nc + 2 * pair[j], ne + na + nc + 2 * pair[j] + 1]
        ptr.append(len(order))
        mus.append(mu[pair[j]] if pair[j] >= 0 else 0.0)
    return np.asarray(order, int), np.asarray(ptr), np.asarray(mus, float), pair
