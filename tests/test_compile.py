"""The first run after an install: every kernel compiled ahead, in parallel processes
(catheter_drake/fem/_jit.py ensure_compiled, catheter-compile), into an empty numba cache.

Checked from outside: a fresh process that builds an FE model fills the cache with the
core kernels (the one ``compiling FE kernels`` line on stderr) and writes the stamp; a
second fresh process then runs one of every real pass but the friction solves (FE loop in
the S-tube with contacts, equilibrium, obstacles by segments, the inverse cold and warm,
the LCP, tendon friction) and compiles none of the package's kernels (numba's compile
events, counted in it); a third, the Coulomb friction solve and its inverse, has their
kernels compiled ahead at their first call (one ``compiling the friction kernels`` line)
and compiles none itself either. The workers' own logs of those events show that no
specialisation was compiled by two of them (the groups that call another's kernels start
after it) and that each kernel was compiled for one set of argument types."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

from catheter_drake.cli.compile import GROUPS, LOG_ENV
from catheter_drake.fem._jit import (_KERNEL_MODULES, FRICTION_MESSAGE, KERNEL_SETS, MESSAGE, _STAMP, _stamp_name,
                                     _stamp_text, stale_modules)


PACKAGE = Path(__file__).resolve().parents[1] / "catheter_drake"

SEVERAL_SPECIALISATIONS = {
    "catheter_drake.control.lcp._cholesky_solve",     # right-hand sides (n,) in lcp, (n, k) in mode_qp
    "catheter_drake.geometry.environment._pair_row",  # the tube's and the obstacles' row tuples
}
"""Kernels compiled for more than one set of argument types in the first run (tiny
ones, for genuinely different arguments)."""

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
print("compiled:", sorted(set(compiled)))
"""

FRICTION = PASSES.split("from catheter_drake.control.fe_loop")[0] + """
from catheter_drake.control.friction import solve_friction
from catheter_drake.control.friction_inverse import solve_inverse_friction_blocks
W = np.eye(6) + 0.1
r = solve_friction(W, -np.ones(6), np.array([0, 3, 6]), np.full(2, 0.3))
assert r.status == "solved", r.status
solve_inverse_friction_blocks(W[:, 2:], -np.ones(6), 2, 1, np.array([0, 3]), np.full(1, 0.3), np.zeros(2), 1.0)
print("compiled:", sorted(set(compiled)))
"""


def _run(code_or_args, cache, timeout=900, **extra):
    env = {k: v for k, v in os.environ.items() if k not in ("CATHETER_DRAKE_PRECOMPILE", LOG_ENV)}
    env["NUMBA_CACHE_DIR"] = str(cache)
    env.update(extra)
    args = code_or_args if isinstance(code_or_args, list) else ["-c", code_or_args]
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True, timeout=timeout)


