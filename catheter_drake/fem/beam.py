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

from ._jit import njit
from .so3 import poly3

__all__ = ["effective_shear", "element_terms", "ElementTerms", "mid_frames", "rotation_terms",
           "chord_consistent_positions"]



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


# Below _SERIES_MAX rad the ten functions come from their Taylor series in t^2 (degree 18:
# truncation < 1e-17 relative there, the nearest singularity being at t = pi); elements bent
# more than that between two nodes use the closed forms.
_SERIES_MAX = 1.0
# = _series_coefficients(18), stored: deriving it with exact rationals took ~20 ms of every
# import (tests/test_kernels.py checks the table against the derivation)
_SERIES = np.array([
    [1.0, 1.0, 0.5, 0.125, 1.0, 0.5, 0.08333333333333333, 0.5, 0.125, 0.0],
    [0.16666666666666666, -0.125, 0.0625, 0.0390625, -0.08333333333333333, 0.08333333333333333,
     0.029166666666666667, 0.0, 0.0234375, 0.0],
    [0.019444444444444445, 0.0026041666666666665, 0.006510416666666667, 0.007486979166666667,
     -0.001388888888888889, 0.009722222222222222, 0.006051587301587302, 0.0, 0.0029296875, 0.0],
    [0.00205026455026455, -2.170138888888889e-05, 0.0006618923611111111, 0.001156277126736111,
     -3.306878306878307e-05, 0.001025132275132275, 0.000986276455026455, 0.0, 0.00031941731770833334, 0.0],
    [0.0002099867724867725, 9.68812003968254e-08, 6.709023127480159e-05, 0.00015904260060143848,
     -8.267195767195768e-07, 0.00010499338624338625, 0.00014065506253006254, 0.0, 3.316970098586309e-05, 0.0],
    [2.1336045641601196e-05, -2.691144455467372e-10, 6.797965451733355e-06, 2.0415274133968184e-05,
     -2.08767569878681e-08, 1.0668022820800598e-05, 1.8503498724232853e-05, 0.0, 3.387360345749628e-06, 0.0],
    [2.1633474427786596e-06, 5.096864498991235e-13, 6.887813488808023e-07, 2.5061564980411533e-06,
     -5.284190138687493e-10, 1.0816737213893298e-06, 2.3105801978983195e-06, 0.0, 3.4404274972753875e-07, 0.0],
    [2.192327134456764e-07, -7.001187498614334e-16, 6.978818039443449e-08, 2.9833012601775517e-07,
     -1.3382536530684679e-11, 1.096163567228382e-07, 2.784465451313875e-07, 0.0, 3.488392131149553e-08, 0.0],
    [2.2213930853920414e-08, 7.292903644389931e-19, 7.071021479625106e-09, 3.4727974300704085e-08,
     -3.3896802963225827e-13, 1.1106965426960207e-08, 3.2711024069534836e-08, 0.0, 3.535218814816249e-09, 0.0],
    [2.2507674795567867e-09, -5.958254611429682e-22, 7.164442708064928e-10, 3.974760725711914e-09,
     -8.586062056277845e-15, 1.1253837397783934e-09, 3.770324049238063e-09, 0.0, 3.5821387091007354e-10, 0.0],
    [2.280510770721821e-10, 3.919904349624791e-25, 7.259098158739882e-11, 4.489397094743599e-10,
     -2.174868698558062e-16, 1.1402553853609105e-10, 4.2822347220160354e-10, 0.0, 3.6295259415635785e-11, 0.0],
    [2.3106421580996967e-11, -2.1211603623510776e-28, 7.355004176819387e-12, 5.0169426806714036e-11,
     -5.5090028283602295e-18, 1.1553210790498484e-11, 4.807035559514365e-11, 0.0, 3.67749566935632e-12, 0.0],
    [2.3411704028931947e-12, 9.606704539633503e-32, 7.452177288967147e-13, 5.557645573977729e-12,
     -1.3954464685812522e-19, 1.1705852014465973e-12, 5.3449628097472264e-12, 0.0, 3.72608687713008e-13, 0.0],
    [2.3721016693292245e-13, -3.694886361397501e-35, 7.550634236314913e-14, 6.111760452351832e-13,
     -3.534707039629467e-21, 1.1860508346646122e-13, 5.896267036929236e-13, 0.0, 3.775316634667517e-14, 0.0],
    [2.4034415154237358e-14, 1.2218539554885916e-38, 7.650391980738752e-15, 6.679547076003301e-14,
     -8.953517427037546e-23, 1.2017207577118679e-14, 6.461206381686113e-14, 0.0, 3.825195858828134e-15, 0.0],
    [2.435195398382432e-15, -3.511074584737332e-42, 7.751467708163094e-16, 7.261269910376074e-15,
     -2.267952452337683e-24, 1.217597699191216e-15, 7.0400444711210115e-15, 0.0, 3.8757338184638445e-16, 0.0],
    [2.4673688033682493e-16, 8.848474255890454e-46, 7.853878831564451e-17, 7.857198073404851e-16,
     -5.744790668872202e-26, 1.2336844016841247e-16, 7.633049821344116e-16, 0.0, 3.9269394061780867e-17, 0.0],
    [2.4999672768310465e-17, -1.9715851728811172e-49, 7.95764299397611e-18, 8.467605375522427e-17,
     -1.455172475614865e-27, 1.2499836384155232e-17, 8.240495708077628e-17, 0.0, 3.9788214944078585e-18, 0.0],
    [2.532996435666915e-18, 3.9118753430180897e-53, 8.06277807152816e-19, 9.092770386503863e-18,
     -3.6859949406653103e-29, 1.2664982178334575e-18, 8.862660181750823e-18, 0.0, 4.0313890350731617e-19, 0.0]])


