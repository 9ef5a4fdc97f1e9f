"""Run the hardware station against the virtual bench (emulated drives + Aurora + simulated
robot, real time) and report its end-to-end figures.

    python -m catheter_drake.cli.virtual_bench tracking_rigid_1p2 --duration 10 [--set insertion.start=0.025]
        [--out out/bench] [--inject emcy|heartbeat_loss|bus_silent|tracker_invalid --at 3.0]

Prints the error figures (run.summarise on the bench robot's truth), the real-time factor
(simulated s / wall s), any fault, and the tracker -> command latency: for every robot
controller update (tracker rate, simulated time t_k) the wall time from the Aurora
emulator writing the frame that update used (the frame latched by the AuroraTracker at
the previous latch, t_k - tracker_period) to the drives' publish at t_k that streams the
new command to the bus. Writes ``<out>/<name>.log.jsonl``, ``.faults.jsonl``,
``.summary.json``.
"""
from __future__ import annotations

import bisect
import logging
import os
import sys

import numpy as np

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.bench import VirtualBench
from catheter_drake.systems.run import run_hardware
from catheter_drake.cli.common import Parser, guard, number, set_item
from catheter_drake.cli.run_scenario import parse_sets


def tracker_to_command_latency(send_log, latch_log, write_times, tracker_rate: float, latch_period: float):
    """Latencies (s) as defined in the module doc."""
    sends = [(w, t) for (w, t, sent) in send_log if sent]
    if not sends:
        return []
    wall_of = {round(t, 6): w for (w, t) in sends}
    latches = sorted((tl, fn) for fn, tl in latch_log if fn is not None)
    lt = [x[0] for x in latches]
    out = []
    period = 1.0 / tracker_rate
    k = 1
    t_end = sends[-1][1]
    while k * period <= t_end:
        tk = round(k * period, 6)
        w_k, w_prev = wall_of.get(tk), wall_of.get(round(tk - latch_period, 6))
        k += 1
        if w_k is None or w_prev is None:
            continue
        i = bisect.bisect_right(lt, w_prev + 1e-4) - 1
        if i < 0:
            continue
        fn = latches[i][1]
        if fn in write_times:
            out.append(w_k - write_times[fn])
    return out


@guard
def main(argv=None):
    ap = Parser(prog="catheter-virtual-bench", description=__doc__)
    ap.add_argument("scenario")
    ap.add_argument("--set", action="append", type=set_item, metavar="KEY=VALUE")
    ap.add_argument("--duration", type=number(0, lo_open=True, unit="s"), default=10.0)
    ap.add_argument("--out", default="out/bench")
    ap.add_argument("--inject", choices=["emcy", "heartbeat_loss", "bus_silent", "tracker_invalid"])
    ap.add_argument("--at", type=number(0, unit="s"), default=3.0, help="simulated time of the injection (s)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    sc = load_scenario(a.scenario, parse_sets(a.set))
    done = {}
    with VirtualBench(sc) as bench:
        def on_step(sim, session):
            if a.inject and "t" not in done and sim.get_context().get_time() >= a.at - 1e-9:
                done["t"] = (bench.inject_tracker("missing") if a.inject == "tracker_invalid"
                             else bench.inject_drive(a.inject, None if a.inject == "bus_silent" else "cable_1"))
        cpu0 = os.times()
        s = run_hardware(bench.scenario_for(), a.out, duration=a.duration, truth=bench.truth_system(),
                         on_step=on_step)
        cpu1 = os.times()
        tracker = s.pop("tracker_latch_log")
        lat = tracker_to_command_latency(s.pop("drives_send_log"), tracker, dict(bench.aurora.write_times),
                                         sc.plant.tracker.rate, bench.devices.tracker_period)
        cpu = (cpu1.user - cpu0.user + cpu1.system - cpu0.system) / s["wall_time_s"]
        print(f"{s['scenario']} on the virtual bench: {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s "
              f"wall (real-time factor {s['realtime_factor']:.2f}); process CPU {100 * cpu:.0f} % of one core")
        if "true" in s:
            print("  true error (mm):     " + " ".join(f"{k.removesuffix('_error_mm')} {v:.3f}"
                                                       for k, v in s["true"].items()))
            print("  measured error (mm): " + " ".join(f"{k.removesuffix('_error_mm')} {v:.3f}"
                                                       for k, v in s["measured"].items()))
        if lat:
            q = np.percentile(np.array(lat) * 1e3, [50, 95, 100])
            print(f"  tracker -> command latency (ms): median {q[0]:.1f}, p95 {q[1]:.1f}, max {q[2]:.1f} "
                  f"(n={len(lat)})")
        print(f"  bench robot: {bench.steps} FE steps, {bench.step_failures} failed, longest step "
              f"{1e3 * bench.step_time_max:.1f} ms, worst wake-up lateness {1e3 * bench.late_max:.1f} ms")
        for f in s["faults"]:
            print(f"  FAULT {f['source']}/{f['kind']}: {f['detail']}")
        if "t" in done:
            rep = bench.stop_report(done["t"])
            print(f"  injected {a.inject}: quick stop at every drive after {1e3 * rep.worst_stop:.1f} ms, "
                  f"standstill after {1e3 * rep.worst_still:.1f} ms; moved afterwards (counts): "
                  f"{rep.moved_after_still}")
        print(f"log: {s['log_path']}")
    return 0 if not s["faults"] or a.inject else 1


if __name__ == "__main__":
    sys.exit(main())
