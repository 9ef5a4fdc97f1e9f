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


def _series_coefficients(degree: int) -> np.ndarray:
    """Taylor coefficients in q = t^2 (exact rationals, then rounded) of the ten functions of
    the relative rotation angle t that :func:`_relative_rotation_terms` needs: column 0 is
    f = t / sin t (phi = f v), columns 1-9 the coefficients (c0, c1 f, c2 f^2) of exp(phi/2),
    J_r(phi)^-1 and M on the basis (I, [v], v v^T), v the axial vector of (Dr - Dr^T)/2."""
    from fractions import Fraction
    from math import factorial

    n = degree + 1
    A = [Fraction(0)] * (2 * n + 3)
    bern = []  # Bernoulli numbers B_0 .. B_{2n+2} (Akiyama-Tanigawa)
    for m in range(2 * n + 3):
        A[m] = Fraction(1, m + 1)
        for j in range(m, 0, -1):
            A[j - 1] = j * (A[j - 1] - A[j])
        bern.append(A[0])
    h = Fraction(1, 2)

    def mul(a, b):
        return [sum(a[i] * b[k - i] for i in range(k + 1)) for k in range(n)]

    def lin(*terms):  # sum of scalar * series
        return [sum(c * s[k] for c, s in terms) for k in range(n)]

    one = [Fraction(1)] + [Fraction(0)] * (n - 1)
    q = [Fraction(0), Fraction(1)] + [Fraction(0)] * (n - 2)
    # sin(t/2)/t, (1 - cos(t/2))/t^2, 2 (t/2 - sin(t/2))/t^3, t/sin t, 1/t^2 - cot(t/2)/(2t)
    e1 = [(-1) ** k * h ** (2 * k + 1) / factorial(2 * k + 1) for k in range(n)]
    e2 = [(-1) ** k * h ** (2 * k + 2) / factorial(2 * k + 2) for k in range(n)]
    a2 = [2 * (-1) ** k * h ** (2 * k + 3) / factorial(2 * k + 3) for k in range(n)]
    f = [Fraction(1)] + [(-1) ** (k + 1) * 2 * (2 ** (2 * k - 1) - 1) * bern[2 * k] / factorial(2 * k)
                         for k in range(1, n)]
    b2 = [(-1) ** k * bern[2 * k + 2] / factorial(2 * k + 2) for k in range(n)]
    a1 = lin((-2, e2))
    b1 = lin((h, one))
    m1 = lin((h, a1), (h, b1), (-h, mul(q, lin((1, mul(a1, b2)), (1, mul(a2, b1))))))
    m2 = lin((h, a2), (h, b2), (h, mul(a1, b1)), (-h, mul(q, mul(a2, b2))))
    f2 = mul(f, f)
    cols = [f]
    for c0, c1, c2 in ((one, e1, e2), (one, b1, b2), (b1, m1, m2)):
        cols += [lin((1, c0), (-1, mul(q, c2))), mul(c1, f), mul(c2, f2)]
    return np.array([[float(c[k]) for c in cols] for k in range(n)])


# Below _SERIES_MAX rad the ten functions come from one product with their Taylor series in
# t^2 (degree 18: truncation < 1e-17 relative there, the nearest singularity being at t = pi);
# elements bent more than that between two nodes use the closed forms.
_SERIES_MAX = 1.0
_SERIES = _series_coefficients(18)


def _closed_form_coefficients(t: np.ndarray) -> np.ndarray:
    """The columns of :func:`_series_coefficients`, from closed forms (for t >= _SERIES_MAX)."""
    q = t * t
    s, c = np.sin(t), np.cos(t)
    sh, ch = np.sin(0.5 * t), np.cos(0.5 * t)
    f = t / s
    e1 = sh / t
    e2 = (1.0 - ch) / q
    a1 = -2.0 * e2
    a2 = 2.0 * (0.5 * t - sh) / (q * t)
    b1 = 0.5
    b2 = 1.0 / q - (1.0 + c) / (2.0 * t * s)
    m1 = 0.5 * (a1 + b1 - q * (a1 * b2 + a2 * b1))
    m2 = 0.5 * (a2 + b2 + a1 * b1 - q * a2 * b2)
    ff = f * f
    return np.stack([f, 1.0 - e2 * q, e1 * f, e2 * ff, 1.0 - b2 * q, b1 * f, b2 * ff,
                     0.5 - m2 * q, m1 * f, m2 * ff], axis=1)


_I9 = np.eye(3).reshape(9)


