"""Geometrically exact 3D beam elements (Simo-Reissner rod, one-point quadrature).

Each element joins nodes a and b. With R_a, R_b the nodal frames (columns: axis, y, z)
and d = p_b - p_a, the element's relative rotation is phi = log(R_a^T R_b), its mid frame
R_m = R_a exp(phi/2), and its strains, in the mid (material) frame, are::

    Gamma = R_m^T d / L0 - e_x     (extension, two shears)
    kappa = phi / L0               (torsion, two curvatures)

The element energy is E = L0/2 (Gamma^T C_g Gamma + kappa^T C_k kappa). These strain
measures are exact for arbitrarily large rotations and objective, so the internal forces
F = -dE/dx are exact for the discrete model; the discretisation converges at O(h^2) to
the Kirchhoff-Cosserat rod (the elastica in the plane).

Shear stiffness: one-point quadrature of a two-node Timoshenko element is exact for
linear statics if its shear stiffness is replaced by 1/(1/(kGA) + L0^2/(12 EI)) (MacNeal's
residual bending flexibility); :func:`effective_shear` does that, so small deflections
match Euler-Bernoulli/Timoshenko nodal values exactly and large ones converge fast.

Variations use world-frame spins: R <- exp([dtheta]) R. Per element the DOF order is
[p_a (3), theta_a (3), p_b (3), theta_b (3)]. The tangent is the exact material part
B^T D B / L0 plus the leading-order geometric stiffness of the rotating force resultant
(symmetrised); it only sets the Newton convergence rate, not the equilibrium.
"""
from __future__ import annotations

import numpy as np

from . import so3

__all__ = ["effective_shear", "element_terms", "ElementTerms", "mid_frames", "rotation_terms"]

_EX = np.array([1.0, 0.0, 0.0])
_I1 = np.array([2, 0, 1])
_I2 = np.array([1, 2, 0])
_DIAG6 = np.arange(6)
_DIAG3 = np.arange(3)
# C maps element DOFs [p_a, th_a, p_b, th_b] to [p_b - p_a, th_a + th_b, th_b - th_a]: the geometric
# stiffness is C^T G C with G = [[0, -S], [S, T]] (see element_terms).


def effective_shear(C_gamma: np.ndarray, C_kappa: np.ndarray, L0: np.ndarray) -> np.ndarray:
    """Shear stiffnesses with the residual-bending-flexibility correction (see module doc)."""
    Cg = np.array(C_gamma, float, copy=True)
    # Shear along local y bends about local z (EI_z), and along z about y (EI_y).
    Cg[:, 1] = 1.0 / (1.0 / Cg[:, 1] + L0 ** 2 / (12.0 * C_kappa[:, 2]))
    Cg[:, 2] = 1.0 / (1.0 / Cg[:, 2] + L0 ** 2 / (12.0 * C_kappa[:, 1]))
    return Cg


class ElementTerms:
    """Gradient and tangent of every element, evaluated together.

    Attributes:
        grad: (ne, 12) dE/dq per element (N for p rows, N m for theta rows).
        K: (ne, 12, 12) symmetric tangent (or None when not requested).
        K_material: (ne, 12, 12) its material part B^T D B / L0 alone (always positive
            semi-definite), when the geometric part was added; else None (K is material).
        Rm: (ne, 3, 3) mid frames.
        gam, kap: (ne, 3) strains Gamma and kappa; n, m: (ne, 3) material-frame force
            (N) and moment (N m) resultants; ``energy`` (ne,) J and ``strain``/``stress``
            (ne, 6) are derived on request.
    """

    __slots__ = ("grad", "K", "K_material", "gam", "kap", "n", "m", "L0", "Rm")

    @property
    def energy(self) -> np.ndarray:
        return 0.5 * self.L0 * (np.einsum("ei,ei->e", self.gam, self.n) + np.einsum("ei,ei->e", self.kap, self.m))

    @property
    def strain(self) -> np.ndarray:
        return np.concatenate([self.gam, self.kap], axis=1)

    @property
    def stress(self) -> np.ndarray:
        return np.concatenate([self.n, self.m], axis=1)