def test_the_first_model_compiles_every_kernel_ahead_and_later_runs_compile_none(tmp_path):
    cache = tmp_path / "numba-cache"
    logs = tmp_path / "logs"
    logs.mkdir()
    p = _run(BUILD, cache, **{LOG_ENV: str(logs)})
    assert p.returncode == 0, p.stderr[-3000:]
    # every group ran in its own worker, and a kernel specialisation that several groups
    # call (the LCP's pivoting, the cable pass, the mode search) was compiled by one of them
    # only, the others loading it from the cache (numba's compile events in each worker)
    by_group = {f.stem: json.loads(f.read_text())["compiled"] for f in logs.glob("*.json")}
    assert set(by_group) == set(KERNEL_SETS["core"]), sorted(by_group)
    assert p.stderr.splitlines().count(MESSAGE) == 1, p.stderr[-3000:]
    assert not list(cache.rglob(_stamp_name("friction")))

    q = _run(PASSES, cache)
    assert q.returncode == 0, q.stderr[-3000:]
    assert "compiled: []" in q.stdout, q.stdout[-3000:]
    assert MESSAGE not in q.stderr and FRICTION_MESSAGE not in q.stderr, q.stderr[-3000:]

    # the friction solves: their set compiled ahead by their first call, once
    logs2 = tmp_path / "logs2"
    logs2.mkdir()
    fr = _run(FRICTION, cache, **{LOG_ENV: str(logs2)})
    assert fr.returncode == 0, fr.stderr[-3000:]
    assert "compiled: []" in fr.stdout, fr.stdout[-3000:]
    assert fr.stderr.splitlines().count(FRICTION_MESSAGE) == 1 and MESSAGE not in fr.stderr, fr.stderr[-3000:]
    friction_groups = {f.stem: json.loads(f.read_text())["compiled"] for f in logs2.glob("*.json")}
    assert set(friction_groups) == set(KERNEL_SETS["friction"]), sorted(friction_groups)
    assert set(KERNEL_SETS["core"]) | set(KERNEL_SETS["friction"]) == set(GROUPS)
    by_group.update(friction_groups)
    fr2 = _run(FRICTION, cache)
    assert "compiled: []" in fr2.stdout and FRICTION_MESSAGE not in fr2.stderr, (fr2.stdout[-3000:], fr2.stderr[-3000:])
    where = {}
    for g, names in by_group.items():
        for k in names:
            where.setdefault(k, []).append(g)
    twice = {k: v for k, v in where.items() if len(v) > 1}
    assert not twice, twice
    for k in ("catheter_drake.control.lcp._pivot", "catheter_drake.fem.cables._cable_kernel",
              "catheter_drake.control.mode_qp._mode_kernel"):
        assert len([g for g, names in by_group.items() if any(n.startswith(k + "(") for n in names)]) == 1, k
    # one specialisation per kernel: a literal constant, a read-only global or another
    # layout at one call site compiles the whole tree under it again (each several seconds)
    sigs = {}
    for k in where:
        name, args = k.split("(", 1)
        sigs.setdefault(name, set()).add(args)
    several = {k: v for k, v in sigs.items() if len(v) > 1 and k not in SEVERAL_SPECIALISATIONS}
    assert not several, several
    assert len(sigs) > 60, len(sigs)   # (the logs name the kernels compiled: most of the package's)
    stamps = list(cache.rglob(_STAMP))
    assert len(stamps) == 1, stamps
    text = stamps[0].read_text()
    assert "numba " in text and "fem/model.py " in text and "control/mode_qp.py " in text
    assert [f.read_text() for f in cache.rglob(_stamp_name("friction"))] == [text]

    # the command on a filled cache: nothing to do
    c = _run(["-m", "catheter_drake.cli.compile"], cache, timeout=120)
    assert c.returncode == 0 and "compiled in" in c.stderr, c.stderr

    # lcp.py changed since the stamp: its cache entries go, and those of the modules whose
    # kernels have lcp's compiled into them (mode_qp, fem_controller); the others stay
    files = {f.name for f in cache.rglob("*.nbi")}
    assert any(f.startswith("mode_qp.") for f in files) and any(f.startswith("friction.") for f in files)
    clear = ("from catheter_drake.fem._jit import _clear_stale, _stamp_text\n"
             "t = _stamp_text()\n"
             "_clear_stale('\\n'.join(l if not l.startswith('control/lcp.py ') else 'control/lcp.py 0 0'"
             " for l in t.splitlines()) + '\\n', t)\n")
    d = _run(clear, cache, timeout=120)
    assert d.returncode == 0, d.stderr
    left = {f.name for f in cache.rglob("*.nb[ic]")}
    for gone in ("lcp.", "mode_qp.", "fem_controller."):
        assert not any(f.startswith(gone) for f in left), (gone, sorted(left))
    for kept in ("friction.", "model.", "environment.", "so3."):
        assert any(f.startswith(kept) for f in left), (kept, sorted(left))


