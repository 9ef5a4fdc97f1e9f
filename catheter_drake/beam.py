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

__all__ = ["effective_shear", "element_terms", "ElementTerms"]

_EX = np.array([1.0, 0.0, 0.0])


def effective_shear(C_gamma: np.ndarray, C_kappa: np.ndarray, L0: np.ndarray) -> np.ndarray:
    """Shear stiffnesses with the residual-bending-flexibility correction (see module doc)."""
    Cg = np.array(C_gamma, float, copy=True)
    # Shear along local y bends about local z (EI_z), and along z about y (EI_y).
    Cg[:, 1] = 1.0 / (1.0 / Cg[:, 1] + L0 ** 2 / (12.0 * C_kappa[:, 2]))
    Cg[:, 2] = 1.0 / (1.0 / Cg[:, 2] + L0 ** 2 / (12.0 * C_kappa[:, 1]))
    return Cg


class ElementTerms:
    """Energy, nodal gradient and tangent of every element, evaluated together.

    Attributes:
        energy: (ne,) J.
        grad: (ne, 12) dE/dq per element (N for p rows, N m for theta rows).
        K: (ne, 12, 12) symmetric tangent (or None when not requested).
        strain: (ne, 6) [Gamma, kappa].
        stress: (ne, 6) material-frame resultants [n (N), m (N m)].
    """

    __slots__ = ("energy", "grad", "K", "strain", "stress")


def _relative_rotation_terms(Dr: np.ndarray):
    """For relative rotations Dr (ne,3,3): phi = log Dr, exp(phi/2), J_r(phi)^-1 and
    M = J_r(phi/2) J_r(phi)^-1 / 2, all as polynomials in K = [phi] sharing one set of
    trigonometric values (K^3 = -t^2 K reduces the product M to degree 2)."""
    v = 0.5 * np.stack([Dr[:, 2, 1] - Dr[:, 1, 2], Dr[:, 0, 2] - Dr[:, 2, 0], Dr[:, 1, 0] - Dr[:, 0, 1]], axis=1)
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
    eye = np.eye(3)

    def poly(c0, c1, c2):
        return (c0 - c2 * t2)[:, None, None] * eye + c1[:, None, None] * K + c2[:, None, None] * P

    one = np.ones_like(t)
    return phi, poly(one, e1, e2), poly(one, np.full_like(t, b1), b2), poly(0.5 * one, m1, m2)


def element_terms(p: np.ndarray, R: np.ndarray, L0: np.ndarray, C_gamma: np.ndarray,
                  C_kappa: np.ndarray, kappa0: np.ndarray | None = None,
                  tangent: bool = True, geometric: bool = True) -> ElementTerms:
    """Evaluate all elements of a chain with node positions ``p`` (N,3) and frames ``R`` (N,3,3).

    ``C_gamma`` must already hold the effective shear stiffnesses (:func:`effective_shear`).
    """
    Ra, Rb = R[:-1], R[1:]
    Dr = np.swapaxes(Ra, 1, 2) @ Rb
    phi, Eh, Jinv, M = _relative_rotation_terms(Dr)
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

    stress = np.concatenate([n, m], axis=1)
    out = ElementTerms()
    out.energy = 0.5 * L0 * (np.einsum("ei,ei->e", gam, n) + np.einsum("ei,ei->e", kap, m))
    out.grad = (stress[:, None, :] @ B)[:, 0]
    out.strain = np.concatenate([gam, kap], axis=1)
    out.stress = stress
    out.K = None
    if tangent:
        Dm = np.concatenate([C_gamma, C_kappa], axis=1) / L
        K = np.swapaxes(B * Dm[:, :, None], 1, 2) @ B
        if geometric:
            Nw = (Rm @ n[:, :, None])[:, :, 0]
            S = 0.5 * so3.hat(Nw)
            for t in (slice(3, 6), slice(9, 12)):
                K[:, 0:3, t] += S
                K[:, t, 0:3] -= S
                K[:, 6:9, t] -= S
                K[:, t, 6:9] += S
            outer = 0.5 * (Nw[:, :, None] * d[:, None, :] + d[:, :, None] * Nw[:, None, :])
            Ktt = 0.25 * (outer - np.einsum("ei,ei->e", Nw, d)[:, None, None] * np.eye(3))
            for ti in (slice(3, 6), slice(9, 12)):
                for tj in (slice(3, 6), slice(9, 12)):
                    K[:, ti, tj] += Ktt
        out.K = 0.5 * (K + np.swapaxes(K, 1, 2))
    return out
