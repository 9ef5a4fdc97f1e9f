"""Trapezoidal point-to-point motion profiles (the emulated drive's motion model).

A profile is a list of constant-acceleration segments starting from (t0, p0, v0); it ends
at rest at the target. Units are the drive's: counts, counts/s, counts/s^2, s.
"""
from __future__ import annotations

import dataclasses
import math

__all__ = ["Profile", "plan_move", "plan_stop"]


@dataclasses.dataclass
class Profile:
    t0: float
    p0: float
    v0: float
    segments: list[tuple[float, float]]   # (duration s, acceleration counts/s^2)

    @property
    def duration(self) -> float:
        return sum(d for d, _ in self.segments)

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def at(self, t: float) -> tuple[float, float, bool]:
        """(position, velocity, finished) at time t."""
        p, v, tau = self.p0, self.v0, max(0.0, t - self.t0)
        for d, a in self.segments:
            if tau <= d:
                return p + v * tau + 0.5 * a * tau * tau, v + a * tau, False
            p, v, tau = p + v * d + 0.5 * a * d * d, v + a * d, tau - d
        return p, 0.0, True


def plan_stop(t0: float, p0: float, v0: float, dec: float) -> Profile:
    """Decelerate from v0 to rest at ``dec`` (> 0)."""
    if v0 == 0.0:
        return Profile(t0, p0, 0.0, [])
    return Profile(t0, p0, v0, [(abs(v0) / dec, -math.copysign(dec, v0))])


def plan_move(t0: float, p0: float, v0: float, target: float, vmax: float, acc: float, dec: float) -> Profile:
    """Time-optimal trapezoid from (p0, v0) to rest at ``target`` with |v| <= vmax.

    If the drive cannot stop before the target in its direction of travel (or moves away
    from it) it first decelerates to rest, then moves.
    """
    if vmax <= 0 or acc <= 0 or dec <= 0:
        raise ValueError(f"profile needs vmax, acc, dec > 0, got {vmax}, {acc}, {dec}")
    segs: list[tuple[float, float]] = []
    p, v = p0, v0
    delta = target - p
    stop_dist = v * abs(v) / (2.0 * dec)
    if v != 0.0 and (math.copysign(1.0, v) != math.copysign(1.0, delta) or abs(stop_dist) > abs(delta) or delta == 0):
        d = abs(v) / dec
        segs.append((d, -math.copysign(dec, v)))
        p, v = p + stop_dist, 0.0
        delta = target - p
    if delta == 0.0:
        return Profile(t0, p0, v0, segs)
    s = math.copysign(1.0, delta)
    D, u0 = abs(delta), abs(v)
    if u0 > vmax:   # slow down to vmax first (with dec)
        d = (u0 - vmax) / dec
        segs.append((d, -s * dec))
        D -= (u0 * u0 - vmax * vmax) / (2.0 * dec)
        u0 = vmax
    vp2 = (D + u0 * u0 / (2.0 * acc)) / (1.0 / (2.0 * acc) + 1.0 / (2.0 * dec))
    vp = math.sqrt(max(vp2, u0 * u0))
    if vp > vmax:
        t1 = (vmax - u0) / acc
        t3 = vmax / dec
        cruise = D - (vmax * vmax - u0 * u0) / (2.0 * acc) - vmax * vmax / (2.0 * dec)
        segs += [(t1, s * acc), (max(cruise, 0.0) / vmax, 0.0), (t3, -s * dec)]
    else:
        segs += [((vp - u0) / acc, s * acc), (vp / dec, -s * dec)]
    return Profile(t0, p0, v0, [(d, a) for d, a in segs if d > 0.0])
