"""Quasi-static Coulomb contact in constraint space: the forward friction problem.

Rows are grouped in blocks. A block of one row is a unilateral row (a position-controlled
cable or a frictionless contact): ``0 <= lam ⊥ w >= 0``. A block of three rows
``[n, t1, t2]`` is a frictional contact (normal, then two orthonormal tangents), with
``w = W lam + q`` the normal gap and the tangential displacement increment of the
catheter's material point over the step, and the circular Coulomb cone of coefficient mu::

    0 <= lam_n ⊥ w_n >= 0,   |lam_t| <= mu lam_n,
    stick: w_t = 0;   slip: |lam_t| = mu lam_n and w_t = -s lam_t / |lam_t|, s >= 0
    (the tangential force opposes the slip: maximum dissipation).

Units are the caller's (constraint space: lam in N, W in m/N, q and w in m).

Method (:func:`solve_friction`): projected Gauss-Seidel over the blocks (each block solved
exactly for the others held: a unilateral row in closed form; a contact by the zero force
if its free gap is open, else the stick solution if it lies in the cone, else the slip
solution, found as the root in the slip angle of the 1-D condition "the tangential
displacement is parallel to the slip direction", bracketed on a scan of the circle and
bisected), warm-started, then a semismooth Newton polish on the Alart-Curnier function
with a backtracking line search, its Jacobian that of a proximal problem (W + D with D a
small multiple of W's diagonal that follows the residual down, :func:`_newton`): it stays
nonsingular when W is singular (redundant contacts, several samples on one rigid wall, the
forces not unique but w unique) and converges fast once the modes are right; the two
alternate until the residual is below ``tol``.

Residual (:func:`friction_residual`), with s_lam = max|lam| and s_w = max(max|q|, max|W lam|)
(each 1 when zero), the largest over blocks of

* normal complementarity: max(-lam_n / s_lam, -w_n / s_w, |lam_n w_n| / (s_lam s_w));
* cone feasibility: max(0, |lam_t| - mu lam_n) / s_lam;
* maximum dissipation (De Saxce's bipotential gap, >= 0 inside the cone and 0 exactly
  when stick or slip against the force): (mu lam_n |w_t| + lam_t . w_t) / (s_lam s_w).

Products rather than separate relative terms, so a contact with both force ~ 0 and gap ~ 0
reports no violation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fem._jit import ensure_compiled, njit

__all__ = ["FrictionResult", "solve_friction", "friction_residual", "SEPARATED", "STICK", "SLIP"]

SEPARATED, STICK, SLIP = 0, 1, 2
"""Contact modes of a frictional block (and of a unilateral row: SEPARATED or STICK = active);
a block whose normal force is of round-off size beside its open gap is SEPARATED."""

_SCAN = 48          # slip-angle scan points of the exact block solve
_BISECT = 60        # bisection steps on the bracketed slip angle


@dataclass
class FrictionResult:
    """lam (n,), w = W lam + q (n,), mode per block, residual (module doc), sweeps of
    Gauss-Seidel, Newton iterations, status ``"solved"`` or ``"failed: ..."``."""

    lam: np.ndarray
    w: np.ndarray
    mode: np.ndarray
    residual: float
    sweeps: int
    newton: int
    status: str


@njit
def _slip_eval(A, b, mu, phi):
    """For slip direction d = (cos phi, sin phi): (valid, f, lam_n, u1, u2) with lam_t =
    -mu lam_n d, the normal row satisfied, u the tangential displacement and f = d x u."""
    c, s = np.cos(phi), np.sin(phi)
    g1, g2 = -mu * c, -mu * s
    a0 = A[0, 0] + A[0, 1] * g1 + A[0, 2] * g2
    if not a0 > 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    ln = -b[0] / a0
    u1 = ln * (A[1, 0] + A[1, 1] * g1 + A[1, 2] * g2) + b[1]
    u2 = ln * (A[2, 0] + A[2, 1] * g1 + A[2, 2] * g2) + b[2]
    return True, c * u2 - s * u1, ln, u1, u2


@njit
def _solve3(A, r):
    """A^-1 r for a 3x3 A (Cramer); (x, ok)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    x = np.zeros(3)
    if not abs(det) > 0.0:
        return x, False
    c10 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c20 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c21 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    x[0] = (c00 * r[0] + c10 * r[1] + c20 * r[2]) / det
    x[1] = (c01 * r[0] + c11 * r[1] + c21 * r[2]) / det
    x[2] = (c02 * r[0] + c12 * r[1] + c22 * r[2]) / det
    return x, True


