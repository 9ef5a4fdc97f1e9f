"""Cable actuators routed through the catheter wall, with optional tendon-sheath friction.

Cable k passes through a guide at every node i of its routing (first..last), at the
offset r_k = r (0, cos a, sin a) in the node's cross-section frame, and is anchored at the
last one. Its path length is L(x) = sum |g_{i+1} - g_i| with g_i = p_i + R_i r_k, and its
actuator displacement is delta_a = L0 - L(x) (pulling is positive), L0 being the length in
the straight reference configuration.

The row H_a = d delta_a / dx has translational and rotational parts at every guide, so a
tension lambda_a gives, through H_a^T lambda_a, the correct force at every guide (pointing
along the bisector of the cable's turn) and the anchoring force at the termination - not a
tip wrench. For a straight tip-terminated cable this gives a constant moment T r, i.e. a
circular arc of curvature T r / EI.

Tendon-sheath friction (``friction`` mu_c per cable, capstan law). The cable turns by the
wrap angle theta_i = angle(t_(i-1), t_i) at each interior guide i (t_e: unit direction of
span e, numbered from the actuator end). While it slides, the tension drops across a guide
by exp(-mu_c theta_i) in the direction of sliding: pulled (sliding towards the actuator)
T_e = T_(e-1) exp(-mu_c theta_e); released T_e = T_(e-1) exp(+mu_c theta_e). Between the two
the guide sticks and the span keeps the tension it held. One rule gives all three, from the
actuator end::

    T_first = lambda_a,   T_e = clip(T_e,held, T_(e-1) exp(-mu_c theta_e), T_(e-1) exp(mu_c theta_e))

(:func:`capstan_profile`), T_held being the profile of the last step, kept in the model's
state (``BeamState.cable_profile``): which exponential it lies on is the direction of the
cable's last motion, and a profile inside the band is held until the actuator tension has
changed by enough to make the guides slip again (from the actuator end on, as in a real
tendon-sheath: the loop of bend vs tension). A cable starting with no held profile slides as
pulled. mu_c = 0 gives T_e = lambda_a everywhere and the frictionless arithmetic, bit for bit.

Equilibrium solves (``FEModel.solve``) apply this rule with the profile of their starting
state held for the whole solve: the equilibrium reached from it, stick band included. A
time step (``FEModel.step``, one Newton step; ``FEModel.linearise``) instead takes, for
each cable, the exponential of the direction of its last motion (``BeamState.cable_motion``,
from the commands between steps): an inextensible cable that its drive moves slides at
every guide, so the band is crossed within the step in which the drive reverses (the
actuator tension drops or rises by up to exp(2 mu_c theta) at constant displacement), and the
profile is held while the drive does not move. (Reading the direction from the solved
tensions would not do: they zigzag from step to step in the one-Newton-step scheme.)

What lambda_a and delta_a mean with friction. lambda_a is the tension at the actuator end
(the drive's force); delta_a = L0 - L(x) stays the cable's geometric displacement (an
inextensible cable: what the drive measures). The loads on the catheter follow the local
tension: sum_e T_e (-d l_e / dx) = lambda_a Hs_a^T, Hs_a = sum_e (T_e / lambda_a)(-d l_e / dx)
the secant row (= H_a for mu_c = 0). The actuator row of the constraint space is the slope
row Hd_a = sum_e (d T_e / d lambda_a)(-d l_e / dx), the loads' change per unit of actuator
tension (= Hs_a while every guide slides; only the spans up to the first one that holds
while some stick), and the loads' rest, (Hs_a - Hd_a)^T lambda_a, is a load of the free
motion. W = H K^-1 H^T is built from Hd_a, so it stays symmetric positive semi-definite
(the LCP stays a convex QP, the inverse unchanged). The exact linearisation of delta_a is
H_a; its difference from Hd_a (the friction's non-reciprocity, |H_a - Hd_a| <= (1 -
exp(-mu_c theta)) |H_a| while sliding) at the tensions T the rows were built with goes into
the row's value (``FEModel._linearise``): delta_free = delta_a + H_a (dx_free + K^-1 Hd_a^T T)
+ Hd_a (...)(lambda_a - T), exact for a slack cable and at a fixed point (lambda_a = T,
dx = 0), where equilibrium with the frictional loads and delta_a(x) = commanded both hold;
only the response to a change of tension uses the symmetric part. J_a = W_ea W_aa^-1 is
then the tip motion per unit of slope-row displacement, within that factor of
d tip / d delta_a.

The tangent is that of the loads with the profile held (T_e fixed): exact while the cable
sticks, and missing the (non-symmetric) change of the ratios with the wrap angles while it
slides (the tangent only sets the convergence rate).
"""
from __future__ import annotations