def _geometric_map() -> np.ndarray:
    """(15, 144) map from (N_w, mu_w, vec(N_w d^T)) to the element's geometric stiffness over
    the blocks [p_a, th_a, p_b, th_b] (see element_terms)."""
    out = np.zeros((15, 4, 3, 4, 3))
    E = np.eye(3)
    for i in range(3):
        S = 0.5 * so3.hat(E[i])        # -[N_w]x / 2 between dp and th_a + th_b
        Mh = 0.5 * so3.hat(E[i])       # [mu_w]x / 4 between th_a + th_b and th_b - th_a
        for a, b in ((0, 1), (0, 3), (1, 2), (3, 2)):
            out[i, a, :, b] = S
        for a, b in ((2, 1), (2, 3), (1, 0), (3, 0)):
            out[i, a, :, b] = -S
        out[3 + i, 1, :, 3] = Mh
        out[3 + i, 3, :, 1] = -Mh
    for i in range(3):
        for j in range(3):
            T = np.zeros((3, 3))       # sym(N_w d^T) / 8 - (N_w . d) I / 4 within th_a + th_b
            T[i, j] += 0.125
            T[j, i] += 0.125
            if i == j:
                T -= 0.25 * np.eye(3)
            for a, b in ((1, 1), (3, 3), (1, 3), (3, 1)):
                out[6 + 3 * i + j, a, :, b] = T
    return out.reshape(15, 144)


_KG_MAP = _geometric_map()


def _relative_rotation_terms(Dr: np.ndarray):
    """For relative rotations Dr (ne,3,3): phi = log Dr (ne,3), exp(phi/2) (ne,3,3) and
    [J_r(phi)^-1; M] (ne,6,3) with M = J_r(phi/2) J_r(phi)^-1 / 2. Each is c0 I + c1 [phi] + c2 [phi]^2 with scalar
    functions of the angle t; written on the basis (I, [v], v v^T) of the axial vector v of
    (Dr - Dr^T)/2 (phi = f v), all three come from one product of the coefficients with
    the basis, and the coefficients from one product with their series in t^2."""
    ne = len(Dr)
    v = 0.5 * (Dr[:, _I1, _I2] - Dr[:, _I2, _I1])
    c = 0.5 * (Dr[:, 0, 0] + Dr[:, 1, 1] + Dr[:, 2, 2] - 1.0)
    t = np.arctan2(np.sqrt(np.einsum("ei,ei->e", v, v)), c)
    V = np.empty((_SERIES.shape[0], ne))  # powers of t^2, one row each
    V[0] = 1.0
    V[1:] = t * t
    np.cumprod(V, axis=0, out=V)
    coef = V.T @ _SERIES
    if t.max(initial=0.0) >= _SERIES_MAX:
        big = t >= _SERIES_MAX
        coef[big] = _closed_form_coefficients(t[big])
    basis = np.empty((ne, 3, 9))
    basis[:, 0] = _I9
    basis[:, 1] = v @ so3._HAT
    basis[:, 2] = (v[:, :, None] * v[:, None, :]).reshape(ne, 9)
    out = coef[:, 1:].reshape(ne, 3, 3) @ basis
    return coef[:, :1] * v, out[:, 0].reshape(ne, 3, 3), out[:, 1:].reshape(ne, 6, 3)


def rotation_terms(R: np.ndarray):
    """(phi, exp(phi/2), [J_r(phi)^-1; M]) of every element of a chain with frames R (N, 3, 3);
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
    phi, Eh, JM = rotation_terms(R) if rot is None else rot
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
    ne = len(L0)
    JMRbT = JM @ RbT  # [J_r^-1 R_b^T; M R_b^T]
    JRbT, MRbT = JMRbT[:, :3], JMRbT[:, 3:]
    XY = np.empty((ne, 3, 6))
    XY[:, :, :3] = RmT - MRbT
    XY[:, :, 3:] = MRbT
    HXY = so3.hat(h) @ XY

    B = np.zeros((ne, 6, 12))
    B[:, :3, 0:3] = -RmT
    B[:, :3, 3:6] = HXY[:, :, :3]
    B[:, :3, 6:9] = RmT
    B[:, :3, 9:12] = HXY[:, :, 3:]
    B[:, 3:, 3:6] = -JRbT
    B[:, 3:, 9:12] = JRbT

    out = ElementTerms()
    out.gam, out.kap, out.n, out.m, out.L0, out.Rm = gam, kap, n, m, L0, Rm
    nm = np.concatenate([n, m], axis=1)
    out.grad = (nm[:, None, :] @ B)[:, 0]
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
            # K_g is linear in (N_w, mu_w, N_w d^T): one product with a constant map.
            g = np.empty((ne, 15))
            w = nm.reshape(ne, 2, 3) @ RmT  # rows N_w^T, mu_w^T
            g[:, :6] = w.reshape(ne, 6)
            g[:, 6:] = (w[:, 0, :, None] * d[:, None, :]).reshape(ne, 9)
            out.K_material = K
            K = K + (g @ _KG_MAP).reshape(ne, 12, 12)
        out.K = K
    return out
