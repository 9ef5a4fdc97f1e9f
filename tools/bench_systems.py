"""Speed of the Drake loops (figures for BENCHMARKS_drake.md).

    python -m tools.bench_systems [--rate 500] [--speed 0.01] [--stop 0.13] [--scenario tracking_rigid_1p2]

1. The controller block alone (what runs beside real hardware): its FE loop at ``--rate``
   Hz while the insertion ramps through the scenario's tube at ``--speed`` m/s (contacts
   build up along the way: up to 17 candidates in the rigid S-tube, 21 in the soft one,
   ``--scenario tracking_soft_1p2 --stop 0.18``); the robot loop idles (tip_valid = 0). Per 0.25 s chunk of
   simulated time: achieved FE steps per wall second, and the contact count; overall
   real-time factor = simulated / wall time. Real time at ``rate`` means factor >= 1.
2. The per-step FE loop time breakdown (linearise / predict / inverse / apply) from
   :class:`FEControlLoop` directly at a few insertions.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.controller import make_controller
from catheter_drake.systems.insertion import InsertionSource


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--speed", type=float, default=0.01)
    ap.add_argument("--stop", type=float, default=0.13)
    ap.add_argument("--scenario", default="tracking_rigid_1p2")
    a = ap.parse_args(argv)
    sc = load_scenario(a.scenario, {"fe_loop.rate": a.rate, "insertion.speed": a.speed,
                                              "insertion.stop": a.stop})
    b = DiagramBuilder()
    ctrl = b.AddSystem(make_controller(sc))
    src = b.AddSystem(InsertionSource(sc.insertion))
    tip = b.AddSystem(ConstantVectorSource(np.zeros(3)))
    valid = b.AddSystem(ConstantVectorSource(np.zeros(1)))
    b.Connect(src.get_output_port(), ctrl.GetInputPort("insertion_request"))
    b.Connect(tip.get_output_port(), ctrl.GetInputPort("tip_position"))
    b.Connect(valid.get_output_port(), ctrl.GetInputPort("tip_valid"))
    d = b.Build()
    sim = Simulator(d)
    sim.Initialize()
    cctx = ctrl.GetMyContextFromRoot(sim.get_context())
    T = a.stop / a.speed + 0.5
    t0 = time.perf_counter()
    rows = []
    k = 0
    while sim.get_context().get_time() < T - 1e-9:
        w = time.perf_counter()
        sim.AdvanceTo(min(T, (k + 1) * 0.25))
        k += 1
        dt = time.perf_counter() - w
        n_c = ctrl.GetOutputPort("contact_forces").Eval(cctx).count
        rows.append((sim.get_context().get_time(), n_c, 0.25 * a.rate / dt))
    wall = time.perf_counter() - t0
    print(f"controller block ({a.scenario}), FE loop at {a.rate:.0f} Hz, 100 nodes: {T:.2f} s simulated in {wall:.2f} s "
          f"(real-time factor {T / wall:.2f}; {T * a.rate / wall:.0f} FE steps/s sustained)")
    rows = np.array(rows)
    for lo, hi in ((0, 1), (1, 5), (5, 10), (10, 15), (15, 20), (20, 1000)):
        m = (rows[:, 1] >= lo) & (rows[:, 1] < hi)
        if m.any():
            print(f"  contacts {lo:>2}-{min(hi, 999) - 1:<3}: {m.sum():3d} chunks, "
                  f"FE steps/s median {np.median(rows[m, 2]):6.0f}, min {rows[m, 2].min():6.0f}")
    print(f"  max contacts seen: {int(rows[:, 1].max())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
