"""Quasi-static FE model of the catheter and its environment, in constraint space.

This is the paper's Section II (eqs. 1-8). One linearisation at configuration x:

1. internal forces F(x) = -dE/dx and tangent K(x) of the beam chain (:mod:`.beam`),
   assembled in band form and factored with a banded Cholesky (:mod:`.banded`); the base
   node is clamped to the insertion stage (a moving Dirichlet condition, never a DOF);
2. free motion  K dx_free = f_ext + F(x)  (lambda = 0);
3. constraint rows H: the effector (tip point, 3), the cables (delta_a = L0 - L(x); with
   tendon-sheath friction the row of the loads' change per unit of actuator tension, the
   capstan profile kept in the state: fem/cables.py), the contacts found by collision
   detection (gap), and optionally prescribed tip coordinates;
4. W = H K^-1 H^T and delta_free = delta(x) + H dx_free, from solves with the factor
   (K^-1 is never formed);
5. the constraint forces lambda from the inputs (given tensions, position-controlled
   cables and Signorini contacts as one LCP, i.e. the bound-constrained convex QP
   min 1/2 l^T W l + q^T l, l >= 0);
6. dx = dx_free + K^-1 H^T lambda; positions add, rotations update multiplicatively,
   R <- exp([dtheta]) R.

:meth:`FEModel.step` does this once (the paper's real-time scheme); :meth:`FEModel.solve`
iterates to a static equilibrium. Both are pure: they return a new :class:`BeamState`
and never modify the one passed in, so a failed call leaves the caller's state as it was.

Frames and units: world frame; node frames R have the catheter axis as first column;
lengths in m, forces in N, moments in N m.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import so3
from .so3 import _exp_kernel
from ._jit import ensure_compiled, njit
from .banded import (BandAssembler, BandedCholesky, NotPositiveDefinite, _assemble_vector, _backward,
                     _cholesky, _projected_compliance)
from .beam import (_SERIES, _SERIES_MAX, _chord_kernel, _element_kernel, _energy_kernel, _rotation_kernel,
                   chord_consistent_positions, effective_shear, element_terms, mid_frames, rotation_terms)
from .cables import CableFriction, Cables, tangent_into_band
from .catheter import CatheterSpec, Sections, load_catheter
from .constraint_space import ConstraintSpace
from .contacts import ContactSampler, Contacts, _jacobian_rows, curvature_kernel
from ..geometry.environment import _NO_PIECES, _NO_TUBE
from ..control.friction import solve_friction
from ..control.lcp import TOL as _LCP_TOL
from ..control.lcp import _max_iter, _no_bounds, _solve_checked, solve_lcp

__all__ = ["BeamState", "Inputs", "StepResult", "FEModel", "CatheterSim", "Linearisation", "ModelError"]

_D3 = np.arange(3)
_ROUND_OFF_MARGIN = 2.0  # FEModel._round_off_floor: the floor is twice the bound derived there


_NO_VEC = np.zeros(0)
_NO_ROWS = np.zeros((0, 0))
# the cable tangent of Cables.evaluate(..., into_band=True) when no cable is tensioned
_NO_KC = (np.zeros((0, 0, 3)), np.zeros((0, 0, 3)), np.zeros((0, 0)), np.zeros(0), np.zeros((0, 0)),
          np.zeros((0, 0), dtype=np.bool_), False)
_NO_ROT = np.zeros((0, 2, 3))
_NO_TAN = np.zeros((0, 3))
_NO_D = np.zeros((0, 3))
_NO_Z = np.zeros((0, 0))
_NO_ORDER = np.zeros(0, np.int64)
_NO_ROT_TERMS = (np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 6, 3)))
_E = Contacts.empty()
_NO_FRICTION_CONTACTS = np.zeros(0, dtype=int)   # ConstraintSpace's default without friction
# _linearise_kernel's arguments after the cables' without contacts, tangential or prescribed rows
_NO_CONTACT_ARGS = (_E.element, _E.weight, _E.normal, _E.rot, _E.gap, _E.compliance, _E.xi, _E.sample, _E.source,
                    _E.s, _E.radius, _NO_VEC, _NO_TUBE, _NO_PIECES, _NO_TAN, _NO_ROWS, _NO_VEC, _NO_ORDER, _NO_D)


class ModelError(ValueError):
    """Invalid input to the FE model (non-finite values, wrong shapes, out of bounds)."""


@dataclass
class BeamState:
    """Configuration of the chain: node positions (N,3) m, frames (N,3,3), insertion (m)."""

    p: np.ndarray
    R: np.ndarray
    insertion: float = 0.0
    lam_a: np.ndarray | None = None  # last solved cable tensions (N): tangent estimate only
    lam_c_sample: np.ndarray | None = None  # last contact force per sample point (N): tangent hint
    lam_t_sample: np.ndarray | None = None  # last friction force per sample (n_samples, 3) N, world: warm start
    # Tendon-sheath friction: each cable's span tensions (N - 1, a), N, after the last step;
    # the capstan stick band holds them and their slope is the direction of the last motion
    # (fem/cables.py). None: no friction, or no step yet.
    cable_profile: np.ndarray | None = None
    # With friction: (2, a) the direction of each cable's last motion (+1 pulled, -1 paid
    # out, 0 none yet) and the furthest commanded displacement (m) reached that way, or the
    # last given tension (N), of a time step.
    cable_motion: np.ndarray | None = None

    def copy(self) -> "BeamState":
        return BeamState(self.p.copy(), self.R.copy(), float(self.insertion),
                         None if self.lam_a is None else self.lam_a.copy(),
                         None if self.lam_c_sample is None else self.lam_c_sample.copy(),
                         None if self.lam_t_sample is None else self.lam_t_sample.copy(),
                         None if self.cable_profile is None else self.cable_profile.copy(),
                         None if self.cable_motion is None else self.cable_motion.copy())

    def to_vector(self) -> np.ndarray:
        """Flat vector [insertion, p (3N), R (9N)] for a Drake discrete state."""
        return np.concatenate([[self.insertion], self.p.ravel(), self.R.ravel()])

    @classmethod
    def from_vector(cls, v: np.ndarray, n_nodes: int) -> "BeamState":
        v = np.asarray(v, float)
        p = v[1:1 + 3 * n_nodes].reshape(n_nodes, 3).copy()
        R = v[1 + 3 * n_nodes:1 + 12 * n_nodes].reshape(n_nodes, 3, 3).copy()
        return cls(p, R, float(v[0]))


@dataclass
class Inputs:
    """What drives one step. Forces in N, moments in N m, lengths in m, world frame.

    Give at most one of ``cable_tensions`` (forces imposed) and ``cable_displacements``
    (position-controlled cables: they only pull, so a cable whose path is shorter than
    its commanded length goes slack). ``prescribed_tip`` = (D (k,3), values (k,)) imposes
    D @ tip = values with bilateral reactions (e.g. a tip pushed to a position).
    """

    insertion: float | None = None
    cable_tensions: np.ndarray | None = None
    cable_displacements: np.ndarray | None = None
    tip_force: np.ndarray | None = None
    tip_moment: np.ndarray | None = None
    prescribed_tip: tuple[np.ndarray, np.ndarray] | None = None


@dataclass
class StepResult:
    """Outcome of :meth:`FEModel.step` or :meth:`FEModel.solve`."""

    state: BeamState
    converged: bool
    iterations: int
    residual: float                 # max out-of-balance nodal force or moment (N, N m)
    correction: float               # max |dx| of the last linear solve (m or rad)
    lam_a: np.ndarray               # cable tensions (N)
    lam_c: np.ndarray               # contact forces (N)
    lam_tip: np.ndarray             # reactions of prescribed tip rows (N)
    contacts: Contacts
    constraint_space: ConstraintSpace
    complementarity: float          # max |lam_i * delta_i| over unilateral rows (N m)
    complementarity_rel: float      # the same / (max|lam| * max(|W lam|, |delta_free|))
    status: str = "ok"
    time_s: float = 0.0
    # Contact friction (environments with mu > 0; empty / zero otherwise):
    lam_t: np.ndarray = None               # (n_t,) forces on the tangential rows (N), 2 per frictional contact
    contact_tangential: np.ndarray = None  # (n_c, 3) friction force on the catheter per contact (N, world)
    contact_mode: np.ndarray = None        # (n_c,) -1 frictionless, 0 separated, 1 stick, 2 slip
    friction_residual: float = 0.0         # cone/complementarity residual (control.friction), 0 without friction

    @property
    def tip(self) -> np.ndarray:
        lam = [self.lam_a, self.lam_c] if self.lam_t is None else [self.lam_a, self.lam_c, self.lam_t]
        return self.constraint_space.delta_free[:3] + self.constraint_space.W[:3] @ np.concatenate(lam)


@dataclass
class _Linearisation:
    K: BandedCholesky
    f: np.ndarray          # f_ext + F(x) on the free DOFs
    Z: np.ndarray          # (n_free, 1 + m) [L^-1 f | L^-1 H^T in ``order``] (K = L L^T)
    order: np.ndarray      # (m,) the rows in the order of Z's columns
    H: np.ndarray          # (m, n_free) rows [e, a, c, b]
    first: np.ndarray      # (m,) first free DOF where each row may be non-zero
    delta: np.ndarray      # (m,) row values at x
    n_e: int
    n_a: int
    n_c: int
    n_b: int
    contacts: Contacts
    Rm: np.ndarray         # element mid frames at x (ne, 3, 3)
    Wfull: np.ndarray      # (m, m) H K^-1 H^T + the environment's compliance on the contact rows
    dfree: np.ndarray      # (m,) delta + H dx_free
    n_t: int = 0                   # tangential rows (after the contacts, before the prescribed tip)
    friction_sel: np.ndarray | None = None  # (n_t / 2,) contacts with mu > 0
    friction_mu: np.ndarray | None = None   # (n_t / 2,) their coefficients
    tangents: np.ndarray | None = None      # (n_t / 2, 2, 3) their tangent bases
    friction_mode: np.ndarray | None = None  # set by FEModel._forces: per frictional contact
    friction_residual: float = 0.0
    cable_friction: CableFriction | None = None  # wrap angles and held profile (cables with friction)

    def increment(self, lam_rows: np.ndarray) -> np.ndarray:
        """dx = dx_free + K^-1 H^T lam for the forces ``lam_rows`` (m,) on all rows (N)."""
        return _increment_kernel(self.K._c, self.Z, self.order, lam_rows)


@dataclass
class Linearisation:
    """Public handle on one linearisation: the state it was taken at and its constraint space."""

    state: BeamState
    _lin: _Linearisation
    constraint_space: ConstraintSpace

    @property
    def contacts(self) -> Contacts:
        return self._lin.contacts


class FEModel:
    """The catheter FE model: constant data (sections, cables, environment) and the solvers.

    Build it from files with :meth:`from_files` or from a :class:`CatheterSpec`; or
    directly from :class:`Sections` for reference beams (tests).
    """

    def __init__(self, sections: Sections, cables: Cables | None = None, environment=None,
                 tip_offset: float = 0.0, gravity=None, base_position=(0.0, 0.0, 0.0),
                 insertion_axis=(1.0, 0.0, 0.0), base_rotation: np.ndarray | None = None,
                 contact_samples_per_element: int = 3, contact_margin: float = 3e-4,
                 geometric_stiffness: bool = True, spec: CatheterSpec | None = None,
                 friction_on_surface: bool = False):
        ensure_compiled()   # the first run after an install: every kernel, in parallel processes
        self.sections = sections
        self.spec = spec
        self.n_nodes = len(sections.L0) + 1
        self.L0 = sections.L0
        self.C_gamma = effective_shear(sections.C_gamma, sections.C_kappa, sections.L0)
        self.C_kappa = sections.C_kappa
        self.cables = cables if cables is not None else Cables(self.n_nodes, [], np.zeros((0, 3)))
        self.environment = environment
        self.tip_offset = float(tip_offset)
        self.axis = np.asarray(insertion_axis, float) / np.linalg.norm(insertion_axis)
        self.base_position = np.asarray(base_position, float)
        self.base_rotation = _frame_along(self.axis) if base_rotation is None else np.asarray(base_rotation, float)
        self.geometric_stiffness = geometric_stiffness
        self.friction_on_surface = bool(friction_on_surface)  # see Contacts.tangential_rows_into
        self._assembler = BandAssembler(self.n_nodes)
        self._arc = np.concatenate([[0.0], np.cumsum(self.L0)])[:, None]   # (N, 1) rest arc length of each node (m)
        self._length = float(self.L0.sum())
        self._cable_first = 6 * np.array([r[0] for r in self.cables.routes], int)  # first DOF of each cable row
        self.sampler = ContactSampler(self.n_nodes, sections.radius, sections.L0,
                                      contact_samples_per_element, contact_margin)
        # Lumped nodal loads from gravity.
        self.f_gravity = np.zeros((self.n_nodes, 6))
        if gravity is not None:
            g = np.asarray(gravity, float)
            self.f_gravity[:-1, :3] += 0.5 * sections.mass[:, None] * g
            self.f_gravity[1:, :3] += 0.5 * sections.mass[:, None] * g
        rest = self.rest_state(0.0)
        self.cables.set_reference(rest.p, rest.R)
        # The residual's round-off bound (see _round_off_floor), per unit of coordinate size.
        eps = np.finfo(float).eps
        # (margin, force, moment, bending) coefficients of :meth:`_round_off_floor`
        self._floors = (float(_ROUND_OFF_MARGIN), 2 * eps * float(np.max(self.C_gamma / self.L0[:, None])),
                        eps * float(np.max(self.C_gamma)), 4 * eps * float(np.max(self.C_kappa / self.L0[:, None])))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_spec(cls, spec: CatheterSpec, environment=None, **kw) -> "FEModel":
        kw.setdefault("contact_samples_per_element", spec.contact_samples_per_element)
        kw.setdefault("contact_margin", spec.contact_margin)
        return cls(Sections.from_spec(spec), Cables.from_spec(spec), environment, spec.tip_offset,
                   spec.gravity, spec.base_position, spec.insertion_axis, spec=spec, **kw)

    @classmethod
    def from_files(cls, catheter: str | Path, environment: str | Path | None = None, **kw) -> "FEModel":
        """Load a catheter YAML file and, optionally, an environment YAML file."""
        env = None
        if environment is not None:
            from ..geometry.environment import load_environment
            env = load_environment(environment)
        return cls.from_spec(load_catheter(catheter), env, **kw)

    @property
    def n_cables(self) -> int:
        return self.cables.count

    @property
    def length(self) -> float:
        """Rest length of the catheter (m)."""
        return self._length

    def base_pose(self, insertion: float) -> tuple[np.ndarray, np.ndarray]:
        """World position and frame of the clamped base node for an insertion (m)."""
        # (in Python floats: the same products and sums as numpy's, 1.0 against 1.3 us)
        b, a, s = self.base_position.tolist(), self.axis.tolist(), float(insertion)
        return np.array([b[0] + s * a[0], b[1] + s * a[1], b[2] + s * a[2]]), self.base_rotation

    def rest_state(self, insertion: float = 0.0) -> BeamState:
        """The straight, unloaded catheter along the insertion axis."""
        p0, R0 = self.base_pose(insertion)
        p = p0 + self._arc * R0[:, 0]
        R = np.empty((self.n_nodes, 3, 3))
        R[:] = R0
        return BeamState(p, R, float(insertion))

    # ------------------------------------------------------------------ read-outs
    # ------------------------------------------------------------------ flat state (Drake)
    @property
    def state_vector_size(self) -> int:
        """Length of :meth:`state_vector`: [insertion, p (3N), R (9N), lam_a hint (a),
        lam_c hint per contact sample, and with cable friction the span tensions (N - 1) a
        and the cables' last motion 2 a]."""
        return 1 + 12 * self.n_nodes + self.n_cables + self.sampler.n_samples + self._profile_size

    @property
    def _profile_size(self) -> int:
        return (self.n_nodes + 1) * self.n_cables if self.cables.has_friction else 0

    def state_vector(self, state: BeamState) -> np.ndarray:
        """The state and its tangent hints as one flat vector (for a Drake discrete state)."""
        la = np.zeros(self.n_cables) if state.lam_a is None else state.lam_a
        lc = np.zeros(self.sampler.n_samples) if state.lam_c_sample is None else state.lam_c_sample
        if not self._profile_size:
            return np.concatenate([state.to_vector(), la, lc])
        a = self.n_cables
        cp = np.zeros((self.n_nodes - 1) * a) if state.cable_profile is None else np.ravel(state.cable_profile)
        cm = np.zeros(2 * a) if state.cable_motion is None else np.ravel(state.cable_motion)
        return np.concatenate([state.to_vector(), la, lc, cp, cm])

    def state_from_vector(self, v: np.ndarray) -> BeamState:
        v = np.asarray(v, float)
        nb = 1 + 12 * self.n_nodes
        s = BeamState.from_vector(v[:nb], self.n_nodes)
        s.lam_a = np.array(v[nb:nb + self.n_cables])
        o = nb + self.n_cables + self.sampler.n_samples
        s.lam_c_sample = np.array(v[nb + self.n_cables:o])
        if self._profile_size:
            n = (self.n_nodes - 1) * self.n_cables
            s.cable_profile = np.array(v[o:o + n]).reshape(self.n_nodes - 1, self.n_cables)
            s.cable_motion = np.array(v[o + n:o + self._profile_size]).reshape(2, self.n_cables)
        return s

    def tip_position(self, state: BeamState) -> np.ndarray:
        return state.p[-1] + state.R[-1][:, 0] * self.tip_offset

    def energy(self, state: BeamState) -> float:
        return float(element_terms(state.p, state.R, self.L0, self.C_gamma, self.C_kappa, tangent=False).energy.sum())

    def strains(self, state: BeamState) -> np.ndarray:
        """(ne, 6) material strains [Gamma, kappa] of every element."""
        return element_terms(state.p, state.R, self.L0, self.C_gamma, self.C_kappa, tangent=False).strain

    def cable_displacements(self, state: BeamState) -> np.ndarray:
        return self.cables.evaluate(state.p, state.R)[0]  # delta_a = L0 - L(x)

    def detect_contacts(self, state: BeamState) -> Contacts:
        return self.sampler.detect(state.p, self.environment, state.R)

    # ------------------------------------------------------------------ core
    def _check_inputs(self, state: BeamState, inputs: Inputs) -> None:
        if not (_all_finite(np.asarray(state.p, float).ravel(), np.asarray(state.R, float).ravel())
                and _finite(state.insertion)):
            raise ModelError("BeamState: node positions, frames or insertion are not finite")
        if inputs.cable_tensions is None and inputs.cable_displacements is None and inputs.tip_force is None \
                and inputs.tip_moment is None and inputs.prescribed_tip is None:   # (a controller's step)
            if inputs.insertion is not None and not _finite(inputs.insertion):
                raise ModelError(f"Inputs.insertion = {np.asarray(inputs.insertion, float).tolist()}: must be finite")
            return

        def finite(name, v, shape=None):
            if v is None:
                return
            if shape is None and isinstance(v, float):   # (a number: math.isfinite, no array)
                if not math.isfinite(v):
                    raise ModelError(f"Inputs.{name} = {v}: must be finite")
                return
            a = np.asarray(v, float)
            if shape is not None and a.shape != shape:
                raise ModelError(f"Inputs.{name}: expected shape {shape}, got {a.shape}")
            if not (all(map(math.isfinite, a.ravel().tolist())) if a.size <= 6 else np.isfinite(a).all()):
                raise ModelError(f"Inputs.{name} = {a.tolist()}: must be finite")
        finite("insertion", inputs.insertion)
        finite("cable_tensions", inputs.cable_tensions, (self.n_cables,))
        finite("cable_displacements", inputs.cable_displacements, (self.n_cables,))
        finite("tip_force", inputs.tip_force, (3,))
        finite("tip_moment", inputs.tip_moment, (3,))
        if inputs.cable_tensions is not None and inputs.cable_displacements is not None:
            raise ModelError("Inputs: give cable_tensions or cable_displacements, not both")
        if inputs.cable_tensions is not None:
            T = np.asarray(inputs.cable_tensions, float)
            bad = np.nonzero((T < 0) | (T > self.cables.max_tension))[0]
            if len(bad):
                k = bad[0]
                raise ModelError(f"Inputs.cable_tensions[{k}] ({self.cables.names[k]}) = {T[k]:g} N: "
                                 f"must be in [0, {self.cables.max_tension[k]:g}] (cables only pull)")
        if inputs.prescribed_tip is not None:
            D, v = inputs.prescribed_tip
            D = np.atleast_2d(np.asarray(D, float))
            finite("prescribed_tip[0]", D, (D.shape[0], 3))
            finite("prescribed_tip[1]", v, (D.shape[0],))
            if D.shape[0] > 3 or np.linalg.matrix_rank(D) < D.shape[0]:
                raise ModelError(f"Inputs.prescribed_tip = {D.tolist()}: its rows are linearly dependent "
                                 "(singular bilateral constraint)")

    def _effector_block(self, state: BeamState) -> np.ndarray:
        """d tip / d [p, theta] of the last node (3, 6): [I, -[R e_x offset]x]."""
        He = np.zeros((3, 6))
        He[_D3, _D3] = 1.0
        if self.tip_offset:
            He[:, 3:] = -so3.hat(state.R[-1][:, 0] * self.tip_offset)
        return He

    def _external(self, state: BeamState, inputs: Inputs) -> np.ndarray:
        f = self.f_gravity.copy()
        if inputs.tip_force is not None:
            F = np.asarray(inputs.tip_force, float)
            f[-1, :3] += F
            if self.tip_offset:  # the moment of the force about the last node
                f[-1, 3:] += np.cross(state.R[-1][:, 0] * self.tip_offset, F)
        if inputs.tip_moment is not None:
            f[-1, 3:] += np.asarray(inputs.tip_moment, float)
        return f.reshape(-1)

    def _linearise(self, state: BeamState, inputs: Inputs, with_contacts: bool = True,
                   rot=None, anchor: BeamState | None = None, held: np.ndarray | None = None) -> _Linearisation:
        """Steps 1-4 of the module docstring at ``state``: contact detection and the cable
        pass (one compiled call each), then everything else in :func:`_linearise_kernel`.
        With ``anchor`` (the step's start) contacts whose source has a Coulomb coefficient
        > 0 gain two tangential rows each, their values the tangential displacement of the
        material point since the anchor. ``held``: the cables' held span tensions with
        tendon-sheath friction (default ``state.cable_profile``)."""
        p, R = state.p, state.R
        # (_E: the shared empty contacts, as detect's for no environment: no entries to change)
        contacts = self.sampler.detect(p, self.environment, R) if with_contacts and self.environment is not None \
            else _E
        N = self.n_nodes
        T = None
        fr = None
        f_ext = self._external(state, inputs)
        if self.n_cables:
            T = inputs.cable_tensions if inputs.cable_tensions is not None else state.lam_a
            if self.cables.has_friction:
                # The profile at the actuator tensions given, or the last ones; the slope row
                # for tensions changing the way the inputs ask (a drive pulling or paying out
                # the cable beyond where it is, or a given tension above or below the last).
                fr = CableFriction()
                last = np.zeros(self.n_cables) if state.lam_a is None else np.asarray(state.lam_a, float)
                T = last if T is None else np.asarray(T, float)
                if inputs.cable_displacements is not None:
                    sense = np.asarray(inputs.cable_displacements, float) + self.cables.lengths(p, R) \
                        - self.cables.L0
                else:
                    sense = T - last
                da, Ha, Kc = self.cables.evaluate(p, R, T, state.cable_profile if held is None else held, fr, sense,
                                                  into_band=True)
                if not self.geometric_stiffness:
                    Kc = None
                # The cables' loads are T Hs^T = T H^T + (their part that holds whatever T does).
                f_ext = f_ext + (fr.secant - Ha).T @ T
            else:
                da, Ha, Kc = self.cables.evaluate(p, R, T if self.geometric_stiffness else None, into_band=True)
        else:
            da, Ha, Kc = _NO_VEC, _NO_ROWS, None
        n_c = contacts.count
        env = self.environment
        curv = self.geometric_stiffness and n_c and state.lam_c_sample is not None \
            and env is not None and env.tube is not None
        lam_s = np.ascontiguousarray(state.lam_c_sample, dtype=float) if curv else _NO_VEC
        D = _NO_D if inputs.prescribed_tip is None else \
            np.ascontiguousarray(np.atleast_2d(np.asarray(inputs.prescribed_tip[0], float)))
        tube = env.tube_data if curv else _NO_TUBE
        tab = env.tube_tables if curv else _NO_PIECES
        sel = None
        if anchor is not None and n_c and env.frictional:
            sel = np.flatnonzero(env.friction[contacts.source] > 0.0)
        if sel is not None and len(sel):
            n_t = 2 * len(sel)
            tangents = contacts.tangent_basis(p)[sel]
            Ht = np.zeros((n_t, 6 * N))
            dt = contacts.tangential_rows_into(Ht, sel, tangents, p, R, anchor.p, anchor.R, self.L0,
                                               self.friction_on_surface)
            t_first = np.repeat(6 * contacts.element[sel], 2)
        else:
            n_t, Ht, dt, t_first = 0, _NO_ROWS, _NO_VEC, _NO_ORDER
        out = _linearise_kernel(
            np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(R, dtype=float),
            *(_NO_ROT_TERMS if rot is None else rot), rot is not None, _SERIES, _SERIES_MAX,
            self.L0, self.C_gamma, self.C_kappa, self.geometric_stiffness, _NO_KC if Kc is None else Kc,
            f_ext, self.tip_offset, np.ascontiguousarray(Ha), da, self._cable_first,
            contacts.element, contacts.xi if contacts.weight is None else contacts.weight, contacts.normal,
            _NO_ROT if contacts.rot is None else contacts.rot, contacts.gap, contacts.compliance,
            contacts.xi, contacts.sample, contacts.source, contacts.s if contacts.s is not None else _NO_VEC,
            contacts.radius, lam_s, tube, tab, contacts.tube_tangents(env, lam_s) if curv else _NO_TAN,
            Ht, dt, t_first, D)
        info, c, f, Z, order, H, first, delta, W, dfree, Rm = out
        if info < 0:
            raise NotPositiveDefinite(f"stiffness matrix is not positive definite (pivot at DOF {-info - 1})")
        if info > 0 and not self.geometric_stiffness:
            raise NotPositiveDefinite(f"stiffness matrix is not positive definite (pivot at DOF {info - 1})")
        lin = _Linearisation(BandedCholesky.from_factor(c), f, Z, order, H, first, delta, 3, self.n_cables, n_c,
                             D.shape[0], contacts, Rm, W, dfree, cable_friction=fr)
        if fr is not None:
            # W keeps the slope row Hd_a (symmetric); the exact linearisation of delta_a is
            # H_a. Its part at the tensions T the rows were built with goes into the row's
            # value: delta_free = delta + H_a (dx_free + K^-1 Hd_a^T T) + Hd_a (...)(lam - T),
            # exact for a slack cable and at a fixed point (lam = T, dx = 0).
            a = self.n_cables
            Hx = self.cables.evaluate(p, R)[1][:, 6:] - H[3:3 + a]
            lam_rows = np.zeros(len(order))
            lam_rows[3:3 + a] = T
            corr = Hx @ lin.increment(lam_rows)
            delta[3:3 + a] += corr
            dfree[3:3 + a] += corr
        if n_t:
            lin.n_t, lin.friction_sel, lin.tangents = n_t, sel, tangents
            lin.friction_mu = env.friction[contacts.source[sel]]
        return lin

    def linearise(self, state: BeamState, inputs: Inputs | None = None,
                  anchor: BeamState | None = None) -> "Linearisation":
        """One linearisation at ``state`` (insertion from ``inputs`` applied), for controllers.

        Returns the constraint space (``.constraint_space``: W, delta_free, contacts) and what
        :meth:`apply` needs to move the model with forces chosen elsewhere (e.g. by the FEM
        controller). The state passed in is not modified. With ``anchor`` (the step's start,
        usually ``state``) contacts with friction get their tangential rows, as in
        :meth:`constraint_space`.
        """
        inputs = inputs or Inputs()
        self._check_inputs(state, inputs)
        s = self._with_insertion(state, inputs)
        lin = self._linearise(s, inputs, anchor=anchor, held=self._sliding(s, inputs)[0])  # a time step's profile
        return Linearisation(s, lin, self._constraint_space(lin))

    def apply(self, lin: "Linearisation", lam_a: np.ndarray, lam_c: np.ndarray,
              lam_t: np.ndarray | None = None) -> BeamState:
        """New state dx = dx_free + K^-1 H^T lambda for the forces ``lam_a`` (N), ``lam_c`` (N)
        and, when ``lin`` has tangential rows, ``lam_t`` (N; zero if None) on the rows of
        ``lin`` (eq. 8)."""
        return self._apply(lin, lam_a, lam_c, lam_t)[0]

    def _apply(self, lin: "Linearisation", lam_a, lam_c, lam_t=None, shift: np.ndarray | None = None):
        """:meth:`apply`, and with ``shift`` (3,) m the largest displacement of nodes 1..
        beyond that rigid shift (m; else 0): (new state, that displacement)."""
        L = lin._lin
        n_a, n_c, n_t = L.n_a, L.n_c, L.n_t
        lam_a = np.asarray(lam_a, float).reshape(-1)
        lam_c = np.asarray(lam_c, float).reshape(-1)
        lam_t = _NO_VEC if lam_t is None and not n_t else np.asarray(
            np.zeros(n_t) if lam_t is None else lam_t, float).reshape(-1)
        if lam_a.shape[0] != n_a or lam_c.shape[0] != n_c or lam_t.shape[0] != n_t:
            raise ModelError(f"apply: expected lam_a ({n_a},), lam_c ({n_c},) and lam_t "
                             f"({n_t},), got {lam_a.shape}, {lam_c.shape} and {lam_t.shape}")
        lam = np.concatenate((lam_a, lam_c, lam_t))
        if not np.isfinite(lam).all():
            raise ModelError("apply: forces must be finite")
        new, _, _, d_max = self._update(lin.state, L, lam, shift=shift)
        if not np.isfinite(new.p).all():
            raise FloatingPointError("FE update produced non-finite positions; state left unchanged")
        return new, d_max

    def constraint_space(self, state: BeamState, inputs: Inputs | None = None,
                         anchor: BeamState | None = None) -> ConstraintSpace:
        """W and delta_free at ``state`` (eqs. 5-7), without solving for the forces. With
        ``anchor`` (the step's start; ``state`` itself for a step from it) the contacts with
        friction get their tangential rows (displacement of the material point since it)."""
        inputs = inputs or Inputs()
        self._check_inputs(state, inputs)
        state = self._with_insertion(state, inputs)
        return self._constraint_space(self._linearise(state, inputs, anchor=anchor))

    @staticmethod
    def _constraint_space(lin: _Linearisation) -> ConstraintSpace:
        m = lin.n_e + lin.n_a + lin.n_c + lin.n_t
        W = lin.Wfull[:m, lin.n_e:m]
        dfree = lin.dfree[:m].copy()
        c = lin.contacts
        if not lin.n_t:   # (the shared empty friction arrays: no entries to change)
            return ConstraintSpace(W.copy(), dfree, lin.n_e, lin.n_a, lin.n_c, c.point, c.normal,
                                   c.surface_point, c.source, 0, _NO_FRICTION_CONTACTS, _NO_ROT)
        return ConstraintSpace(W.copy(), dfree, lin.n_e, lin.n_a, lin.n_c, c.point, c.normal,
                               c.surface_point, c.source, lin.n_t, lin.friction_sel, lin.tangents)

    def _with_insertion(self, state: BeamState, inputs: Inputs) -> BeamState:
        ins = state.insertion if inputs.insertion is None else float(inputs.insertion)
        p0, R0 = self.base_pose(ins)
        if ins == state.insertion and state.p[0].tolist() == p0.tolist():
            return state
        s = state.copy()
        s.p[0] = p0
        s.R[0] = R0
        s.insertion = ins
        return s

    def warm_start_forces(self, state: BeamState, lin: "Linearisation") -> np.ndarray | None:
        """The last step's forces of ``state`` mapped onto the rows of ``lin`` (N), as the
        model's own solves warm-start: [lam_a (n_a,) | lam_c (n_c,) at each contact's sample
        | lam_t (n_t,), each frictional contact's sample force on this linearisation's two
        tangents (world frame -> tangent components) | zeros (n_b,) for the prescribed-tip
        rows]; zeros where the state has no such force; None when it has none at all."""
        return self._warm_start(state, lin._lin)

    @staticmethod
    def _warm_start(state: BeamState, lin: _Linearisation) -> np.ndarray | None:
        """Last step's forces on the current rows: in a stepping loop the active set rarely changes."""
        if state.lam_a is None and state.lam_c_sample is None:
            return None
        la = state.lam_a if state.lam_a is not None and len(state.lam_a) == lin.n_a else np.zeros(lin.n_a)
        lc = state.lam_c_sample[lin.contacts.sample] if state.lam_c_sample is not None and lin.n_c else np.zeros(lin.n_c)
        if not lin.n_t:
            return np.concatenate([la, lc, np.zeros(lin.n_b)])
        lt = np.zeros(lin.n_t)
        if state.lam_t_sample is not None:
            ft = state.lam_t_sample[lin.contacts.sample[lin.friction_sel]]
            lt = np.einsum("kj,kij->ki", ft, lin.tangents).reshape(-1)
        return np.concatenate([la, lc, lt, np.zeros(lin.n_b)])

    def _forces(self, lin: _Linearisation, inputs: Inputs, lam0: np.ndarray | None = None):
        """Solve for [lam_a, lam_c, lam_t, lam_b]; returns lam, complementarity (abs, rel), status.

        The rows are contiguous by kind: the cables [0, n_a), fixed (given tensions, or none:
        no tension) or position-controlled (unilateral with the contacts, target the
        commanded displacement); the contacts, then their tangential rows (solved with the
        unilateral ones by the friction solver), up to b; the prescribed tip's bilateral rows
        [b, m), eliminated first."""
        n_a, n_c, n_b, n_t = lin.n_a, lin.n_c, lin.n_b, lin.n_t
        if n_a + n_c + n_b == 0:
            return np.zeros(0), 0.0, 0.0, "ok"
        e = lin.n_e
        m = n_a + n_c + n_t + n_b
        b = m - n_b     # the first bilateral row
        W = lin.Wfull[e:e + m, e:e + m]
        q = lin.dfree[e:e + m].copy()
        lam = np.zeros(m)
        u = n_a         # the first unilateral row: after the cables when they are fixed
        if n_a:
            if inputs.cable_tensions is not None:
                lam[:n_a] = inputs.cable_tensions
            elif inputs.cable_displacements is not None:
                q[:n_a] -= inputs.cable_displacements
                u = 0
        if n_b:
            q[b:] -= inputs.prescribed_tip[1]
        if u:
            q += W[:, :u] @ lam[:u]
        status = "ok"
        if n_b:
            try:
                S = np.linalg.solve(W[b:, b:], np.column_stack([W[b:, u:b], q[b:]]))
            except np.linalg.LinAlgError as err:
                raise ModelError("Inputs.prescribed_tip: its rows are linearly dependent "
                                 "(singular bilateral constraint)") from err
            Wu = W[u:b, u:b] - W[u:b, b:] @ S[:, :-1]
            qu = q[u:b] - W[u:b, b:] @ S[:, -1]
        else:
            Wu, qu = W[u:b, u:b], q[u:b]
        comp = comp_rel = 0.0
        if b > u and n_t:
            lam[u:b], comp, comp_rel, status = self._friction_forces(lin, np.arange(u, b), Wu, qu, lam0)
        elif b > u:
            Ws, n = 0.5 * (Wu + Wu.T), b - u
            l0 = lam0[u:b] if lam0 is not None else None
            if _all_finite(Ws.reshape(-1), qu) and (l0 is None or _all_finite(l0, _NO_VEC)):
                # (what solve_lcp would check, passed: its solve without the checks)
                res = _solve_checked(Ws, qu, _no_bounds(n), None, _LCP_TOL, l0, _max_iter(n), time.perf_counter())
            else:
                res = solve_lcp(Ws, qu, lam0=l0)   # (raises on the non-finite entries)
            lam[u:b] = res.lam
            if not res.status.startswith("solved"):
                status = f"lcp {res.status}"
            comp, comp_rel = res.residual.comp_abs, res.residual.comp_rel
        if n_b:
            lam[b:] = -(S[:, -1] + S[:, :-1] @ lam[u:b])
        return lam, comp, comp_rel, status

    @staticmethod
    def _friction_forces(lin: _Linearisation, U: np.ndarray, Wu: np.ndarray, qu: np.ndarray,
                         lam0: np.ndarray | None):
        """The unilateral and tangential rows ``U`` (indices into [a, c, t, b]) as blocks of
        the friction solver (a cable or frictionless contact: one row; a frictional contact:
        [normal, t1, t2]). Returns their forces (in the order of U), the normal rows'
        largest complementarity product (N m), the friction residual and the status; the
        modes and residual are also kept on ``lin``."""
        n_a, n_c = lin.n_a, lin.n_c
        pos = np.full(n_a + n_c + lin.n_t + lin.n_b, -1)
        pos[U] = np.arange(len(U))
        fric = np.full(n_c, -1)
        fric[lin.friction_sel] = np.arange(len(lin.friction_sel))
        order, ptr, mu = [], [0], []
        for i in U[U < n_a]:
            order.append(pos[i])
            ptr.append(len(order))
            mu.append(0.0)
        for j in range(n_c):
            order.append(pos[n_a + j])
            f = fric[j]
            if f >= 0:
                order += [pos[n_a + n_c + 2 * f], pos[n_a + n_c + 2 * f + 1]]
                mu.append(lin.friction_mu[f])
            else:
                mu.append(0.0)
            ptr.append(len(order))
        order = np.asarray(order)
        Wp = Wu[np.ix_(order, order)]
        Wp = 0.5 * (Wp + Wp.T)
        qp = qu[order]
        heads = np.asarray(ptr[:-1])
        if lam0 is None:  # cold: start from the frictionless solution (exact pivoting on the normal rows)
            start = np.zeros(len(order))
            start[heads] = solve_lcp(Wp[np.ix_(heads, heads)], qp[heads]).lam
        else:
            start = lam0[U][order]
        res = solve_friction(Wp, qp, np.asarray(ptr), np.asarray(mu), start)
        out = np.empty(len(U))
        out[order] = res.lam
        comp = float(np.max(np.abs(res.lam[heads] * res.w[heads]))) if len(heads) else 0.0
        blocks = np.arange(len(heads))[-n_c:] if n_c else np.zeros(0, int)
        lin.friction_mode = res.mode[blocks][lin.friction_sel]
        lin.friction_residual = res.residual
        status = "ok" if res.status == "solved" else f"friction {res.status}"
        return out, comp, res.residual, status

    def _update(self, state: BeamState, lin: _Linearisation, lam: np.ndarray,
                max_rotation: float = np.inf, consistent: bool = False,
                shift: np.ndarray | None = None) -> tuple[BeamState, float, tuple | None, float]:
        """New state, the largest correction, (for a chord-consistent update) the new
        frames' :func:`~.beam.rotation_terms` for the next linearisation, else None, and,
        with ``shift`` (3,) m, the largest displacement of nodes 1.. beyond that rigid
        shift (m; else 0). One compiled call (:func:`_update_kernel`) but for the
        chord-consistent positions and friction's hints."""
        n_a, n_c = lin.n_a, lin.n_c
        lam = np.ascontiguousarray(lam, dtype=float)
        if lam.shape != (lin.order.shape[0] - lin.n_e,):
            raise ModelError(f"FE update: forces on the {lin.order.shape[0] - lin.n_e} rows after the effector "
                             f"expected, got shape {lam.shape}")
        p, R, dx, rot, corr, lc, d_max = _update_kernel(
            lin.K._c, lin.Z, lin.order, lin.n_e, lam, n_a, n_c, float(max_rotation),
            np.ascontiguousarray(state.p, dtype=float), np.ascontiguousarray(state.R, dtype=float),
            np.ascontiguousarray(lin.contacts.sample, dtype=np.int64) if n_c else _NO_ORDER,
            self.sampler.n_samples if n_c else 0,
            _NO_VEC if shift is None else shift)
        new = BeamState(p, R, float(state.insertion),
                        np.array(lam[:n_a], float) if n_a else (None if state.lam_a is None else state.lam_a.copy()),
                        lc if n_c else None,
                        None if state.lam_t_sample is None else state.lam_t_sample.copy(),
                        None if state.cable_profile is None else state.cable_profile.copy(),
                        None if state.cable_motion is None else state.cable_motion.copy())
        rot_new = None
        if consistent and rot > 0.0 and n_c == 0 and lin.n_b == 0:
            new.p, rot_new = self._chord_consistent_positions(state, new, dx.reshape(-1, 6), lin.Rm)
        elif consistent:
            rot_new = rotation_terms(new.R)  # the next linearisation (or residual) needs them
        if n_a and lin.cable_friction is not None:
            new.cable_profile = self.cables.profile(lin.cable_friction, new.lam_a)
        if lin.n_t:
            new.lam_t_sample = np.zeros((self.sampler.n_samples, 3))
            np.add.at(new.lam_t_sample, lin.contacts.sample[lin.friction_sel], self._tangential_forces(lin, lam))
        return new, corr, rot_new, d_max

    def _sliding(self, state: BeamState, inputs: Inputs) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(held profile, motion) for a time step (one Newton step) with cable friction.

        An inextensible cable that the drive moves slides at every guide, so in a time step
        each cable's profile is the exponential of the direction of its last motion (held
        taken as 0 when pulled, inf when paid out): the stick band is crossed within the
        step in which the motion reverses (the tension jumps at constant displacement), and
        the profile is held while the cable does not move. The direction comes from the
        commands (displacements, or given tensions) between steps, not from the solved
        tensions, whose step-to-step zigzag in the one-Newton-step scheme would read as
        reversals. A drive's reversal counts once it has moved back by more than the cable's
        ``friction_play`` (m) from the furthest point reached (the cable's stretch across the
        band, which a real tendon takes up before its guides slip back; 0: at once).
        Returns (None, None) without friction."""
        if not self.cables.has_friction:
            return None, None
        a = self.n_cables
        last = np.zeros((2, a)) if state.cable_motion is None else np.array(state.cable_motion, float)
        d = last[0]
        if inputs.cable_displacements is not None:
            # The drive's reversal counts once it exceeds the cable's play from the last
            # extreme (last[1]: the furthest displacement reached in the current direction).
            cmd = np.asarray(inputs.cable_displacements, float)
            ext = last[1] if state.cable_motion is not None else self.cables.L0 - self.cables.lengths(state.p, state.R)
            play = self.cables.friction_play
            up = np.where(d >= 0, cmd > ext, cmd > ext + play)
            down = np.where(d < 0, cmd < ext, cmd < ext - play)
            direction = np.where(up, 1.0, np.where(down, -1.0, d))
            ext = np.where(up | down, cmd, ext)
        else:
            cmd = np.asarray(inputs.cable_tensions, float) if inputs.cable_tensions is not None else last[1]
            ref = last[1] if inputs.cable_tensions is None else (
                np.zeros(a) if state.lam_a is None else np.asarray(state.lam_a, float))
            direction = np.where(cmd > ref, 1.0, np.where(cmd < ref, -1.0, d))
            ext = cmd
        held = np.zeros((self.n_nodes - 1, a))
        held[:, direction < 0] = np.inf
        return held, np.vstack([direction, ext])

    def _chord_consistent_positions(self, old: BeamState, new: BeamState, dq: np.ndarray,
                                    Rm_old: np.ndarray | None = None) -> tuple[np.ndarray, tuple]:
        """Positions rebuilt from the new frames and each element's linearised chord.

        A Newton step adds dp linearly while rotations update exactly, so after a large
        rotation every chord is stretched by O(dtheta^2) and the next iterations are spent
        undoing huge axial forces. Here each element keeps its material-frame chord h =
        R_m^T d advanced by its linearised change dh = R_m^T dd + h x omega_m (first-order
        identical to the Newton step), and the chain is re-integrated from the base with the
        new mid frames. Used by :meth:`solve` for steps that
        have no contact or prescribed rows (whose linearised satisfaction it would perturb
        at second order; in the S-tube that cost convergence). ``Rm_old``: the old mid
        frames when known. Returns the positions and the new frames' rotation terms.
        """
        if Rm_old is None:
            Rm_old = mid_frames(old.R)
        rot_new = rotation_terms(new.R)
        return chord_consistent_positions(old.p, dq, Rm_old, new.R, rot_new), rot_new

    def _round_off_floor(self, state: BeamState) -> float:
        """Smallest out-of-balance nodal force or moment (N, N m) resolvable at ``state``.

        Node coordinates are stored to within half a unit in the last place, eps X / 2 with
        X the largest coordinate magnitude. An element's chord (two nodes) and so its strain
        then carry an error up to eps X / L0_e, its force an error C_gamma eps X / L0_e: the
        floor grows with the number of elements and with the distance from the origin. A
        node's residual is the difference of its two elements' forces: |df| <= 2 eps X
        max(C_gamma / L0). Moments: the element's half chord times that force error, summed
        over the two elements, eps X max(C_gamma), plus the frames' rounding (eps in each of
        two frames per element, two elements) in the bending moments, 4 eps max(C_kappa / L0).
        The floor is that bound times ``_ROUND_OFF_MARGIN`` (the force evaluation's own
        arithmetic adds a few eps of the resultants).
        """
        return _round_off_floor_kernel(np.ascontiguousarray(state.p, dtype=float), self._floors)

    def _residual(self, state: BeamState, inputs: Inputs, lin: _Linearisation, lam: np.ndarray,
                  rot=None) -> float:
        """Out-of-balance force at ``state`` with forces lam along the rows of ``lin`` re-evaluated there."""
        R = np.ascontiguousarray(state.R, dtype=float)
        f = _out_of_balance(np.ascontiguousarray(state.p, dtype=float), R, *(rotation_terms(R) if rot is None else rot),
                            self.L0, self.C_gamma, self.C_kappa, self._external(state, inputs))
        N = self.n_nodes
        if lin.n_a:
            fr = lin.cable_friction
            if fr is not None:
                fr2 = CableFriction()
                self.cables.evaluate(state.p, state.R, lam[:lin.n_a], fr.held, fr2)
                Ha = fr2.secant
            else:
                Ha = self.cables.displacement_and_jacobian(state.p, state.R)[1]
            f += Ha.T @ lam[:lin.n_a]
        if lin.n_c:
            f += lin.contacts.jacobian(N).T @ lam[lin.n_a:lin.n_a + lin.n_c]
        if lin.n_t:
            j = lin.n_e + lin.n_a + lin.n_c
            f[6:] += lin.H[j:j + lin.n_t].T @ lam[lin.n_a + lin.n_c:lin.n_a + lin.n_c + lin.n_t]
        if lin.n_b:
            D = np.atleast_2d(np.asarray(inputs.prescribed_tip[0], float))
            f[-6:] += (D @ self._effector_block(state)).T @ lam[lin.n_a + lin.n_c + lin.n_t:]
        return float(np.max(np.abs(f[6:])))

    def _shear_instability(self, state: BeamState) -> str:
        """``""``, or why the discretisation has no stable equilibrium at ``state``.

        An element's shear stiffness is the effective one (:func:`~.beam.effective_shear`),
        about 12 EI / L0^2 (N) for a slender rod. Under an axial force N above it, shearing
        the element by gamma lengthens its chord by L0 gamma^2 / 2 and releases
        N L0 gamma^2 / 2 of load potential for (12 EI / L0^2) L0 gamma^2 / 2 of energy: the
        straight element is unstable (its frame and chord part: zigzag), whatever the
        solver. Reported when the axial force of an element exceeds its smaller effective
        shear stiffness."""
        t = element_terms(state.p, state.R, self.L0, self.C_gamma, self.C_kappa, tangent=False)
        shear = np.minimum(self.C_gamma[:, 1], self.C_gamma[:, 2])
        over = t.n[:, 0] > shear
        if not np.any(over):
            return ""
        e = int(np.flatnonzero(over)[0])
        return (f": {int(over.sum())} elements carry an axial force above their effective shear stiffness "
                f"(element {e}: {t.n[e, 0]:.3g} N > {shear[e]:.3g} N, ~12 EI / L0^2), where the discretisation "
                f"is unstable in tension; the elements need L0 < sqrt(12 EI / N) for the axial force N they "
                f"carry at equilibrium")

    def _line_search(self, state: BeamState, inputs: Inputs, lin: _Linearisation, lam: np.ndarray, full,
                     max_rotation: float, U0: float | None = None, halvings: int = 20):
        """The Newton update ``full`` (the result of :meth:`_update`) or, when it does not
        lower the merit enough, a fraction of it (backtracking, Armijo 1e-4).

        Merit: the total potential with the external loads and the step's constraint forces
        (contacts, their friction, cables, prescribed rows: H^T lam) held as dead loads,
        phi(t) = U(x + t dx) - U(x) - t (f_ext + H^T lam) . dx (J; U the elastic energy):
        its slope at 0 is -dx . K dx < 0 for the positive definite K the step was solved
        with, and a step keeps the linearised constraints it was solved for (the
        constraint set is convex in dx). Decrease smaller than the energy's round-off
        (1e-12 |U| + 1e-12 |work|) counts as enough, so near the solution the full step is
        kept. A fraction t of the step is the update with its largest rotation t times
        the full one's. Not used with tendon-sheath friction (its loads are not the
        external ones plus H^T lam) nor for corrections below 1e-3 of the catheter's
        length (Newton's local steps, where the full step is the right one). ``U0``: U(x)
        when known. Returns the update and its U (None when not evaluated)."""
        lam = np.ascontiguousarray(lam, dtype=float)
        chord = lin.n_c == 0 and lin.n_b == 0   # as _update's chord-consistent positions
        # (the argument types of _newton_kernel's call: one compiled signature for both)
        new, _, rot = full
        rows = np.zeros(len(lin.order))
        rows[lin.n_e:] = lam
        dx = lin.increment(rows)                                    # (before the cap)
        dq = dx.reshape(-1, 6)[:, 3:]
        r = float(np.sqrt(np.max(np.einsum("ij,ij->i", dq, dq)))) if dq.size else 0.0
        p = np.ascontiguousarray(state.p, dtype=float)
        R = np.ascontiguousarray(state.R, dtype=float)
        t, U, _, _, cap = _line_search_kernel(
            lin.K._c, lin.Z, lin.order, lin.H, int(lin.n_e), lam, bool(chord), float(max_rotation), p, R,
            lin.Rm, lin.f, self._external(state, inputs), _SERIES, _SERIES_MAX, self.L0, self.C_gamma, self.C_kappa,
            np.nan if U0 is None else float(U0), (new.p, new.R, *rot, r, 0.0, dx * min(1.0, max_rotation / r) if r > 0
                                               else dx), int(halvings))
        if t == 1.0:
            return full, (None if np.isnan(U) else U)
        return self._update(state, lin, lam, cap, consistent=True)[:3], U

    def _solve_free(self, state: BeamState, s: BeamState, inputs: Inputs, load_steps: int, max_iterations: int,
                    max_rotation: float, big: float, screen: float, tol: float, t0: float) -> StepResult:
        """:meth:`solve` from ``s`` (``state`` with the insertion applied) for a model with
        no rows but the effector's and loads independent of the state: one
        :func:`_newton_kernel` call per load step."""
        p = np.ascontiguousarray(s.p, dtype=float)
        R = np.ascontiguousarray(s.R, dtype=float)
        rot, given, U = _NO_ROT_TERMS, False, np.nan
        it_total = 0
        head = (_SERIES, _SERIES_MAX, self.L0, self.C_gamma, self.C_kappa, self.geometric_stiffness, _NO_KC)
        for j in range(1, load_steps + 1):
            inp = _scaled(inputs, j / load_steps) if load_steps > 1 else inputs
            f_ext = self._external(s, inp)
            lin_args = (*head, f_ext, self.tip_offset, _NO_ROWS, _NO_VEC, self._cable_first, *_NO_CONTACT_ARGS)
            status, n_it, info, p, R, phi, Eh, JM, U, corr, residual, W, dfree = _newton_kernel(
                p, R, *rot, given, lin_args, f_ext, int(max_iterations), float(max_rotation), float(big),
                float(screen), float(tol), self._floors, U, 20)
            it_total += n_it
            if status == 3:
                raise NotPositiveDefinite("stiffness matrix is not positive definite (pivot at DOF "
                                          f"{(-info if info < 0 else info) - 1})")
            # (the result needs only the constraint space: W and delta_free of the last linearisation)
            # (_E: the empty contacts, shared: their arrays have no entries to change)
            lin = _Linearisation(None, None, None, None, None, None, None, 3, 0, 0, 0, _E, None, W, dfree)
            lam = _NO_VEC
            if status == 2:
                return self._result(state, lin, lam, 0.0, 0.0, "diverged", it_total, float("inf"), corr, False, t0)
            s = BeamState(p, R, s.insertion, None if s.lam_a is None else s.lam_a.copy(), None,
                          None if s.lam_t_sample is None else s.lam_t_sample.copy(),
                          None if s.cable_profile is None else s.cable_profile.copy(),
                          None if s.cable_motion is None else s.cable_motion.copy())
            if status == 1:
                residual = self._residual(s, inp, lin, lam)
                return self._result(s, lin, lam, 0.0, 0.0, "not converged" + self._shear_instability(s),
                                    it_total, residual, corr, False, t0)
            rot, given = (phi, Eh, JM), True
        return self._result(s, lin, lam, 0.0, 0.0, "ok", it_total, residual, corr, True, t0)

    @staticmethod
    def _tangential_forces(lin: _Linearisation, lam: np.ndarray) -> np.ndarray:
        """(n_t / 2, 3) friction force on the catheter of each frictional contact (N, world)."""
        j = lin.n_a + lin.n_c
        lt = lam[j:j + lin.n_t].reshape(-1, 2)
        return np.einsum("ki,kij->kj", lt, lin.tangents)

    def _result(self, state, lin, lam, comp, comp_rel, status, it, residual, corr, converged, t0):
        n_a, n_c, n_t = lin.n_a, lin.n_c, lin.n_t
        r = StepResult(state, converged, it, residual, corr, lam[:n_a].copy(), lam[n_a:n_a + n_c].copy(),
                       lam[n_a + n_c + n_t:].copy(), lin.contacts, self._constraint_space(lin), comp, comp_rel,
                       status, time.perf_counter() - t0)
        r.lam_t = lam[n_a + n_c:n_a + n_c + n_t].copy()
        r.contact_tangential = np.zeros((n_c, 3))
        r.contact_mode = np.empty(n_c, np.int64)   # (np.full costs more than this at these sizes)
        r.contact_mode.fill(-1)
        if n_t:
            r.contact_tangential[lin.friction_sel] = self._tangential_forces(lin, lam)
            r.contact_mode[lin.friction_sel] = lin.friction_mode
            r.friction_residual = lin.friction_residual
        return r

    def step(self, state: BeamState, inputs: Inputs | None = None, tol: float = 1e-9,
             check_residual: bool = False) -> StepResult:
        """One linearisation and update (the paper's real-time scheme).

        ``converged`` is true when the Newton correction was below ``tol`` (the input state
        was already at equilibrium to first order); with ``check_residual`` the residual at
        the new state is also evaluated (costs one more force evaluation).
        """
        t0 = time.perf_counter()
        inputs = inputs or Inputs()
        self._check_inputs(state, inputs)
        s = self._with_insertion(state, inputs)
        held, motion = self._sliding(s, inputs)
        lin = self._linearise(s, inputs, anchor=state, held=held)
        lam, comp, comp_rel, status = self._forces(lin, inputs, self._warm_start(s, lin))
        new, corr, _, _ = self._update(s, lin, lam)
        new.cable_motion = motion
        if not _all_finite(new.p.ravel(), _NO_VEC):
            raise FloatingPointError("FE step produced non-finite positions; state left unchanged")
        residual = self._residual(new, inputs, lin, lam) if check_residual else float("nan")
        return self._result(new, lin, lam, comp, comp_rel, status, 1, residual, corr, corr <= tol, t0)

    def solve(self, state: BeamState, inputs: Inputs | None = None, tol: float = 1e-8,
              max_iterations: int = 100, load_steps: int = 1, max_rotation_step: float = 0.3) -> StepResult:
        """Iterate to a static equilibrium.

        Converged when the largest out-of-balance nodal force/moment is below ``tol``
        times the load scale (N, N m; the scale is the largest of the external and
        constraint forces and 1, and never below the residual's round-off floor, about
        4 eps X max(EA/L0) with X the largest node coordinate magnitude: it grows with the
        number of elements). The residual is evaluated once a Newton correction has
        fallen below sqrt(``tol``) * length: Newton converges quadratically, so the next
        correction would be of the order of ``tol`` * length.
        A Newton correction rotating any node by more than ``max_rotation_step`` (rad) is
        scaled down to it (damped Newton), which keeps large-deflection solves robust, and
        backtracked while it does not lower the total potential with the step's constraint
        forces held (:meth:`_line_search`; a very flexible rod's first steps from a
        tension-free state, whose tangent lacks the stiffness tension will give it).
        A status "not converged" says when elements carry an axial force above their
        effective shear stiffness (~12 EI / L0^2, :meth:`_shear_instability`): no solver
        converges there, the mesh must be finer.
        ``load_steps`` > 1 ramps tip loads and cable tensions (continuation) for very large
        deflections. Never raises on non-convergence: it returns ``converged=False``.
        """
        t0 = time.perf_counter()
        if not 0.0 < tol < math.inf:
            raise ModelError(f"FEModel.solve: tol = {tol!r}: must be a finite number > 0")
        inputs = inputs or Inputs()
        self._check_inputs(state, inputs)
        s = self._with_insertion(state, inputs)
        it_total = 0
        res = None
        rot = None  # the frames' rotation terms, when the last update computed them
        U = None    # the elastic energy at s, when the line search computed it
        screen = math.sqrt(tol) * self._length
        big = 1e-3 * self._length  # a correction above it is line-searched (Newton's local steps are smaller)
        held = None  # the stick band holds the profile of the start for the whole solve
        if self.cables.has_friction:
            held = (np.zeros((self.n_nodes - 1, self.n_cables)) if s.cable_profile is None
                    else np.array(s.cable_profile, float))
        # Only the effector's rows and loads independent of the state: the whole iteration
        # is one compiled call per load step (_newton_kernel), the same passes in the same order.
        free = (self.environment is None and not self.n_cables and inputs.prescribed_tip is None
                and not (self.tip_offset and inputs.tip_force is not None))
        if free:
            return self._solve_free(state, s, inputs, load_steps, max_iterations, max_rotation_step, big, screen, tol,
                                    t0)
        for j in range(1, load_steps + 1):
            frac = j / load_steps
            inp = _scaled(inputs, frac) if load_steps > 1 else inputs
            for it in range(max_iterations):
                it_total += 1
                lin = self._linearise(s, inp, rot=rot, anchor=state, held=held)
                lam, comp, comp_rel, status = self._forces(lin, inp, self._warm_start(s, lin))
                new, corr, rot, _ = self._update(s, lin, lam, max_rotation_step, consistent=True)
                if corr > big and not self.cables.has_friction:
                    (new, corr, rot), U = self._line_search(s, inp, lin, lam, (new, corr, rot), max_rotation_step, U)
                else:
                    U = None
                if not _all_finite(new.p.ravel(), _NO_VEC):
                    return self._result(state, lin, lam, comp, comp_rel, "diverged", it_total, float("inf"),
                                        corr, False, t0)
                s = new
                if corr <= screen:
                    residual = self._residual(s, inp, lin, lam, rot)
                    scale = max(1.0, float(np.max(np.abs(lam))) if lam.size else 0.0,
                                float(np.max(np.abs(self._external(s, inp)))))
                    if residual <= max(tol * scale, self._round_off_floor(s)):
                        res = self._result(s, lin, lam, comp, comp_rel, status, it_total, residual, corr, True, t0)
                        break
            else:
                residual = self._residual(s, inp, lin, lam)
                return self._result(s, lin, lam, comp, comp_rel, "not converged" + self._shear_instability(s),
                                    it_total, residual, corr, False, t0)
        return res


@njit
def _linearise_kernel(p, R, phi, Eh, JM, rot_given, series, series_max, L0, Cg, Ck, geometric, Kc, f_ext,
                      tip_offset, Ha, da, cable_first, c_el, c_w, c_n, c_rot, c_gap, c_comp, c_xi, c_sample,
                      c_source, c_s, c_radius, lam_sample, tube, tab, tangents, Ht, dt, t_first, D):
    """One linearisation (steps 1-4 of the module docstring) from the contacts and cable
    rows already found: the element pass (:func:`~.beam._element_kernel`, rotation terms
    unless ``rot_given``) with the cable load tangent ``Kc`` (:func:`~.cables.tangent_into_band`) and the
    tube contacts' curvature blocks (:func:`~.contacts.curvature_kernel`, when
    ``lam_sample`` is given) added, the band of K over the free DOFs factored (the material
    part alone when the geometric one makes it indefinite), f = f_ext + F(x),
    the rows H = [effector (3), cables ``Ha`` (a, 6N), contacts, tangential ``Ht`` (t, 6N)
    with values ``dt`` and first DOFs ``t_first``, prescribed ``D`` (b, 3) applied to the
    effector] over the free DOFs with each row's first column, their values
    delta, W = H K^-1 H^T plus the contacts' compliance, and delta + H K^-1 f, from one
    forward substitution of [f | H^T] (no dx_free is solved for: :func:`_increment_kernel`
    gives the update's dx with one backward substitution).

    Returns (info, factor (n, 12), f, Z, order (of :func:`~.banded._projected_compliance`), H,
    first, delta, W, delta_free, mid frames);
    info 0, or j + 1 when the geometric tangent failed at pivot j and the material one was
    used, or -(j + 1) when that failed too."""
    N = p.shape[0]
    ne = N - 1
    if not rot_given:
        phi, Eh, JM = np.empty((ne, 3)), np.empty((ne, 3, 3)), np.empty((ne, 6, 3))
        _rotation_kernel(R, series, series_max, phi, Eh, JM)
    grad, Rm = np.empty((ne, 12)), np.empty((ne, 3, 3))
    gam, kap, nf, mf = np.empty((ne, 3)), np.empty((ne, 3)), np.empty((ne, 3)), np.empty((ne, 3))
    # The element kernel adds each element's tangent straight into the band; the material
    # tangent alone (for the fallback below) is recomputed only when the geometric one fails.
    n = 6 * N
    band = np.zeros((n, 12))
    no_k = np.empty((0, 12, 12))   # (not a global: numba would type it read-only)
    _element_kernel(p, R, L0, Cg, Ck, np.zeros((ne, 3)), phi, Eh, JM, np.bool_(True), geometric,
                    grad, no_k, no_k, band, Rm, gam, kap, nf, mf)
    tangent_into_band(Kc, band)   # (given with the geometric terms only, as lam_sample)
    if lam_sample.shape[0] > 0:
        el, blocks = curvature_kernel(c_el, c_xi, c_n, c_sample, c_source, c_s, c_radius, c_gap,
                                      lam_sample, tube, tab, tangents)
        for r in range(el.shape[0]):
            o = 6 * el[r]
            for cc in range(12):
                for rr in range(cc, 12):
                    band[o + cc, rr - cc] += blocks[r, rr, cc]
    g = np.zeros((N, 6))
    _assemble_vector(grad, g)
    f = f_ext[6:] - g.reshape(-1)[6:]
    c = band[6:]
    info = _cholesky(c)
    if info != 0:
        if geometric:
            band[:] = 0.0
            _element_kernel(p, R, L0, Cg, Ck, np.zeros((ne, 3)), phi, Eh, JM, np.bool_(True), np.bool_(False),
                            np.empty((ne, 12)), no_k, no_k, band, np.empty((ne, 3, 3)), np.empty((ne, 3)),
                            np.empty((ne, 3)), np.empty((ne, 3)), np.empty((ne, 3)))
            c = band[6:]
            info2 = _cholesky(c)
            if info2 != 0:
                return -info2, c, f, _NO_Z, _NO_ORDER, _NO_Z, _NO_ORDER, f, _NO_Z, f, Rm
        else:
            return info, c, f, _NO_Z, _NO_ORDER, _NO_Z, _NO_ORDER, f, _NO_Z, f, Rm
    # rows over the free DOFs (column j = DOF j + 6); first: each row's first free column
    a, nc, nt, nb = Ha.shape[0], c_el.shape[0], Ht.shape[0], D.shape[0]
    m = 3 + a + nc + nt + nb
    H = np.zeros((m, n - 6))
    first = np.empty(m, np.int64)
    delta = np.empty(m)
    t0 = n - 12   # the last node's first free column
    w = np.empty(3)
    for i in range(3):
        w[i] = R[ne, i, 0] * tip_offset
    He = np.zeros((3, 6))            # d tip / d [p, theta] of the last node: [I, -[w]x]
    for i in range(3):
        He[i, i] = 1.0
    He[0, 4], He[0, 5] = w[2], -w[1]
    He[1, 3], He[1, 5] = -w[2], w[0]
    He[2, 3], He[2, 4] = w[1], -w[0]
    for i in range(3):
        for j in range(6):
            H[i, t0 + j] = He[i, j]
        first[i] = t0
        delta[i] = p[ne, i] + w[i]
    for k in range(a):
        for j in range(n - 6):
            H[3 + k, j] = Ha[k, 6 + j]
        first[3 + k] = max(cable_first[k] - 6, 0)
        delta[3 + k] = da[k]
    _jacobian_rows(H[3 + a:3 + a + nc], np.int64(6), c_el, c_w, c_n, c_rot)
    for k in range(nc):
        first[3 + a + k] = max(6 * c_el[k] - 6, 0)
        delta[3 + a + k] = c_gap[k]
    for k in range(nt):
        r = 3 + a + nc + k
        for j in range(n - 6):
            H[r, j] = Ht[k, 6 + j]
        first[r] = max(t_first[k] - 6, 0)
        delta[r] = dt[k]
    for k in range(nb):
        r = 3 + a + nc + nt + k
        acc = 0.0
        for i in range(3):
            acc += D[k, i] * delta[i]
        for j in range(6):
            H[r, t0 + j] = D[k, 0] * He[0, j] + D[k, 1] * He[1, j] + D[k, 2] * He[2, j]
        first[r] = t0
        delta[r] = acc
    W = np.empty((m, m))
    Z = np.empty((n - 6, m + 1))
    Z[:, 0] = f
    order = np.empty(m, np.int64)
    hf = np.empty(m)
    _projected_compliance(c, H, first, W, Z, order, hf)
    for k in range(nc):
        W[3 + a + k, 3 + a + k] += c_comp[k]
    return info, c, f, Z, order, H, first, delta, W, delta + hf, Rm


@njit
def _increment_kernel(c, Z, order, lam_rows):
    """dx = K^-1 (f + H^T lam) = L^-T (L^-1 f + Z_H lam[order]) from the factor ``c`` and Z
    = [L^-1 f | Z_H] of :func:`~.banded._projected_compliance` (``lam_rows`` (m,): the
    force on every row, 0 on the effector's)."""
    n = Z.shape[0]
    x = np.empty((n, 1))
    for j in range(n):
        x[j, 0] = Z[j, 0]
    for a in range(order.shape[0]):
        la = lam_rows[order[a]]
        if la != 0.0:
            for j in range(n):
                x[j, 0] += Z[j, 1 + a] * la
    _backward(c, x)
    return x.reshape(n)


@njit
def _all_rows(order, n_e, lam):
    """The forces on all m rows: 0 on the effector's n_e, then ``lam``."""
    rows = np.zeros(order.shape[0])
    for k in range(lam.shape[0]):
        rows[n_e + k] = lam[k]
    return rows


@njit
def _step_rotation(c, Z, order, n_e, lam):
    """dx = K^-1 (f + H^T lam) (:func:`_increment_kernel`, ``lam`` N on the rows after the
    effector's n_e), its largest nodal rotation (rad), and the forces on all rows (m,)."""
    rows = _all_rows(order, n_e, lam)
    dx = _increment_kernel(c, Z, order, rows)
    rot2 = 0.0
    for i in range(dx.shape[0] // 6):
        rot2 = max(rot2, dx[6 * i + 3] ** 2 + dx[6 * i + 4] ** 2 + dx[6 * i + 5] ** 2)
    return dx, np.sqrt(rot2), rows


@njit
def _update_kernel(c, Z, order, n_e, lam, n_a, n_c, max_rotation, p, R, sample, n_samples, shift):
    """Eq. 8 and the state update of :meth:`FEModel._update`: dx = K^-1 (f + H^T lam)
    (:func:`_increment_kernel`, ``lam`` (m - n_e,) N on the rows after the effector), scaled
    down so that no node rotates by more than ``max_rotation`` (rad); positions add
    (nodes 1..; node 0 is clamped), frames update as exp([dtheta]x) R (world spins,
    :func:`~.so3._exp_kernel`). Returns (p, R, dx (6(N-1),), largest rotation increment
    before scaling (rad), max |dx|, the contact forces lam[n_a:n_a + n_c] summed per
    sample point (n_samples,), d_max): d_max is the largest |dp_i - shift| over nodes 1..
    (m; 0 without ``shift``)."""
    dx, rot, _ = _step_rotation(c, Z, order, n_e, lam)
    N = p.shape[0]
    if rot > max_rotation:  # damped Newton: cap the largest nodal rotation increment
        dx *= max_rotation / rot
    p_new = np.empty_like(p)
    R_new = np.empty_like(R)
    phi = np.empty((N - 1, 3))
    corr = 0.0
    d2 = 0.0
    for a in range(3):
        p_new[0, a] = p[0, a]
        for b in range(3):
            R_new[0, a, b] = R[0, a, b]
    for i in range(N - 1):
        dd = 0.0
        for a in range(3):
            v = dx[6 * i + a]
            p_new[i + 1, a] = p[i + 1, a] + v
            phi[i, a] = dx[6 * i + 3 + a]
            if shift.shape[0] == 3:
                dd += (v - shift[a]) ** 2
        d2 = max(d2, dd)
    for j in range(dx.shape[0]):
        corr = max(corr, abs(dx[j]))
    _exp_kernel(phi, R[1:], R_new[1:])
    lc = np.zeros(n_samples)
    for k in range(n_c):
        lc[sample[k]] += lam[n_a + k]
    return p_new, R_new, dx, rot, corr, lc, np.sqrt(d2)


@njit
def _out_of_balance(p, R, phi, Eh, JM, L0, Cg, Ck, f_ext):
    """f_ext - dE/dx (6N,): the nodal out-of-balance forces (N) and moments (N m, world) of
    the loads ``f_ext`` (6N,) and the elements alone, at frames R with rotation terms phi,
    Eh, JM (:func:`~.beam.rotation_terms`)."""
    N = p.shape[0]
    ne = N - 1
    grad = np.empty((ne, 12))
    no_k = np.empty((0, 12, 12))
    _element_kernel(p, R, L0, Cg, Ck, np.zeros((ne, 3)), phi, Eh, JM, np.bool_(False), np.bool_(False),
                    grad, no_k, no_k, np.empty((0, 12)), np.empty((ne, 3, 3)), np.empty((ne, 3)),
                    np.empty((ne, 3)), np.empty((ne, 3)), np.empty((ne, 3)))
    g = np.zeros((N, 6))
    _assemble_vector(grad, g)
    return f_ext - g.reshape(-1)


@njit
def _trial(c, Z, order, n_e, lam, chord, max_rotation, p, R, Rm, series, series_max):
    """The update of :meth:`FEModel._update` with ``consistent``, its frames' rotation
    terms computed, positions chord-consistent when ``chord`` (no contact or prescribed
    rows): (p, R, phi, Eh, JM, largest rotation before the cap (rad), max |dx|, dx after
    the cap). (No per-sample contact forces: they do not depend on the step's length.)"""
    zero = np.int64(0)   # (not a literal: the specialisation FEModel._update calls)
    p1, R1, dx, rot, corr, _, _ = _update_kernel(c, Z, order, n_e, lam, zero, zero, max_rotation, p, R,
                                                 np.zeros(0, np.int64), zero, np.zeros(0))
    ne = p.shape[0] - 1
    phi, Eh, JM = np.empty((ne, 3)), np.empty((ne, 3, 3)), np.empty((ne, 6, 3))
    _rotation_kernel(R1, series, series_max, phi, Eh, JM)
    if chord and rot > 0.0:
        _chord_kernel(p, dx.reshape((ne, 6)), Rm, R1, Eh, p1)
    return p1, R1, phi, Eh, JM, rot, corr, dx


@njit
def _line_search_kernel(c, Z, order, H, n_e, lam, chord, max_rotation, p, R, Rm, f, f_ext,
                        series, series_max, L0, Cg, Ck, U0, full, halvings):
    """The step of :meth:`FEModel._line_search` from the state (p, R) and the factor, Z
    and rows H of its linearisation, ``full`` the full step's :func:`_trial`; U0 the
    energy at (p, R) (J; nan: computed here). Returns (t, the energy there, U0, that
    step's :func:`_trial`, the rotation cap that gives it (rad)); t = 1 and energy nan
    when the step does not rotate."""
    rot, dx = full[5], full[7]             # (dx after the cap)
    if not rot > 0.0:
        return 1.0, np.nan, U0, full, np.inf
    scale = min(1.0, max_rotation / rot)   # the cap the update applied
    rows = _all_rows(order, n_e, lam)
    m = rows.shape[0]
    n = dx.shape[0]
    hl = np.zeros(n)                       # H^T lam
    for a in range(m):
        if rows[a] != 0.0:
            for j in range(n):
                hl[j] += H[a, j] * rows[a]
    slope = 0.0
    work = 0.0
    for j in range(n):
        slope += (f[j] + hl[j]) * dx[j]
        work += (f_ext[6 + j] + hl[j]) * dx[j]
    slope = -slope
    ne = L0.shape[0]
    k0 = np.zeros((ne, 3))
    if np.isnan(U0):
        phi0, Eh0, JM0 = np.empty((ne, 3)), np.empty((ne, 3, 3)), np.empty((ne, 6, 3))
        _rotation_kernel(R, series, series_max, phi0, Eh0, JM0)
        U0 = _energy_kernel(p, R, L0, Cg, Ck, k0, phi0, Eh0)
    best, best_phi, best_U, best_t, t = full, np.inf, np.nan, 1.0, 1.0
    tol = 1e-12 * (abs(U0) + abs(work))
    for _ in range(halvings + 1):
        trial = full if t == 1.0 else _trial(c, Z, order, n_e, lam, chord, t * scale * rot, p, R, Rm,
                                             series, series_max)
        U = _energy_kernel(trial[0], trial[1], L0, Cg, Ck, k0, trial[2], trial[3])
        merit = U - U0 - t * work
        if merit <= 1e-4 * t * slope + tol:
            return t, U, U0, trial, t * scale * rot
        if merit < best_phi:
            best, best_phi, best_U, best_t = trial, merit, U, t
        t *= 0.5
    return best_t, best_U, U0, best, best_t * scale * rot


@njit
def _round_off_floor_kernel(p, floors):
    """The residual's round-off floor (N, N m) at node positions p (N, 3) m, ``floors`` =
    (margin, force, moment, bending) coefficients (:meth:`FEModel._round_off_floor`)."""
    X = 0.0
    for v in p.ravel():
        X = max(X, abs(v))
    return floors[0] * max(floors[1] * X, floors[2] * X + floors[3])


@njit
def _newton_kernel(p, R, phi, Eh, JM, rot_given, lin_args, f_ext, max_iterations, max_rotation, big, screen,
                   tol, floors, U, halvings):
    """The equilibrium iteration of :meth:`FEModel.solve` (one load step) for a model whose
    only rows are the effector's (no cables, contacts or prescribed rows) and whose loads
    ``f_ext`` (6N,) do not depend on the state: per iteration :func:`_linearise_kernel`
    (``lin_args``: its arguments after ``rot_given``), the chord-consistent update
    (:func:`_trial`), the line search (:func:`_line_search_kernel`) for corrections above
    ``big`` (m), and once the correction is below ``screen`` (m) the residual
    (:func:`_out_of_balance`) against max(tol * load scale, the round-off floor of
    ``floors`` = (margin, force, moment, bending), see :meth:`FEModel._round_off_floor`).
    ``U``: the energy at (p, R) (J) or nan.

    Returns (status: 0 converged, 1 not converged, 2 diverged, 3 tangent not positive
    definite (info as :func:`_linearise_kernel`'s); iterations, info, the last state's p,
    R, phi, Eh, JM, its energy (nan when not evaluated), the last correction (m), the
    residual (N, N m; nan when not evaluated), and the last linearisation's W and
    delta_free: what the result's constraint space needs)."""
    no_lam = np.zeros(0)
    # (not literals: the line search's compiled signature is the one FEModel._line_search calls)
    n_e, chord = np.int64(3), np.bool_(True)
    scale = 1.0
    for v in f_ext:
        scale = max(scale, abs(v))
    status, it, corr, residual = 1, 0, np.inf, np.nan
    info, c, f, Z, order, H, first, delta, W, dfree, Rm = _linearise_kernel(p, R, phi, Eh, JM, rot_given, *lin_args)
    while True:
        it += 1
        if info < 0 or (info > 0 and not lin_args[5]):
            status = 3
            break
        full = _trial(c, Z, order, n_e, no_lam, chord, max_rotation, p, R, Rm, lin_args[0], lin_args[1])
        corr = full[6]
        if corr > big:
            t, U, _, full, _ = _line_search_kernel(c, Z, order, H, n_e, no_lam, chord, max_rotation, p, R, Rm, f,
                                                f_ext, lin_args[0], lin_args[1], lin_args[2], lin_args[3],
                                                lin_args[4], U, full, halvings)
            corr = full[6]
        else:
            U = np.nan
        if not np.all(np.isfinite(full[0])):
            status = 2
            break
        p, R, phi, Eh, JM = full[0], full[1], full[2], full[3], full[4]
        if corr <= screen:
            r = _out_of_balance(p, R, phi, Eh, JM, lin_args[2], lin_args[3], lin_args[4], f_ext)
            residual = 0.0
            for j in range(6, r.shape[0]):
                residual = max(residual, abs(r[j]))
            if residual <= max(tol * scale, _round_off_floor_kernel(p, floors)):
                status = 0
                break
        if it >= max_iterations:
            break
        info, c, f, Z, order, H, first, delta, W, dfree, Rm = _linearise_kernel(p, R, phi, Eh, JM, np.bool_(True),
                                                                                *lin_args)
    return status, it, info, p, R, phi, Eh, JM, U, corr, residual, W, dfree


@njit
def _all_finite(a, b):
    """Every value of the 1-D arrays ``a`` and ``b`` is finite."""
    for v in a:
        if not np.isfinite(v):
            return False
    for v in b:
        if not np.isfinite(v):
            return False
    return True


def _finite(x) -> bool:
    """Every value of ``x`` (a number or an array-like) is finite (math.isfinite for a
    number, whose numpy test costs more than the check)."""
    if isinstance(x, (float, int)):
        return math.isfinite(x)
    return bool(np.all(np.isfinite(np.asarray(x, float))))


def _scaled(inputs: Inputs, frac: float) -> Inputs:
    def sc(v):
        return None if v is None else np.asarray(v, float) * frac
    return replace(inputs, cable_tensions=sc(inputs.cable_tensions), tip_force=sc(inputs.tip_force),
                   tip_moment=sc(inputs.tip_moment))


def _frame_along(axis: np.ndarray) -> np.ndarray:
    """A frame whose first column is ``axis``; identity when axis = +x."""
    x = axis / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(ref, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


class CatheterSim:
    """A stateful convenience wrapper: one model, its current state and inputs.

    ``step`` and ``solve`` commit the new state only when the call succeeds (``solve``:
    only when it converged), so a failure leaves the simulation where it was::

        sim = CatheterSim(FEModel.from_files("models/catheters/paper_catheter.yaml",
                                             "models/environments/paper_rigid_tube.yaml"))
        sim.set_insertion(0.03)
        sim.set_cable_tensions([0, 0, 0, 1.0])
        result = sim.solve()
        sim.tip, sim.contact_forces(), sim.W
    """

    def __init__(self, model: FEModel, state: BeamState | None = None):
        self.model = model
        self.state = state.copy() if state is not None else model.rest_state(0.0)
        self.inputs = Inputs(insertion=self.state.insertion)
        self.last: StepResult | None = None

    def set_insertion(self, insertion_m: float) -> None:
        self.inputs = replace(self.inputs, insertion=float(insertion_m))

    def set_cable_tensions(self, tensions_n) -> None:
        self.inputs = replace(self.inputs, cable_tensions=np.asarray(tensions_n, float), cable_displacements=None)

    def set_cable_displacements(self, displacements_m) -> None:
        self.inputs = replace(self.inputs, cable_displacements=np.asarray(displacements_m, float),
                              cable_tensions=None)

    def set_tip_load(self, force_n=None, moment_nm=None) -> None:
        self.inputs = replace(self.inputs, tip_force=force_n, tip_moment=moment_nm)

    def step(self) -> StepResult:
        r = self.model.step(self.state, self.inputs)
        self.state, self.last = r.state, r
        return r

    def solve(self, **kw) -> StepResult:
        r = self.model.solve(self.state, self.inputs, **kw)
        if r.converged:
            self.state = r.state
        self.last = r
        return r

    @property
    def nodes(self) -> np.ndarray:
        """Node positions (N, 3), m, world frame."""
        return self.state.p

    @property
    def frames(self) -> np.ndarray:
        return self.state.R

    @property
    def tip(self) -> np.ndarray:
        return self.model.tip_position(self.state)

    @property
    def W(self) -> np.ndarray:
        return self.model.constraint_space(self.state, self.inputs).W

    def contact_force_components(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(points (c,3) m, normals (c,3), normal magnitudes (c,) N, friction forces (c,3) N,
        world) of the last step's contacts: the force on the catheter at contact i is
        normal[i] * magnitude[i] + friction[i]."""
        if self.last is None:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
        c = self.last.contacts
        return c.point, c.normal, self.last.lam_c, self.last.contact_tangential

    def contact_forces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(points (c,3) m, normals (c,3), magnitudes (c,) N) of the last step's contacts."""
        if self.last is None:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        c = self.last.contacts
        return c.point, c.normal, self.last.lam_c