def _terms_needed(series: np.ndarray, eps: float = 2.0 ** -54) -> np.ndarray:
    """t_K (K = 0 .. nk): below the angle t_K the first K terms of every one of the ten
    series are enough, the first omitted term (times 1.2 for the rest of the tail, which
    shrinks faster than (t / pi)^2 per term) staying below ``eps`` of the function's
    value; t_nk = inf. Found on a grid of angles up to 1 rad."""
    nk = series.shape[0]
    out = np.zeros(nk + 1)
    t = np.linspace(1e-6, _SERIES_MAX, 4001)
    q = t * t
    vals = np.array([np.polyval(series[::-1, j], q) for j in range(series.shape[1])])
    for K in range(1, nk):
        bad = np.flatnonzero(~np.all(1.2 * np.abs(series[K][:, None]) * q ** K <= eps * np.abs(vals), axis=0))
        out[K] = _SERIES_MAX if not len(bad) else (t[bad[0] - 1] if bad[0] > 0 else 0.0)
    out[nk] = np.inf
    return out


# A constant of _rotation_kernel (its degree per angle): = _terms_needed(_SERIES), stored
# (checked against it in tests/test_kernels.py).
_TERMS_BELOW = np.array([
    0.0, 0.0, 1e-06, 0.00375099625, 0.020000979999999998, 0.053750946249999994, 0.10425089574999999,
    0.16775083224999998, 0.23975076024999997, 0.31700068299999995, 0.39700060299999995, 0.4775005224999999,
    0.55725044275, 0.63525036475, 0.711000289, 0.78425021575, 0.8545001455, 0.922000078, 0.9865000134999999,
    np.inf])

