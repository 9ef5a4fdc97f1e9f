"""Benchmark: the inverse with friction against the frictionless inverse of the same instance.

Instance: the paper's catheter in the soft S-tube with wall friction mu (default 0.2),
inserted to --insertion (default 160 mm: 20 contact candidates, all frictional) with
cable 4 pulled (an equilibrium with friction), the constraint space at that state with
its tangential rows (anchor: the state). A closed-loop-like sequence of targets: the tip
moved by --step (m) from its place in a direction turning by 30 degrees per solve in the
y-z plane, each solve warm-started from the previous one's (cold: no warm start): the
friction inverse with the last result's cable and contact forces [lam_a | lam_c | lam_t],
the frictionless one with [lam_a | lam_c] (the first solve from lam_a = (0, 0, 0, 1) N).
A and B are interleaved call by call; medians in microseconds.

With ``--base REV`` the friction inverse of that git revision (extracted as in
``tools.bench_ab``) is timed too, interleaved, each warm-started from its own previous
solve.

Run: python -m tools.bench_friction_inverse [--reps 40] [--mu 0.2] [--insertion 0.16] [--base REV]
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


def _targets(tip, step, reps):
    for k in range(reps):
        ang = np.pi / 6 * k
        yield tip + step * np.array([0.0, np.cos(ang), np.sin(ang)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--mu", type=float, default=0.2)
    ap.add_argument("--insertion", type=float, default=0.16)
    ap.add_argument("--step", type=float, default=1e-5)
    ap.add_argument("--base", default=None,
                    help="git revision whose friction inverse is timed too, interleaved (as tools.bench_ab)")
    a = ap.parse_args(argv)
    m, r, cs, normal = instance(a.mu, a.insertion)
    mu = np.full(cs.n_t // 2, a.mu)
    tip = m.tip_position(r.state)
    active = int((r.lam_c > 0).sum())
    with tempfile.TemporaryDirectory() as tmp:
        solvers = {"friction": solve_inverse_friction}
        if a.base:
            import importlib
            from tools.bench_ab import load_base
            base = load_base(a.base)
            solvers[f"friction@{a.base}"] = importlib.import_module(
                f"{base.__name__}.control.friction_inverse").solve_inverse_friction
        for f in solvers.values():
            f(cs, tip, 3.0, mu)           # compile
        t = {name: {"warm": [], "cold": []} for name in [*solvers, "frictionless"]}
        its, fwd, errs, res, status = ({name: [] for name in solvers} for _ in range(5))
        warm = {name: [0, 0, 0, 1.0] for name in solvers}
        warm_b = np.array([0, 0, 0, 1.0])
        for dd in _targets(tip, a.step, a.reps):
            t0 = time.perf_counter()
            rb = solve_inverse(normal, dd, 3.0, warm_start=warm_b)
            t["frictionless"]["warm"].append(time.perf_counter() - t0)
            warm_b = np.concatenate([rb.lam_a, rb.lam_c])
            for name, f in solvers.items():
                t0 = time.perf_counter()
                ra = f(cs, dd, 3.0, mu, warm_start=warm[name])
                t[name]["warm"].append(time.perf_counter() - t0)
                its[name].append(ra.iterations)
                fwd[name].append(ra.forward_solves)
                errs[name].append(ra.tracking_error)
                res[name].append(ra.friction_residual)
                status[name].append(ra.status)
                warm[name] = np.concatenate([ra.lam_a, ra.lam_c, ra.lam_t])   # a base revision may use lam_a only
            t0 = time.perf_counter()
            solve_inverse(normal, dd, 3.0)
            t["frictionless"]["cold"].append(time.perf_counter() - t0)
            for name, f in solvers.items():
                t0 = time.perf_counter()
                f(cs, dd, 3.0, mu)
                t[name]["cold"].append(time.perf_counter() - t0)
    med = lambda v: float(np.median(v)) * 1e6
    print(f"soft S-tube, mu = {a.mu}, insertion {a.insertion * 1e3:.0f} mm: {cs.n_c} contact rows "
          f"({active} carrying force at the start), {cs.n_t} tangential rows "
          f"({len(cs.friction_contacts)} frictional contacts); {a.reps} targets {a.step * 1e3:g} mm from the tip")
    fl = t["frictionless"]
    print(f"frictionless: warm {med(fl['warm']):.0f} us, cold {med(fl['cold']):.0f} us")
    for name in solvers:
        tw, tc = t[name]["warm"], t[name]["cold"]
        print(f"{name}: warm {med(tw):.0f} us, ratio {med(tw) / med(fl['warm']):.2f} (median of per-call ratios "
              f"{float(np.median(np.array(tw) / np.array(fl['warm']))):.2f}); cold {med(tc):.0f} us, ratio "
              f"{med(tc) / med(fl['cold']):.2f}")
        reached = sum(s == "solved" for s in status[name])
        print(f"  warm: Gauss-Newton steps median {np.median(its[name]):.0f} (max {max(its[name])}), forward solves "
              f"median {np.median(fwd[name]):.0f} (max {max(fwd[name])}); {reached}/{a.reps} reached, tracking "
              f"error max {max(errs[name]) * 1e9:.1f} nm, friction residual max {max(res[name]):.1e}")
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name")), "?")
    print(f"machine: {model}, {os.cpu_count()} cores, Python {platform.python_version()}, load {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