import numpy as np

from ._jit import njit
from .catheter import CatheterSpec

__all__ = ["Cables", "CableFriction", "capstan_profile", "tangent_into_band"]


@njit
def capstan_profile(theta, on, mu, T0, held, sense, prof, ratio, slope):
    """Span tensions of every cable by the capstan rule with a stick band (module doc).

    theta (N, a) wrap angle at each guide (rad; 0 where not interior), on (N, a) routing,
    mu (a,), T0 (a,) actuator-end tensions (N), held (N - 1, a) last profile (N), sense (a,)
    the way T0 is changing (>= 0 growing, < 0 falling). Writes prof (N - 1, a) span
    tensions (N), ratio = prof / T0 (where T0 = 0, the ratios of a cable starting to be
    pulled, exp(-mu sum theta)) and slope = d prof / d T0 for a change of T0 that way:
    the product of the guides' factors up to the first span that holds (zero beyond it).
    Cables with mu = 0 get prof = T0 and ratio = slope = 1 on their spans."""
    N = on.shape[0]
    a = on.shape[1]
    tie = 1e-9  # relative: a span at a limit to round-off slips if T0 moves that way
    for k in range(a):
        t = T0[k]
        r = 1.0
        d = 1.0
        first = True
        for e in range(N - 1):
            if not (on[e, k] and on[e + 1, k]):
                prof[e, k] = 0.0
                ratio[e, k] = 0.0
                slope[e, k] = 0.0
                continue
            if not first and mu[k] > 0.0:
                g = np.exp(mu[k] * theta[e, k])
                lo = t / g
                hi = t * g
                h = held[e, k]
                r = r / g
                if h < lo or (sense[k] >= 0.0 and h <= lo * (1.0 + tie)):
                    d = d / g
                elif h > hi or (sense[k] < 0.0 and h >= hi * (1.0 - tie)):
                    d = d * g
                else:
                    d = 0.0
                t = lo if h < lo else (hi if h > hi else h)
            first = False
            prof[e, k] = t
            if T0[k] > 0.0:
                ratio[e, k] = t / T0[k]
                slope[e, k] = d
            else:
                ratio[e, k] = r
                slope[e, k] = r
    return 0


@njit
def _guide_row(out, f, w):
    """Row entries (6,) at a guide of a cable whose length changes by f . dg there:
    -f on the position, -(w x f) on the rotation (dg = dp + dtheta x w)."""
    out[0] = -f[0]
    out[1] = -f[1]
    out[2] = -f[2]
    out[3] = f[1] * w[2] - f[2] * w[1]
    out[4] = f[2] * w[0] - f[0] * w[2]
    out[5] = f[0] * w[1] - f[1] * w[0]


