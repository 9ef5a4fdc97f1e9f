"""Interleaved A/B of the controller block (the setup of :mod:`tools.bench_systems`) against
an earlier git revision, in one process.

Run one after the other, two runs of ``tools.bench_systems`` on this shared guest differ by
up to 2x (measured: 1.21x to 2.20x real time for the same tree within three minutes). Here
the base revision's ``catheter_drake`` is imported as ``catheter_drake_base`` (as
:mod:`tools.bench_ab` does), both controller blocks are built on the same scenario and
advanced alternately by 0.25 s chunks of simulated time (the order swapped every chunk),
so that the drift is common to both; the figures are the medians of the chunk rates per
contact count and the median ratio of the paired chunk times. The final FE tips of the
two runs are printed (equal when only the speed changed).

    python -m tools.bench_systems_ab --base e91f351 [--scenario tracking_soft_1p2] [--stop 0.18]
        [--base-dir DIR]

``--base-dir``: extract the base into DIR (kept, with its compiled kernels, for the next
run); by default :func:`tools.bench_ab.load_base`'s folder kept per commit.
"""
from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from tools.bench_ab import load_base

CHUNK = 0.25  # s of simulated time per alternation


def build(pkg: str, scenario: str, rate: float, speed: float, stop: float):
    """(simulator, controller, its context) of version ``pkg`` (bench_systems' diagram)."""
    S = importlib.import_module(pkg + ".scenario")
    C = importlib.import_module(pkg + ".systems.controller")
    I = importlib.import_module(pkg + ".systems.insertion")
    sc = S.load_scenario(scenario, {"fe_loop.rate": rate, "insertion.speed": speed, "insertion.stop": stop})
    b = DiagramBuilder()
    ctrl = b.AddSystem(C.make_controller(sc))
    src = b.AddSystem(I.InsertionSource(sc.insertion))
    tip = b.AddSystem(ConstantVectorSource(np.zeros(3)))
    valid = b.AddSystem(ConstantVectorSource(np.zeros(1)))
    b.Connect(src.get_output_port(), ctrl.GetInputPort("insertion_request"))
    b.Connect(tip.get_output_port(), ctrl.GetInputPort("tip_position"))
    b.Connect(valid.get_output_port(), ctrl.GetInputPort("tip_valid"))
    sim = Simulator(b.Build())
    sim.Initialize()
    return sim, ctrl, ctrl.GetMyContextFromRoot(sim.get_context())


def run(a, versions) -> None:
    sims = {name: build(pkg, a.scenario, a.rate, a.speed, a.stop) for name, pkg in versions}
    T = a.stop / a.speed + 0.5
    rows = {name: [] for name, _ in versions}
    k = 0
    while sims["new"][0].get_context().get_time() < T - 1e-9:
        order = ("new", "base") if k % 2 else ("base", "new")
        for name in order:
            sim, ctrl, cctx = sims[name]
            w = time.perf_counter()
            sim.AdvanceTo(min(T, (k + 1) * CHUNK))
            rows[name].append((ctrl.GetOutputPort("contact_forces").Eval(cctx).count, time.perf_counter() - w))
        k += 1
    new, base = np.array(rows["new"]), np.array(rows["base"])
    print(f"controller block A/B ({a.scenario}, FE loop at {a.rate:.0f} Hz, {T:.2f} s simulated, "
          f"{CHUNK} s chunks alternated): real-time factor new {T / new[:, 1].sum():.2f}, base "
          f"{T / base[:, 1].sum():.2f} (wall new/base {new[:, 1].sum() / base[:, 1].sum():.3f})")
    for lo, hi in ((0, 1), (1, 20), (20, 1000)):
        m = (new[:, 0] >= lo) & (new[:, 0] < hi)
        if m.any():
            rn, rb = CHUNK * a.rate / new[m, 1], CHUNK * a.rate / base[m, 1]
            print(f"  contacts {lo:>2}-{min(hi, 1000) - 1:<3}: {m.sum():3d} chunks, FE steps/s median new "
                  f"{np.median(rn):5.0f} ({np.median(rn) / a.rate:.2f}x real time), base {np.median(rb):5.0f} "
                  f"({np.median(rb) / a.rate:.2f}x); median chunk time new/base {np.median(new[m, 1] / base[m, 1]):.3f}")
    tips = [np.asarray(sims[n][1].GetOutputPort("fe_tip_position").Eval(sims[n][2])) for n in ("new", "base")]
    print(f"  final FE tips differ by {np.abs(tips[0] - tips[1]).max():.1e} m; max contacts {int(new[:, 0].max())}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="git revision to compare against")
    ap.add_argument("--scenario", default="tracking_soft_1p2")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--speed", type=float, default=0.01)
    ap.add_argument("--stop", type=float, default=0.18)
    ap.add_argument("--base-dir", type=Path, default=None,
                    help="folder to extract the base into and keep (default: tools.bench_ab.load_base's, kept per commit)")
    a = ap.parse_args(argv)
    versions = (("new", "catheter_drake"), ("base", "catheter_drake_base"))
    load_base(a.base, a.base_dir)
    run(a, versions)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
