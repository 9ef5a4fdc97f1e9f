"""Benchmark: the inverse with friction against the frictionless inverse of the same instance.

Instance: the paper's catheter in the soft S-tube with wall friction mu (default 0.2),
inserted to --insertion with cable 4 pulled (an equilibrium with friction), the constraint
space at that state with its tangential rows (anchor: the state). A closed-loop-like
sequence of targets: the tip moved by --step (m) from its place in a direction turning by
30 degrees per solve in the y-z plane, each solve warm-started from the previous one's
(cold: no warm start).
A and B are interleaved call by call; medians in microseconds.

Run: python tools/bench_friction_inverse.py [--reps 40] [--mu 0.2] [--insertion 0.12]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from catheter_drake.control.fem_controller import solve_inverse
from catheter_drake.control.friction_inverse import solve_inverse_friction
from catheter_drake.fem.constraint_space import ConstraintSpace
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.geometry.environment import load_environment
from catheter_drake.resources import model_path


def instance(mu: float, insertion: float):
    text = model_path("environments", "paper_soft_tube.yaml").read_text()
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "tube.yaml"
        f.write_text(text.replace("  wall: soft\n", f"  wall: soft\n  friction: {mu}\n"))
        env = load_environment(f)
    m = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"))
    m.environment = env
    s = m.rest_state(0.0)
    for j in range(1, 13):   # insert in steps (continuation), then pull cable 4
        s = m.solve(s, Inputs(insertion=insertion * j / 12), tol=1e-8).state
    r = m.solve(s, Inputs(insertion=insertion, cable_tensions=[0, 0, 0, 1.0]), tol=1e-8, load_steps=4)
    cs = m.constraint_space(r.state, Inputs(insertion=insertion), anchor=r.state)
    n = cs.n_e + cs.n_a + cs.n_c
    normal = ConstraintSpace(cs.W[:n, :cs.n_a + cs.n_c], cs.delta_free[:n], cs.n_e, cs.n_a, cs.n_c)
    return m, r, cs, normal


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--mu", type=float, default=0.2)
    ap.add_argument("--insertion", type=float, default=0.12)
    ap.add_argument("--step", type=float, default=1e-5)
    a = ap.parse_args(argv)
    m, r, cs, normal = instance(a.mu, a.insertion)
    mu = np.full(cs.n_t // 2, a.mu)
    tip = m.tip_position(r.state)
    active = int((r.lam_c > 0).sum())
    t_a, t_b, t_ac, t_bc, its, fwd, errs = [], [], [], [], [], [], []
    warm_a, warm_b = [0, 0, 0, 1.0], np.concatenate([[0, 0, 0, 1.0], r.lam_c])
    solve_inverse_friction(cs, tip, 3.0, mu)           # compile
    for k in range(a.reps):
        ang = np.pi / 6 * k
        dd = tip + a.step * np.array([0.0, np.cos(ang), np.sin(ang)])
        t0 = time.perf_counter()
        rb = solve_inverse(normal, dd, 3.0, warm_start=warm_b)
        t1 = time.perf_counter()
        ra = solve_inverse_friction(cs, dd, 3.0, mu, warm_start=warm_a)
        t2 = time.perf_counter()
        t_b.append(t1 - t0)
        t_a.append(t2 - t1)
        its.append(ra.iterations)
        fwd.append(ra.forward_solves)
        errs.append(ra.tracking_error)
        warm_a, warm_b = ra.lam_a, np.concatenate([rb.lam_a, rb.lam_c])
        t0 = time.perf_counter()
        solve_inverse(normal, dd, 3.0)
        t1 = time.perf_counter()
        solve_inverse_friction(cs, dd, 3.0, mu)
        t2 = time.perf_counter()
        t_bc.append(t1 - t0)
        t_ac.append(t2 - t1)
    med = lambda v: float(np.median(v)) * 1e6
    print(f"soft S-tube, mu = {a.mu}, insertion {a.insertion * 1e3:.0f} mm: {cs.n_c} contact rows "
          f"({active} carrying force at the start), {cs.n_t} tangential rows; {a.reps} targets "
          f"{a.step * 1e3:g} mm from the tip")
    print(f"warm: friction {med(t_a):.0f} us, frictionless {med(t_b):.0f} us, ratio {med(t_a) / med(t_b):.2f} "
          f"(median of per-call ratios {float(np.median(np.array(t_a) / np.array(t_b))):.2f})")
    print(f"cold: friction {med(t_ac):.0f} us, frictionless {med(t_bc):.0f} us, ratio {med(t_ac) / med(t_bc):.2f}")
    print(f"friction warm: Gauss-Newton steps median {np.median(its):.0f} (max {max(its)}), forward solves "
          f"median {np.median(fwd):.0f} (max {max(fwd)}), tracking error max {max(errs) * 1e9:.1f} nm")
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name")), "?")
    print(f"machine: {model}, {os.cpu_count()} cores, Python {platform.python_version()}, load {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
