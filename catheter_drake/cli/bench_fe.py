"""Benchmark of the FE model's real-time step and of its equilibrium solve (issue 2).

For N nodes (the paper's catheter file, re-meshed), 4 cables and 0 / 10 / 20 contacts
(small rigid spheres touching the catheter at distinct elements), it times one
linearisation: assembly, banded factorisation, collision detection, W and delta_free
(``FEModel.linearise``), and one full real-time step with position-controlled cables
(``FEModel.step``: the above plus the forward LCP and the update). Beside it, in the same
run, the bare banded factorisation plus the constraint solves for the same matrix
(LAPACK dpbtrf, dtbtrs with the same right-hand sides, Z^T Z, two single solves); the three
are called in rotating order within each repetition. Peak memory from
tracemalloc over one step. Then the time to equilibrium of the k = 1 elastica with 50
elements. Medians of repeated runs; the machine is shared, so compare ratios. On a loaded
machine multithreaded BLAS stalls the bare part (Z^T Z): run with OPENBLAS_NUM_THREADS=1.

    python -m catheter_drake.cli.bench_fe [--quick] [--out BENCHMARKS_fe.md]
"""
from __future__ import annotations

import dataclasses
import platform
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.linalg import lapack

from catheter_drake.cli.common import Parser, guard
from catheter_drake.fem.catheter import Sections, load_catheter
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.resources import model_path
from catheter_drake.yamlio import from_dict


def contact_environment(model: FEModel, state, k: int) -> Environment | None:
    """k rigid spheres touching the catheter from below at k distinct nodes (radius a fifth
    of an element, overlap 50 nm, contact margin 100 nm: one candidate per sphere)."""
    if k == 0:
        return None
    ne = model.n_nodes - 1
    els = np.linspace(ne * 0.2, ne - 2, k).astype(int)
    obstacles = []
    for e in np.unique(els):
        r = model.sections.radius[e]
        rs = 0.2 * model.L0[e]
        c = state.p[e] + np.array([0.0, 0.0, -(r + rs - 5e-8)])
        obstacles.append({"kind": "sphere", "center": c.tolist(), "radius": rs})
    return Environment.from_spec(from_dict(EnvironmentSpec, {"name": "bench", "obstacles": obstacles}))


def median_time(fn, reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def interleaved_medians(fns, reps: int) -> list[float]:
    """Median wall time (s) of each of ``fns``, called in rotating order within each of
    ``reps`` rounds (after one warm-up call each), so that the machine's drift and the other
    cases' cache effects fall on all of them alike."""
    for fn in fns:
        fn()
    ts = [[] for _ in fns]
    for i in range(reps):
        for k in [(i + j) % len(fns) for j in range(len(fns))]:
            t0 = time.perf_counter()
            fns[k]()
            ts[k].append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in ts]


def bench_step(n_nodes: int, n_contacts: int, reps: int) -> dict:
    spec = dataclasses.replace(load_catheter(model_path("catheters", "paper_catheter.yaml")), nodes=n_nodes)
    probe = FEModel.from_spec(spec)
    s0 = probe.rest_state(0.0)
    env = contact_environment(probe, s0, n_contacts)
    model = FEModel.from_spec(spec, env, contact_margin=1e-7)
    inp = Inputs(insertion=1e-5, cable_displacements=np.array([0.0, 0.0, 0.0, 1e-4]))
    lin = model.linearise(s0, inp)
    got = lin.constraint_space.n_c
    # Bare factorisation + solves for the same matrix, same number of right-hand sides.
    ab = np.asfortranarray(model._assembler.assemble(
        __import__("catheter_drake.fem.beam", fromlist=["element_terms"]).element_terms(
            s0.p, s0.R, model.L0, model.C_gamma, model.C_kappa).K)[:, 6:])
    rng = np.random.default_rng(0)
    rhs = np.asfortranarray(rng.standard_normal((ab.shape[1], 3 + 4 + got)))
    one = rng.standard_normal(ab.shape[1])

    def bare():  # what linearise + update need from LAPACK: factor, L^-1 H^T, Z^T Z, two solves
        c, _ = lapack.dpbtrf(ab, lower=1)
        z, _ = lapack.dtbtrs(c, rhs, uplo="L")
        z.T @ z
        lapack.dpbtrs(c, one, lower=1)
        lapack.dpbtrs(c, one, lower=1)

    t_lin, t_step, t_bare = interleaved_medians([lambda: model.linearise(s0, inp), lambda: model.step(s0, inp), bare],
                                                reps)
    tracemalloc.start()
    model.step(s0, inp)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {"N": n_nodes, "contacts": got, "linearise_ms": t_lin * 1e3, "step_ms": t_step * 1e3,
            "bare_ms": t_bare * 1e3, "peak_MiB": peak / 2 ** 20}


