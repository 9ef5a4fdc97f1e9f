"""Compile the FE core's kernels into numba's cache, in parallel: what the first run after
an install does by itself (:func:`catheter_drake.fem._jit.ensure_compiled`: the core
kernels at the first FE model, the friction solves' at their first call), as a command
for an image or a bench to run once before use (every set).

    catheter-compile [--jobs N]

Each group below is a workload on the shipped models that calls one tree of kernels with
the argument types the real passes use; ``--group NAME`` runs one group, ``--fan-out
[--groups A,B]`` all of them (or those) in parallel worker processes (what
:func:`~catheter_drake.fem._jit.compile_all` starts, so that the FE core never imports
these workloads).
"""
from __future__ import annotations

import argparse
import sys
import time

from catheter_drake.cli.common import Parser, guard, number

__all__ = ["GROUPS", "NEEDS", "COST", "main", "next_group", "rank"]


def _paper_model(environment: str | None, catheter: str = "paper_catheter.yaml"):
    from catheter_drake.fem.model import FEModel
    from catheter_drake.resources import model_path
    env = None if environment is None else model_path("environments", environment)
    return FEModel.from_files(model_path("catheters", catheter), env)


def _obstacles():
    from catheter_drake.geometry.environment import Environment, EnvironmentSpec
    from catheter_drake.yamlio import from_dict
    return Environment.from_spec(from_dict(EnvironmentSpec, {"name": "compile", "obstacles": [
        {"kind": "sphere", "center": [0.05, 0.0, -0.0045], "radius": 0.001},
        {"kind": "capsule", "a": [0.08, -0.01, -0.0046], "b": [0.08, 0.01, -0.0046], "radius": 0.001},
        {"kind": "plane", "point": [0.0, 0.0, -0.01], "normal": [0.0, 0.0, 1.0]}]}))


def group_detection():
    """Contact detection: the rigid S-tube (nearest points on its piece centreline) and
    spheres, capsules and a plane on the elements' Hermite centrelines; the projection on
    a piece centreline and the FE loop's predict step on it (Projection.plane_space)."""
    import numpy as np
    from catheter_drake.fem.constraint_space import ConstraintSpace
    from catheter_drake.fem.model import FEModel
    from catheter_drake.control.projection import Projection
    m = _paper_model("paper_rigid_tube.yaml")
    s = m.rest_state(0.1)
    m.detect_contacts(s).jacobian(m.n_nodes)   # (H_c from Python: the equilibrium's residual)
    pr = Projection(m.environment.centreline, 0.01)   # the FE loop's projection on the tube's centreline
    pr.project(m.tip_position(s), pr.project(m.tip_position(s), None).s)
    pr.plane_space(ConstraintSpace(np.zeros((9, 6)), np.zeros(9), 3, 4, 2), np.zeros(6), 0.05)
    mo = FEModel(m.sections, m.cables, _obstacles(), spec=m.spec)
    mo.detect_contacts(mo.rest_state(0.1))


def group_model():
    """The fused linearisation, the cable pass, the state update and the equilibrium
    iteration, without contacts."""
    import numpy as np
    from catheter_drake.fem.catheter import Sections
    from catheter_drake.fem.model import FEModel, Inputs
    el = FEModel(Sections.uniform(1.0, 50, EA=1e8, GA=1e8, EI=1.0, GJ=1 / 1.3))
    el.solve(el.rest_state(), Inputs(tip_force=[0, 0, -1.0]))
    m = _paper_model(None)
    m.step(m.rest_state(0.1), Inputs(insertion=0.1, cable_displacements=np.array([0, 0, 0, 1e-4])))
    m.step(m.rest_state(0.1), Inputs(insertion=0.1, cable_tensions=np.array([0, 0, 0, 0.5])))
    mf = _paper_model(None, "paper_catheter_cable_friction.yaml")
    mf.step(mf.rest_state(0.1), Inputs(insertion=0.1, cable_tensions=np.array([0, 0, 0, 0.5])))


