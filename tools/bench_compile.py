"""Compilation cost of the FE core's kernels: a first run after a fresh install (empty numba
cache) against a later run (cache filled), each a new process; the first run as shipped
(every kernel compiled ahead in parallel processes, catheter_drake/fem/_jit.py
ensure_compiled) and with that off (``CATHETER_DRAKE_PRECOMPILE=0``: each kernel compiles
in the process at its first call), alternately.

Each process imports the package and runs one of every compiled pass on the shipped
models (an FE-loop step through the S-tube with contacts, an equilibrium solve, a
static-demo equilibrium with sphere and capsule obstacles, a contact LCP and a cold and a
warm inverse), and prints its wall time. The numba cache goes to a fresh temporary folder
(``NUMBA_CACHE_DIR``), so the repository's own cache is neither used nor touched. Python
caches the package's bytecode as an installed package has it (``PYTHONDONTWRITEBYTECODE``
removed from the runs' environment; ``--no-bytecode-cache`` keeps it: each process then
compiles the package's sources again, about 0.35 s).

With ``--base REV`` the package of git revision REV (``git archive``) is timed too, its
runs alternating with this tree's, so that both see the same load; the CPU seconds (the
process and the compiling workers it waits for) are less sensitive to the load of a
shared machine than the wall time.

``--profile [GROUP ...]`` instead compiles each group of :mod:`catheter_drake.cli.compile`
alone on an empty cache and lists its costliest kernels (numba's compile events, CPU
seconds, exclusive of the compilations nested in them) and its share in LLVM's
finalisation (each library's linked module optimised and turned into machine code, the
callees' code included).

    python -m tools.bench_compile [--repeat 3] [--later 2] [--base REV] [--no-serial] [--no-bytecode-cache]
    python -m tools.bench_compile --profile [GROUP ...] [--top 12]
"""
from __future__ import annotations

import argparse
import contextlib
import os
import resource
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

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


PROFILE = r"""
import json, sys, time
from numba.core import codegen, event
stack, rows, fin = [], [], [0.0]
class Timer(event.Listener):   # inclusive / exclusive CPU seconds of each compilation
    def on_start(self, ev):
        stack.append([ev.data.get("dispatcher"), str(ev.data.get("args")), time.process_time(), 0.0])
    def on_end(self, ev):
        d, sig, c0, inner = stack.pop()
        dt = time.process_time() - c0
        f = getattr(d, "py_func", None)
        rows.append((f"{f.__module__}.{f.__qualname__}" if f else "?", sig, dt, dt - inner))
        if stack:
            stack[-1][3] += dt
event.register("numba:compile", Timer())
_finalize = codegen.CPUCodeLibrary.finalize
def finalize(self):   # LLVM: the linked module's optimisation and machine code
    c0 = time.process_time()
    _finalize(self)
    fin[0] += time.process_time() - c0
codegen.CPUCodeLibrary.finalize = finalize
from catheter_drake.cli.compile import GROUPS
c0 = time.process_time()
GROUPS[sys.argv[1]]()
json.dump({"cpu": time.process_time() - c0, "finalize": fin[0], "rows": rows}, sys.stdout)
"""


def profile(groups: list[str], top: int) -> None:
    """Each group of catheter_drake.cli.compile in a fresh process on an empty cache (so a
    group compiles the kernels of the groups it needs too): its CPU seconds, the share in
    LLVM's finalisation of the libraries, and its costliest kernels by exclusive CPU
    seconds, summed over its specialisations (the compilations nested in a kernel's typing
    counted in theirs), the inclusive seconds of its largest one, and the number of its
    specialisations; then the argument types of every package kernel compiled more than
    once (literal, read-only or layout variants of one call)."""
    import json
    from collections import defaultdict
    for g in groups:
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as d:
            env = dict(os.environ, NUMBA_CACHE_DIR=d, CATHETER_DRAKE_PRECOMPILE="0")
            p = subprocess.run([sys.executable, "-c", PROFILE, g], env=env, capture_output=True, text=True, cwd=ROOT)
        if p.returncode != 0:
            raise SystemExit(f"error: profiling group {g} failed: {p.stderr.strip().splitlines()[-1:]}")
        r = json.loads(p.stdout)
        agg = defaultdict(lambda: [0, 0.0, 0.0])
        for name, _, incl, excl in r["rows"]:
            a = agg[name]
            a[0] += 1
            a[1] += excl
            a[2] = max(a[2], incl)
        print(f"[{g}] CPU {r['cpu']:.1f} s, of which LLVM finalisation {r['finalize']:.1f} s; "
              f"{len(r['rows'])} compilations; load {os.getloadavg()[0]:.2f}")
        for name, (n, excl, incl) in sorted(agg.items(), key=lambda kv: -kv[1][1])[:top]:
            print(f"  {excl:6.2f} s excl  {incl:6.2f} s incl (largest)  x{n:<3d} {name}")
        sigs = defaultdict(set)
        for name, sig, _, _ in r["rows"]:
            if name.startswith("catheter_drake."):
                sigs[name].add(sig)
        for name, ss in sorted(sigs.items()):
            if len(ss) > 1:   # the package's kernels compiled for several argument types
                print(f"  {len(ss)} specialisations of {name}:")
                for sig in sorted(ss):
                    print(f"      {sig}")