def bench_equilibrium(reps: int) -> dict:
    ref = (0.056433, 0.30172)
    model = FEModel(Sections.uniform(1.0, 50, EA=1e8, GA=1e8, EI=1.0, GJ=1 / 1.3))
    inp = Inputs(tip_force=[0, 0, -1.0])
    out = {}

    def run():
        out["r"] = model.solve(model.rest_state(), inp, tol=1e-6, max_rotation_step=1.0)

    t = median_time(run, reps)
    r = out["r"]
    tip = model.tip_position(r.state)
    err = max(abs(1 - tip[0] - ref[0]), abs(-tip[2] - ref[1]))
    return {"ms": t * 1e3, "iterations": r.iterations, "tip_error_over_L": err, "converged": r.converged}


def machine() -> str:
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
        model = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Model name")), "?")
    except OSError:
        model = "?"
    import os
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


@guard
def main(argv=None) -> None:
    ap = Parser(prog="catheter-bench-fe", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer sizes and repetitions")
    ap.add_argument("--out", type=Path, default=None, help="write a markdown table here")
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="node counts (default 25 50 100 200 500 1000 2000; --quick: 25 100)")
    ap.add_argument("--contacts", type=int, nargs="+", default=[0, 10, 20], help="contact counts (default 0 10 20)")
    a = ap.parse_args(argv)
    sizes = a.sizes or ([25, 100] if a.quick else [25, 50, 100, 200, 500, 1000, 2000])
    bad = [n for n in sizes if n < 25] + [c for c in a.contacts if not 0 <= c <= 20]
    if bad:
        ap.error(f"--sizes must be >= 25 nodes and --contacts in 0 .. 20, got {bad}")
    rows = []
    for n in sizes:
        for c in a.contacts:
            reps = 15 if a.quick else (200 if n <= 200 else 40)
            rows.append(bench_step(n, c, reps))
            r = rows[-1]
            print(f"N={r['N']:5d} contacts={r['contacts']:3d}  linearise {r['linearise_ms']:7.3f} ms  "
                  f"step {r['step_ms']:7.3f} ms  bare factor+solves {r['bare_ms']:6.3f} ms  "
                  f"linearise/bare {r['linearise_ms'] / r['bare_ms']:5.2f}  step/bare {r['step_ms'] / r['bare_ms']:5.2f}  "
                  f"peak {r['peak_MiB']:6.2f} MiB", flush=True)
    eq = bench_equilibrium(20 if a.quick else 200)
    print(f"equilibrium k=1 elastica, 50 elements: {eq['ms']:.2f} ms, {eq['iterations']} iterations, "
          f"tip error {eq['tip_error_over_L']:.2e} L, converged={eq['converged']}")
    if a.out:
        lines = [f"Machine: {machine()}", "", "Command: `" + " ".join(["python -m catheter_drake.cli.bench_fe", *(sys.argv[1:] if argv is None else argv)])
                 + "`",
                 "", "| N | contacts | linearise (ms) | step with LCP (ms) | bare LAPACK part (ms) | linearise / bare "
                 "| step / bare | peak (MiB) |",
                 "|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            lines.append(f"| {r['N']} | {r['contacts']} | {r['linearise_ms']:.3f} | {r['step_ms']:.3f} | "
                         f"{r['bare_ms']:.3f} | {r['linearise_ms'] / r['bare_ms']:.2f} | {r['step_ms'] / r['bare_ms']:.2f} "
                         f"| {r['peak_MiB']:.2f} |")
        lines += ["", f"Equilibrium, k = 1 elastica, 50 elements: {eq['ms']:.2f} ms median, "
                  f"{eq['iterations']} Newton iterations, tip error {eq['tip_error_over_L']:.1e} L."]
        a.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