@njit
def _contact_block(A, b, mu, out):
    """Exact solution ``out`` (3,) of one frictional contact, w = A lam + b; returns its mode."""
    out[:] = 0.0
    if b[0] >= 0.0:
        return SEPARATED
    x, ok = _solve3(A, -b)
    if ok and x[0] > 0.0 and np.hypot(x[1], x[2]) <= mu * x[0]:
        out[:] = x
        return STICK
    # slip: scan the circle from the direction opposite the stick solution's tangential force
    phi0 = np.arctan2(-x[2], -x[1]) if ok else 0.0
    best = -1.0
    best_lo = 0.0
    dphi = 2.0 * np.pi / _SCAN
    for k in range(1, _SCAN + 1):
        for sgn in (1.0, -1.0):
            lo = phi0 + sgn * (k - 1) * dphi
            hi = phi0 + sgn * k * dphi
            vl, fl, _, _, _ = _slip_eval(A, b, mu, lo)
            vh, fh, _, _, _ = _slip_eval(A, b, mu, hi)
            if vl and vh and fl * fh <= 0.0:
                c, s = np.cos(0.5 * (lo + hi)), np.sin(0.5 * (lo + hi))
                vm, fm, _, m1, m2 = _slip_eval(A, b, mu, 0.5 * (lo + hi))
                if vm and c * m1 + s * m2 >= 0.0:
                    best = 1.0
                    best_lo = lo if sgn > 0 else hi
                    break
        if best > 0.0:
            break
    if best < 0.0:  # no slip root: the projection of the stick solution on the cone
        if ok and x[0] > 0.0:
            t = np.hypot(x[1], x[2])
            out[0] = x[0]
            out[1] = mu * x[0] * x[1] / t
            out[2] = mu * x[0] * x[2] / t
            return SLIP
        return SEPARATED
    lo = best_lo
    hi = lo + dphi
    _, flo, _, _, _ = _slip_eval(A, b, mu, lo)
    for _ in range(_BISECT):
        mid = 0.5 * (lo + hi)
        _, fm, _, _, _ = _slip_eval(A, b, mu, mid)
        if fm * flo <= 0.0:
            hi = mid
        else:
            lo, flo = mid, fm
    phi = 0.5 * (lo + hi)
    _, _, ln, _, _ = _slip_eval(A, b, mu, phi)
    out[0] = ln
    out[1] = -mu * ln * np.cos(phi)
    out[2] = -mu * ln * np.sin(phi)
    return SLIP


@njit
def _scales(lam, w, q):
    """(s_lam, s_w) of the residual (module doc)."""
    s_lam = 0.0
    s_w = 0.0
    for i in range(lam.shape[0]):
        s_lam = max(s_lam, abs(lam[i]))
        s_w = max(s_w, abs(q[i]), abs(w[i] - q[i]))
    return (s_lam if s_lam > 0.0 else 1.0), (s_w if s_w > 0.0 else 1.0)


@njit
def _residual(lam, w, q, W, ptr, mu):
    s_lam, s_w = _scales(lam, w, q)
    r = 0.0
    for k in range(ptr.shape[0] - 1):
        i = ptr[k]
        ln, wn = lam[i], w[i]
        r = max(r, -ln / s_lam, -wn / s_w, abs(ln * wn) / (s_lam * s_w))
        if ptr[k + 1] - i == 3:
            lt = np.hypot(lam[i + 1], lam[i + 2])
            wt = np.hypot(w[i + 1], w[i + 2])
            r = max(r, (lt - mu[k] * ln) / s_lam,
                    (mu[k] * ln * wt + lam[i + 1] * w[i + 1] + lam[i + 2] * w[i + 2]) / (s_lam * s_w))
    return r


