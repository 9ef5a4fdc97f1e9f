"""The first run after an install: every kernel compiled ahead, in parallel processes
(catheter_drake/fem/_jit.py ensure_compiled, catheter-compile), into an empty numba cache.

Checked from outside: a fresh process that builds an FE model fills the cache (the one
``compiling FE kernels`` line on stderr) and writes the stamp; a second fresh process then
runs one of every real pass (FE loop in the S-tube with contacts, equilibrium, obstacles
by segments, the inverse cold and warm, the LCP, the friction solve, tendon friction) and
compiles none of the package's kernels (numba's compile events, counted in it)."""
from __future__ import annotations

import os
import subprocess
import sys

from catheter_drake.fem._jit import MESSAGE, _STAMP

BUILD = """
from catheter_drake.fem.model import FEModel
from catheter_drake.resources import model_path
FEModel.from_files(model_path("catheters", "paper_catheter.yaml"))
"""

PASSES = """
import numpy as np
from numba.core import event
compiled = []
class Count(event.Listener):
    def on_start(self, ev):
        f = getattr(ev.data.get("dispatcher"), "py_func", None)
        if f is not None and f.__module__.startswith("catheter_drake"):
            compiled.append(f.__module__ + "." + f.__name__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Count())
from catheter_drake.control.fe_loop import FEControlLoop
from catheter_drake.control.fem_controller import solve_inverse
from catheter_drake.control.friction import solve_friction
from catheter_drake.control.lcp import solve_lcp
from catheter_drake.fem.model import FEModel, Inputs
from catheter_drake.cli.compile import _obstacles
from catheter_drake.resources import model_path
m = FEModel.from_files(model_path("catheters", "paper_catheter.yaml"), model_path("environments", "paper_rigid_tube.yaml"))
loop = FEControlLoop(m, m.environment.centreline)
s = m.rest_state(0.0)
mem = loop.initial_memory(s)
n_c = 0
for k in range(1, 30):
    r = loop.step(s, 0.06 + 2e-3 * k, mem)
    s, mem = r.state, r.memory
    n_c = max(n_c, len(r.lam_c))
assert n_c > 0, "no contacts: the check would not cover the contact passes"
cs = m.linearise(s, Inputs(insertion=s.insertion)).constraint_space
r = solve_inverse(cs, cs.delta_free[:3] + 1e-4, 3.0)
solve_inverse(cs, cs.delta_free[:3] + 1e-4, 3.0, warm_start=np.concatenate([r.lam_a, r.lam_c]))
m.solve(m.rest_state(0.1), Inputs(insertion=0.1, cable_tensions=np.array([0, 0, 0, 0.3])))
mo = FEModel(m.sections, m.cables, _obstacles(), spec=m.spec)
mo.step(mo.rest_state(0.1), Inputs(insertion=0.1, cable_displacements=np.array([0, 0, 0, 1e-4])))
mf = FEModel.from_files(model_path("catheters", "paper_catheter_cable_friction.yaml"))
mf.step(mf.rest_state(0.1), Inputs(insertion=0.1, cable_tensions=np.array([0, 0, 0, 0.5])))
W = np.eye(6) + 0.1
solve_lcp(W, -np.ones(6))
solve_friction(W, -np.ones(6), np.array([0, 3, 6]), np.full(2, 0.3))
print("compiled:", sorted(set(compiled)))
"""


def _run(code_or_args, cache, timeout=900):
    env = {k: v for k, v in os.environ.items() if k != "CATHETER_DRAKE_PRECOMPILE"}
    env["NUMBA_CACHE_DIR"] = str(cache)
    args = code_or_args if isinstance(code_or_args, list) else ["-c", code_or_args]
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True, timeout=timeout)


def test_the_first_model_compiles_every_kernel_ahead_and_later_runs_compile_none(tmp_path):
    cache = tmp_path / "numba-cache"
    p = _run(BUILD, cache)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stderr.splitlines().count(MESSAGE) == 1, p.stderr[-3000:]
    stamps = list(cache.rglob(_STAMP))
    assert len(stamps) == 1, stamps
    text = stamps[0].read_text()
    assert "numba " in text and "fem/model.py " in text and "control/mode_qp.py " in text

    q = _run(PASSES, cache)
    assert q.returncode == 0, q.stderr[-3000:]
    assert MESSAGE not in q.stderr, q.stderr[-3000:]
    assert "compiled: []" in q.stdout, q.stdout[-3000:]

    # the command on a filled cache: nothing to do
    c = _run(["-m", "catheter_drake.cli.compile"], cache, timeout=120)
    assert c.returncode == 0 and "compiled in" in c.stderr, c.stderr


def test_catheter_compile_rejects_a_bad_job_count(tmp_path):
    p = _run(["-m", "catheter_drake.cli.compile", "--jobs", "0"], tmp_path / "c", timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and lines[-1].startswith("error: ") and "--jobs" in lines[-1], p.stderr
    assert not (tmp_path / "c").exists() or not list((tmp_path / "c").rglob(_STAMP))