@njit
def _cable_kernel(p, R, off, on, L0, T, fric, mu, T0, held, sense, want_K, delta, H, K, theta, prof, ratio,
                  slope, Hs, w, tt, ln):
    """Path lengths, rows and load tangent of every cable (see :meth:`Cables.evaluate`).

    Writes delta (a,) = L0 - L(x), H (a, N, 6), the guide offsets w (N, a, 3) m (world),
    unit span directions tt (N - 1, a, 3) (to be given zero) and span lengths ln (N - 1, a)
    m (to be given ones) and, where ``want_K`` and T[k] > 0, the tangent of the cable loads
    into K (ne, 12, 12) (:func:`_tangent_block`). With ``fric``: the wrap angles theta
    (N, a), the span tensions prof, ratios and slopes (N - 1, a) from the actuator tensions
    T0 and the held profile (:func:`capstan_profile`); H is then the row weighted by the
    slopes (the loads' change per unit of T0), Hs (a, N, 6) the one weighted by the ratios
    (the loads are T0 Hs^T), and K uses the span tensions T[k] ratio[e, k]. Returns -1, or
    e * a + k for the first zero-length span (e, k)."""
    N = p.shape[0]
    a = off.shape[0]
    for i in range(N):
        for k in range(a):
            for r in range(3):
                w[i, k, r] = R[i, r, 0] * off[k, 0] + R[i, r, 1] * off[k, 1] + R[i, r, 2] * off[k, 2]
    for k in range(a):
        total = 0.0
        for e in range(N - 1):
            if not (on[e, k] and on[e + 1, k]):
                continue
            s0 = p[e + 1, 0] + w[e + 1, k, 0] - p[e, 0] - w[e, k, 0]
            s1 = p[e + 1, 1] + w[e + 1, k, 1] - p[e, 1] - w[e, k, 1]
            s2 = p[e + 1, 2] + w[e + 1, k, 2] - p[e, 2] - w[e, k, 2]
            l = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            if not l > 0.0:
                return e * a + k
            ln[e, k] = l
            tt[e, k, 0] = s0 / l
            tt[e, k, 1] = s1 / l
            tt[e, k, 2] = s2 / l
            total += l
        delta[k] = L0[k] - total
    if fric:
        for k in range(a):
            for i in range(N):
                theta[i, k] = 0.0
                if 0 < i < N - 1 and on[i - 1, k] and on[i, k] and on[i + 1, k]:
                    c = tt[i - 1, k, 0] * tt[i, k, 0] + tt[i - 1, k, 1] * tt[i, k, 1] + tt[i - 1, k, 2] * tt[i, k, 2]
                    x0 = tt[i - 1, k, 1] * tt[i, k, 2] - tt[i - 1, k, 2] * tt[i, k, 1]
                    x1 = tt[i - 1, k, 2] * tt[i, k, 0] - tt[i - 1, k, 0] * tt[i, k, 2]
                    x2 = tt[i - 1, k, 0] * tt[i, k, 1] - tt[i - 1, k, 1] * tt[i, k, 0]
                    theta[i, k] = np.arctan2(np.sqrt(x0 * x0 + x1 * x1 + x2 * x2), c)
        capstan_profile(theta, on, mu, T0, held, sense, prof, ratio, slope)
    f = np.empty(3)
    fs = np.empty(3)
    for k in range(a):
        for i in range(N):
            for r in range(3):   # dL/dg_i = t_(i-1) - t_i (span-weighted with friction)
                fa = tt[i - 1, k, r] if i > 0 else 0.0
                fb = tt[i, k, r] if i < N - 1 else 0.0
                if fric:
                    da = fa * slope[i - 1, k] if i > 0 else 0.0
                    db = fb * slope[i, k] if i < N - 1 else 0.0
                    fa = fa * ratio[i - 1, k] if i > 0 else 0.0
                    fb = fb * ratio[i, k] if i < N - 1 else 0.0
                    fs[r] = da - db
                f[r] = fa - fb
            if fric:   # Hs: the secant (load) row; H: the slope row
                _guide_row(Hs[k, i], f, w[i, k])
                _guide_row(H[k, i], fs, w[i, k])
            else:
                _guide_row(H[k, i], f, w[i, k])
    if want_K:
        acc = np.empty((12, 12))
        for e in range(N - 1):
            _tangent_block(e, w, tt, ln, T, ratio, on, fric, acc, f)
            for r in range(12):
                for c in range(r + 1):
                    K[e, r, c] = acc[r, c]
                    K[e, c, r] = acc[r, c]
    return -1


