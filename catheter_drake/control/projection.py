"""Algorithm 1 of the paper: projection of the tip on the desired trajectory.

Each step, for the tip position ``tip`` (world, m):

1. P = the trajectory point nearest the tip, searched in the arc-length window
   ``[s_hint - window, s_hint + window]`` around the previous step's arc length (or over
   the whole curve when ``s_hint`` is None). The window keeps P continuous along the
   trajectory: it never jumps to another branch of an S-curve passing near the tip.
2. The frame at P: P_x the unit tangent, (P_y, P_z) the rotation-minimising (parallel
   transported) normals of :meth:`Centreline.frames`, which never flip.
3. The 3D error tip - P and its bending-plane part [P_y, P_z]^T (tip - P) (2,): the
   component along P_x is what insertion (owned by the operator) changes and is never
   servoed.
4. The constraint space (5)-(7) with its effector rows projected on the plane:
   delta_e -> [P_y; P_z] (delta_e - P), W_e -> [P_y; P_z] W_e (eq. 5 in plane coordinates);
   the FEM controller's target is then delta_d = 0 (the tip on the trajectory).

One :class:`Projection` object serves both loops (FE model and robot). ``project`` is pure
(no hidden memory): the caller keeps ``s`` and passes it back as ``s_hint``.

Units: m; frames are world-frame rotation matrices with columns (P_x, P_y, P_z).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.centreline import Centreline
from ..fem.constraint_space import ConstraintSpace

__all__ = ["ProjectionFrame", "Projection"]


@dataclass
class ProjectionFrame:
    """The projection of one tip position on the trajectory (world frame, m)."""

    s: float                 # arc length of P on the trajectory (m)
    P: np.ndarray            # (3,) nearest trajectory point, world (m)
    frame: np.ndarray        # (3,3) columns P_x (tangent), P_y, P_z (world)
    error_3d: np.ndarray     # (3,) tip - P (m)
    error_2d: np.ndarray     # (2,) [P_y, P_z]^T (tip - P) (m): the bending-plane error

    @property
    def plane(self) -> np.ndarray:
        """(2,3) = [P_y; P_z]: maps world vectors to bending-plane coordinates."""
        return self.frame[:, 1:3].T


class Projection:
    """Algorithm 1 on one trajectory.

    Args:
        trajectory: the desired trajectory (e.g. the tube's centreline).
        window: half-width (m) of the arc-length search interval around ``s_hint``. It
            must exceed the largest arc-length advance of P in one step (at 2.4 mm/s and
            100 Hz that is 24 um) and stay below the arc-length separation of two branches
            of the curve that come close to each other. Default 10 mm.
    """

    def __init__(self, trajectory: Centreline, window: float = 0.01):
        if not isinstance(trajectory, Centreline):
            raise TypeError(f"Projection: trajectory must be a Centreline, got {type(trajectory).__name__}")
        window = float(window)
        if not (np.isfinite(window) and window > 0):
            raise ValueError(f"Projection: window must be a finite length > 0 (m), got {window}")
        self.trajectory = trajectory
        self.window = window

    def project(self, tip: np.ndarray, s_hint: float | None) -> ProjectionFrame:
        """P, its frame and the errors for ``tip`` (3,) m; windowed around ``s_hint`` (m),
        or a global search when ``s_hint`` is None. Pure."""
        x = np.ascontiguousarray(tip, dtype=float)
        if x.shape != (3,):
            raise ValueError(f"Projection.project: tip must have shape (3,), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"Projection.project: tip must be finite, got {x.tolist()}")
        if s_hint is None:
            return self._project(x, None)
        h = float(s_hint)
        if not math.isfinite(h):
            raise ValueError(f"Projection.project: s_hint must be finite or None, got {s_hint}")
        return self._project(x, h)

    def _project(self, x: np.ndarray, s_hint: float | None) -> ProjectionFrame:
        """:meth:`project` of a validated point: ``x`` a finite float array (3,), ``s_hint``
        a finite float or None (Centreline.closest and .frames without their per-call
        argument handling, in one compiled call on a piece curve)."""
        return ProjectionFrame(*self.trajectory._project1(x, s_hint, None if s_hint is None else self.window))

    def plane_space(self, cs: ConstraintSpace, lam: np.ndarray, s_hint: float | None):
        """Algorithm 1 on the tip that ``cs`` predicts for the forces ``lam`` (N; one per
        column of cs.W), with the constraint space in its plane: the predicted tip
        delta_e,free + W_e lam (m), its :meth:`project` (windowed around ``s_hint``, m) and
        :meth:`project_constraint_space` of ``cs`` on that projection, in one compiled call
        on a piece curve. ``cs`` must have the 3 world tip rows as its effector (n_e = 3);
        its arrays are taken as they are (C-contiguous float, as the FE model makes them).
        Returns (ProjectionFrame, the projected ConstraintSpace, its max |W| (m/N)).
        Raises ValueError when the projected rows or values are not all finite."""
        if cs.n_e != 3:
            raise ValueError(f"Projection.plane_space: cs must have 3 world effector rows (the tip), got n_e = {cs.n_e}")
        W = np.ascontiguousarray(cs.W, dtype=float)
        d = np.ascontiguousarray(cs.delta_free, dtype=float)
        lam = np.ascontiguousarray(lam, dtype=float)
        if lam.shape != (W.shape[1],):
            raise ValueError(f"Projection.plane_space: lam must have shape ({W.shape[1]},), got {lam.shape}")
        if s_hint is not None:
            s_hint = float(s_hint)
            if not math.isfinite(s_hint):
                raise ValueError(f"Projection.plane_space: s_hint must be finite or None, got {s_hint}")
        W2 = np.empty((W.shape[0] - 1, W.shape[1]))
        d2 = np.empty(W.shape[0] - 1)
        _, out, wmax, ok = self.trajectory._plane_space1(W, d, lam, s_hint, None if s_hint is None else self.window,
                                                         W2, d2)
        if not ok:
            raise ValueError("Projection.plane_space: the constraint space in the plane has non-finite entries "
                             "(W or delta_free)")
        cs2 = ConstraintSpace(W2, d2, 2, cs.n_a, cs.n_c, cs.contact_points, cs.contact_normals,
                              cs.contact_surface_points, cs.contact_sources, cs.n_t, cs.friction_contacts,
                              cs.contact_tangents)
        return ProjectionFrame(*out), cs2, wmax

    @staticmethod
    def project_constraint_space(cs: ConstraintSpace, pf: ProjectionFrame) -> ConstraintSpace:
        """Eqs. (5)-(7) with the effector rows in bending-plane coordinates:
        rows = plane @ (delta_e - P), W_e -> plane @ W_e. ``cs`` must have the 3 world
        tip rows as its effector (n_e = 3)."""
        if cs.n_e != 3:
            raise ValueError(f"Projection.project_constraint_space: cs must have 3 world effector "
                             f"rows (the tip), got n_e = {cs.n_e}")
        return cs.project_effector(pf.plane, pf.P)