@njit
def _modes(lam, w, q, ptr, mu, mode):
    """The mode of each block: SEPARATED when its normal force, relative to the largest
    force, is not above its gap relative to the largest displacement (so a force of
    round-off size at an open gap is no contact), else STICK or SLIP (at the cone)."""
    s_lam, s_w = _scales(lam, w, q)
    for k in range(ptr.shape[0] - 1):
        i = ptr[k]
        if lam[i] <= 0.0 or lam[i] * s_w <= w[i] * s_lam:
            mode[k] = SEPARATED
        elif ptr[k + 1] - i == 1:
            mode[k] = STICK
        elif np.hypot(lam[i + 1], lam[i + 2]) < mu[k] * lam[i] * (1.0 - 1e-9):
            mode[k] = STICK
        else:
            mode[k] = SLIP


@njit
def _gauss_seidel(W, q, ptr, mu, lam, w, sweeps, tol):
    """Block projected Gauss-Seidel sweeps on lam in place (w = W lam + q kept); returns
    (sweeps done, residual)."""
    n = lam.shape[0]
    nb = ptr.shape[0] - 1
    A = np.zeros((3, 3))
    b = np.zeros(3)
    x = np.zeros(3)
    r = _residual(lam, w, q, W, ptr, mu)
    done = 0
    while done < sweeps and r > tol:
        for k in range(nb):
            i = ptr[k]
            if ptr[k + 1] - i == 1:
                d = W[i, i]
                new = max(0.0, lam[i] - w[i] / d) if d > 0.0 else lam[i]
                dl = new - lam[i]
                if dl != 0.0:
                    lam[i] = new
                    for j in range(n):
                        w[j] += W[j, i] * dl
                continue
            for a in range(3):
                b[a] = w[i + a]
                for c in range(3):
                    A[a, c] = W[i + a, i + c]
                    b[a] -= W[i + a, i + c] * lam[i + c]
            _contact_block(A, b, mu[k], x)
            for a in range(3):
                dl = x[a] - lam[i + a]
                if dl != 0.0:
                    lam[i + a] = x[a]
                    for j in range(n):
                        w[j] += W[j, i + a] * dl
        done += 1
        if done % 32 == 0:  # the incremental w drifts by round-off
            w[:] = W @ lam + q
        r = _residual(lam, w, q, W, ptr, mu)
    w[:] = W @ lam + q
    return done, _residual(lam, w, q, W, ptr, mu)


@njit
def _ac_function(W, q, ptr, mu, rho, lam, F, J, with_jacobian):
    """Alart-Curnier function F(lam) (and its generalised Jacobian J) with per-block
    augmentation rho: a unilateral row lam - max(0, lam - rho w); a contact
    lam_n - max(0, z_n) and lam_t - P_{|.| <= mu max(0, z_n)}(lam_t - rho w_t)."""
    n = lam.shape[0]
    w = W @ lam + q
    if with_jacobian:
        J[:, :] = 0.0
    for k in range(ptr.shape[0] - 1):
        i = ptr[k]
        p = rho[k]
        zn = lam[i] - p * w[i]
        if zn <= 0.0:
            F[i] = lam[i]
            if with_jacobian:
                J[i, i] = 1.0
        else:
            F[i] = p * w[i]
            if with_jacobian:
                for j in range(n):
                    J[i, j] = p * W[i, j]
        if ptr[k + 1] - i == 1:
            continue
        R = mu[k] * max(zn, 0.0)
        z1 = lam[i + 1] - p * w[i + 1]
        z2 = lam[i + 2] - p * w[i + 2]
        zt = np.hypot(z1, z2)
        if zt <= R:
            F[i + 1] = p * w[i + 1]
            F[i + 2] = p * w[i + 2]
            if with_jacobian:
                for j in range(n):
                    J[i + 1, j] = p * W[i + 1, j]
                    J[i + 2, j] = p * W[i + 2, j]
        else:
            e1, e2 = z1 / zt, z2 / zt
            F[i + 1] = lam[i + 1] - R * e1
            F[i + 2] = lam[i + 2] - R * e2
            if with_jacobian:
                # d(R e) = e dR + (R / |z|) (I - e e^T) dz, dz = dlam_t - rho W_t dlam,
                # dR = mu dz_n when z_n > 0
                g = R / zt
                P11, P12, P22 = g * (1.0 - e1 * e1), -g * e1 * e2, g * (1.0 - e2 * e2)
                for j in range(n):
                    dz1 = -p * W[i + 1, j]
                    dz2 = -p * W[i + 2, j]
                    if j == i + 1:
                        dz1 += 1.0
                    if j == i + 2:
                        dz2 += 1.0
                    dR = 0.0
                    if zn > 0.0:
                        dR = mu[k] * ((1.0 if j == i else 0.0) - p * W[i, j])
                    J[i + 1, j] = (1.0 if j == i + 1 else 0.0) - e1 * dR - (P11 * dz1 + P12 * dz2)
                    J[i + 2, j] = (1.0 if j == i + 2 else 0.0) - e2 * dR - (P12 * dz1 + P22 * dz2)
    return w


