"""Benchmark of the geometry queries used at every real-time step (not a test).

Run: /work/venv/bin/python -m tools.bench_geometry [--repeat N]

Reports the median (and 10th percentile) wall time of
  * Centreline.closest for 300 query points on the paper's 5-piece S-curve, without and
    with a window (target <= 50 us without window),
  * Environment.query for 300 points (catheter radius 3.5 mm, margin 1 mm) against the
    paper's rigid tube plus 2 obstacles (a sphere and a capsule) (target <= 100 us),
  * Centreline.closest on a spline centreline through 30 points, for comparison.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from catheter_drake.geometry.centreline import Centreline
from catheter_drake.geometry.environment import Environment, EnvironmentSpec, ObstacleSpec, load_environment

MODELS = Path(__file__).resolve().parents[1] / "models" / "environments"


def timeit(fn, repeat: int) -> tuple[float, float]:
    for _ in range(max(20, repeat // 20)):
        fn()
    t = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    return float(np.median(t)) * 1e6, float(np.percentile(t, 10)) * 1e6


def catheter_points(c: Centreline, n: int, rng) -> np.ndarray:
    """n points inside the tube along the centreline (like catheter samples)."""
    s = np.linspace(0.0, c.length, n)
    F = c.frames(s)
    ang = rng.uniform(0, 2 * np.pi, n)
    rho = rng.uniform(0.0, 0.011, n)
    off = np.cos(ang)[:, None] * F[:, :, 1] + np.sin(ang)[:, None] * F[:, :, 2]
    return c.point(s) + rho[:, None] * off, s


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    tube_env = load_environment(MODELS / "paper_rigid_tube.yaml")
    c = tube_env.centreline
    x, s = catheter_points(c, 300, rng)
    spec = tube_env.spec
    env = Environment.from_spec(EnvironmentSpec(
        name="bench", tube=spec.tube,
        obstacles=[ObstacleSpec("sphere", center=[0.06, 0.0, -0.02], radius=0.004),
                   ObstacleSpec("capsule", a=[0.1, -0.01, -0.04], b=[0.1, 0.01, -0.04], radius=0.002)]))
    q = env.query(x, 0.0035, 1e-3)
    spline = Centreline.from_points(c.point(np.linspace(0, c.length, 30)), direction=[1, 0, 0], up=[0, 0, 1])
    rows = [
        ("Centreline.closest, 300 pts, 5 pieces, no window", lambda: c.closest(x), "<= 50"),
        ("Centreline.closest, 300 pts, 5 pieces, window 5 mm", lambda: c.closest(x, s, 0.005), ""),
        ("Centreline.closest, 1 pt, 5 pieces, window 5 mm", lambda: c.closest(x[150], s[150], 0.005), ""),
        (f"Environment.query, 300 pts, tube + 2 obstacles ({q.count} candidates)",
         lambda: env.query(x, 0.0035, 1e-3), "<= 100"),
        ("Centreline.closest, 300 pts, spline (30 points)", lambda: spline.closest(x), ""),
    ]
    print(f"{'query':64s} {'median us':>10s} {'p10 us':>8s}  target us")
    for name, fn, target in rows:
        med, p10 = timeit(fn, args.repeat if "spline" not in name else max(50, args.repeat // 20))
        print(f"{name:64s} {med:10.1f} {p10:8.1f}  {target}")


if __name__ == "__main__":
    main()