@njit
def _rotation_kernel(R, series, series_max, phi, Eh, JM):
    """phi = log(R_a^T R_b), exp(phi/2) and [J_r(phi)^-1; M] of every element (see
    :func:`rotation_terms`), written into ``phi`` (ne,3), ``Eh`` (ne,3,3), ``JM`` (ne,6,3).

    Each of the three is c0 I + c1 [v] + c2 v v^T on the axial vector v of (Dr - Dr^T)/2
    (phi = f v), with scalar coefficients of the angle t (series in t^2 or closed forms).
    A series is summed to as many terms as the angle needs (:data:`_TERMS_BELOW`, for the
    module's ``series``: 4 at 0.01 rad), the ten of them together term by term."""
    ne = R.shape[0] - 1
    nk = series.shape[0]
    coef = np.empty(10)
    Dr = np.empty((3, 3))
    for e in range(ne):
        for i in range(3):
            for j in range(3):
                Dr[i, j] = R[e, 0, i] * R[e + 1, 0, j] + R[e, 1, i] * R[e + 1, 1, j] + R[e, 2, i] * R[e + 1, 2, j]
        v0 = 0.5 * (Dr[2, 1] - Dr[1, 2])
        v1 = 0.5 * (Dr[0, 2] - Dr[2, 0])
        v2 = 0.5 * (Dr[1, 0] - Dr[0, 1])
        c = 0.5 * (Dr[0, 0] + Dr[1, 1] + Dr[2, 2] - 1.0)
        t = np.arctan2(np.sqrt(v0 * v0 + v1 * v1 + v2 * v2), c)
        q = t * t
        if t < series_max:
            K = 1
            while K < nk and t >= _TERMS_BELOW[K]:
                K += 1
            for j in range(10):
                coef[j] = series[K - 1, j]
            for k in range(K - 2, -1, -1):
                for j in range(10):
                    coef[j] = coef[j] * q + series[k, j]
        else:
            s, cs = np.sin(t), np.cos(t)
            sh, ch = np.sin(0.5 * t), np.cos(0.5 * t)
            f = t / s
            e1 = sh / t
            e2 = (1.0 - ch) / q
            a1 = -2.0 * e2
            a2 = 2.0 * (0.5 * t - sh) / (q * t)
            b1 = 0.5
            b2 = 1.0 / q - (1.0 + cs) / (2.0 * t * s)
            m1 = 0.5 * (a1 + b1 - q * (a1 * b2 + a2 * b1))
            m2 = 0.5 * (a2 + b2 + a1 * b1 - q * a2 * b2)
            ff = f * f
            coef[0] = f
            coef[1] = 1.0 - e2 * q
            coef[2] = e1 * f
            coef[3] = e2 * ff
            coef[4] = 1.0 - b2 * q
            coef[5] = b1 * f
            coef[6] = b2 * ff
            coef[7] = 0.5 - m2 * q
            coef[8] = m1 * f
            coef[9] = m2 * ff
        phi[e, 0] = coef[0] * v0
        phi[e, 1] = coef[0] * v1
        phi[e, 2] = coef[0] * v2
        poly3(Eh[e], coef[1], coef[2], coef[3], v0, v1, v2)
        poly3(JM[e, 0:3], coef[4], coef[5], coef[6], v0, v1, v2)
        poly3(JM[e, 3:6], coef[7], coef[8], coef[9], v0, v1, v2)


@njit(inline="always")
def _strains(e, p, R, L0, kappa0, phi, Eh, Rm, gam, kap, d):
    """Element e's mid frame Rm[e] = R_a exp(phi/2), chord d = p_b - p_a (3,), and strains
    gam[e] = R_m^T d / L0 - e_x, kap[e] = phi / L0 - kappa0 (1/m), in place."""
    L = L0[e]
    for i in range(3):
        a0, a1, a2 = R[e, i, 0], R[e, i, 1], R[e, i, 2]   # (scalars: the stores to Rm would reload them)
        for j in range(3):
            Rm[e, i, j] = a0 * Eh[e, 0, j] + a1 * Eh[e, 1, j] + a2 * Eh[e, 2, j]
    for i in range(3):
        d[i] = p[e + 1, i] - p[e, i]
    for j in range(3):
        gam[e, j] = (Rm[e, 0, j] * d[0] + Rm[e, 1, j] * d[1] + Rm[e, 2, j] * d[2]) / L
        kap[e, j] = phi[e, j] / L - kappa0[e, j]
    gam[e, 0] -= 1.0