def test_catheter_compile_rejects_a_bad_job_count(tmp_path):
    p = _run(["-m", "catheter_drake.cli.compile", "--jobs", "0"], tmp_path / "c", timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and lines[-1].startswith("error: ") and "--jobs" in lines[-1], p.stderr
    assert not (tmp_path / "c").exists() or not list((tmp_path / "c").rglob(_STAMP))


def test_the_stamp_lists_every_module_that_defines_kernels():
    defining = {str(f.relative_to(PACKAGE)) for f in PACKAGE.rglob("*.py")
                if re.search(r"^@njit", f.read_text(), re.M)}
    assert defining == set(_KERNEL_MODULES)


def test_a_changed_module_makes_its_callers_caches_stale():
    """The modules' own imports (read from their sources here) say who compiles whose
    kernels in: mode_qp and fem_controller import lcp's, beam, contacts and model so3's."""
    t = _stamp_text()

    def changed(rel):
        return "".join(f"{rel} 0 0\n" if ln.startswith(rel + " ") else ln + "\n" for ln in t.splitlines())

    src = {rel: (PACKAGE / rel).read_text() for rel in _KERNEL_MODULES}
    assert "from .lcp import" in src["control/mode_qp.py"] and "from . import so3" in src["fem/model.py"]
    assert stale_modules(changed("control/lcp.py"), t) == {
        "catheter_drake.control.lcp", "catheter_drake.control.mode_qp", "catheter_drake.control.fem_controller",
        "catheter_drake.control.friction_inverse"}
    so3 = stale_modules(changed("fem/so3.py"), t)
    assert {"catheter_drake.fem.so3", "catheter_drake.fem.beam", "catheter_drake.fem.contacts",
            "catheter_drake.fem.model"} <= so3 and not any(".control." in m for m in so3)
    assert stale_modules(t, t) == set()
    assert len(stale_modules(None, t)) == len(_KERNEL_MODULES)
    assert len(stale_modules(t.replace("numba ", "numba 0.0 was "), t)) == len(_KERNEL_MODULES)


def _makespan(workers: int, pick=None) -> tuple[float, float]:
    """(end, critical path) of the groups on ``workers`` workers, each taking
    ``pick(pending, done)`` (default cli.compile.next_group) when free, every group lasting
    its COST (an event simulation)."""
    from catheter_drake.cli.compile import COST, NEEDS, next_group
    pick = pick or next_group
    pending, done, clock, running = list(GROUPS), set(), 0.0, []   # running: (end, group)
    while pending or running:
        while len(running) < workers:
            g = pick(pending, done)
            if g is None:
                break
            pending.remove(g)
            running.append((clock + COST[g], g))
        running.sort()
        clock, g = running.pop(0)
        done.add(g)

    def chain(g):   # the longest chain of NEEDS ending with g, independently of compile.rank
        return COST[g] + max((chain(n) for n in NEEDS[g]), default=0.0)
    return clock, max(chain(g) for g in GROUPS)


def _topological_orders(done=frozenset(), rest=None):
    from catheter_drake.cli.compile import NEEDS
    rest = set(GROUPS) if rest is None else rest
    if not rest:
        yield []
    for g in sorted(rest):
        if all(n in done for n in NEEDS[g]):
            for o in _topological_orders(done | {g}, rest - {g}):
                yield [g, *o]


def test_the_groups_schedule_as_well_as_the_best_priority_order():
    """The scheduler (a free worker takes the ready group with the longest chain after it)
    against every priority order there is (each topological order of NEEDS, a free worker
    taking the first ready group in it; 2 195 of them): within 5 % of the best on 1, 2 and
    3 workers, and never below max(total / workers, the longest chain), no schedule can."""
    from catheter_drake.cli.compile import COST, NEEDS
    orders = list(_topological_orders())
    assert len(orders) > 100
    for workers in (1, 2, 3):
        end, path = _makespan(workers)
        best = min(_makespan(workers, lambda pending, done, o=o: next(
            (g for g in o if g in pending and all(n in done for n in NEEDS[g])), None))[0] for o in orders)
        assert max(sum(COST.values()) / workers, path) <= best <= end <= 1.05 * best, (workers, end, best)
    assert _makespan(1)[0] == sum(COST.values())


def test_an_unknown_kernel_set_is_refused():
    import pytest
    from catheter_drake.fem._jit import ensure_compiled
    with pytest.raises(ValueError, match="kernel_set 'frictions'"):
        ensure_compiled(kernel_set="frictions")


KERNELS = '''
import numpy as np
from catheter_drake.fem._jit import njit

@njit
def affine(x):
    return 2.0 * x + 1.0

@njit
def squares(n):   # an array allocated by numba's runtime
    return np.arange(n) ** 2.0

@njit
def calls_affine(x):   # compiled after affine was loaded: links affine's cached bitcode
    return 3.0 * affine(x)
'''

LOAD = """
import sys
import kernels_under_test as k
a, s = k.affine(2.0), float(k.squares(5).sum())
loaded = tuple(sum(f.stats.cache_hits.values()) for f in (k.affine, k.squares))
registries = [m for m in ("numba.np.arraymath", "numba.np.linalg", "scipy.linalg") if m in sys.modules]
c = k.calls_affine(2.0) if len(sys.argv) > 1 else None
print(repr((a, s, loaded, registries, c)))
"""


def test_cached_kernels_load_without_numbas_registries_and_link_into_later_callers(tmp_path):
    """A kernel loaded from the cache (catheter_drake/fem/_jit.py _Cache) runs as compiled,
    its array allocated by numba's runtime; loading imports none of numba's compile-time
    registries; a kernel compiled afterwards in the same process that calls it links its
    bitcode (parsed then) and computes the closed form."""
    import ast
    (tmp_path / "kernels_under_test.py").write_text(KERNELS)
    cache = tmp_path / "cache"
    path = {"PYTHONPATH": os.pathsep.join([str(tmp_path), str(PACKAGE.parent)])}
    first = _run(LOAD, cache, **path)   # compiles affine and squares into the cache
    assert first.returncode == 0, first.stderr[-3000:]
    assert ast.literal_eval(first.stdout.strip())[:3] == (5.0, 30.0, (0, 0))
    later = _run(["-c", LOAD, "link"], cache, **path)
    assert later.returncode == 0, later.stderr[-3000:]
    a, s, loaded, registries, c = ast.literal_eval(later.stdout.strip())
    assert (a, s, loaded) == (5.0, 30.0, (1, 1))   # 2*2+1, 0+1+4+9+16, both from the cache
    assert registries == []
    assert c == 15.0   # 3*(2*2+1)


SLICE = """
import numpy as np
from numba import njit
from catheter_drake.fem._jit import _cheap_shape_error
_cheap_shape_error()

@njit(cache=False)
def put(a, b):
    a[1:3] = b
    return a

print(put(np.zeros(4), np.array([2.0, 3.0])).tolist())
try:
    put(np.zeros(4), np.ones(3))
except ValueError as e:
    print("ValueError:", e)
"""


def test_a_slice_assignment_of_another_shape_still_raises_once_its_error_is_cheap(tmp_path):
    """catheter_drake/fem/_jit.py _cheap_shape_error (done before a process first compiles
    a package kernel): the assignment itself unchanged, a shape mismatch a ValueError."""
    p = _run(SLICE, tmp_path / "cache")
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.splitlines() == ["[0.0, 2.0, 3.0, 0.0]",
                                     "ValueError: cannot assign slice from input of different size"], p.stdout
