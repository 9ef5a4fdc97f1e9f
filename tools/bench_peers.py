"""Peer benchmark: the FE model against MuJoCo's hinge chain on the k = 1 elastica (not a test).

The problem: a clamped rod, L = 1 m, EI = 1 N m^2, a dead tip load P = 1 N (-z), no gravity,
k = PL^2/EI = 1; reference tip u/L = 0.056433, w/L = 0.30172 (DESIGN.md section 9).

(a) ours: ``FEModel(Sections.uniform(1.0, 50, EA=1e8, GA=1e8, EI=1.0, GJ=1/1.3))`` solved to
    static equilibrium from the rest state, ``solve(tol=1e-6, max_rotation_step=1.0)``, as
    ``catheter_drake.cli.bench_fe``: out-of-balance nodal forces/moments below 1e-6 N (N m).
(b) MuJoCo: a planar chain of n = 50 (100, 200) rigid links, l = L/n, on hinge joints at
    the link ends, a welded tip body carrying ``xfrc_applied``. The discrete elastica is Hencky's bar chain:
    each joint stands for a length l of rod, stiffness EI/l, except the clamp joint, which
    stands for the half length l/2 beside the wall, stiffness 2 EI/l. Its small-load tip
    deflection is PL^3/3EI (1 + 1/(2 n^2)); with EI/l at the clamp too it is
    PL^3/3EI (1 + 1/n)(1 + 1/(2n)), 3 % too soft at n = 50 (both are checked and printed).
    MuJoCo has no static solver, so equilibrium is reached by stepping an overdamped chain:
    Euler with joint damping integrated implicitly (MuJoCo's default ``eulerdamp``), a long
    step h = 1 s and damping b_j = c k_j h, so that with inertia small beside h b one step
    is the relaxation dq = -(1/c) K^-1 grad E of the chain's energy (K = diag k_j). Statics
    depends on none of mass, damping or step; c in 0.8 ... 1.5 and two link masses (1e-6 kg,
    or a steel rod of this EI, 0.44 kg/m) are swept and the setting with the fewest steps
    is timed (the sweep is printed). Stopping criterion, the same tolerance as ours in its
    units: the static joint-torque residual, spring + J^T F = qfrc_smooth - qfrc_damper +
    qfrc_bias at the step's start state, below 1e-6 N m, checked from Python after every
    ``mj_step`` (the tip reported is that start state's). The 50-link chain is also timed
    without that check, ``mj_step(nstep=n)`` with the step count found beforehand: a lower
    bound for a user who knew n in advance. Chains of 100 and 200 links show accuracy
    against cost.

All cases are timed interleaved, call by call, each round in a new random order (seeded),
in the same process, so that the machine's drift cancels in the ratios and no case always
runs after the same one (in a fixed cyclic order our solve always ran after the 200-link
chain, whose run leaves the caches cold, and its copy as the base after a short one);
medians of wall time and, beside them, of the process's CPU time, which leaves out the
time the process was descheduled (on a loaded machine a call of 1-2 ms is often preempted
for 5-15 ms, one of 0.3 ms rarely, which biases wall-time medians against the longer call).

With ``--base REV`` the FE solve of git revision REV (its ``catheter_drake`` extracted
with ``git archive`` by ``tools.bench_ab.load_base`` into a folder kept per commit, so
that its numba cache is compiled once) is a further case of the same rounds: an A/B of our
solve with MuJoCo beside it, the tips of both versions printed.

    pip install mujoco        # a benchmark peer only, not a dependency of catheter_drake
    python tools/bench_peers.py [--reps 1000] [--base REV]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

import numpy as np

L, EI, P = 1.0, 1.0, 1.0
REF = (0.056433, 0.30172)          # u/L, w/L of the k = 1 elastica (Mattiasson 1981)
TOL = 1e-6                          # residual tolerance, N (N m), both models
STEP = 1.0                          # s, MuJoCo timestep
MASSES = {"negligible": 1e-6,       # kg per link: inertia ~1e-6 of h * damping
          "steel": 0.44}            # kg/m, a steel rod of this EI (r = 4.2 mm), times l
DAMPING = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3, 1.5)   # factors c swept


def fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def chain_xml(n: int, c: float, mass: str, clamp_factor: float = 2.0) -> str:
    """MJCF of the n-link chain along +x, hinges about y at the link ends, damping factor c,
    link mass ``MASSES[mass]`` (per link, or per metre for "steel"), a tip body of 1e-6 kg."""
    l = L / n
    k = np.full(n, EI / l)
    k[0] *= clamp_factor
    b = c * k * STEP
    m = MASSES[mass] * (l if mass == "steel" else 1.0)
    I = m * l * l / 12
    body = ('<body name="tip" pos="{l} 0 0"><inertial pos="0 0 0" mass="1e-6" '
            'diaginertia="1e-12 1e-12 1e-12"/></body>').format(l=l)
    for j in reversed(range(n)):
        body = (f'<body name="link{j}" pos="{0.0 if j == 0 else l} 0 0">'
                f'<joint type="hinge" axis="0 1 0" stiffness="{float(k[j])!r}" damping="{float(b[j])!r}"/>'
                f'<inertial pos="{l / 2} 0 0" mass="{m}" diaginertia="{I} {I} {I}"/>{body}</body>')
    return (f'<mujoco><option timestep="{STEP}" gravity="0 0 0" integrator="Euler">'
            '<flag contact="disable" constraint="disable"/></option>'
            f'<worldbody>{body}</worldbody></mujoco>')


class Chain:
    """A MuJoCo hinge chain brought to equilibrium under a tip load by overdamped stepping."""

    def __init__(self, mujoco, n: int, c: float, mass: str = "negligible", clamp_factor: float = 2.0,
                 load: float = P):
        self.mj = mujoco
        self.n, self.c, self.mass = n, c, mass
        self.m = mujoco.MjModel.from_xml_string(chain_xml(n, c, mass, clamp_factor))
        self.d = mujoco.MjData(self.m)
        self.tip = self.m.body("tip").id
        self.load = load
        self.steps = 0
        # views into MjData's buffers, bound once (they follow every step)
        self._smooth, self._damper, self._bias = self.d.qfrc_smooth, self.d.qfrc_damper, self.d.qfrc_bias
        self._r = np.empty(self.m.nv)

    @property
    def setting(self) -> str:
        return f"c = {self.c}, {self.mass} mass"

    def _reset(self):
        self.mj.mj_resetData(self.m, self.d)
        self.d.xfrc_applied[self.tip, 2] = -self.load

    def run(self, max_steps: int = 10000, limit: float | None = None) -> int:
        """Step until the static joint-torque residual is below ``limit`` (N m; default
        TOL * max(1, P L)); returns the steps taken."""
        mj, m, d, r = self.mj, self.m, self.d, self._r
        self._reset()
        limit = TOL * max(1.0, self.load * L) if limit is None else limit
        for i in range(1, max_steps + 1):
            mj.mj_step(m, d)
            np.subtract(self._smooth, self._damper, out=r)
            r += self._bias
            if max(r.max(), -r.min()) <= limit:
                self.steps = i
                return i
        raise RuntimeError(f"MuJoCo chain did not reach equilibrium in {max_steps} steps")

    def run_fixed(self, n: int) -> None:
        """Exactly n steps in one call (no convergence check)."""
        self._reset()
        self.mj.mj_step(self.m, self.d, nstep=n)

    def tip_position(self) -> np.ndarray:
        """Tip (m, world) at the start state of the last step, where the residual was measured."""
        return self.d.xipos[self.tip].copy()


def tip_error(tip) -> float:
    """Largest of |u/L - ref| and |w/L - ref| for a tip at (x, ., z) (m)."""
    return max(abs((L - tip[0]) / L - REF[0]), abs(-tip[2] / L - REF[1]))


def machine() -> str:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
    model = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Model name")), "?")
    return f"{model}, nproc = {os.cpu_count()}, Python {platform.python_version()}, numpy {np.__version__}"


def load_average() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def linear_check(mujoco) -> None:
    """Small load (k = 1e-4): chain tip deflection against PL^3/3EI and the bar chain's closed form."""
    p = 1e-4
    w_eb = p * L ** 3 / (3 * EI)
    for n, f in ((50, 2.0), (200, 2.0), (50, 1.0)):
        ch = Chain(mujoco, n, 1.0, clamp_factor=f, load=p)
        ch.run(limit=1e-10 * p * L)
        w = -ch.tip_position()[2]
        if f == 2.0:
            label, closed = "2 EI/l at the clamp", 1 + 1 / (2 * n * n)
        else:
            label, closed = "EI/l at the clamp too", (1 + 1 / n) * (1 + 1 / (2 * n))
        print(f"  n = {n:3d}, {label:21s}: w / (PL^3/3EI) = {w / w_eb:.7f}  (bar-chain closed form {closed:.7f})")