@njit
def _element_kernel(p, R, L0, Cg, Ck, kappa0, phi, Eh, JM, tangent, geometric,
                    grad, K, Kmat, band, Rm, gam, kap, n, m):
    """Strains, resultants, gradient and tangent of every element (see :func:`element_terms`).

    Outputs of the tangent (with ``tangent``; each may be empty, shape (0, ...), to skip it):
    ``K`` (ne, 12, 12) each element's tangent (material + geometric with ``geometric``),
    ``Kmat`` (ne, 12, 12) its material part alone, ``band`` (6N, 12) the tangent's lower
    band, added in (``band[6e + c, r - c] += K_e[r, c]`` for r >= c, the layout of
    :func:`~.banded._assemble_band`). Each entry is computed once, geometric terms
    included, and written only to the outputs asked for (the band: its lower entries alone).

    Per element, with RmT = R_m^T and [J_r^-1; M] R_b^T, the strain map B (6 x 12) over
    [p_a, th_a, p_b, th_b] is::

        [ -RmT   [h](RmT - M R_b^T)   RmT   [h] M R_b^T ]
        [  0     -J_r^-1 R_b^T         0     J_r^-1 R_b^T ]

    grad = B^T [n; m]; K_material = B^T diag(C/L0) B. The geometric stiffness of the
    rotating resultants (leading order, symmetrised) over [dp = p_b - p_a, S = th_a + th_b,
    D = th_b - th_a]: force N_w = R_m n gives -[N_w]x / 2 between dp and S and
    sym(N_w d^T) / 8 - (N_w . d) I / 4 within S; moment mu_w = R_m m gives [mu_w]x / 4
    between S and D (the frame's rotation of mu_w plus the variation of J_r^-T; it couples
    torsion with bending and governs lateral-torsional modes of a bent rod).

    Computed block by block, never as the 6 x 12 product: with A = RmT, X1 = [h](RmT -
    M R_b^T), X2 = [h] M R_b^T, J = J_r^-1 R_b^T and Dg, Dk the diagonal stiffnesses / L0,
    the blocks of K_material are +-A^T Dg A, +-A^T Dg X_i, X_i^T Dg X_j +- J^T Dk J."""
    ne = L0.shape[0]
    d = np.empty(3)
    h = np.empty(3)
    MR = np.empty((6, 3))
    X = np.empty((2, 3, 3))     # X1 = [h](RmT - M Rb^T), X2 = [h] M Rb^T
    Y = np.empty((3, 3))
    Nw = np.empty(3)
    Mw = np.empty(3)
    S = np.empty((3, 3))
    T = np.empty((3, 3))
    Mh = np.empty((3, 3))
    to_k, to_mat, to_band = K.shape[0] == ne, Kmat.shape[0] == ne, band.shape[0] > 0
    for e in range(ne):
        L = L0[e]
        _strains(e, p, R, L0, kappa0, phi, Eh, Rm, gam, kap, d)
        for i in range(3):
            h[i] = L * (gam[e, i] + (1.0 if i == 0 else 0.0))
            n[e, i] = Cg[e, i] * gam[e, i]
            m[e, i] = Ck[e, i] * kap[e, i]
        for j in range(3):
            b0, b1, b2 = R[e + 1, j, 0], R[e + 1, j, 1], R[e + 1, j, 2]
            for i in range(6):
                MR[i, j] = JM[e, i, 0] * b0 + JM[e, i, 1] * b1 + JM[e, i, 2] * b2
        # Y = columns of (A - Mr), then X1 = [h] Y, X2 = [h] Mr
        for i in range(3):
            for j in range(3):
                Y[i, j] = Rm[e, j, i] - MR[3 + i, j]
        for j in range(3):
            for q in range(2):
                if q == 0:
                    y0, y1, y2 = Y[0, j], Y[1, j], Y[2, j]
                else:
                    y0, y1, y2 = MR[3, j], MR[4, j], MR[5, j]
                X[q, 0, j] = -h[2] * y1 + h[1] * y2
                X[q, 1, j] = h[2] * y0 - h[0] * y2
                X[q, 2, j] = -h[1] * y0 + h[0] * y1
        n0, n1, n2 = n[e, 0], n[e, 1], n[e, 2]
        m0, m1, m2 = m[e, 0], m[e, 1], m[e, 2]
        for j in range(3):
            rn = Rm[e, j, 0] * n0 + Rm[e, j, 1] * n1 + Rm[e, j, 2] * n2      # (A^T n)_j = (Rm n)_j
            jm = MR[0, j] * m0 + MR[1, j] * m1 + MR[2, j] * m2               # (J^T m)_j
            grad[e, j] = -rn
            grad[e, 6 + j] = rn
            grad[e, 3 + j] = X[0, 0, j] * n0 + X[0, 1, j] * n1 + X[0, 2, j] * n2 - jm
            grad[e, 9 + j] = X[1, 0, j] * n0 + X[1, 1, j] * n1 + X[1, 2, j] * n2 + jm
        if not tangent:
            continue
        g0, g1, g2 = Cg[e, 0] / L, Cg[e, 1] / L, Cg[e, 2] / L
        k0, k1, k2 = Ck[e, 0] / L, Ck[e, 1] / L, Ck[e, 2] / L
        # The geometric terms as 3 x 3 blocks (zero without ``geometric``): S = [N_w]x / 2,
        # Mh = [mu_w]x / 2, T = sym(N_w d^T) / 8 - (N_w . d) I / 4 (module docstring).
        if geometric:
            for i in range(3):
                Nw[i] = Rm[e, i, 0] * n0 + Rm[e, i, 1] * n1 + Rm[e, i, 2] * n2
                Mw[i] = Rm[e, i, 0] * m0 + Rm[e, i, 1] * m1 + Rm[e, i, 2] * m2
            Nd = Nw[0] * d[0] + Nw[1] * d[1] + Nw[2] * d[2]
            for i in range(3):
                for j in range(3):
                    if i == j:
                        S[i, j] = 0.0
                        Mh[i, j] = 0.0
                    else:
                        k = 3 - i - j
                        sign = 1.0 if (j - i) % 3 == 1 else -1.0
                        S[i, j] = -0.5 * sign * Nw[k]
                        Mh[i, j] = -0.5 * sign * Mw[k]
                    T[i, j] = 0.125 * (Nw[i] * d[j] + Nw[j] * d[i]) - (0.25 * Nd if i == j else 0.0)
        o = 6 * e
        for i in range(3):
            # row i of A^T, X1^T, X2^T, J^T held in scalars across j (stores to the outputs
            # would force their reloads: the compiler cannot tell the arrays apart)
            r0, r1, r2 = Rm[e, i, 0], Rm[e, i, 1], Rm[e, i, 2]
            a0, a1, a2 = X[0, 0, i], X[0, 1, i], X[0, 2, i]
            b0, b1, b2 = X[1, 0, i], X[1, 1, i], X[1, 2, i]
            u0, u1, u2 = MR[0, i], MR[1, i], MR[2, i]
            for j in range(3):
                # column j of Dg A, Dg X1, Dg X2, Dk J (A = Rm^T)
                p0, p1, p2 = g0 * Rm[e, j, 0], g1 * Rm[e, j, 1], g2 * Rm[e, j, 2]
                q0, q1, q2 = g0 * X[0, 0, j], g1 * X[0, 1, j], g2 * X[0, 2, j]
                w0, w1, w2 = g0 * X[1, 0, j], g1 * X[1, 1, j], g2 * X[1, 2, j]
                v0, v1, v2 = k0 * MR[0, j], k1 * MR[1, j], k2 * MR[2, j]
                app = r0 * p0 + r1 * p1 + r2 * p2                  # A^T Dg A
                aq1 = r0 * q0 + r1 * q1 + r2 * q2                  # A^T Dg X1
                aq2 = r0 * w0 + r1 * w1 + r2 * w2                  # A^T Dg X2
                x11 = a0 * q0 + a1 * q1 + a2 * q2                  # X1^T Dg X1
                x12 = a0 * w0 + a1 * w1 + a2 * w2                  # X1^T Dg X2
                x22 = b0 * w0 + b1 * w1 + b2 * w2                  # X2^T Dg X2
                jj = u0 * v0 + u1 * v1 + u2 * v2                   # J^T Dk J
                # the material entries at (row, column), each with its mirror (column, row):
                # (i, j), (6+i, 6+j) app; (6+i, j) -app; (3+j, i) -aq1; (9+j, i) -aq2;
                # (6+i, 3+j) aq1; (9+j, 6+i) aq2; (3+i, 3+j) x11 + jj; (9+i, 9+j) x22 + jj;
                # (9+j, 3+i) x12 - jj
                if to_mat:
                    Kmat[e, i, j] = app
                    Kmat[e, 6 + i, 6 + j] = app
                    Kmat[e, 6 + i, j] = -app
                    Kmat[e, j, 6 + i] = -app
                    Kmat[e, 3 + j, i] = -aq1
                    Kmat[e, i, 3 + j] = -aq1
                    Kmat[e, 9 + j, i] = -aq2
                    Kmat[e, i, 9 + j] = -aq2
                    Kmat[e, 6 + i, 3 + j] = aq1
                    Kmat[e, 3 + j, 6 + i] = aq1
                    Kmat[e, 9 + j, 6 + i] = aq2
                    Kmat[e, 6 + i, 9 + j] = aq2
                    Kmat[e, 3 + i, 3 + j] = x11 + jj
                    Kmat[e, 9 + i, 9 + j] = x22 + jj
                    Kmat[e, 9 + j, 3 + i] = x12 - jj
                    Kmat[e, 3 + i, 9 + j] = x12 - jj
                if geometric:   # (S, Mh skew, T symmetric: the mirrors stay symmetric)
                    sij, sji, tij, mij = S[i, j], S[j, i], T[i, j], Mh[i, j]
                    v_t1a = -aq1 - sji
                    v_t2a = -aq2 - sji
                    v_bt1 = aq1 - sij
                    v_t2b = aq2 + sji
                    v_t11 = x11 + jj + tij
                    v_t22 = x22 + jj + tij
                    v_t21 = x12 - jj + tij + mij
                else:
                    v_t1a, v_t2a, v_bt1, v_t2b = -aq1, -aq2, aq1, aq2
                    v_t11, v_t22, v_t21 = x11 + jj, x22 + jj, x12 - jj
                if to_k:
                    K[e, i, j] = app
                    K[e, 6 + i, 6 + j] = app
                    K[e, 6 + i, j] = -app
                    K[e, j, 6 + i] = -app
                    K[e, 3 + j, i] = v_t1a
                    K[e, i, 3 + j] = v_t1a
                    K[e, 9 + j, i] = v_t2a
                    K[e, i, 9 + j] = v_t2a
                    K[e, 6 + i, 3 + j] = v_bt1
                    K[e, 3 + j, 6 + i] = v_bt1
                    K[e, 9 + j, 6 + i] = v_t2b
                    K[e, 6 + i, 9 + j] = v_t2b
                    K[e, 3 + i, 3 + j] = v_t11
                    K[e, 9 + i, 9 + j] = v_t22
                    K[e, 9 + j, 3 + i] = v_t21
                    K[e, 3 + i, 9 + j] = v_t21
                if to_band:     # the lower entries (row >= column) at band[o + column, row - column]
                    if i >= j:
                        band[o + j, i - j] += app
                        band[o + 6 + j, i - j] += app
                        band[o + 3 + j, i - j] += v_t11
                        band[o + 9 + j, i - j] += v_t22
                    band[o + j, 6 + i - j] -= app
                    band[o + i, 3 + j - i] += v_t1a
                    band[o + i, 9 + j - i] += v_t2a
                    band[o + 3 + j, 3 + i - j] += v_bt1
                    band[o + 6 + i, 3 + j - i] += v_t2b
                    band[o + 3 + i, 6 + j - i] += v_t21


