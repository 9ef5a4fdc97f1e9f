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

Pretension of opposite cables (``pairs`` and ``slack_margin``; off by default). The
robot's cables only pull. A pair of opposite cables (i, j) bends the catheter through the
difference of their displacements; their mean m = (d_i + d_j) / 2 only compresses it, once
both are taut, i.e. once m reaches the catheter's shortening c (axial compression under
the cables' tensions, plus the second-order path changes of the bend). Below it the pair is
slack by c - m: the law (whose pseudo-inverse moves a pair differentially) then winds the
pair for seconds before the tip moves (the paper's Fig. 7 positioning: cables 1 and 3 wind
up by about +-0.55 mm while the tip sits still). With pretension the pair's mean is set
every update to c_est - margin, c_est = (t_i + t_j) / 2 from the FE model's path
displacements t (``taut`` in :meth:`update`: the model's shape being the robot's, to the
mismatch); the difference d_i - d_j, which bends, is the law's. ``margin`` (m) keeps the
pair short of co-contraction where the model's shortening exceeds the robot's.
``last_slack`` reports the offset (c_est - margin - m) added to each cable this update.

Drive rate (``drive_step``, m per update; None, the default: off). The drives move a
cable at most so far per update (their speed times the period); a command further ahead
(the pretension's first jump, 0.5 mm on the paper's catheter) is followed updates later
while the law keeps integrating the unchanged error, and the tip overshoots. With
``drive_step`` the whole change of the command in one update (law and pretension) is
scaled down uniformly, like ``max_step``, so that no cable moves more than that.

