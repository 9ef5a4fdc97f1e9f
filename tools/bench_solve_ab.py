"""A/B of ``FEModel.solve`` (static equilibrium, Newton with its line search) against a base revision.

Cases: the paper's catheter in the rigid S-tube from rest at 60 mm inserted, cable 4 at
2.5 N (frictionless); the free paper catheter under a tip force (0.2, 0.3, -0.4) N. Both
versions (the base extracted as in ``tools.bench_ab``) alternately, call by call; medians,
their ratio, the Newton iterations of each; the final states must agree to 1e-9 m.

    python -m tools.bench_solve_ab --base 52e1360 [--reps 20]
"""
from __future__ import annotations

import argparse
import importlib
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from tools.bench_ab import interleaved, load_base


def cases(pkg: str):
    M = importlib.import_module(f"{pkg}.fem.model")
    res = importlib.import_module(f"{pkg}.resources")
    tube = M.FEModel.from_files(res.model_path("catheters", "paper_catheter.yaml"),
                                res.model_path("environments", "paper_rigid_tube.yaml"))
    free = M.FEModel.from_files(res.model_path("catheters", "paper_catheter.yaml"))
    return [("S-tube, 60 mm, T4 2.5 N, from rest",
             lambda: tube.solve(tube.rest_state(0.06), M.Inputs(insertion=0.06, cable_tensions=[0, 0, 0, 2.5]),
                                tol=1e-9)),
            ("free, tip force (0.2, 0.3, -0.4) N",
             lambda: free.solve(free.rest_state(0.0), M.Inputs(tip_force=[0.2, 0.3, -0.4]), tol=1e-10))]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True)
    ap.add_argument("--reps", type=int, default=20)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = load_base(a.base, Path(tmp))
        for (name, fb), (_, fn) in zip(cases(base.__name__), cases("catheter_drake")):
            rb, rn = fb(), fn()  # compile
            tb, tn = interleaved(lambda: fb().state.p.ravel(), lambda: fn().state.p.ravel(), a.reps)
            print(f"{name}: base {np.median(tb) * 1e3:.2f} ms ({rb.iterations} it), this "
                  f"{np.median(tn) * 1e3:.2f} ms ({rn.iterations} it), this/base {np.median(tn) / np.median(tb):.3f}")
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