@njit
def _newton_step(J, F):
    """dx with J dx = -F, the rows of J that are unit rows (the open contacts' rows of the
    Alart-Curnier Jacobian: dx_i = -F_i) eliminated first (least squares if the rest is
    singular)."""
    n = F.shape[0]
    dx = np.zeros(n)
    keep = np.empty(n, np.int64)
    nk = 0
    for a in range(n):
        unit = J[a, a] == 1.0
        if unit:
            for c in range(n):
                if c != a and J[a, c] != 0.0:
                    unit = False
                    break
        if unit:
            dx[a] = -F[a]
        else:
            keep[nk] = a
            nk += 1
    if nk == 0:
        return dx
    Jr = np.empty((nk, nk))
    r = np.empty(nk)
    for i in range(nk):
        a = keep[i]
        v = -F[a]
        for c in range(n):
            if dx[c] != 0.0:
                v -= J[a, c] * dx[c]
        r[i] = v
        for j in range(nk):
            Jr[i, j] = J[a, keep[j]]
    try:
        y = np.linalg.solve(Jr, r)
    except Exception:
        y = np.linalg.lstsq(Jr, r, rcond=1e-13)[0]
    for i in range(nk):
        dx[keep[i]] = y[i]
    return dx


@njit
def _newton(W, q, ptr, mu, lam, iterations, tol):
    """Proximal semismooth Newton on the Alart-Curnier function from lam (in place, kept
    only if it lowers the residual); returns (iterations, residual).

    Each step is the Newton step of the proximal problem at the current lam_k: W + D,
    q - D lam_k with D = eps diag(the blocks' mean diagonal of W), whose function equals
    the original one at lam_k (w is unchanged there) and whose Jacobian is nonsingular
    even when W is singular (redundant contacts: several rows of one rigid region), with
    a backtracking line search on that problem's |F|^2. eps starts at min(1e-2, 10 r) and
    follows the residual r down (eps <= 10 r, floor 1e-12): a Levenberg-Marquardt-like
    regularisation, converging in w where the forces are not unique."""
    n = lam.shape[0]
    nb = ptr.shape[0] - 1
    rho = np.zeros(nb)
    scale = np.zeros(n)
    for k in range(nb):
        i = ptr[k]
        s = 0.0
        for a in range(i, ptr[k + 1]):
            s += W[a, a]
        rho[k] = (ptr[k + 1] - i) / s if s > 0.0 else 1.0
        for a in range(i, ptr[k + 1]):
            scale[a] = s / (ptr[k + 1] - i) if s > 0.0 else 1.0
    F = np.zeros(n)
    Ft = np.zeros(n)
    J = np.zeros((n, n))
    Wr = W.copy()
    qr = np.empty(n)
    x = lam.copy()
    best = _residual(lam, W @ lam + q, q, W, ptr, mu)
    eps = max(min(1e-2, 10.0 * best), 1e-12)
    it = 0
    while it < iterations and best > tol:
        it += 1
        for a in range(n):
            Wr[a, a] = W[a, a] + eps * scale[a]
            qr[a] = q[a] - eps * scale[a] * x[a]
        _ac_function(Wr, qr, ptr, mu, rho, x, F, J, np.bool_(True))   # (not literals: one specialisation)
        phi = F @ F
        dx = _newton_step(J, F)
        t = 1.0
        ok = False
        for _ in range(30):
            xt = x + t * dx
            _ac_function(Wr, qr, ptr, mu, rho, xt, Ft, J, np.bool_(False))
            if Ft @ Ft <= (1.0 - 1e-4 * t) * phi:
                ok = True
                break
            t *= 0.5
        if not ok:
            break
        x = xt
        r = _residual(x, W @ x + q, q, W, ptr, mu)
        eps = max(min(eps, 10.0 * r), 1e-12)
        if r < best:
            best = r
            lam[:] = x
    return it, best