def group_inverse():
    """The inverse solve (:func:`_inverse_kernel` with the finiteness checks, the scaling,
    the contact-LCP verification), cold and warm, on a constraint space of the paper's
    catheter with contacts against its side; its mode search and its LCP come compiled
    from the ``mode_qp`` and ``lcp`` groups."""
    import numpy as np
    from catheter_drake.control.fem_controller import solve_inverse
    from catheter_drake.fem.constraint_space import ConstraintSpace
    rng = np.random.default_rng(0)
    n_a, n_c = 4, 6
    B = rng.standard_normal((3 + n_a + n_c, 40)) * 1e-2
    W = B @ B[3:].T
    d = rng.standard_normal(3 + n_a + n_c) * 1e-3
    cs = ConstraintSpace(W, d, 3, n_a, n_c, rng.standard_normal((n_c, 3)), np.tile([0.0, 0.0, 1.0], (n_c, 1)))
    cs2 = cs.project_effector(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    r = solve_inverse(cs2, np.zeros(2), 1.0)
    solve_inverse(cs2, np.zeros(2), 1.0, warm_start=np.concatenate([r.lam_a, r.lam_c]))


def group_mode_qp():
    """The inverse's search over contact modes (``_descent``, the mode QPs, the active-set
    kernel), compiled for the argument types of its calls in ``_inverse_kernel`` (C-order
    float64 arrays, a bool mode vector, bool flags, float64 tolerances, an int64 budget)
    without running it."""
    import numba
    import numpy as np
    from catheter_drake.control.mode_qp import _descent
    f2, f1, b1 = np.zeros((1, 1)), np.zeros(1), np.zeros(1, dtype=np.bool_)
    args = (f2, f2, f2, f2, f2, f1, False, b1, f1, 0.0, False, 0.0, 0.0, 200)
    _descent.compile(tuple(numba.typeof(a) for a in args))


def _lcp_problem():
    """A 9-row contact LCP (W symmetric positive definite, q mixed in sign)."""
    import numpy as np
    rng = np.random.default_rng(1)
    B = rng.standard_normal((9, 12))
    return B @ B.T / 12 + 1e-3 * np.eye(9), rng.standard_normal(9)


def group_lcp():
    """The contact LCP's block pivoting (with its least-squares and Cholesky steps), called
    as :func:`~catheter_drake.control.lcp.solve_lcp` calls it, which the FE model's step,
    the inverse's contact LCP and the friction solve share."""
    from catheter_drake.control.lcp import solve_lcp
    solve_lcp(*_lcp_problem())


def group_cables():
    """The cable pass (path lengths at the reference configuration) of the paper's
    catheter, which both contact detection and the model's passes call."""
    _paper_model(None)


def group_friction():
    """The Coulomb friction solve (the forward solve of the inverse with friction) and the
    inverse's block layout."""
    import numpy as np
    from catheter_drake.control.friction import solve_friction
    from catheter_drake.control.friction_inverse import _layout_kernel
    W, q = _lcp_problem()
    solve_friction(W, q, np.array([0, 3, 6, 9]), np.full(3, 0.3))
    _layout_kernel(2, 1, 2, np.array([0, 1]), np.full(2, 0.3))   # solve_inverse_friction's block layout


def group_friction_plan():
    """The inverse with friction's Gauss-Newton step (``_step``: the mode Jacobian and the
    box QP) and its scaled problem, from a forward solution given, without a forward solve:
    in parallel with ``friction``."""
    import numpy as np
    from catheter_drake.control.friction_inverse import _Problem, _step
    W, q = _lcp_problem()
    P = _Problem(np.ascontiguousarray(W[:, 2:]), q, np.arange(9), np.arange(7), 2, 1, np.array([0, 3, 6]),
                 np.full(2, 0.3), np.zeros(2), np.ones(1), 1e-10, 1e-8, np.zeros(0))
    m = P.Wcc.shape[0]
    no, yes = np.bool_(False), np.bool_(True)   # (as _descend_kernel's flags: not literals)
    _step(P.Wea, P.Wec, P.Wcc, P.Wca, P.ptr, P.mu, np.full(m, 0.1), np.zeros(m), np.ones(2, np.int64), P.dc_scale,
          no, yes, np.full(2, 1e-3), np.zeros(1), P.effort, P.amax)


def group_solvers():
    """The inverse with friction (its forward solve from ``friction``, its step from
    ``friction_plan``, its LCP from ``lcp``)."""
    import numpy as np
    from catheter_drake.control.friction_inverse import solve_inverse_friction_blocks
    W, q = _lcp_problem()
    solve_inverse_friction_blocks(W[:, 2:], q, 2, 1, np.array([0, 3, 6]), np.full(2, 0.3), np.zeros(2), 1.0)


GROUPS = {"mode_qp": group_mode_qp, "lcp": group_lcp, "inverse": group_inverse, "cables": group_cables,
          "model": group_model, "detection": group_detection, "friction": group_friction,
          "friction_plan": group_friction_plan, "solvers": group_solvers}
"""Workloads by name."""

NEEDS = {"mode_qp": ("lcp",), "lcp": (), "cables": (), "inverse": ("mode_qp", "lcp"),
         "model": ("lcp", "cables"), "detection": ("cables",), "friction": (), "friction_plan": ("lcp", "mode_qp"),
         "solvers": ("lcp", "friction", "friction_plan")}
"""The groups whose kernels a group calls (compiled into its own): it starts once they
have filled the cache, so that it loads them from there instead of compiling them again
in its own process (the mode search calls the LCP module's least squares and SVD)."""

COST = {"mode_qp": 12.0, "lcp": 9.0, "inverse": 12.5, "cables": 5.0, "model": 34.5, "detection": 18.5,
        "friction": 17.5, "friction_plan": 16.5, "solvers": 13.0}
"""Each group's compile CPU seconds (as measured with :data:`LOG_ENV`, on a cache holding
its :data:`NEEDS`): only the order of :func:`next_group` depends on them."""


def rank(name: str) -> float:
    """The CPU seconds from the start of group ``name`` to the end of the longest chain of
    groups that need it (:data:`COST`, :data:`NEEDS`): its critical path."""
    return COST[name] + max((rank(g) for g, needs in NEEDS.items() if name in needs), default=0.0)


def next_group(pending, done) -> str | None:
    """The group a free worker takes: of those ``pending`` whose :data:`NEEDS` are all
    ``done``, the one with the longest critical path (:func:`rank`); None if none is ready."""
    ready = [g for g in pending if all(n in done for n in NEEDS[g])]
    return max(ready, key=rank, default=None)


LOG_ENV = "CATHETER_DRAKE_COMPILE_LOG"
"""Environment variable: a folder; each group's worker then writes there ``<group>.json``
(wall and CPU seconds, and the package's kernel specialisations it compiled)."""


def _run_group(name: str) -> None:
    """Run group ``name``; with :data:`LOG_ENV` set, log what it compiled (numba's compile
    events of the package's kernels, by module, name and argument types)."""
    import os
    folder = os.environ.get(LOG_ENV)
    if not folder:
        GROUPS[name]()
        return
    import json
    from numba.core import event
    compiled = []

    class _Log(event.Listener):
        def on_start(self, ev):
            f = getattr(ev.data.get("dispatcher"), "py_func", None)
            if f is not None and f.__module__.startswith("catheter_drake"):
                compiled.append(f"{f.__module__}.{f.__qualname__}{ev.data.get('args')}")

        def on_end(self, ev):
            pass

    w0, c0 = time.perf_counter(), time.process_time()
    with event.install_listener("numba:compile", _Log()):
        GROUPS[name]()
    with open(os.path.join(folder, f"{name}.json"), "w") as f:
        json.dump({"group": name, "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
                   "compiled": compiled}, f)


def fan_out(jobs: int, groups=tuple(GROUPS)) -> bool:
    """Run every group in ``jobs`` worker processes (``--worker``), each taking group after
    group, so that the compiled numba internals (array constructors, indexing, BLAS
    bindings: compiled once per process, never cached) serve all the groups of a worker: a
    free worker takes a group whose :data:`NEEDS` have ended (a
    failed one too: the group then compiles those kernels itself), the longest critical
    path first (:func:`next_group`); only ``groups`` (those they need are in the cache).
    Whether all of them succeeded."""
    import os
    import selectors
    import subprocess
    jobs = max(1, min(len(groups), jobs))
    sel = selectors.DefaultSelector()
    workers = []
    for _ in range(jobs):
        w = subprocess.Popen([sys.executable, "-m", "catheter_drake.cli.compile", "--worker"], env=os.environ,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                             bufsize=1)
        sel.register(w.stdout, selectors.EVENT_READ, w)
        workers.append(w)
    pending, busy, done, ok = list(groups), {}, set(GROUPS) - set(groups), True
    try:
        while pending or busy:
            for w in [w for w in workers if w not in busy and w.poll() is None]:
                name = next_group(pending, done)
                if name is None:
                    break
                pending.remove(name)
                busy[w] = name
                w.stdin.write(name + "\n")
                w.stdin.flush()
            if not busy:   # every worker died with groups left
                return False
            for key, _ in sel.select():
                w = key.data
                line = w.stdout.readline()
                name = busy.pop(w, None)
                if name is not None:
                    done.add(name)
                    ok = ok and line.strip() == f"ok {name}"
                if not line:   # the worker ended
                    sel.unregister(w.stdout)
                    ok = False
        return ok
    finally:
        for w in workers:
            if w.poll() is None:
                w.stdin.close()
        for w in workers:
            w.wait()


def _worker() -> int:
    """``--worker``: run the groups named on stdin, one a line, answering ``ok NAME`` or
    ``failed NAME`` on stdout after each (anything else the groups print goes to stderr);
    end at the end of stdin."""
    out, sys.stdout = sys.stdout, sys.stderr
    for line in sys.stdin:
        name = line.strip()
        try:
            _run_group(name)
            out.write(f"ok {name}\n")
        except Exception:   # noqa: BLE001 (a failed group is not fatal: its kernels compile at first use)
            out.write(f"failed {name}\n")
        out.flush()
    return 0


@guard
def main(argv=None) -> int:
    p = Parser(prog="catheter-compile", description=__doc__)
    p.add_argument("--jobs", type=number(1, integer=True), default=None,
                   help="processes at a time (default: the number of CPUs)")
    p.add_argument("--group", choices=sorted(GROUPS), help=argparse.SUPPRESS)
    p.add_argument("--fan-out", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--groups", help=argparse.SUPPRESS)   # with --fan-out: comma-separated names
    a = p.parse_args(argv)
    if a.group:
        _run_group(a.group)
        return 0
    if a.worker:
        return _worker()
    if a.fan_out:   # the worker of fem._jit.compile_all, under its lock
        groups = GROUPS if a.groups is None else a.groups.split(",")
        bad = [g for g in groups if g not in GROUPS]
        if bad:
            p.error(f"--groups: unknown group(s) {bad}; known: {sorted(GROUPS)}")
        return 0 if fan_out(a.jobs or 1, tuple(groups)) else 1
    from catheter_drake.fem._jit import cache_dir, compile_all
    t0 = time.perf_counter()
    if cache_dir() is None:
        print("numba's cache is off or not writable here: nothing to compile ahead", file=sys.stderr)
        return 0
    ok = compile_all(a.jobs, quiet=True)
    print(f"{'compiled' if ok else 'compiled with failures (those kernels compile at first use)'} "
          f"in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