def sweep(mujoco, n: int) -> tuple[float, str]:
    """Steps to equilibrium over the damping factors and link masses; returns the fewest's (c, mass)."""
    best = None
    for mass in MASSES:
        row = []
        for c in DAMPING:
            try:
                s = Chain(mujoco, n, c, mass).run(2000)
            except RuntimeError:
                s = None
            row.append(f"{s}" if s else ">2000")
            if s and (best is None or s < best[0]):
                best = (s, c, mass)
        print(f"  n = {n:3d}, {mass:10s} mass: " + ", ".join(f"c={c}: {r}" for c, r in zip(DAMPING, row)))
    return best[1], best[2]


def load_base(rev: str):
    """``catheter_drake`` of git revision ``rev`` imported as the package catheter_drake_base
    (``tools.bench_ab.load_base``: kept per commit, numba caches there). Returns its
    fem.catheter and fem.model modules."""
    import importlib
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from tools.bench_ab import load_base as extract
    try:
        extract(rev)
    except ValueError as e:
        fail(str(e))
    return (importlib.import_module("catheter_drake_base.fem.catheter"),
            importlib.import_module("catheter_drake_base.fem.model"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=1000, help="interleaved repetitions (default 1000)")
    ap.add_argument("--base", default=None, help="also time the FE solve of this git revision (A/B)")
    a = ap.parse_args(argv)
    if a.reps < 5:
        fail(f"--reps must be >= 5, got {a.reps}")
    try:
        import mujoco
    except ImportError:
        fail("MuJoCo is not installed; run `pip install mujoco` (a benchmark peer only, "
             "not a dependency of catheter_drake)")
    from catheter_drake.fem.catheter import Sections
    from catheter_drake.fem.model import FEModel, Inputs

    print(f"machine: {machine()}, MuJoCo {mujoco.__version__}")
    print(f"load at start: {load_average()}")
    print("hinge-chain stiffness model, small-load limit:")
    linear_check(mujoco)
    print(f"steps to equilibrium (Euler, implicit joint damping, h = {STEP} s, damping c k_j h):")
    chains = {n: Chain(mujoco, n, *sweep(mujoco, n)) for n in (50, 100, 200)}
    n50 = chains[50].run()
    fixed = Chain(mujoco, 50, chains[50].c, chains[50].mass)

    model = FEModel(Sections.uniform(L, 50, EA=1e8, GA=1e8, EI=EI, GJ=1 / 1.3))
    inp = Inputs(tip_force=[0, 0, -P])
    ours = {}

    def run_ours():
        ours["r"] = model.solve(model.rest_state(), inp, tol=TOL, max_rotation_step=1.0)

    cases = {"ours": run_ours, "fixed50": lambda: fixed.run_fixed(n50)}
    if a.base:
        bC, bM = load_base(a.base)
        base_model = bM.FEModel(bC.Sections.uniform(L, 50, EA=1e8, GA=1e8, EI=EI, GJ=1 / 1.3))
        base_inp = bM.Inputs(tip_force=[0, 0, -P])

        def run_base():
            ours["base"] = base_model.solve(base_model.rest_state(), base_inp, tol=TOL, max_rotation_step=1.0)
        cases["base"] = run_base
    cases.update({f"mj{n}": ch.run for n, ch in chains.items()})
    for fn in cases.values():           # warm-up (numba kernels compile or load here)
        for _ in range(3):
            fn()
    names = list(cases)
    t = {k: np.empty(a.reps) for k in names}      # wall time
    cpu = {k: np.empty(a.reps) for k in names}    # process CPU time (excludes time descheduled)
    rng = np.random.default_rng(0)
    for i in range(a.reps):
        for k in rng.permutation(names):
            c0, t0 = time.process_time(), time.perf_counter()
            cases[k]()
            t1, c1 = time.perf_counter(), time.process_time()
            t[k][i], cpu[k][i] = t1 - t0, c1 - c0
    load_end = load_average()

    r = ours["r"]
    if not r.converged:
        raise RuntimeError("the FE model did not converge")
    med = {k: float(np.median(v)) * 1e3 for k, v in t.items()}
    med_cpu = {k: float(np.median(v)) * 1e3 for k, v in cpu.items()}
    tip_ours = model.tip_position(r.state)
    tight = model.solve(model.rest_state(), inp, tol=1e-11, max_rotation_step=1.0)
    gap = {"ours": np.max(np.abs(tip_ours - model.tip_position(tight.state))) / L}
    for n, ch in chains.items():
        tip = ch.tip_position()
        probe = Chain(mujoco, n, ch.c, ch.mass)
        probe.run(limit=1e-12)
        gap[n] = np.max(np.abs(tip - probe.tip_position())) / L
    print(f"load at end: {load_end}")
    print(f"\ninterleaved, {a.reps} repetitions of each case, each round in a random order, medians:\n")
    print("| model | elements / links | wall time to equilibrium (ms) | CPU time (ms) | iterations / steps "
          "| tip error / L | ours / this, wall: ratio of medians (median of paired ratios) | ours / this, CPU |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    print(f"| FE model, `FEModel.solve(tol=1e-6)` | 50 | {med['ours']:.3f} | {med_cpu['ours']:.3f} "
          f"| {r.iterations} Newton | {tip_error(tip_ours):.1e} | 1 | 1 |")
    rows = [("mj50", chains[50], "residual checked after every step")]
    rows.append(("fixed50", fixed, f"`mj_step(nstep={n50})`, no check (lower bound)"))
    rows += [(f"mj{n}", chains[n], "residual checked after every step") for n in (100, 200)]
    if a.base:
        rb = ours["base"]
        tip_base = base_model.tip_position(rb.state)
        ratio = float(np.median(t["ours"] / t["base"]))
        print(f"| FE model of {a.base} (base), same call | 50 | {med['base']:.3f} | {med_cpu['base']:.3f} "
              f"| {rb.iterations} Newton | {tip_error(tip_base):.1e} | {med['ours'] / med['base']:.2f} ({ratio:.2f}) "
              f"| {med_cpu['ours'] / med_cpu['base']:.2f} |")
    for k, ch, how in rows:
        steps = n50 if k == "fixed50" else ch.steps
        ratio = float(np.median(t["ours"] / t[k]))
        print(f"| MuJoCo hinge chain ({ch.setting}), {how} | {ch.n} | {med[k]:.3f} | {med_cpu[k]:.3f} "
              f"| {steps} steps | {tip_error(ch.tip_position()):.1e} | {med['ours'] / med[k]:.2f} ({ratio:.2f}) "
              f"| {med_cpu['ours'] / med_cpu[k]:.2f} |")
    if a.base:
        print(f"\n|tip ours - tip base| = {np.max(np.abs(tip_ours - tip_base)):.1e} m")
    print("\nconvergence: |tip at the timed tolerance - tip at 1e-11 N (ours) / 1e-12 N m (MuJoCo)| / L: "
          f"ours {gap['ours']:.1e}, " + ", ".join(f"MuJoCo {n} links {gap[n]:.1e}" for n in chains))


if __name__ == "__main__":
    main()
