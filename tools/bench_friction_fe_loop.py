"""A/B of the FE loop with wall friction (``FEControlLoop(friction=True)``) against a base revision.

The paper's catheter through the rigid S-tube with wall mu (``paper_rigid_tube_mu0p1.yaml``
by default) on an insertion ramp (``--rate`` Hz, ``--speed`` m/s, from rest to ``--stop``
m), the loop of each version on its own trajectory, the two called alternately step by
step (the machine's drift common to both; the base extracted as in ``tools.bench_ab``).
Printed: the median (and p90) step time with and without contact candidates, and how
far the two versions' tips drift apart (the inverse's tie-breaks may differ within its
reach tolerance).

    python -m tools.bench_friction_fe_loop --base REV [--rate 100] [--speed 0.01] [--stop 0.13]
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from tools.bench_ab import ROOT, load_base, modules


def ramp(pkgs, env, rate, speed, stop):
    loops = {}
    for name, m in pkgs.items():
        model = m["model"].FEModel.from_files(ROOT / "models/catheters/paper_catheter.yaml", env)
        loop = m["fe_loop"].FEControlLoop(model, model.environment.centreline, effort_weight=1e-10, friction=True)
        s = model.rest_state(0.0)
        loops[name] = [loop, s, loop.initial_memory(s)]
    t = {name: [] for name in pkgs}
    n_c, tips = [], {name: [] for name in pkgs}
    ins = 0.0
    while ins < stop:
        ins += speed / rate
        for name in pkgs:
            loop, s, mem = loops[name]
            t0 = time.perf_counter()
            r = loop.step(s, ins, mem)
            t[name].append(time.perf_counter() - t0)
            loops[name][1], loops[name][2] = r.state, r.memory
            tips[name].append(r.tip)
            if name == "new":
                n_c.append(len(r.lam_c))
    return np.array(n_c), {k: np.array(v) for k, v in t.items()}, {k: np.array(v) for k, v in tips.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="git revision to compare against")
    ap.add_argument("--env", default=str(ROOT / "models/environments/paper_rigid_tube_mu0p1.yaml"))
    for flag, default in (("--rate", 100.0), ("--speed", 0.01), ("--stop", 0.13)):   # Hz, m/s, m
        ap.add_argument(flag, type=float, default=default)
    a = ap.parse_args(argv)
    load_base(a.base)
    pkgs = {"new": modules("catheter_drake"), "base": modules("catheter_drake_base")}
    n_c, t, tips = ramp(pkgs, Path(a.env), a.rate, a.speed, a.stop)
    print(f"FE loop with wall friction ({Path(a.env).name}), ramp to {a.stop * 1e3:.0f} mm at "
          f"{a.speed * 1e3:g} mm/s, {a.rate:g} Hz: working tree vs {a.base}, load {os.getloadavg()}")
    for lo, hi, label in ((0, 0, "no contacts"), (1, 10 ** 6, "with contacts")):
        m = (n_c >= lo) & (n_c <= hi)
        if m.any():
            tn, tb = t["new"][m], t["base"][m]
            print(f"  {label:13s} ({m.sum():5d} steps) new {np.median(tn) * 1e3:7.3f} ms   base "
                  f"{np.median(tb) * 1e3:7.3f} ms   new/base {np.median(tn) / np.median(tb):.2f}   "
                  f"(p90 {np.percentile(tn, 90) * 1e3:.3f} / {np.percentile(tb, 90) * 1e3:.3f} ms)")
    print(f"  tips of the two versions agree to {np.abs(tips['new'] - tips['base']).max():.1e} m over the ramp")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