Backlash compensation (:func:`backlash_inverse`, ``robot_loop.backlash_play``; 0 by
default: the law's command unchanged). A drive with a dead band of width b between motor
and cable (the cable's stretch across its sheath's stick band, a gear's lash) moves the
cable only once the motor has taken up b after a reversal. The classic inverse adds b/2 in
the direction of the command's last motion, so a reversal jumps the command by b.
"""
from __future__ import annotations

import numpy as np

from ..fem.constraint_space import ConstraintSpace

__all__ = ["RobotController", "actuator_jacobian", "jacobian_from_compliance", "damped_pinv", "backlash_inverse"]


def actuator_jacobian(cs: ConstraintSpace, rcond: float = 1e-9) -> np.ndarray:
    """J_a = W_ea W_aa^-1 (eq. 20), (n_e, n_a), m of tip per m of cable displacement.

    W_aa is symmetric PSD but singular whenever the cables' displacements are dependent:
    four cables at 90 degrees on a straight catheter have rank-3 H_a (pulling cables 1+3
    shortens the path exactly as 2+4 does), so W_aa has a zero eigenvalue. Eq. 20 is then
    taken with the pseudo-inverse, singular values below ``rcond`` times the largest
    dropped (the minimum-norm tension change for a cable displacement change; on
    well-conditioned W_aa this equals the inverse)."""
    return jacobian_from_compliance(cs.W_ea, cs.W_aa, rcond)


def jacobian_from_compliance(Wea: np.ndarray, Waa: np.ndarray, rcond: float = 1e-9) -> np.ndarray:
    """:func:`actuator_jacobian` from the blocks W_ea (n_e, n_a) and W_aa (n_a, n_a) (m/N)."""
    Ws = 0.5 * (Waa + Waa.T)
    w, V = np.linalg.eigh(Ws)
    keep = w > rcond * max(float(np.abs(w).max(initial=0.0)), 1e-300)
    Vk = V[:, keep]
    return (Wea @ Vk / w[keep]) @ Vk.T


def damped_pinv(J: np.ndarray, sigma_threshold: float, damping: float) -> tuple[np.ndarray, float]:
    """(J^+, mu): exact right pseudo-inverse J^T (J J^T)^-1 when sigma_min(J) >=
    sigma_threshold, else the damped J^T (J J^T + mu^2 I)^-1 (see module doc)."""
    s = np.linalg.svd(J, compute_uv=False)
    smin = float(s[-1]) if s.size and J.shape[0] <= J.shape[1] else 0.0
    mu2 = 0.0
    if smin < sigma_threshold:
        mu2 = damping ** 2 * (1.0 - (smin / sigma_threshold) ** 2)
    JJ = J @ J.T + mu2 * np.eye(J.shape[0])
    return np.linalg.solve(JJ, J).T, float(np.sqrt(mu2))


def backlash_inverse(d, d_prev, direction, play) -> tuple[np.ndarray, np.ndarray]:
    """Dead-band inverse of a cable displacement command (module doc).

    d (n_a,) m: the new uncompensated command; d_prev (n_a,) m: the previous one;
    direction (n_a,): sign (-1, 0, +1) of the command's last nonzero change (0: not moved
    yet); play (n_a,) or scalar, m >= 0: the drive's dead band (total width). Returns
    (command, direction'): direction' = sign(d - d_prev) where d != d_prev, else
    direction; command = d + play / 2 * direction' (m)."""
    d = np.asarray(d, float).reshape(-1)
    n = d.shape[0]
    prev = np.asarray(d_prev, float).reshape(-1)
    s = np.asarray(direction, float).reshape(-1)
    b = np.broadcast_to(np.asarray(play, float), (n,))
    for name, v in (("d", d), ("d_prev", prev), ("direction", s), ("play", b)):
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise ValueError(f"backlash_inverse: {name} must be {n} finite values, got {v!r}")
    if np.any(b < 0):
        raise ValueError(f"backlash_inverse: play must be >= 0 (m), got {b!r}")
    s = np.where(d > prev, 1.0, np.where(d < prev, -1.0, np.sign(s)))
    return d + 0.5 * b * s, s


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
        pairs: opposite cables [(i, j), ...] for the pretension, with ``slack_margin``
            (m, >= 0); None (default): no pretension, the paper's law.
        drive_step: largest change of any cable's command per update, pretension included
            (m, > 0, scalar or (n_a,)); None (default): off.
    """

    def __init__(self, n_a: int = 4, K_P: float = 0.2, K_D: float = 0.002,
                 d_min=-0.01, d_max=0.01, max_step=1e-3, mode: str = "decoupled",
                 sigma_threshold: float = 1e-3, damping: float = 1e-2, d0=None, pairs=None,
                 slack_margin: float | None = None, drive_step=None):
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
        if (pairs is None) != (slack_margin is None):
            raise ValueError("pairs and slack_margin go together (pretension), or neither")
        if slack_margin is not None and not (np.isfinite(slack_margin) and slack_margin >= 0):
            raise ValueError(f"slack_margin must be a finite value >= 0 (m), got {slack_margin!r}")
        self.pairs = None if pairs is None else np.asarray(pairs, int).reshape(-1, 2)
        if self.pairs is not None and (np.any(self.pairs < 0) or np.any(self.pairs >= n_a)
                                       or np.any(self.pairs[:, 0] == self.pairs[:, 1])):
            raise ValueError(f"pairs must index two different cables of {n_a}, got {pairs!r}")
        self.slack_margin = None if slack_margin is None else float(slack_margin)
        self.last_slack = np.zeros(n_a)
        self.drive_step = None
        if drive_step is not None:
            ds = np.broadcast_to(np.asarray(drive_step, float), (n_a,)).copy()
            if not np.all(np.isfinite(ds) & (ds > 0)):
                raise ValueError(f"drive_step must be finite values > 0 (m), got {drive_step!r}")
            self.drive_step = ds

    def reset(self, d0=None):
        self.e_prev = None
        self.last_error = None
        self.last_u = np.zeros(self.n_a)
        if d0 is not None:
            self.cable_displacement = np.clip(np.asarray(d0, float), self.d_min, self.d_max)

    def _pretension(self, taut, d) -> np.ndarray:
        """Offsets (n_a,) m putting each pair's mean at the model's shortening minus the margin."""
        t = np.asarray(taut, float)
        if t.shape != (self.n_a,) or not np.all(np.isfinite(t)):
            raise ValueError(f"taut must have shape ({self.n_a},) and be finite, got {t!r}")
        off = np.zeros(self.n_a)
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        o = 0.5 * (t[i] + t[j]) - self.slack_margin - 0.5 * (d[i] + d[j])
        off[i] += o
        off[j] += o
        self.last_slack = off
        return off

    def error(self, tip_measured, P, frame, target=None) -> np.ndarray:
        """Decoupled: [P_y, P_z]^T (tip - P) (2,); coupled: tip - target (3,), target
        defaulting to P. ``frame`` (3,3) has columns P_x, P_y, P_z (world)."""
        d = np.asarray(tip_measured, float) - np.asarray(P if target is None else target, float)
        if self.mode == "decoupled":
            return np.asarray(frame, float)[:, 1:3].T @ d
        return d

    def update(self, tip_measured, P, frame, J_a_3d, valid: bool = True, target=None, taut=None) -> np.ndarray:
        """One control step; returns the new cable displacement command (n_a,) (m).

        tip_measured (3,) m world; P (3,) nearest trajectory point (m, world); frame
        (3,3) rotation with columns [P_x, P_y, P_z]; J_a_3d (3, n_a) = W_ea W_aa^-1 in the
        world frame; valid: tracker sample valid; target: coupled mode goal (default P);
        taut (n_a,) m: the FE model's cable path displacements, used only with pretension
        (module doc).
        """
        if not valid:
            return self.cable_displacement.copy()
        tip = np.asarray(tip_measured, float)
        J3 = np.asarray(J_a_3d, float)
        R = np.asarray(frame, float)
        for name, a, shape in (("tip_measured", tip, (3,)), ("P", np.asarray(P, float), (3,)),
                               ("frame", R, (3, 3)), ("J_a_3d", J3, (3, self.n_a))):
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite")
        e = self.error(tip, P, R, target)
        J = R[:, 1:3].T @ J3 if self.mode == "decoupled" else J3
        if self.e_prev is None:
            self.e_prev = e
        Jp, self.last_damping = damped_pinv(J, self.sigma_threshold, self.damping)
        u = -Jp @ (self.K_P * e + self.K_D * (e - self.e_prev))
        ratio = float(np.max(np.abs(u) / self.max_step)) if u.size else 0.0
        if ratio > 1.0:
            u = u / ratio
        base = self.cable_displacement
        if self.pairs is not None and taut is not None:
            base = base + self._pretension(taut, base)
        new = np.clip(base + u, self.d_min, self.d_max)
        if self.drive_step is not None:   # the drives' travel in one update (module doc)
            du = new - self.cable_displacement
            r = float(np.max(np.abs(du) / self.drive_step))
            if r > 1.0:
                new = self.cable_displacement + du / r
        self.last_u = new - self.cable_displacement
        self.cable_displacement = new
        self.e_prev = e
        self.last_error = e
        return new.copy()