@njit
def _project_cones(lam, ptr, mu):
    """lam in place on each block's cone (lam_n >= 0, |lam_t| <= mu lam_n, radially)."""
    for k in range(ptr.shape[0] - 1):
        i = ptr[k]
        lam[i] = max(lam[i], 0.0)
        if ptr[k + 1] - i == 3:
            t = np.hypot(lam[i + 1], lam[i + 2])
            if t > mu[k] * lam[i]:
                f = mu[k] * lam[i] / t
                lam[i + 1] *= f
                lam[i + 2] *= f


@njit
def _solve_kernel(W, q, ptr, mu, lam, rounds, sweeps, newton_it, tol, mode):
    w = W @ lam + q
    total_sweeps = 0
    total_newton = 0
    r = _residual(lam, w, q, W, ptr, mu)
    for _ in range(rounds):
        if r <= tol:
            break
        s, r = _gauss_seidel(W, q, ptr, mu, lam, w, sweeps, tol)
        total_sweeps += s
        if r <= tol:
            break
        it, r = _newton(W, q, ptr, mu, lam, newton_it, tol)
        total_newton += it
        w[:] = W @ lam + q
    _modes(lam, w, q, ptr, mu, mode)
    return w, r, total_sweeps, total_newton


def solve_friction(W: np.ndarray, q: np.ndarray, ptr: np.ndarray, mu: np.ndarray,
                   lam0: np.ndarray | None = None, tol: float = 1e-8, rounds: int = 6,
                   sweeps: int = 200, newton_iterations: int = 300) -> FrictionResult:
    """Solve the blocked Coulomb problem (module doc) for W (n, n) symmetric PSD, q (n,).

    ``ptr`` (nb + 1,) block start rows (blocks of 1 or 3 rows, contiguous, in order);
    ``mu`` (nb,) the Coulomb coefficient of each block (ignored for 1-row blocks);
    ``lam0`` warm start (projected on the blocks' cones first). A residual above ``tol``
    after ``rounds`` of Gauss-Seidel + Newton gives status ``"failed: ..."`` with the best
    candidate.
    """
    ensure_compiled(kernel_set="friction")   # (the friction kernels ahead, at the first use)
    W = np.ascontiguousarray(W, float)
    q = np.ascontiguousarray(q, float)
    ptr = np.ascontiguousarray(ptr, np.int64)
    mu = np.ascontiguousarray(mu, float)
    n = q.shape[0]
    lam = np.zeros(n) if lam0 is None else np.array(lam0, float)
    if lam.shape != (n,) or not np.all(np.isfinite(lam)):
        lam = np.zeros(n)
    _project_cones(lam, ptr, mu)
    mode = np.zeros(len(ptr) - 1, np.int64)
    w, r, s, it = _solve_kernel(W, q, ptr, mu, lam, rounds, sweeps, newton_iterations, tol, mode)
    status = "solved" if r <= tol else f"failed: residual {r:.3g} > {tol:g}"
    return FrictionResult(lam, w, mode, float(r), int(s), int(it), status)


def friction_residual(W: np.ndarray, q: np.ndarray, ptr: np.ndarray, mu: np.ndarray,
                      lam: np.ndarray) -> float:
    """The relative residual of ``lam`` (module doc)."""
    ensure_compiled(kernel_set="friction")   # (the friction kernels ahead, at the first use)
    W = np.ascontiguousarray(W, float)
    q = np.ascontiguousarray(q, float)
    lam = np.ascontiguousarray(lam, float)
    return float(_residual(lam, W @ lam + q, q, W, np.ascontiguousarray(ptr, np.int64),
                           np.ascontiguousarray(mu, float)))
