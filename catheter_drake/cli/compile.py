"""Compile the FE core's kernels into numba's cache, in parallel: what the first run after
an install does by itself (:func:`catheter_drake.fem._jit.ensure_compiled`), as a command
for an image or a bench to run once before use.

    catheter-compile [--jobs N]

Each group below is a workload on the shipped models that calls one tree of kernels with
the argument types the real passes use; ``--group NAME`` runs one group, ``--fan-out``
all of them in parallel processes (what :func:`~catheter_drake.fem._jit.compile_all`
starts, so that the FE core never imports these workloads).
"""
from __future__ import annotations

import argparse
import sys
import time

from catheter_drake.cli.common import Parser, guard, number

__all__ = ["GROUPS", "main"]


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
    """The inverse solve (mode QPs, their active-set kernel), cold and warm, on a
    constraint space of the paper's catheter with contacts against its side."""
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


def group_solvers():
    """The forward contact LCP, the Coulomb friction solve and the inverse with friction."""
    import numpy as np
    from catheter_drake.control.friction import solve_friction
    from catheter_drake.control.friction_inverse import _layout_kernel, solve_inverse_friction_blocks
    from catheter_drake.control.lcp import solve_lcp
    rng = np.random.default_rng(1)
    B = rng.standard_normal((9, 12))
    W = B @ B.T / 12 + 1e-3 * np.eye(9)
    q = rng.standard_normal(9)
    solve_lcp(W, q)
    solve_friction(W, q, np.array([0, 3, 6, 9]), np.full(3, 0.3))
    solve_inverse_friction_blocks(W[:, 2:], q, 2, 1, np.array([0, 3, 6]), np.full(2, 0.3), np.zeros(2), 1.0)
    _layout_kernel(2, 1, 2, np.array([0, 1]), np.full(2, 0.3))   # solve_inverse_friction's block layout


GROUPS = {"inverse": group_inverse, "detection": group_detection, "model": group_model,
          "solvers": group_solvers}
"""Workloads by name, the largest first (a worker each; ``compile_all`` starts them in
this order, so that the longest tree, the inverse kernel's, does not start last)."""


def fan_out(jobs: int) -> bool:
    """Run every group in its own process, ``jobs`` at a time, in :data:`GROUPS`' order;
    whether all of them succeeded."""
    import os
    import subprocess
    jobs = max(1, min(len(GROUPS), jobs))
    pending, running, ok = list(GROUPS), [], True
    while pending or running:
        while pending and len(running) < jobs:
            running.append(subprocess.Popen([sys.executable, "-m", "catheter_drake.cli.compile", "--group",
                                             pending.pop(0)], env=os.environ, stdin=subprocess.DEVNULL,
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        time.sleep(0.05)
        for proc in [q for q in running if q.poll() is not None]:
            running.remove(proc)
            ok = proc.returncode == 0 and ok
    return ok


@guard
def main(argv=None) -> int:
    p = Parser(prog="catheter-compile", description=__doc__)
    p.add_argument("--jobs", type=number(1, integer=True), default=None,
                   help="processes at a time (default: the number of CPUs)")
    p.add_argument("--group", choices=sorted(GROUPS), help=argparse.SUPPRESS)
    p.add_argument("--fan-out", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.group:
        GROUPS[a.group]()
        return 0
    if a.fan_out:   # the worker of fem._jit.compile_all, under its lock
        return 0 if fan_out(a.jobs or 1) else 1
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
