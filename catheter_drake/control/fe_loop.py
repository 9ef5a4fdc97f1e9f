"""The FE model loop of the paper's Fig. 2: the FE catheter driven along the trajectory.

One :meth:`FEControlLoop.step` (plain numpy; the Drake controller block wraps it):

1. linearise the FE model at the new insertion (eqs. 3-7; insertion is the operator's
   input, a moving Dirichlet condition, never servoed);
2. Algorithm 1 on the *predicted* tip: the tip the model would reach in this step if the
   actuation did not change, delta_e,pred = delta_e,free + W_ea lam_a,last + W_ec lam_c,
   lam_c from the exact contact LCP for lam_a,last. Why not the current tip: the current
   tip is where the catheter was *before* the insertion increment and the contact changes
   of this step; the predicted tip already includes both, so P is (to first order) the
   trajectory point nearest the tip at the end of the step and the window search sees
   the same motion the model will make. The extra cost is one warm-started contact LCP,
   whose lam_c is also the warm start of the inverse solve. (At 2.4 mm/s and 100 Hz the
   two choices differ by 24 um along the tangent, i.e. by nm in the plane; the choice
   matters at larger steps.)
3. the constraint space projected on (P_y, P_z) (eqs. 5-7 in plane coordinates) and the
   inverse problem (10)-(12) with delta_d = 0: the FE tip driven onto the trajectory;
4. apply lam = (lam_a, lam_c) (eq. 8). A failed solve keeps the last safe actuation: the
   last lam_a is applied with the contact forces of the exact contact LCP for it (the
   physical response of the model), and the status says so. A step that would move a
   node by more than 2 max_tip_step (beyond the insertion's rigid advance) is cut to that
   length: lam_a that fraction of the way from the last actuation, with the exact
   contact forces for it ("step limited" in the status);
5. return the new state, the forces, the contacts, the projection of the new tip, the
   actuator Jacobian J_a = W_ea W_aa^-1 (world frame, for the robot loop) and the cable
   displacements delta_a of the FE model after the step.

Units: SI (m, N); world frame everywhere except the plane coordinates of the error.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..geometry.centreline import Centreline
from .fem_controller import LEAST_TENSION_WEIGHT, METHODS, REACH_ABS, _Contacts, _solve_inverse
from ..fem.model import BeamState, FEModel, Inputs, ModelError
from .friction import solve_friction
from .friction_inverse import block_layout, solve_inverse_friction
from .projection import Projection, ProjectionFrame
from .robot_controller import jacobian_from_compliance

__all__ = ["LoopMemory", "FELoopResult", "FEControlLoop"]


@dataclass
class LoopMemory:
    """What the loop carries from one step to the next."""

    lam_a: np.ndarray        # (a,) last cable tensions (N) = warm start / last safe actuation
    s: float | None          # last P arc length (m); None = global search next step
    unreached: int = 0       # consecutive steps that ended short of their target


@dataclass
class FELoopResult:
    """Outcome of one FE loop step (world frame, SI)."""

    state: BeamState
    memory: LoopMemory
    lam_a: np.ndarray               # (a,) cable tensions applied (N)
    lam_c: np.ndarray               # (c,) contact forces applied (N), magnitudes along the normals
    contact_points: np.ndarray      # (c,3) points on the catheter axis where they act (m)
    contact_normals: np.ndarray     # (c,3) unit force directions on the catheter
    projection: ProjectionFrame     # of the FE tip after the step
    W_ea: np.ndarray                # (3, a) effector-cable compliance of the step's linearisation (m/N)
    W_aa: np.ndarray                # (a, a) cable-cable compliance (m/N)
    cable_displacement: np.ndarray  # (a,) delta_a of the FE model after the step (m)
    tip: np.ndarray                 # (3,) FE tip after the step (m)
    status: str                     # inverse-solve status ("solved", "failed: ...; kept last safe actuation", ...)
    complementarity: float          # relative LCP residual of the applied contact forces
    solve_time_s: float             # wall time of the whole step (s)
    timing: dict | None = None      # breakdown (s): linearise, predict, inverse, apply, outputs
    contact_friction: np.ndarray | None = None  # (c,3) friction force on the catheter per contact (N, world)

    @property
    def J_a(self) -> np.ndarray:
        """(3, a) W_ea W_aa^-1 (eq. 20), world frame (m tip / m cable), computed when asked:
        the robot loop reads it at the tracker's rate, a fraction of the FE loop's."""
        return jacobian_from_compliance(self.W_ea, self.W_aa)

    @property
    def ok(self) -> bool:
        return not self.status.startswith("failed")


class FEControlLoop:
    """The FE model driven along ``trajectory`` by the FEM controller.

    Args:
        model: the FE model (cables, environment).
        trajectory: desired trajectory (e.g. ``environment.centreline``).
        method: inverse-problem method, "modes" (exact, default) or "converted" (17).
        eps: weight of the LCP merit in (17) (used by "converted").
        lam_a_max: cable-force limits (N), default the cables' ``max_tension``.
        lam_c_max: contact-force limits (N), default none.
        window: half-width of the projection's arc-length search window (m).
        effort_weight: Tikhonov weight on the cable forces in the inverse problem (scaled
            units, see :func:`~.fem_controller.solve_inverse`). With four cables and a
            2D error the paper's objective (9) leaves a 2D null space of cable forces
            (antagonist co-contraction) that it does not care about; the solver then
            keeps whatever tensions it reached, and co-contraction compresses the soft
            bending section axially (10 mm at 1.7 N on two antagonists, measured in
            the rod-contact case). The default small weight (1e-10) picks the
            least-tension solution; its bias on the tip is ~weight x max|W| x force
            (below 1e-9 m); 0 = the paper's objective alone.
        max_tip_step: largest tip motion asked of one step (m; default the model's contact
            margin). Contact candidates are found at the start of a step, within the
            margin: a step that moves the catheter further can carry it through an
            obstacle it did not see (measured: a target 18 mm away, reached in one step,
            put the catheter under the rod post instead of on it). A far target is then
            approached at max_tip_step per step (0.3 mm x 200 Hz = 60 mm/s).
        friction: the model's wall friction (the environment's ``friction`` coefficients)
            in the loop: contacts gain their tangential rows (anchored at the step's start),
            the predicted tip comes from the exact forward friction solve and the inverse
            is :func:`~.friction_inverse.solve_inverse_friction`. Off (default): the
            paper's frictionless model, whatever the environment says.
    """

    RESTART_EVERY = 20  # steps between mode-search restarts while the target stays out of reach
    # Tracking error (m) of the FE tip counted as "on target" (no restarts): what a restart
    # could still gain is then below 0.1 um, nothing against the tracker's 0.3 mm noise or
    # a 10 um cable step; the least-tension solution's bias (effort_weight 1e-10) is 1-13 nm
    # in the S-tube, and restarts (up to ~50 mode QPs) cannot remove it.
    REACHED = REACH_ABS

    def __init__(self, model: FEModel, trajectory: Centreline, method: str = "modes",
                 eps: float = 1.0, lam_a_max=None, lam_c_max=None, window: float = 0.01,
                 effort_weight: float = LEAST_TENSION_WEIGHT, max_tip_step: float | None = None,
                 friction: bool = False):
        if method not in METHODS:
            raise ValueError(f"FEControlLoop: method must be one of {METHODS}, got {method!r}")
        if model.n_cables == 0:
            raise ValueError("FEControlLoop: the model has no cables to control")
        self.model = model
        self.projection = Projection(trajectory, window)
        self.method = method
        self.eps = float(eps)
        self.effort_weight = float(effort_weight)
        step = model.sampler.margin if max_tip_step is None else float(max_tip_step)
        if not (np.isfinite(step) and step > 0):
            raise ValueError(f"FEControlLoop: max_tip_step must be finite and > 0 (m), got {max_tip_step}")
        self.max_tip_step = step
        amax = model.cables.max_tension if lam_a_max is None else lam_a_max
        amax = np.broadcast_to(np.asarray(amax, float), (model.n_cables,)).copy()
        if not np.all(np.isfinite(amax)) or np.any(amax <= 0):
            raise ValueError(f"FEControlLoop: lam_a_max must be finite and > 0 (N), got {amax.tolist()}")
        self.lam_a_max = amax
        self.lam_c_max = np.inf if lam_c_max is None else lam_c_max
        self.friction = bool(friction) and model.environment is not None and model.environment.frictional
        if self.friction and method != "modes":
            raise ValueError(f"FEControlLoop: friction needs method 'modes', got {method!r}")

    def initial_memory(self, state: BeamState) -> LoopMemory:
        """Memory for the first step: the state's last tensions (or none) and the arc
        length of its tip found by a global search."""
        n_a = self.model.n_cables
        lam = np.zeros(n_a) if state.lam_a is None else np.clip(np.asarray(state.lam_a, float), 0, self.lam_a_max)
        s = self.projection.project(self.model.tip_position(state), None).s
        return LoopMemory(lam, s)

    def warm_up(self, insertion: float = 0.0) -> None:
        """One step from the rest state at ``insertion`` (m), discarded: loads (or, after a
        fresh install, compiles) the step's kernels before a real-time loop starts, whose
        first step would otherwise be late by that time (a few hundred ms)."""
        s = self.model.rest_state(insertion)
        self.step(s, insertion, self.initial_memory(s))

    def step(self, state: BeamState, insertion: float, memory: LoopMemory) -> FELoopResult:
        """One step of the FE loop at insertion ``insertion`` (m); pure (``state`` and
        ``memory`` are not modified)."""
        t0 = time.perf_counter()
        lam_last = np.asarray(memory.lam_a, float)
        if lam_last.shape != (self.model.n_cables,) or not np.isfinite(lam_last).all():
            raise ValueError(f"FEControlLoop.step: memory.lam_a must be ({self.model.n_cables},) finite, "
                             f"got {lam_last}")
        if self.friction:
            lin = self.model.linearise(state, Inputs(insertion=float(insertion)), anchor=state)
            if lin.constraint_space.n_t:
                return self._step_friction(state, insertion, memory, lin, lam_last, t0)
        else:
            lin = self.model.linearise(state, Inputs(insertion=float(insertion)))
        cs = lin.constraint_space
        t1 = time.perf_counter()
        # 2. predicted tip under the last actuation (contacts by the exact LCP)
        guess = None  # warm start: last step's contact force at each contact's sample point
        hint = getattr(state, "lam_c_sample", None)
        if hint is not None and cs.n_c and lin.contacts.sample is not None:
            guess = np.asarray(hint, float)[lin.contacts.sample]
        # The contact rows' constants (W_ca, symmetrised W_cc) shared by this estimate and
        # the inverse solve on the projected copy (same contact rows): = estimate_contact_forces(
        # cs, lam_last, lam_c0=guess), then solve_inverse(cs2, ...). cs comes from the model
        # (float arrays of the right shapes); its values are checked once, in the plane
        # (Projection.plane_space: W and delta_free are finite iff the projected ones are).
        contacts = _Contacts(cs, cs.W, cs.delta_free)
        lam_c0 = contacts.solve(lam_last, guess, full=False)
        lam0 = np.concatenate([lam_last, lam_c0])
        pf0, cs2, delta_d, wmax2 = self._plane_target(cs, lam0, memory)
        t2 = time.perf_counter()
        # The mode search restarts from other points when it stops short of the target (the
        # problem is non-convex over contact modes). Held against an obstacle the target
        # stays out of reach step after step, and the restarts (several mode searches)
        # would find the same optimum each time: then they run every RESTART_EVERY steps.
        restarts = memory.unreached % self.RESTART_EVERY == 0
        reached_tol = max(self.REACHED, 1e-6 * self.max_tip_step)
        t_inv = time.perf_counter()
        r = _solve_inverse(cs2, cs2.W, cs2.delta_free, wmax2, contacts, delta_d, self.lam_a_max, self.lam_c_max,
                           method=self.method, eps=self.eps, warm_start=lam0,
                           last_safe=lam_last, effort_weight=self.effort_weight, restarts=restarts,
                           reach_abs=reached_tol, t0=t_inv)
        t3 = time.perf_counter()
        # 4. apply (a failed solve already returns lam_a = last safe, lam_c = exact LCP for it)
        lam_a, lam_c, status, comp = r.lam_a, r.lam_c, r.status, float(r.complementarity.rel)
        shift = (float(insertion) - state.insertion) * self.model.axis  # the insertion's rigid advance
        new, d_max = self.model._apply(lin, lam_a, lam_c, shift=shift)
        # Nor may any node move further than 2 max_tip_step (beyond the insertion's rigid
        # advance; the tip's plane step plus as much again along the trajectory and
        # elsewhere): the linearisation holds for small steps, and the contact candidates
        # were found within the margin. A longer step (seen: the least-tension optimum at a
        # frictionless post 0.8 N of cable force away, one step throwing the catheter 6 mm
        # into the post) goes the allowed fraction of the way in cable forces, with the
        # exact contact forces for them. (d_max: the largest |dp_i - shift| over nodes 1..
        # from the update; near the limit it is recomputed from the positions, so that the
        # decision and the cut are those of new.p - state.p to the last bit.)
        if d_max > 1.9 * self.max_tip_step:
            move = new.p[1:] - state.p[1:] - shift
            d_max = float(np.sqrt(np.max(np.einsum("ij,ij->i", move, move))))
        limited = d_max > 2.0 * self.max_tip_step
        if limited:
            lam_a = lam_last + (2.0 * self.max_tip_step / d_max) * (lam_a - lam_last)
            cf = contacts.solve(lam_a, lam_c)
            lam_c, comp = cf.magnitudes, float(cf.residual.rel)
            status += "; step limited"
            new = self.model.apply(lin, lam_a, lam_c)
        t4 = time.perf_counter()
        # 5. outputs
        a = cs.a   # delta_a after eq. 8 (first order): W_aa lam_a + W_ac lam_c + delta_a,free
        d_a = cs.W[a] @ np.concatenate((lam_a, lam_c)) + cs.delta_free[a]
        reached = r.tracking_error <= reached_tol and not limited
        return self._outputs(new, cs, pf0, lam_a, lam_c, d_a, status, comp, r.ok, reached, memory, lam_last,
                             (t0, t1, t2, t3, t4))

    def _outputs(self, new, cs, pf0, lam_a, lam_c, d_a, status, comp, ok, reached, memory, lam_last, times,
                 contact_friction=None) -> FELoopResult:
        """Stage 5 of :meth:`step`: the new tip's projection, the memory and the result."""
        t0, t1, t2, t3, t4 = times
        tip = self.model.tip_position(new)   # (finite: apply checks the new positions)
        pf = self.projection._project(tip, float(pf0.s))
        t5 = time.perf_counter()
        mem = LoopMemory(lam_a.copy() if ok else lam_last.copy(), pf.s, 0 if reached else memory.unreached + 1)
        return FELoopResult(
            state=new, memory=mem, lam_a=lam_a, lam_c=lam_c,
            contact_points=np.asarray(cs.contact_points, float), contact_normals=np.asarray(cs.contact_normals, float),
            projection=pf, W_ea=cs.W_ea, W_aa=cs.W_aa, cable_displacement=d_a, tip=tip, status=status,
            complementarity=comp, solve_time_s=t5 - t0,
            timing=dict(linearise=t1 - t0, predict_project=t2 - t1, inverse=t3 - t2, apply=t4 - t3,
                        outputs=t5 - t4), contact_friction=contact_friction)

    def _plane_target(self, cs, lam, memory):
        """(projection at the tip predicted for the forces ``lam`` on cs's columns, the
        constraint space projected on its plane, delta_d, its max |W|): the plane error to
        zero (delta_d = 0), or by max_tip_step towards it when further (then delta_d is
        what remains of the predicted error)."""
        pf0, cs2, wmax2 = self.projection.plane_space(cs, lam, memory.s)
        e_pred = pf0.error_2d
        n_e = math.hypot(e_pred[0], e_pred[1])
        delta_d = np.zeros(2) if n_e <= self.max_tip_step else e_pred * (1.0 - self.max_tip_step / n_e)
        return pf0, cs2, delta_d, wmax2

    def _step_friction(self, state, insertion, memory, lin, lam_last, t0) -> FELoopResult:
        """:meth:`step` with wall friction (``lin`` has tangential rows): the same five
        stages, each contact-force evaluation by the exact forward friction solve."""
        cs = lin.constraint_space
        env = self.model.environment
        mu = env.friction[np.asarray(cs.contact_sources)[np.asarray(cs.friction_contacts, int)]]
        t1 = time.perf_counter()
        # warm from the last step's contact forces at each contact's sample point (N; friction
        # forces on this step's tangents)
        last = self.model.warm_start_forces(state, lin)
        forward = _FrictionForward(cs, mu, None if last is None else last[cs.n_a:cs.n_a + cs.n_c + cs.n_t])
        lam_c0, lam_t0 = forward.forces(lam_last, exact=False)
        lam0 = np.concatenate([lam_last, lam_c0, lam_t0])
        pf0, cs2, delta_d, _ = self._plane_target(cs, lam0, memory)
        t2 = time.perf_counter()
        reached_tol = max(self.REACHED, 1e-6 * self.max_tip_step)
        r = solve_inverse_friction(cs2, delta_d, self.lam_a_max, mu, warm_start=lam0, last_safe=lam_last,
                                   effort_weight=self.effort_weight, reach_abs=reached_tol)
        t3 = time.perf_counter()
        lam_a, status = r.lam_a, r.status
        if r.ok:
            lam_c, lam_t, resid = r.lam_c, r.lam_t, r.friction_residual
        else:                          # the last safe actuation with its exact contact forces
            lam_c, lam_t = forward.forces(lam_a)
            resid = forward.residual
        new = self.model.apply(lin, lam_a, lam_c, lam_t)
        move = new.p[1:] - state.p[1:] - (float(insertion) - state.insertion) * self.model.axis
        d_max = float(np.sqrt(np.max(np.einsum("ij,ij->i", move, move))))
        limited = d_max > 2.0 * self.max_tip_step
        if limited:
            lam_a = lam_last + (2.0 * self.max_tip_step / d_max) * (lam_a - lam_last)
            lam_c, lam_t = forward.forces(lam_a)
            resid = forward.residual
            status += "; step limited"
            new = self.model.apply(lin, lam_a, lam_c, lam_t)
        t4 = time.perf_counter()
        d_a = cs.W[cs.a] @ np.concatenate([lam_a, lam_c, lam_t]) + cs.delta_a_free
        reached = r.tracking_error <= reached_tol and not limited
        return self._outputs(new, cs, pf0, lam_a, lam_c, d_a, status, resid, r.ok, reached, memory, lam_last,
                             (t0, t1, t2, t3, t4), forward.world_forces(lam_t))


class _FrictionForward:
    """The exact forward friction solve on the contact rows of ``cs`` (block layout of
    :mod:`.friction`) for given cable forces; the last solution warm-starts the next, the
    first from ``lam0`` = [lam_c (n_c,) | lam_t (n_t,)] N if given."""

    def __init__(self, cs, mu, lam0=None):
        ne, na = cs.n_e, cs.n_a
        self.cs = cs
        rows, self.ptr, self.mu, self.pair = block_layout(cs, mu)
        self.at = rows - ne - na   # block row -> index in [lam_c | lam_t]
        Wcc = cs.W[rows][:, rows - ne]
        self.Wcc = 0.5 * (Wcc + Wcc.T)
        self.Wca = cs.W[rows, :na]
        self.dc = cs.delta_free[rows]
        self.lam = None if lam0 is None else np.asarray(lam0, float)[self.at]
        self.residual = 0.0

    def forces(self, lam_a, exact: bool = True):
        """(lam_c (n_c,), lam_t (n_t,)) N for the cable forces lam_a. ``exact``: a solve
        short of the residual bound raises ModelError (the step then fails safe); else its
        best candidate is returned (for the predicted tip, which only places P)."""
        nc, nt = self.cs.n_c, self.cs.n_t
        r = solve_friction(self.Wcc, self.Wca @ lam_a + self.dc, self.ptr, self.mu, self.lam)
        if r.status != "solved" and (exact or not np.all(np.isfinite(r.lam))):
            raise ModelError(f"FE loop: the contact friction problem was not solved ({r.status})")
        self.lam, self.residual = r.lam, r.residual
        out = np.empty(nc + nt)
        out[self.at] = r.lam   # every tangential row is one of a pair's
        return out[:nc], out[nc:]

    def world_forces(self, lam_t):
        """(n_c, 3) friction force on the catheter per contact (N, world)."""
        out = np.zeros((self.cs.n_c, 3))
        T = np.asarray(self.cs.contact_tangents, float)
        for j in np.flatnonzero(self.pair >= 0):
            p = self.pair[j]
            out[j] = lam_t[2 * p] * T[p, 0] + lam_t[2 * p + 1] * T[p, 1]
        return out