@njit
def _tangent_block(e, w, tt, ln, T, ratio, on, fric, acc, f):
    """Element e's block (12, 12) of the cable load tangent into acc (its lower triangle;
    the rest is left as it was): the guide terms T (sym(f w^T) - (f . w) I) on the rotation
    of node e (and of the last node, for the last element), then each cable's span block,
    in cable order. w, tt, ln, ratio as :func:`_cable_kernel` wrote them, T (a,) N the
    actuator tensions (cables with T <= 0 add nothing); f (3,) scratch."""
    N = w.shape[0]
    a = w.shape[1]
    for r in range(12):
        for c in range(r + 1):
            acc[r, c] = 0.0
    for k in range(a):
        if not T[k] > 0.0:
            continue
        for i in range(e, N if e == N - 2 else e + 1):
            for r in range(3):
                fa = tt[i - 1, k, r] if i > 0 else 0.0
                fb = tt[i, k, r] if i < N - 1 else 0.0
                if fric:
                    fa = fa * ratio[i - 1, k] if i > 0 else 0.0
                    fb = fb * ratio[i, k] if i < N - 1 else 0.0
                f[r] = fa - fb
            # guide term T (sym(f w^T) - (f . w) I) on node i's rotation
            fw = f[0] * w[i, k, 0] + f[1] * w[i, k, 1] + f[2] * w[i, k, 2]
            o = 3 if i == e else 9
            for r in range(3):
                for c in range(r + 1):
                    v = 0.5 * T[k] * (f[r] * w[i, k, c] + f[c] * w[i, k, r])
                    if r == c:
                        v -= T[k] * fw
                    acc[o + r, o + c] += v
    for k in range(a):
        if not (T[k] > 0.0 and on[e, k] and on[e + 1, k]):
            continue
        # span block E^T P E, P = (T / l)(I - t t^T) (exactly symmetric), E = [I, Sa, -I, Sb]
        # (Sa = -[w_a]x, Sb = [w_b]x): its lower 3 x 3 blocks X_i^T P X_j (X = I, Sa, -I, Sb),
        # each entry the sum over the three rows in order, as the full product's (to the last
        # bit, the zeros of Sa and Sb included), written out in scalars (PA = P Sa, PB = P Sb);
        # spans added in cable order onto the guide terms.
        s = (T[k] * ratio[e, k] if fric else T[k]) / ln[e, k]
        t0, t1, t2 = tt[e, k, 0], tt[e, k, 1], tt[e, k, 2]
        P00 = s * (1.0 - t0 * t0)
        P10 = s * (0.0 - t1 * t0)
        P11 = s * (1.0 - t1 * t1)
        P20 = s * (0.0 - t2 * t0)
        P21 = s * (0.0 - t2 * t1)
        P22 = s * (1.0 - t2 * t2)
        wa0, wa1, wa2 = w[e, k, 0], w[e, k, 1], w[e, k, 2]
        wb0, wb1, wb2 = w[e + 1, k, 0], w[e + 1, k, 1], w[e + 1, k, 2]
        nwa0, nwa1, nwa2, nwb0, nwb1, nwb2 = -wa0, -wa1, -wa2, -wb0, -wb1, -wb2
        PA00 = P00 * 0.0 + P10 * nwa2 + P20 * wa1
        PA01 = P00 * wa2 + P10 * 0.0 + P20 * nwa0
        PA02 = P00 * nwa1 + P10 * wa0 + P20 * 0.0
        PA10 = P10 * 0.0 + P11 * nwa2 + P21 * wa1
        PA11 = P10 * wa2 + P11 * 0.0 + P21 * nwa0
        PA12 = P10 * nwa1 + P11 * wa0 + P21 * 0.0
        PA20 = P20 * 0.0 + P21 * nwa2 + P22 * wa1
        PA21 = P20 * wa2 + P21 * 0.0 + P22 * nwa0
        PA22 = P20 * nwa1 + P21 * wa0 + P22 * 0.0
        PB00 = P00 * 0.0 + P10 * wb2 + P20 * nwb1
        PB01 = P00 * nwb2 + P10 * 0.0 + P20 * wb0
        PB02 = P00 * wb1 + P10 * nwb0 + P20 * 0.0
        PB10 = P10 * 0.0 + P11 * wb2 + P21 * nwb1
        PB11 = P10 * nwb2 + P11 * 0.0 + P21 * wb0
        PB12 = P10 * wb1 + P11 * nwb0 + P21 * 0.0
        PB20 = P20 * 0.0 + P21 * wb2 + P22 * nwb1
        PB21 = P20 * nwb2 + P21 * 0.0 + P22 * wb0
        PB22 = P20 * wb1 + P21 * nwb0 + P22 * 0.0
        acc[0, 0] += P00
        acc[3, 3] += 0.0 * PA00 + nwa2 * PA10 + wa1 * PA20
        acc[6, 6] += P00
        acc[9, 9] += 0.0 * PB00 + wb2 * PB10 + nwb1 * PB20
        acc[3, 0] += PA00
        acc[6, 0] += -P00
        acc[6, 3] += -PA00
        acc[9, 0] += PB00
        acc[9, 3] += 0.0 * PA00 + wb2 * PA10 + nwb1 * PA20
        acc[9, 6] += -PB00
        acc[3, 1] += PA10
        acc[6, 1] += -P10
        acc[6, 4] += -PA01
        acc[9, 1] += PB10
        acc[9, 4] += 0.0 * PA01 + wb2 * PA11 + nwb1 * PA21
        acc[9, 7] += -PB10
        acc[3, 2] += PA20
        acc[6, 2] += -P20
        acc[6, 5] += -PA02
        acc[9, 2] += PB20
        acc[9, 5] += 0.0 * PA02 + wb2 * PA12 + nwb1 * PA22
        acc[9, 8] += -PB20
        acc[1, 0] += P10
        acc[4, 3] += wa2 * PA00 + 0.0 * PA10 + nwa0 * PA20
        acc[7, 6] += P10
        acc[10, 9] += nwb2 * PB00 + 0.0 * PB10 + wb0 * PB20
        acc[4, 0] += PA01
        acc[7, 0] += -P10
        acc[7, 3] += -PA10
        acc[10, 0] += PB01
        acc[10, 3] += nwb2 * PA00 + 0.0 * PA10 + wb0 * PA20
        acc[10, 6] += -PB01
        acc[1, 1] += P11
        acc[4, 4] += wa2 * PA01 + 0.0 * PA11 + nwa0 * PA21
        acc[7, 7] += P11
        acc[10, 10] += nwb2 * PB01 + 0.0 * PB11 + wb0 * PB21
        acc[4, 1] += PA11
        acc[7, 1] += -P11
        acc[7, 4] += -PA11
        acc[10, 1] += PB11
        acc[10, 4] += nwb2 * PA01 + 0.0 * PA11 + wb0 * PA21
        acc[10, 7] += -PB11
        acc[4, 2] += PA21
        acc[7, 2] += -P21
        acc[7, 5] += -PA12
        acc[10, 2] += PB21
        acc[10, 5] += nwb2 * PA02 + 0.0 * PA12 + wb0 * PA22
        acc[10, 8] += -PB21
        acc[2, 0] += P20
        acc[5, 3] += nwa1 * PA00 + wa0 * PA10 + 0.0 * PA20
        acc[8, 6] += P20
        acc[11, 9] += wb1 * PB00 + nwb0 * PB10 + 0.0 * PB20
        acc[5, 0] += PA02
        acc[8, 0] += -P20
        acc[8, 3] += -PA20
        acc[11, 0] += PB02
        acc[11, 3] += wb1 * PA00 + nwb0 * PA10 + 0.0 * PA20
        acc[11, 6] += -PB02
        acc[2, 1] += P21
        acc[5, 4] += nwa1 * PA01 + wa0 * PA11 + 0.0 * PA21
        acc[8, 7] += P21
        acc[11, 10] += wb1 * PB01 + nwb0 * PB11 + 0.0 * PB21
        acc[5, 1] += PA12
        acc[8, 1] += -P21
        acc[8, 4] += -PA21
        acc[11, 1] += PB12
        acc[11, 4] += wb1 * PA01 + nwb0 * PA11 + 0.0 * PA21
        acc[11, 7] += -PB12
        acc[2, 2] += P22
        acc[5, 5] += nwa1 * PA02 + wa0 * PA12 + 0.0 * PA22
        acc[8, 8] += P22
        acc[11, 11] += wb1 * PB02 + nwb0 * PB12 + 0.0 * PB22
        acc[5, 2] += PA22
        acc[8, 2] += -P22
        acc[8, 5] += -PA22
        acc[11, 2] += PB22
        acc[11, 5] += wb1 * PA02 + nwb0 * PA12 + 0.0 * PA22
        acc[11, 8] += -PB22