def run_once(cache: str, ahead: bool = True, root: str | None = None, bytecode: bool = True) -> tuple[float, float]:
    """(wall, CPU) seconds of one benchmark process (CPU: user + system of it and the
    compiling workers it waited for), on the package under ``root`` (default: this tree);
    with ``bytecode``, Python's bytecode cache on (as in an installed package)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, CATHETER_DRAKE_PRECOMPILE="1" if ahead else "0")
    if bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    if root is not None:
        env["PYTHONPATH"] = os.pathsep.join([root] + [q for q in [os.environ.get("PYTHONPATH")] if q])
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", WORK], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=root)
    out, err = p.communicate()
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = ru.ru_utime + ru.ru_stime - run_once.cpu_seen
    run_once.cpu_seen = ru.ru_utime + ru.ru_stime
    if p.returncode != 0:
        raise SystemExit(f"error: the benchmark process failed: {err.strip().splitlines()[-1:]}")
    return wall, cpu


run_once.cpu_seen = 0.0


def extract(rev: str, into: str) -> str:
    """The package of git revision ``rev`` extracted under ``into``; the folder."""
    with tempfile.TemporaryFile() as f:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev, "catheter_drake"], stdout=f, check=True)
        f.seek(0)
        with tarfile.open(fileobj=f) as t:
            t.extractall(into, filter="data")
    return into


def _line(label: str, runs: list[tuple[float, float]]) -> str:
    w, c = [r[0] for r in runs], [r[1] for r in runs]
    return (f"{label}: wall median {np.median(w):.1f} s (min {min(w):.1f}, max {max(w):.1f}), "
            f"CPU median {np.median(c):.1f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="fresh caches to time (each: one first run)")
    ap.add_argument("--later", type=int, default=2,
                    help="later runs on each fresh cache (with --base: the trees' alternately)")
    ap.add_argument("--base", help="also time this git revision, alternately with this tree (A/B)")
    ap.add_argument("--no-serial", action="store_true",
                    help="skip the first run with each kernel compiled at its first call")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="keep PYTHONDONTWRITEBYTECODE (each process compiles the package's sources again)")
    ap.add_argument("--profile", nargs="*", metavar="GROUP",
                    help="instead: per-kernel compile CPU seconds of these groups of catheter_drake.cli.compile "
                         "(all without names)")
    ap.add_argument("--top", type=int, default=12, help="with --profile: kernels listed per group")
    a = ap.parse_args(argv)
    if a.profile is not None:
        from catheter_drake.cli.compile import GROUPS
        bad = [g for g in a.profile if g not in GROUPS]
        if bad:
            raise SystemExit(f"error: --profile: unknown group(s) {bad}; known: {sorted(GROUPS)}")
        profile(a.profile or list(GROUPS), a.top)
        return 0
    if a.repeat < 1 or a.later < 1:
        raise SystemExit("error: --repeat and --later must be >= 1")
    with tempfile.TemporaryDirectory(prefix="bench-compile-base-") as base_dir:
        roots = {"this tree": str(ROOT)}
        if a.base:
            roots = {f"base {a.base}": extract(a.base, base_dir), **roots}
        res = {k: {"cold": [], "serial": [], "warm": []} for k in roots}
        loads = []
        bc = not a.no_bytecode_cache
        for _ in range(a.repeat):
            with contextlib.ExitStack() as stack:
                caches = {}
                for name, root in roots.items():
                    r = res[name]
                    loads.append(os.getloadavg()[0])
                    if not a.no_serial:
                        with tempfile.TemporaryDirectory(prefix="numba-cache-") as d:
                            r["serial"].append(run_once(d, ahead=False, root=root, bytecode=bc))
                    caches[name] = stack.enter_context(tempfile.TemporaryDirectory(prefix="numba-cache-"))
                    r["cold"].append(run_once(caches[name], root=root, bytecode=bc))
                for _ in range(a.later):   # the trees' later runs alternately
                    for name, root in roots.items():
                        res[name]["warm"].append(run_once(caches[name], root=root, bytecode=bc))
        for name, r in res.items():
            print(f"[{name}]")
            print("  " + _line(f"first run, kernels compiled ahead in parallel ({os.cpu_count()} CPUs)", r["cold"]))
            if r["serial"]:
                print("  " + _line("first run, each kernel at its first call", r["serial"]))
            print("  " + _line("later runs (cache filled)", r["warm"]))
        if a.base:
            (na, ra), (nb, rb) = res.items()
            for case in ("cold", "warm"):
                print(f"ratio this tree / base, {case}: wall {np.median([x[0] for x in rb[case]]) / np.median([x[0] for x in ra[case]]):.2f}, "
                      f"CPU {np.median([x[1] for x in rb[case]]) / np.median([x[1] for x in ra[case]]):.2f}")
    print(f"Python's bytecode cache: {'off (PYTHONDONTWRITEBYTECODE kept)' if a.no_bytecode_cache else 'on'}")
    print(f"load average (1 min) at the runs' starts: median {np.median(loads):.2f} (min {min(loads):.2f}, "
          f"max {max(loads):.2f}), now {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