def _relative_rotation_terms(Dr: np.ndarray):
    """For relative rotations Dr (ne,3,3): phi = log Dr, exp(phi/2), J_r(phi)^-1 and
    M = J_r(phi/2) J_r(phi)^-1 / 2, all as polynomials in K = [phi] sharing one set of
    trigonometric values (K^3 = -t^2 K reduces the product M to degree 2)."""
    v = 0.5 * (Dr[:, _I1, _I2] - Dr[:, _I2, _I1])
    s = np.sqrt(np.einsum("ei,ei->e", v, v))
    c = 0.5 * (Dr[:, 0, 0] + Dr[:, 1, 1] + Dr[:, 2, 2] - 1.0)
    t = np.arctan2(s, c)
    t2 = t * t
    small = t < 1e-3
    any_small = bool(small.any())
    ts = np.where(small, 1.0, t) if any_small else t
    ss = np.where(small, 1.0, s) if any_small else s
    ch = np.sqrt(np.maximum(0.5 * (1.0 + c), 0.0))          # cos(t/2)
    sh = s / (2.0 * np.maximum(ch, 1e-300))                  # sin(t/2)
    ts2 = ts * ts
    f = ts / ss
    # exp(phi/2) = I + e1 K + e2 K^2
    e1 = sh / ts
    e2 = (1.0 - ch) / ts2
    # J_r(phi/2) = I + a1 K + a2 K^2 ; J_r(phi)^-1 = I + b1 K + b2 K^2
    a1 = -2.0 * e2
    a2 = 2.0 * (0.5 * ts - sh) / (ts2 * ts)
    b1 = 0.5
    b2 = 1.0 / ts2 - (1.0 + c) / (2.0 * ts * ss)
    if any_small:  # series expansions where the closed forms cancel
        i = np.nonzero(small)[0]
        q = t2[i]
        f[i] = 1.0 + q / 6.0
        e1[i] = 0.5 - q / 48.0
        e2[i] = 0.125 - q / 384.0
        a1[i] = -(0.25 - q / 192.0)
        a2[i] = 1.0 / 24.0 - q / 1920.0
        b2[i] = 1.0 / 12.0 + q / 720.0
    phi = f[:, None] * v
    m1 = 0.5 * (a1 + b1 - t2 * (a1 * b2 + a2 * b1))
    m2 = 0.5 * (a2 + b2 + a1 * b1 - t2 * a2 * b2)
    K = so3.hat(phi)
    P = phi[:, :, None] * phi[:, None, :]
    # The three polynomials c0 I + c1 K + c2 K^2 (K^2 = P - t^2 I) in one broadcast.
    ne = len(t)
    c1 = np.empty((ne, 3))
    c1[:, 0], c1[:, 1], c1[:, 2] = e1, b1, m1
    c2 = np.empty((ne, 3))
    c2[:, 0], c2[:, 1], c2[:, 2] = e2, b2, m2
    diag = c2 * (-t2[:, None])
    diag[:, :2] += 1.0
    diag[:, 2] += 0.5
    out = c1[:, :, None, None] * K[:, None] + c2[:, :, None, None] * P[:, None]
    out[:, :, _DIAG3, _DIAG3] += diag[:, :, None]
    return phi, out[:, 0], out[:, 1], out[:, 2]


def rotation_terms(R: np.ndarray):
    """(phi, exp(phi/2), J_r(phi)^-1, M) of every element of a chain with frames R (N, 3, 3);
    what :func:`element_terms` needs from the frames alone (pass it as ``rot`` to reuse)."""
    Ra = R[:-1]
    return _relative_rotation_terms(np.swapaxes(Ra, 1, 2) @ R[1:])


def mid_frames(R: np.ndarray, rot=None) -> np.ndarray:
    """Mid frames R_m = R_a exp(log(R_a^T R_b) / 2) of all elements of a chain (ne, 3, 3)."""
    return R[:-1] @ (rotation_terms(R) if rot is None else rot)[1]


