"""The forward friction solve on redundant contacts: this tree against a base revision (issue 15).

The paper's catheter in the rigid S-tube with wall mu (``paper_rigid_tube_mu0p3.yaml``),
bent by cable 4: for each insertion and tension of a grid, the frictionless equilibrium
(``paper_rigid_tube.yaml``) is solved, the model with friction linearised there (its
tangential rows anchored at that state) and the blocked Coulomb problems that
``FEModel._forces`` hands to ``solve_friction`` are captured, warm (from the state's normal
forces) and cold (from the frictionless LCP's normal forces). Neighbouring samples on the
rigid wall make W singular (rank about half its rows). Each problem is solved by this
tree's ``control.friction.solve_friction`` and by the base revision's (extracted as in
``tools.bench_ab``), alternately, ``--reps`` times; printed: per problem where either
fails (residual > 1e-8) or takes over 5 ms, then the failures, the medians' sum and the
largest residual of each.

    python -m tools.bench_friction_redundant --base 6119afe [--reps 5]
"""
from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import catheter_drake.fem.model as model_module
from catheter_drake.control import friction
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.resources import model_path
from tools.bench_ab import load_base


def problems(insertions, tensions):
    """The (W, q, ptr, mu, start, label) that ``FEModel._forces`` passes to the solver."""
    rough = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"),
                               model_path("environments", "paper_rigid_tube_mu0p3.yaml"))
    smooth = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"),
                                model_path("environments", "paper_rigid_tube.yaml"))
    out = []
    solve = model_module.solve_friction

    def capture(W, q, ptr, mu, lam0=None, **kw):
        out.append((W.copy(), q.copy(), ptr.copy(), mu.copy(), lam0.copy(), label))
        return solve(W, q, ptr, mu, lam0, **kw)

    model_module.solve_friction = capture
    try:
        for ins in insertions:
            for T in tensions:
                inp = Inputs(insertion=ins, cable_tensions=[0, 0, 0, T])
                state = smooth.solve(smooth.rest_state(ins), inp, tol=1e-9).state
                s = rough._with_insertion(state, inp)
                lin = rough._linearise(s, inp, anchor=state)
                if not lin.n_t:
                    continue
                label = f"ins {ins * 1e3:5.1f} mm, T4 {T:.1f} N, {lin.n_c:2d} contacts, warm"
                rough._forces(lin, inp, rough._warm_start(s, lin))
                label = label.replace("warm", "cold")
                rough._forces(lin, inp)
    finally:
        model_module.solve_friction = solve
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="git revision to compare with")
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = load_base(a.base, Path(tmp))
        import importlib
        old = importlib.import_module(f"{base.__name__}.control.friction")
        cases = problems(np.round(np.arange(0.05, 0.1201, 0.01), 3), (1.5, 2.0, 2.5))
        for W, q, ptr, mu, lam0, _ in cases[:2]:  # compile both
            old.solve_friction(W, q, ptr, mu, lam0), friction.solve_friction(W, q, ptr, mu, lam0)
        load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
        print(f"load: {load}; {len(cases)} problems, reps {a.reps} (interleaved medians)")
        t_old, t_new, r_old, r_new = [], [], [], []
        for W, q, ptr, mu, lam0, label in cases:
            ta, tb = [], []
            for _ in range(a.reps):
                t0 = time.perf_counter()
                ro = old.solve_friction(W, q, ptr, mu, lam0)
                t1 = time.perf_counter()
                rn = friction.solve_friction(W, q, ptr, mu, lam0)
                ta.append(t1 - t0)
                tb.append(time.perf_counter() - t1)
            t_old.append(np.median(ta))
            t_new.append(np.median(tb))
            r_old.append(ro.residual)
            r_new.append(rn.residual)
            if max(ro.residual, rn.residual) > 1e-8 or max(t_old[-1], t_new[-1]) > 5e-3:
                print(f"{label} (n {len(q)}, rank {np.linalg.matrix_rank(W)}): base residual {ro.residual:.2e} "
                      f"{t_old[-1] * 1e3:6.2f} ms | this {rn.residual:.2e} {t_new[-1] * 1e3:6.2f} ms")
        r_old, r_new = np.array(r_old), np.array(r_new)
        print(f"failed (> 1e-8): base {(r_old > 1e-8).sum()}, this {(r_new > 1e-8).sum()}; largest residual "
              f"base {r_old.max():.2e}, this {r_new.max():.2e}; sum of medians base {sum(t_old) * 1e3:.1f} ms, "
              f"this {sum(t_new) * 1e3:.1f} ms; median base {np.median(t_old) * 1e3:.3f} ms, "
              f"this {np.median(t_new) * 1e3:.3f} ms")


if __name__ == "__main__":
    main()