@njit
def tangent_into_band(tangent, band):
    """Add the cable load tangent ``tangent`` (the tuple :meth:`Cables.evaluate` gives with
    ``into_band``) to the lower band ``band`` (6N, 12) (out[6e + c, r - c] += K_e[r, c], in
    element order, as :func:`~.banded._assemble_band` adds per-element blocks). Nothing
    when its span lengths are not (N - 1, a) (no tensioned cable)."""
    w, tt, ln, T, ratio, on, fric = tangent
    ne = w.shape[0] - 1
    if ln.shape[0] != ne or ne < 1:
        return
    acc = np.empty((12, 12))
    f = np.empty(3)
    for e in range(ne):
        _tangent_block(e, w, tt, ln, T, ratio, on, fric, acc, f)
        o = 6 * e
        for c in range(12):
            for r in range(c, 12):
                band[o + c, r - c] += acc[r, c]


class Cables:
    """All cables of one catheter: routing data and the vectorised length/Jacobian.

    ``friction``: tendon-sheath friction coefficient mu_c per cable (default 0);
    ``friction_play`` (m, default 0): how far a drive must move back before a reversal
    counts in a time step (FEModel._sliding)."""

    def __init__(self, n_nodes: int, routes: list[tuple[int, int]], offsets: np.ndarray,
                 names: list[str] | None = None, max_tension=None, displacement_limits=None, friction=None,
                 friction_play=None):
        self.n_nodes = n_nodes
        self.routes = [np.arange(a, b + 1) for a, b in routes]
        self.offsets = np.asarray(offsets, float).reshape(-1, 3)  # local frame, m
        self.names = names or [f"cable_{k + 1}" for k in range(len(routes))]
        self.max_tension = (np.full(len(routes), np.inf) if max_tension is None
                            else np.asarray(max_tension, float))
        self.displacement_limits = (np.tile([-np.inf, np.inf], (len(routes), 1)) if displacement_limits is None
                                    else np.asarray(displacement_limits, float))
        self.friction = np.zeros(len(routes)) if friction is None else np.asarray(friction, float).reshape(-1)
        if self.friction.shape != (len(routes),) or not np.all(np.isfinite(self.friction)) \
                or np.any(self.friction < 0):
            raise ValueError(f"Cables: friction must be {len(routes)} finite values >= 0, got {friction!r}")
        self.has_friction = bool(np.any(self.friction > 0))  # the model then keeps a tension profile
        self.friction_play = (np.zeros(len(routes)) if friction_play is None
                              else np.asarray(friction_play, float).reshape(-1))  # m, FEModel._sliding
        if self.friction_play.shape != (len(routes),) or not np.all(np.isfinite(self.friction_play)) \
                or np.any(self.friction_play < 0):
            raise ValueError(f"Cables: friction_play must be {len(routes)} finite values >= 0 (m), "
                             f"got {friction_play!r}")
        self.L0 = np.zeros(len(routes))

    @classmethod
    def from_spec(cls, spec: CatheterSpec) -> "Cables":
        routes = [spec.cable_nodes(c) for c in spec.cables]
        offsets = [[0.0, c.offset_radius * np.cos(c.angle), c.offset_radius * np.sin(c.angle)]
                   for c in spec.cables]
        return cls(spec.nodes, routes, np.array(offsets).reshape(-1, 3), [c.name for c in spec.cables],
                   [c.max_tension for c in spec.cables],
                   [[c.min_displacement, c.max_displacement] for c in spec.cables],
                   [c.friction for c in spec.cables], [c.friction_play for c in spec.cables])

    @property
    def count(self) -> int:
        return len(self.routes)


    def set_reference(self, p: np.ndarray, R: np.ndarray) -> None:
        """Take the current path lengths as L0 (call with the straight rest configuration)."""
        self.L0 = self.lengths(p, R)

    def _routing(self) -> np.ndarray:
        """(N, a) bool: guide (i, k) exists where node i is on cable k's routing."""
        on = getattr(self, "_on", None)
        if on is None:
            on = np.zeros((self.n_nodes, self.count), dtype=np.bool_)
            for k, r in enumerate(self.routes):
                on[r, k] = True
            self._on = on
        return on

    def lengths(self, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Path lengths L(x) (a,), m."""
        if not self.count:
            return np.zeros(0)
        a = self.count
        delta = np.empty(a)
        _cable_kernel(np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(R, dtype=float), self.offsets,
                      self._routing(), np.zeros(a), np.zeros(a), False, self.friction, _NO_T, _NO_P, _NO_T, False,
                      delta, np.empty((a, self.n_nodes, 6)), _NO_K, _NO_P, _NO_P, _NO_P, _NO_P, _NO_H,
                      *self._span_buffers())
        return -delta

    def guide_points(self, p: np.ndarray, R: np.ndarray) -> list[np.ndarray]:
        """World positions of every cable's guides, one (k_i, 3) array per cable."""
        return [p[r] + R[r] @ self.offsets[k] for k, r in enumerate(self.routes)]

    def displacement_and_jacobian(self, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """delta_a = L0 - L(x) (a,) and H_a = d delta_a / dq (a, 6N), q node-major [p, theta]
        (the frictionless row; :meth:`evaluate` gives the work-conjugate one with friction)."""
        delta, H, _ = self.evaluate(p, R)
        return delta, H

    def geometric_stiffness(self, p: np.ndarray, R: np.ndarray, tensions: np.ndarray) -> np.ndarray:
        """Tangent of the cable loads T d^2 L / dq^2 as per-element blocks (ne, 12, 12)."""
        return self.evaluate(p, R, tensions)[2]

    def evaluate(self, p: np.ndarray, R: np.ndarray, tensions: np.ndarray | None = None,
                 held: np.ndarray | None = None, friction: "CableFriction | None" = None,
                 sense: np.ndarray | None = None, into_band: bool = False):
        """delta_a (a,), H_a (a, 6N) and, with ``tensions`` (N), the tangent of the cable
        loads T d^2 L / dq^2 as per-element blocks (ne, 12, 12) (else None); with
        ``into_band`` instead the tuple :func:`tangent_into_band` adds to a band (the
        per-element blocks are then never formed; with no tensioned cable, None as well).

        A tensioned cable resists being pulled off its straight spans: each span (guides
        at nodes i, i+1) adds E^T (T / l)(I - t t^T) E with E = [I, -[w_a]x, -I, [w_b]x],
        and each guide adds T (sym(f w^T) - (f . w) I) on its rotation (the second-order
        rotation of its offset w). This term balances the compressive geometric stiffness
        a tendon puts into the beam; without it Newton steps drift out of the bending
        plane under large tensions.

        Friction: give ``friction`` (a :class:`CableFriction` to fill) to evaluate the
        capstan profile at the actuator tensions ``tensions`` (zeros if None) from the
        ``held`` span tensions (N - 1, a) (zeros if None: a cable starting to be pulled),
        ``sense`` (a,) the way the tensions are changing (default growing). H_a is then the
        slope row (the loads' change per unit of actuator tension), ``friction.secant`` the
        row whose transpose times the tensions is the loads, and the tangent uses the span
        tensions (module doc). Without it the frictionless rows, whatever ``friction`` the
        cables have.
        """
        a = self.count
        N = self.n_nodes
        if not a:
            return np.zeros(0), np.zeros((0, 6 * N)), None
        want_K = tensions is not None
        T = np.ascontiguousarray(tensions, dtype=float) if want_K else np.zeros(a)
        loaded = want_K and bool((T > 0).any())
        K = np.zeros((N - 1, 12, 12)) if loaded and not into_band else _NO_K
        delta, H = np.empty(a), np.empty((a, N, 6))
        fric = friction is not None
        if fric:
            hp = np.zeros((N - 1, a)) if held is None else np.ascontiguousarray(held, dtype=float)
            if hp.shape != (N - 1, a):
                raise ValueError(f"Cables.evaluate: held must have shape {(N - 1, a)}, got {hp.shape}")
            sn = np.ones(a) if sense is None else np.ascontiguousarray(sense, dtype=float)
            friction.held = hp
            friction.theta = np.zeros((N, a))
            friction.profile, friction.ratio, friction.slope = (np.zeros((N - 1, a)) for _ in range(3))
            Hs = np.empty((a, N, 6))
            args = (hp, sn, friction.theta, friction.profile, friction.ratio, friction.slope, Hs)
        else:
            args = (_NO_P, _NO_T, _NO_P, _NO_P, _NO_P, _NO_P, _NO_H)
        spans = self._span_buffers()
        bad = _cable_kernel(np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(R, dtype=float),
                            self.offsets, self._routing(), self.L0, T, fric, self.friction, T, args[0], args[1],
                            K.shape[0] > 0, delta, H, K, *args[2:], *spans)
        if bad >= 0:
            e, k = divmod(bad, a)
            raise FloatingPointError(f"cable {self.names[k]}: two guides coincide (zero-length span at "
                                     f"nodes {e}-{e + 1})")
        if fric:
            friction.secant = Hs.reshape(a, -1)
        if into_band:
            tangent = (*spans, T, friction.ratio if fric else _NO_P, self._routing(), fric) if loaded else None
            return delta, H.reshape(a, -1), tangent
        return delta, H.reshape(a, -1), (K if K.shape[0] else None)

    def _span_buffers(self):
        """Fresh guide offsets (N, a, 3), span directions (zeros) and lengths (ones) for
        :func:`_cable_kernel`."""
        N, a = self.n_nodes, self.count
        return np.empty((N, a, 3)), np.zeros((N - 1, a, 3)), np.ones((N - 1, a))

    def profile(self, friction: "CableFriction", tensions: np.ndarray) -> np.ndarray:
        """Span tensions (N - 1, a), N, for actuator tensions ``tensions`` (a,) with the wrap
        angles and held profile of ``friction`` (an :meth:`evaluate` output)."""
        prof, ratio, slope = (np.zeros_like(friction.profile) for _ in range(3))
        capstan_profile(friction.theta, self._routing(), self.friction, np.asarray(tensions, dtype=float),
                        friction.held, np.ones(self.count), prof, ratio, slope)
        return prof


class CableFriction:
    """What one friction evaluation leaves (filled by :meth:`Cables.evaluate`): the wrap
    angles ``theta`` (N, a) rad at each guide, the ``held`` profile it started from, the
    span tensions ``profile`` (N - 1, a) N, ``ratio`` = profile / actuator tension,
    ``slope`` = d profile / d actuator tension and the ``secant`` row (a, 6N), whose
    transpose times the actuator tensions is the cables' loads."""

    theta: np.ndarray
    held: np.ndarray
    profile: np.ndarray
    ratio: np.ndarray
    slope: np.ndarray
    secant: np.ndarray


_NO_K = np.empty((0, 12, 12))
_NO_P = np.empty((0, 0))
_NO_T = np.empty(0)
_NO_H = np.empty((0, 0, 6))