def element_terms(p: np.ndarray, R: np.ndarray, L0: np.ndarray, C_gamma: np.ndarray,
                  C_kappa: np.ndarray, kappa0: np.ndarray | None = None,
                  tangent: bool = True, geometric: bool = True, rot=None) -> ElementTerms:
    """Evaluate all elements of a chain with node positions ``p`` (N,3) and frames ``R`` (N,3,3).

    ``C_gamma`` must already hold the effective shear stiffnesses (:func:`effective_shear`).
    ``rot``: :func:`rotation_terms` of these frames, when already computed.
    """
    Ra, Rb = R[:-1], R[1:]
    phi, Eh, Jinv, M = rotation_terms(R) if rot is None else rot
    Rm = Ra @ Eh
    d = p[1:] - p[:-1]
    h = (d[:, None, :] @ Rm)[:, 0]  # R_m^T d
    L = L0[:, None]
    gam = h / L - _EX
    kap = phi / L if kappa0 is None else phi / L - kappa0
    n = C_gamma * gam
    m = C_kappa * kap

    RbT = np.swapaxes(Rb, 1, 2)
    RmT = np.swapaxes(Rm, 1, 2)
    Hh = so3.hat(h)
    MRbT = M @ RbT
    JRbT = Jinv @ RbT

    ne = len(L0)
    B = np.zeros((ne, 6, 12))
    B[:, :3, 0:3] = -RmT
    B[:, :3, 3:6] = Hh @ (RmT - MRbT)
    B[:, :3, 6:9] = RmT
    B[:, :3, 9:12] = Hh @ MRbT
    B[:, 3:, 3:6] = -JRbT
    B[:, 3:, 9:12] = JRbT

    out = ElementTerms()
    out.gam, out.kap, out.n, out.m, out.L0, out.Rm = gam, kap, n, m, L0, Rm
    out.grad = (np.concatenate([n, m], axis=1)[:, None, :] @ B)[:, 0]
    out.K = None
    out.K_material = None
    if tangent:
        Dm = np.concatenate([C_gamma, C_kappa], axis=1) / L
        K = np.swapaxes(B * Dm[:, :, None], 1, 2) @ B  # symmetric by construction
        if geometric:
            # K_g = C^T G C over [dp = p_b - p_a, S = th_a + th_b, D = th_b - th_a]: the
            # leading-order (symmetrised) geometric stiffness of the rotating resultants.
            # Force N_w = R_m n: -[N_w]x / 2 between dp and S, and sym(N_w d^T) / 8 -
            # (N_w . d) I / 4 within S. Moment mu_w = R_m m: [mu_w]x / 4 between S and D
            # (the frame's rotation of mu_w plus the variation of J_r^-T; it couples
            # torsion with bending and governs lateral-torsional modes of a bent rod).
            Nw = (Rm @ n[:, :, None])[:, :, 0]
            mw = (Rm @ m[:, :, None])[:, :, 0]
            S = 0.5 * so3.hat(Nw)
            T = 0.125 * (Nw[:, :, None] * d[:, None, :] + d[:, :, None] * Nw[:, None, :])
            T[:, _DIAG3, _DIAG3] -= 0.25 * np.einsum("ei,ei->e", Nw, d)[:, None]
            Mh = 0.5 * so3.hat(mw)          # 2 x [mu_w]x / 4
            out.K_material = K
            # C^T G C written out over the blocks [p_a, th_a, p_b, th_b]: S couples the
            # positions (0, 2) with the rotations (1, 3); T and Mh sit among the rotations.
            Kg = np.empty((ne, 4, 3, 4, 3))
            Kg[:, 0, :, 0] = Kg[:, 2, :, 2] = Kg[:, 0, :, 2] = Kg[:, 2, :, 0] = 0.0
            Kg[:, 0, :, 1] = Kg[:, 0, :, 3] = Kg[:, 1, :, 2] = Kg[:, 3, :, 2] = S
            Kg[:, 2, :, 1] = Kg[:, 2, :, 3] = Kg[:, 1, :, 0] = Kg[:, 3, :, 0] = -S
            Kg[:, 1, :, 1] = Kg[:, 3, :, 3] = T
            Kg[:, 1, :, 3] = T + Mh
            Kg[:, 3, :, 1] = T - Mh
            K = K + Kg.reshape(ne, 12, 12)
        out.K = K
    return out
