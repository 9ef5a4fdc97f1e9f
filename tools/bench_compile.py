"""Compilation cost of the FE core's kernels: a first run after a fresh install (empty numba
cache) against a later run (cache filled), each a new process; the first run as shipped
(every kernel compiled ahead in parallel processes, catheter_drake/fem/_jit.py
ensure_compiled) and with that off (``CATHETER_DRAKE_PRECOMPILE=0``: each kernel compiles
in the process at its first call), alternately.

Each process imports the package and runs one of every compiled pass on the shipped
models (an FE-loop step through the S-tube with contacts, an equilibrium solve, a
static-demo equilibrium with sphere and capsule obstacles, a contact LCP and a cold and a
warm inverse), and prints its wall time. The numba cache goes to a fresh temporary folder
(``NUMBA_CACHE_DIR``), so the repository's own cache is neither used nor touched.

    python -m tools.bench_compile [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

WORK = r"""
import time
t0 = time.perf_counter()
import numpy as np
from catheter_drake.control.fe_loop import FEControlLoop
from catheter_drake.control.fem_controller import solve_inverse
from catheter_drake.fem.catheter import Sections
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.geometry.environment import Environment, EnvironmentSpec
from catheter_drake.resources import model_path
from catheter_drake.yamlio import from_dict
m = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"), model_path("environments", "paper_rigid_tube.yaml"))
loop = FEControlLoop(m, m.environment.centreline)
s = m.rest_state(0.0)
mem = loop.initial_memory(s)
for k in range(1, 40):
    r = loop.step(s, 0.06 + 1e-4 * k, mem)
    s, mem = r.state, r.memory
el = FEModel(Sections.uniform(1.0, 50, EA=1e8, GA=1e8, EI=1.0, GJ=1 / 1.3))
el.solve(el.rest_state(), Inputs(tip_force=[0, 0, -1.0]))
env = Environment.from_spec(from_dict(EnvironmentSpec, {"name": "b", "obstacles": [
    {"kind": "sphere", "center": [0.05, 0.0, -0.0045], "radius": 0.001},
    {"kind": "capsule", "a": [0.08, -0.01, -0.0046], "b": [0.08, 0.01, -0.0046], "radius": 0.001}]}))
mo = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"))
mo = FEModel(mo.sections, mo.cables, env, spec=mo.spec)
r = mo.step(mo.rest_state(0.1), Inputs(insertion=0.1, cable_displacements=np.array([0, 0, 0, 1e-4])))
cs = r.constraint_space
solve_inverse(cs, cs.delta_free[:3] + 1e-4, 3.0)
print(f"{time.perf_counter() - t0:.3f}")
"""


def run_once(cache: str, ahead: bool = True) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, CATHETER_DRAKE_PRECOMPILE="1" if ahead else "0")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", WORK], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"error: the benchmark process failed: {p.stderr.strip().splitlines()[-1:]}")
    return wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="fresh caches to time (each: one cold, two warm runs)")
    a = ap.parse_args(argv)
    cold, serial, warm = [], [], []
    for _ in range(a.repeat):
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as d:
            serial.append(run_once(d, ahead=False))
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as d:
            cold.append(run_once(d))
            warm += [run_once(d), run_once(d)]
    print(f"first run, kernels compiled ahead in parallel ({os.cpu_count()} CPUs): median {np.median(cold):.1f} s  "
          f"(min {min(cold):.1f}, max {max(cold):.1f})")
    print(f"first run, each kernel at its first call: median {np.median(serial):.1f} s  "
          f"(min {min(serial):.1f}, max {max(serial):.1f})")
    print(f"later runs (cache filled): median {np.median(warm):.1f} s  (min {min(warm):.1f}, max {max(warm):.1f})")
    print(f"compilation: {np.median(cold) - np.median(warm):.1f} s ahead, {np.median(serial) - np.median(warm):.1f} s "
          f"at first call; load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
