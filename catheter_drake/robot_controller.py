"""Robot controller: the PD law of Section IV.C (eqs. 18-23) on the real robot.

The FE model gives the actuator Jacobian (eq. 20, from (18)-(19))::

    J_a = W_ea W_aa^-1        (3 x n_a, world frame, m of tip per m of cable)

computed with a linear solve (``actuator_jacobian``), never an explicit inverse. In the
decoupled scheme (paper, Fig. 2) the tip error e_k = tip - P (P: the trajectory point
nearest the tip, Algorithm 1) and J_a are projected on the bending plane (P_y, P_z)::

    u_k = -J^+ [K_P e_k + K_D (e_k - e_{k-1})]                      (21)-(23)

u_k (m) is the change of the n_a cable displacements (pulling positive), J^+ = J^T (J
J^T)^-1. When J is near singular (smallest singular value sigma_min below
``sigma_threshold``) the damped least squares J^T (J J^T + mu^2 I)^-1 is used with
mu^2 = damping^2 (1 - (sigma_min / sigma_threshold)^2) (Nakamura-Hanafusa style: zero
damping, i.e. the exact pseudo-inverse, on well-conditioned Jacobians; the damping grows
smoothly as sigma_min -> 0); ``last_damping`` reports the mu used.

The command is then limited: per-step change |u_i| <= max_step_i (the whole u vector is
scaled down uniformly, preserving its direction), and cable displacement in
[d_min_i, d_max_i] (clipped per cable). Insertion is never servoed (the operator owns it).

``mode="coupled"`` is the alternative of the paper's Fig. 1 / Fig. 10: the 3D error
tip - target (insertion axis included) and the unprojected 3 x n_a Jacobian.

First valid sample: e_{k-1} := e_k (no derivative kick). Invalid tip (tracker dropout):
the last command is held and e_{k-1} is not updated.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgesdd as _dgesdd, dgesdd_lwork as _dgesdd_lwork
from scipy.linalg.lapack import dgesv as _dgesv
from scipy.linalg.lapack import dsyevd as _dsyevd, dsyevd_lwork as _dsyevd_lwork

from .constraint_space import ConstraintSpace

__all__ = ["RobotController", "actuator_jacobian", "damped_pinv"]


def actuator_jacobian(cs: ConstraintSpace, rcond: float = 1e-9) -> np.ndarray:
    """J_a = W_ea W_aa^-1 (eq. 20), (n_e, n_a), m of tip per m of cable displacement.

    W_aa is symmetric PSD but singular whenever the cables' displacements are dependent:
    four cables at 90 degrees on a straight catheter have rank-3 H_a (pulling cables 1+3
    shortens the path exactly as 2+4 does), so W_aa has a zero eigenvalue. Eq. 20 is then
    taken with the pseudo-inverse, singular values below ``rcond`` times the largest
    dropped (the minimum-norm tension change for a cable displacement change; on
    well-conditioned W_aa this equals the inverse)."""
    W = cs.W
    ne, na = cs.n_e, cs.n_a
    Wea, Waa = W[:ne, :na], W[ne:ne + na, :na]  # = cs.W_ea, cs.W_aa
    Ws = 0.5 * (Waa + Waa.T)
    w, V = _eigh(Ws)
    keep = w > rcond * max(float(np.abs(w).max(initial=0.0)), 1e-300)
    Vk = V[:, keep]
    return (Wea @ Vk / w[keep]) @ Vk.T


# LAPACK drivers called directly: numpy.linalg.eigh is dsyevd (lower), the singular
# values of numpy.linalg.svd are dgesdd (jobz 'N'), numpy.linalg.solve is dgesv; same
# routines and workspace, without numpy's per-call wrapper. Anything unusual (a LAPACK
# failure, non-finite results) goes through numpy itself, which then behaves as before.
_EIGH_WORK: dict = {}
_SVDS_WORK: dict = {}
_EYE: dict = {}


def _eigh(A):
    n = A.shape[0]
    if A.ndim == 2 and A.shape == (n, n) and n:
        lw = _EIGH_WORK.get(n)
        if lw is None:
            r = _dsyevd_lwork(n, compute_v=1, lower=1)
            lw = _EIGH_WORK[n] = (int(r[0]), int(r[1]))
        w, V, info = _dsyevd(A, compute_v=1, lower=1, lwork=lw[0], liwork=lw[1])
        if info == 0 and np.isfinite(w).all():
            return w, np.ascontiguousarray(V)
    return np.linalg.eigh(A)


def _singular_values(J):
    if J.ndim == 2 and J.size:
        m, n = J.shape
        lw = _SVDS_WORK.get((m, n))
        if lw is None:
            lw = _SVDS_WORK[(m, n)] = int(_dgesdd_lwork(m, n, compute_uv=0, full_matrices=0)[0])
        _, s, _, info = _dgesdd(J, compute_uv=0, full_matrices=0, lwork=lw)
        if info == 0 and np.isfinite(s).all():
            return s
    return np.linalg.svd(J, compute_uv=False)


def _eye(n):
    e = _EYE.get(n)
    if e is None:
        e = _EYE[n] = np.eye(n)
        e.flags.writeable = False
    return e


def damped_pinv(J: np.ndarray, sigma_threshold: float, damping: float) -> tuple[np.ndarray, float]:
    """(J^+, mu): exact right pseudo-inverse J^T (J J^T)^-1 when sigma_min(J) >=
    sigma_threshold, else the damped J^T (J J^T + mu^2 I)^-1 (see module doc)."""
    J = np.asarray(J)
    s = _singular_values(J) if J.dtype == np.float64 else np.linalg.svd(J, compute_uv=False)
    smin = float(s[-1]) if s.size and J.shape[0] <= J.shape[1] else 0.0
    mu2 = 0.0
    if smin < sigma_threshold:
        mu2 = damping ** 2 * (1.0 - (smin / sigma_threshold) ** 2)
    JJ = J @ J.T + mu2 * _eye(J.shape[0])
    if JJ.dtype == np.float64 and J.dtype == np.float64 and np.isfinite(JJ).all():
        _, _, X, info = _dgesv(JJ, J)
        if info == 0:
            return np.ascontiguousarray(X).T, float(np.sqrt(mu2))
    return np.linalg.solve(JJ, J).T, float(np.sqrt(mu2))


class RobotController:
    """PD bending controller with the FE model's Jacobian (eqs. 21-23).

    Args:
        n_a: number of cables.
        K_P, K_D: gains (paper: 0.2, 0.002 at the tracker rate).
        d_min, d_max: cable displacement limits (m), scalar or (n_a,).
        max_step: maximum change of any cable displacement per update (m).
        mode: "decoupled" (projected, default) or "coupled" (3D, Fig. 1).
        sigma_threshold, damping: damped least squares near singularity (m/m).
        d0: initial cable displacement (m).
    """

    def __init__(self, n_a: int = 4, K_P: float = 0.2, K_D: float = 0.002,
                 d_min=-0.01, d_max=0.01, max_step=1e-3, mode: str = "decoupled",
                 sigma_threshold: float = 1e-3, damping: float = 1e-2, d0=None):
        if mode not in ("decoupled", "coupled"):
            raise ValueError(f"mode must be 'decoupled' or 'coupled', got {mode!r}")
        self.n_a = int(n_a)
        self.K_P, self.K_D = float(K_P), float(K_D)
        self.d_min = np.broadcast_to(np.asarray(d_min, float), (n_a,)).copy()
        self.d_max = np.broadcast_to(np.asarray(d_max, float), (n_a,)).copy()
        if np.any(self.d_min > self.d_max):
            raise ValueError(f"d_min must be <= d_max, got {self.d_min} > {self.d_max}")
        self.max_step = np.broadcast_to(np.asarray(max_step, float), (n_a,)).copy()
        if np.any(self.max_step <= 0):
            raise ValueError(f"max_step must be > 0, got {self.max_step}")
        self.mode = mode
        self.sigma_threshold, self.damping = float(sigma_threshold), float(damping)
        d = np.zeros(n_a) if d0 is None else np.asarray(d0, float)
        if d.shape != (n_a,):
            raise ValueError(f"d0 must have shape ({n_a},), got {d.shape}")
        self.cable_displacement = np.clip(d, self.d_min, self.d_max)
        self.e_prev: np.ndarray | None = None
        self.last_error: np.ndarray | None = None
        self.last_damping = 0.0
        self.last_u = np.zeros(n_a)

    def reset(self, d0=None):
        self.e_prev = None
        self.last_error = None
        self.last_u = np.zeros(self.n_a)
        if d0 is not None:
            self.cable_displacement = np.clip(np.asarray(d0, float), self.d_min, self.d_max)

    def error(self, tip_measured, P, frame, target=None) -> np.ndarray:
        """Decoupled: [P_y, P_z]^T (tip - P) (2,); coupled: tip - target (3,), target
        defaulting to P. ``frame`` (3,3) has columns P_x, P_y, P_z (world)."""
        d = np.asarray(tip_measured, float) - np.asarray(P if target is None else target, float)
        if self.mode == "decoupled":
            return np.asarray(frame, float)[:, 1:3].T @ d
        return d

    def update(self, tip_measured, P, frame, J_a_3d, valid: bool = True, target=None) -> np.ndarray:
        """One control step; returns the new cable displacement command (n_a,) (m).

        tip_measured (3,) m world; P (3,) nearest trajectory point (m, world); frame
        (3,3) rotation with columns [P_x, P_y, P_z]; J_a_3d (3, n_a) = W_ea W_aa^-1 in the
        world frame; valid: tracker sample valid; target: coupled mode goal (default P).
        """
        if not valid:
            return self.cable_displacement.copy()
        tip = np.asarray(tip_measured, float)
        J3 = np.asarray(J_a_3d, float)
        R = np.asarray(frame, float)
        Pa = np.asarray(P, float)
        arrays = (("tip_measured", tip, (3,)), ("P", Pa, (3,)), ("frame", R, (3, 3)),
                  ("J_a_3d", J3, (3, self.n_a)))
        # each array's shape, then its finiteness, in this order (one finiteness test
        # for all when the shapes are right; the first offender is then looked up)
        for i, (name, a, shape) in enumerate(arrays):
            if a.shape != shape:
                for name2, a2, _ in arrays[:i]:
                    if not np.isfinite(a2).all():
                        raise ValueError(f"{name2} must be finite")
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
        if not np.isfinite(np.concatenate((tip, Pa, R.ravel(), J3.ravel()))).all():
            for name, a, _ in arrays:
                if not np.isfinite(a).all():
                    raise ValueError(f"{name} must be finite")
        e = self.error(tip, Pa, R, target)
        J = R[:, 1:3].T @ J3 if self.mode == "decoupled" else J3
        if self.e_prev is None:
            self.e_prev = e
        Jp, self.last_damping = damped_pinv(J, self.sigma_threshold, self.damping)
        u = -Jp @ (self.K_P * e + self.K_D * (e - self.e_prev))
        ratio = float((np.abs(u) / self.max_step).max()) if u.size else 0.0
        if ratio > 1.0:
            u = u / ratio
        # = np.clip(d + u, d_min, d_max) (d_min <= d_max)
        new = np.minimum(np.maximum(self.cable_displacement + u, self.d_min), self.d_max)
        self.last_u = new - self.cable_displacement
        self.cable_displacement = new
        self.e_prev = e
        self.last_error = e
        return new.copy()
