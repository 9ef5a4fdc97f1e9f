"""A/B speed comparison of the numerical core against an earlier git revision.

This machine's speed drifts by up to ~40 % within minutes, so two benchmark runs minutes
apart cannot tell a 10 % change from noise. Here the base revision's ``catheter_drake`` is
extracted (``git archive``; :func:`load_base`, into a folder kept per commit with its
compiled kernels) as the package ``catheter_drake_base`` and both versions are called alternately, call by call, on the
same inputs: the drift is common to both, and the ratio of the medians is the figure.
The FE-loop ramp runs each version on its own trajectory; where a version changed the
loop's behaviour (not only its speed) the largest tip difference printed at the end
shows it.

Cases: contact detection (``ContactSampler.detect``: the soft S-tube's sample points, and
the 20 spheres of the linearisation case on the elements' Hermite centrelines), one real-time linearisation (paper catheter re-meshed to 100 nodes, 20 contacts,
as ``catheter_drake.cli.bench_fe``), the k = 1 elastica to equilibrium (50 elements), one warm-started
inverse solve (``solve_inverse``, 4 cables, 0 / 20 contacts, the instances of
``tools.bench_controller``; each version warm-started from its own previous solution on
the same sequence of targets, cable forces checked to agree to 1e-9 N), and
``FEControlLoop.step`` of the paper catheter through the rigid and the soft S-tube on an
insertion ramp (``--rate`` Hz, ``--speed`` m/s, to 0.13 m in the rigid tube, 0.18 m in the
soft one; effort weight 1e-10 as in the scenarios), reported by contact count (rigid: none / some; soft: 1-19 / 20-22, the count of the
tracking_soft_* scenarios' end), median, p90 and p99. The FE cases' results are checked to agree (tips to
1e-9 m), so that equal work is timed.

    python -m tools.bench_ab --base 2fa9a51 [--rate 500] [--speed 0.01] [--reps 300]
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FILES = (ROOT / "models/catheters/paper_catheter.yaml", ROOT / "models/environments/paper_rigid_tube.yaml")
SOFT_TUBE = ROOT / "models/environments/paper_soft_tube.yaml"   # (as the tracking_soft_* scenarios)


def load_base(rev: str, where: Path | None = None):
    """Import ``catheter_drake`` of git revision ``rev`` as the package catheter_drake_base,
    extracted (``git archive``) into ``where``; by default into a folder kept under the
    temporary directory per commit (``catheter_drake_base_<sha>``), so that its compiled
    kernels (numba's cache beside the sources) serve the next run instead of compiling the
    base again (minutes on 2 cores). ValueError if ``rev`` is not a revision here."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                         capture_output=True, text=True)
    if sha.returncode:
        raise ValueError(f"--base {rev}: not a git revision of {ROOT} ({sha.stderr.strip()})")
    sha = sha.stdout.strip()
    given = where is not None   # (the default folder is named by the commit)
    where = Path(where) if given else Path(tempfile.gettempdir()) / f"catheter_drake_base_{sha[:12]}"
    mark = where / "REVISION"
    if (where / "catheter_drake_base").is_dir():
        held = mark.read_text().strip() if mark.exists() else "unknown"
        if given and held != sha:
            raise ValueError(f"{where}: holds revision {held}, not {rev} ({sha}); give an empty or another folder")
    else:
        where.mkdir(parents=True, exist_ok=True)
        part = Path(tempfile.mkdtemp(dir=where))   # (extracted whole, then renamed: no half base is kept)
        tar = part / "base.tar"
        with open(tar, "wb") as f:
            subprocess.run(["git", "-C", str(ROOT), "archive", sha, "catheter_drake"], stdout=f, check=True)
        with tarfile.open(tar) as t:
            t.extractall(part, filter="data")
        (part / "catheter_drake").rename(where / "catheter_drake_base")
        shutil.rmtree(part)
        mark.write_text(sha + "\n")
    sys.path.insert(0, str(where))
    return importlib.import_module("catheter_drake_base")


def modules(pkg: str):
    where = {"model": "fem.model", "catheter": "fem.catheter", "environment": "geometry.environment",
             "yamlio": "yamlio", "fe_loop": "control.fe_loop", "fem_controller": "control.fem_controller",
             "constraint_space": "fem.constraint_space"}
    return {name: importlib.import_module(f"{pkg}.{path}") for name, path in where.items()}


def fe_cases(m):
    """(linearise, elastica) closures for one version's modules ``m``."""
    M, C, E, Y = m["model"], m["catheter"], m["environment"], m["yamlio"]
    spec = dataclasses.replace(C.load_catheter(FILES[0]), nodes=100)
    probe = M.FEModel.from_spec(spec)
    s0 = probe.rest_state(0.0)
    ne = probe.n_nodes - 1
    obstacles = []   # as catheter_drake.cli.bench_fe.contact_environment: 20 small spheres touching 20 nodes
    for e in np.unique(np.linspace(ne * 0.2, ne - 2, 20).astype(int)):
        r, rs = probe.sections.radius[e], 0.2 * probe.L0[e]
        obstacles.append({"kind": "sphere", "center": (s0.p[e] + [0.0, 0.0, -(r + rs - 5e-8)]).tolist(),
                          "radius": rs})
    env = E.Environment.from_spec(Y.from_dict(E.EnvironmentSpec, {"name": "bench", "obstacles": obstacles}))
    model = M.FEModel.from_spec(spec, env, contact_margin=1e-7)
    inp = M.Inputs(insertion=1e-5, cable_displacements=np.array([0.0, 0.0, 0.0, 1e-4]))
    el = M.FEModel(C.Sections.uniform(1.0, 50, EA=1e8, GA=1e8, EI=1.0, GJ=1 / 1.3))
    ein = M.Inputs(tip_force=[0, 0, -1.0])
    return ((lambda: model.tip_position(model.linearise(s0, inp).state)),
            (lambda: el.tip_position(el.solve(el.rest_state(), ein, tol=1e-6, max_rotation_step=1.0).state)))


def detect_cases(m):
    """Contact detection closures (``ContactSampler.detect``, returning the gaps) of version
    ``m``: the paper catheter in the soft S-tube with its nodes moved off the straight
    line (~60 candidates), and the linearise case's 20 spheres (on the Hermite centreline)."""
    M, C, E, Y = m["model"], m["catheter"], m["environment"], m["yamlio"]
    tube = M.FEModel.from_files(FILES[0], ROOT / "models/environments/paper_soft_tube.yaml")
    s = tube.rest_state(0.1)
    s.p[1:] += np.random.default_rng(0).normal(scale=2e-3, size=s.p[1:].shape)
    spec = dataclasses.replace(C.load_catheter(FILES[0]), nodes=100)
    probe = M.FEModel.from_spec(spec)
    s0 = probe.rest_state(0.0)
    ne = probe.n_nodes - 1
    obstacles = []
    for e in np.unique(np.linspace(ne * 0.2, ne - 2, 20).astype(int)):
        r, rs = probe.sections.radius[e], 0.2 * probe.L0[e]
        obstacles.append({"kind": "sphere", "center": (s0.p[e] + [0.0, 0.0, -(r + rs - 5e-8)]).tolist(),
                          "radius": rs})
    env = E.Environment.from_spec(Y.from_dict(E.EnvironmentSpec, {"name": "bench", "obstacles": obstacles}))
    sph = M.FEModel.from_spec(spec, env, contact_margin=1e-7)
    return ((lambda: tube.detect_contacts(s).gap), (lambda: sph.detect_contacts(s0).gap))


def inverse_case(m, cs, targets):
    """A closure solving the next target of ``targets``, warm-started from its own last
    solution, with version ``m``'s solve_inverse; returns the cable forces."""
    F = m["fem_controller"]
    cs = m["constraint_space"].ConstraintSpace(cs.W, cs.delta_free, cs.n_e, cs.n_a, cs.n_c,
                                               cs.contact_points, cs.contact_normals)
    # effort_weight explicit: the default changed (0 -> 1e-10, issue 12), the two versions
    # must solve the same problem; 0 keeps the figures comparable with the earlier runs.
    r0 = F.solve_inverse(cs, targets[0], 1.0, effort_weight=0.0)
    st = {"ws": np.concatenate([r0.lam_a, r0.lam_c]), "k": 0}

    def f():
        r = F.solve_inverse(cs, targets[st["k"] % len(targets)], 1.0, warm_start=st["ws"],
                            effort_weight=0.0)
        st["k"] += 1
        st["ws"] = np.concatenate([r.lam_a, r.lam_c])
        return r.lam_a
    return f


def interleaved(fa, fb, reps):
    ta, tb = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        ra = fa()
        ta.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rb = fb()
        tb.append(time.perf_counter() - t0)
    if np.abs(np.asarray(ra) - np.asarray(rb)).max() > 1e-9:
        raise AssertionError(f"the versions disagree: {ra} vs {rb}")
    return np.array(ta), np.array(tb)


def fe_loop_ramp(new, base, rate, speed, stop=0.13, environment=FILES[1]):
    """Both versions' ``FEControlLoop.step`` on the insertion ramp 0 .. ``stop`` m at
    ``speed`` m/s, ``rate`` Hz, the paper catheter in ``environment`` (a YAML file);
    returns the contact count and the step times (s) of each step, and the largest tip
    difference of the two trajectories (m)."""
    loops = {}
    for name, m in (("new", new), ("base", base)):
        model = m["model"].FEModel.from_files(FILES[0], environment)
        loop = m["fe_loop"].FEControlLoop(model, model.environment.centreline, effort_weight=1e-10)
        s = model.rest_state(0.0)
        loops[name] = [loop, s, loop.initial_memory(s)]
    t = {"new": [], "base": []}
    n_c, tips = [], []
    ins = 0.0
    while ins < stop:
        ins += speed / rate
        for name in ("new", "base"):
            loop, s, mem = loops[name]
            t0 = time.perf_counter()
            r = loop.step(s, ins, mem)
            t[name].append(time.perf_counter() - t0)
            loops[name][1], loops[name][2] = r.state, r.memory
            if name == "new":
                n_c.append(len(r.lam_c))
            tips.append(r.tip)
    tips = np.array(tips)
    return np.array(n_c), np.array(t["new"]), np.array(t["base"]), float(np.abs(tips[0::2] - tips[1::2]).max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="git revision to compare against")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--speed", type=float, default=0.01)
    ap.add_argument("--reps", type=int, default=300)
    a = ap.parse_args(argv)
    load_base(a.base)
    new, base = modules("catheter_drake"), modules("catheter_drake_base")
    print(f"A/B: working tree vs {a.base} (medians of interleaved calls)")
    for (fn, fb), name in zip(zip(fe_cases(new), fe_cases(base)),
                              ("linearise, N = 100, 20 contacts", "elastica k = 1, 50 elements")):
        tn, tb = interleaved(fn, fb, a.reps)
        print(f"  {name:34s} new {np.median(tn) * 1e3:7.3f} ms   base {np.median(tb) * 1e3:7.3f} ms"
              f"   new/base {np.median(tn) / np.median(tb):.2f}")
    for (fn, fb), name in zip(zip(detect_cases(new), detect_cases(base)),
                              ("detect, soft S-tube (samples)", "detect, 20 spheres (Hermite)")):
        tn, tb = interleaved(fn, fb, 4 * a.reps)
        print(f"  {name:34s} new {np.median(tn) * 1e6:7.1f} us   base {np.median(tb) * 1e6:7.1f} us"
              f"   new/base {np.median(tn) / np.median(tb):.2f}")
    from tools.bench_controller import banded_instance
    rng = np.random.default_rng(0)
    for n_c in (0, 20):
        cs, _, dd = banded_instance(rng, n_c=n_c)
        targets = [dd + 1e-6 * rng.standard_normal(2) * np.abs(dd).max() for _ in range(50)]
        tn, tb = interleaved(inverse_case(new, cs, targets), inverse_case(base, cs, targets), 4 * a.reps)
        print(f"  {f'inverse (modes), n_c = {n_c}, warm':34s} new {np.median(tn) * 1e6:7.1f} us   "
              f"base {np.median(tb) * 1e6:7.1f} us   new/base {np.median(tn) / np.median(tb):.2f}")
    for tube, where, stop, bins in (
            ("rigid S-tube", FILES[1], 0.13, ((0, 0, "no contacts"), (1, 10 ** 6, "with contacts"))),
            ("soft S-tube", SOFT_TUBE, 0.18, ((1, 19, "1-19 contacts"), (20, 22, "20-22 contacts")))):
        n_c, tn, tb, dtip = fe_loop_ramp(new, base, a.rate, a.speed, stop, environment=where)
        for lo, hi, label in bins:
            m = (n_c >= lo) & (n_c <= hi)
            if m.any():
                print(f"  FEControlLoop.step, {tube}, {label:14s} ({m.sum():5d} steps)"
                      f" new {np.median(tn[m]) * 1e3:6.3f} ms   base {np.median(tb[m]) * 1e3:6.3f} ms"
                      f"   new/base {np.median(tn[m]) / np.median(tb[m]):.3f}"
                      f"   (p90 {np.percentile(tn[m], 90) * 1e3:.3f} / {np.percentile(tb[m], 90) * 1e3:.3f} ms,"
                      f" p99 {np.percentile(tn[m], 99) * 1e3:.3f} / {np.percentile(tb[m], 99) * 1e3:.3f} ms)")
        print(f"  FE tips of the two versions, {tube}, agree to {dtip:.1e} m over the ramp"
              f" (contacts up to {n_c.max()})")


if __name__ == "__main__":
    main()
