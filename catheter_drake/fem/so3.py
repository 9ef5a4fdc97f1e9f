"""Batched SO(3) utilities: hat, exp, log and the right Jacobian.

All functions take arrays with a leading batch dimension: rotation vectors (n, 3) and
rotation matrices (n, 3, 3). Rotation vectors are in radians. Conventions: ``exp`` is the
Rodrigues map; ``right_jacobian(phi)`` is J_r with exp(phi + dphi) ~ exp(phi) exp(J_r dphi).
"""
from __future__ import annotations

import numpy as np

from ._jit import njit

__all__ = ["hat", "cross", "exp", "rotate", "log", "right_jacobian", "right_jacobian_inv"]

_SMALL = 1e-4  # below this angle the series expansions are used (error ~ theta^4)


# hat(v).reshape(9) = v @ _HAT: one small matrix product instead of six strided writes.
_HAT = np.zeros((3, 9))
_HAT[2, 1], _HAT[1, 2], _HAT[2, 3], _HAT[0, 5], _HAT[1, 6], _HAT[0, 7] = -1, 1, 1, -1, -1, 1
_I1 = np.array([1, 2, 0])
_I2 = np.array([2, 0, 1])
_D3 = np.arange(3)


def hat(v: np.ndarray) -> np.ndarray:
    """Skew matrices [v]x of vectors ``v`` (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, float)
    return (v @ _HAT).reshape(v.shape[:-1] + (3, 3))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products a x b of (n, 3) arrays (np.cross's checks cost more than the
    product at the sizes of a beam model)."""
    return a[:, _I1] * b[:, _I2] - a[:, _I2] * b[:, _I1]


def _coefficients(phi):
    """theta^2, and the Rodrigues coefficients a = sin t / t, b = (1 - cos t) / t^2."""
    t2 = np.einsum("...i,...i->...", phi, phi)
    t = np.sqrt(t2)
    small = t < _SMALL
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    return t, t2, small, ts, a, b


def _poly(phi, c0, c1, c2):
    """c0 I + c1 [phi] + c2 [phi]^2, using [phi]^2 = phi phi^T - |phi|^2 I."""
    t2 = np.einsum("...i,...i->...", phi, phi)
    out = (c1[..., None, None] * hat(phi) + c2[..., None, None] * (phi[..., :, None] * phi[..., None, :]))
    diag = c0 - c2 * t2
    out[..., 0, 0] += diag
    out[..., 1, 1] += diag
    out[..., 2, 2] += diag
    return out


@njit
def poly3(out, c0, c1, c2, v0, v1, v2):
    """out (3, 3) = c0 I + c1 [v]x + c2 v v^T: the form of exp, J_r, J_r^-1 on one axis."""
    out[0, 0] = c0 + c2 * v0 * v0
    out[1, 1] = c0 + c2 * v1 * v1
    out[2, 2] = c0 + c2 * v2 * v2
    out[0, 1] = -c1 * v2 + c2 * v0 * v1
    out[1, 0] = c1 * v2 + c2 * v0 * v1
    out[0, 2] = c1 * v1 + c2 * v0 * v2
    out[2, 0] = -c1 * v1 + c2 * v0 * v2
    out[1, 2] = -c1 * v0 + c2 * v1 * v2
    out[2, 1] = c1 * v0 + c2 * v1 * v2


@njit
def _exp_kernel(phi, R, out):
    """out[i] = exp([phi_i]x) (n, 3, 3), or exp([phi_i]x) @ R[i] when R has n rows."""
    n = phi.shape[0]
    E = np.empty((3, 3))
    for i in range(n):
        x, y, z = phi[i, 0], phi[i, 1], phi[i, 2]
        t2 = x * x + y * y + z * z
        if t2 < _SMALL * _SMALL:
            a = 1.0 - t2 / 6.0
            b = 0.5 - t2 / 24.0
        else:
            t = np.sqrt(t2)
            a = np.sin(t) / t
            b = (1.0 - np.cos(t)) / t2
        poly3(E, 1.0 - b * t2, a, b, x, y, z)
        if R.shape[0] == n:
            for r in range(3):
                for k in range(3):
                    out[i, r, k] = E[r, 0] * R[i, 0, k] + E[r, 1] * R[i, 1, k] + E[r, 2] * R[i, 2, k]
        else:
            out[i] = E


_NO_R = np.empty((0, 3, 3))


def exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrices exp([phi]x) for rotation vectors phi (..., 3)."""
    phi = np.asarray(phi, float)
    p = np.ascontiguousarray(phi.reshape(-1, 3))
    out = np.empty((len(p), 3, 3))
    _exp_kernel(p, _NO_R, out)
    return out.reshape(phi.shape[:-1] + (3, 3))


def rotate(phi: np.ndarray, R: np.ndarray) -> np.ndarray:
    """exp([phi_i]x) R_i for rotation vectors phi (n, 3) and frames R (n, 3, 3): the
    multiplicative update of frames by world-frame spins."""
    p = np.ascontiguousarray(phi, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    if p.ndim != 2 or R.shape != (len(p), 3, 3):
        raise ValueError(f"rotate: phi (n, 3) and R (n, 3, 3) expected, got {p.shape} and {R.shape}")
    out = np.empty_like(R)
    _exp_kernel(p, R, out)
    return out


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices R (..., 3, 3), angle in [0, pi).

    Uses theta = atan2(|v|, cos) with v the axial vector of (R - R^T)/2, which is accurate
    for all angles not close to pi (beam elements never rotate that much relative to each
    other; angles near pi lose accuracy).
    """
    R = np.asarray(R, float)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    t = np.arctan2(s, c)
    small = s < _SMALL
    factor = np.where(small, 1.0 + t * t / 6.0, t / np.where(small, 1.0, s))
    return factor[..., None] * v


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(phi) = I - (1 - cos t)/t^2 [phi] + (t - sin t)/t^3 [phi]^2."""
    phi = np.asarray(phi, float)
    t, t2, small, ts, a, b = _coefficients(phi)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / (ts ** 3))
    return _poly(phi, np.ones_like(a), -b, c)


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """J_r(phi)^-1 = I + [phi]/2 + (1/t^2 - (1 + cos t)/(2 t sin t)) [phi]^2."""
    phi = np.asarray(phi, float)
    t, t2, small, ts, a, b = _coefficients(phi)
    d = np.where(small, 1.0 / 12.0 + t2 / 720.0,
                 1.0 / (ts * ts) - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(np.where(small, 1.0, ts))))
    return _poly(phi, np.ones_like(a), np.full_like(a, 0.5), d)