@njit
def _energy_kernel(p, R, L0, Cg, Ck, kappa0, phi, Eh):
    """Elastic energy (J) of the chain, sum over elements of L0/2 (Gamma . n + kappa . m)
    (n = C_g Gamma, m = C_k kappa), from the frames' rotation terms ``phi``, ``Eh`` of
    :func:`rotation_terms`: the strains alone, no gradient or tangent."""
    ne = L0.shape[0]
    Rm = np.empty((ne, 3, 3))
    gam = np.empty((ne, 3))
    kap = np.empty((ne, 3))
    d = np.empty(3)
    U = 0.0
    for e in range(ne):
        _strains(e, p, R, L0, kappa0, phi, Eh, Rm, gam, kap, d)
        acc = 0.0
        for i in range(3):
            acc += gam[e, i] * (Cg[e, i] * gam[e, i])
        acc2 = 0.0
        for i in range(3):
            acc2 += kap[e, i] * (Ck[e, i] * kap[e, i])
        U += 0.5 * L0[e] * (acc + acc2)
    return U


@njit
def _chord_kernel(p_old, dq, Rm_old, R_new, Eh_new, out):
    """out (N, 3): positions from the base ``p_old[0]`` along the new mid frames' chords,
    each element's material-frame chord h = R_m^T d advanced by its linearised change
    dh = R_m^T (dd + d x omega_m), omega_m the mean spin of its nodes (dq (N-1, 6): the
    increments of nodes 1..N-1; the base does not move)."""
    N = p_old.shape[0]
    d = np.empty(3)
    v = np.empty(3)
    c = np.zeros(3)
    zero = np.zeros(6)
    for k in range(3):
        out[0, k] = p_old[0, k]
    for e in range(N - 1):
        for k in range(3):
            d[k] = p_old[e + 1, k] - p_old[e, k]
        a0 = dq[e - 1] if e > 0 else zero
        b0 = dq[e]
        om0 = 0.5 * (a0[3] + b0[3])
        om1 = 0.5 * (a0[4] + b0[4])
        om2 = 0.5 * (a0[5] + b0[5])
        w0 = b0[0] - a0[0] + d[1] * om2 - d[2] * om1
        w1 = b0[1] - a0[1] + d[2] * om0 - d[0] * om2
        w2 = b0[2] - a0[2] + d[0] * om1 - d[1] * om0
        for k in range(3):   # h + dh = R_m^T (d + dd + d x omega)
            v[k] = Rm_old[e, 0, k] * (d[0] + w0) + Rm_old[e, 1, k] * (d[1] + w1) + Rm_old[e, 2, k] * (d[2] + w2)
        for i in range(3):
            r = 0.0
            for j in range(3):
                m = R_new[e, i, 0] * Eh_new[e, 0, j] + R_new[e, i, 1] * Eh_new[e, 1, j] + R_new[e, i, 2] * Eh_new[e, 2, j]
                r += m * v[j]
            c[i] += r
            out[e + 1, i] = out[0, i] + c[i]


def chord_consistent_positions(p_old: np.ndarray, dq: np.ndarray, Rm_old: np.ndarray, R_new: np.ndarray,
                               rot_new) -> np.ndarray:
    """Node positions (N, 3) rebuilt from the new frames ``R_new`` (their
    :func:`rotation_terms` ``rot_new``) and each element's linearised chord (see
    :meth:`~catheter_drake.fem.model.FEModel._chord_consistent_positions`)."""
    out = np.empty_like(p_old)
    _chord_kernel(np.ascontiguousarray(p_old, dtype=float), np.ascontiguousarray(dq, dtype=float),
                  np.ascontiguousarray(Rm_old, dtype=float), np.ascontiguousarray(R_new, dtype=float),
                  rot_new[1], out)
    return out


def rotation_terms(R: np.ndarray):
    """(phi, exp(phi/2), [J_r(phi)^-1; M]) of every element of a chain with frames R (N, 3, 3):
    phi = log(R_a^T R_b) (ne, 3), exp(phi/2) (ne, 3, 3) and [J_r(phi)^-1; M] (ne, 6, 3) with
    M = J_r(phi/2) J_r(phi)^-1 / 2; what :func:`element_terms` needs from the frames alone
    (pass it as ``rot`` to reuse)."""
    R = np.ascontiguousarray(R, dtype=float)
    ne = R.shape[0] - 1
    phi, Eh, JM = np.empty((ne, 3)), np.empty((ne, 3, 3)), np.empty((ne, 6, 3))
    _rotation_kernel(R, _SERIES, _SERIES_MAX, phi, Eh, JM)
    return phi, Eh, JM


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
    p = np.ascontiguousarray(p, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    phi, Eh, JM = rotation_terms(R) if rot is None else rot
    ne = len(L0)
    out = ElementTerms()
    out.L0 = L0
    out.grad = np.empty((ne, 12))
    out.Rm, out.gam, out.kap = np.empty((ne, 3, 3)), np.empty((ne, 3)), np.empty((ne, 3))
    out.n, out.m = np.empty((ne, 3)), np.empty((ne, 3))
    K = np.empty((ne, 12, 12)) if tangent else _NO_K
    Kmat = np.empty((ne, 12, 12)) if tangent and geometric else _NO_K
    k0 = np.zeros((ne, 3)) if kappa0 is None else np.ascontiguousarray(kappa0, dtype=float)
    _element_kernel(p, R, L0, C_gamma, C_kappa, k0, phi, Eh, JM, tangent, geometric,
                    out.grad, K, Kmat, _NO_BAND, out.Rm, out.gam, out.kap, out.n, out.m)
    out.K = K if tangent else None
    out.K_material = Kmat if tangent and geometric else None
    return out


_NO_K = np.empty((0, 12, 12))
_NO_BAND = np.empty((0, 12))
