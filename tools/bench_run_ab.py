"""Interleaved A/B of the whole simulated closed loop (the README's main job,
``catheter-run-scenario``: station with the simulated plant and its forked FE worker,
insertion source, run logger) against an earlier git revision, in one process.

Both versions' run Diagrams (:func:`catheter_drake.systems.run.build_run`, logs in a
temporary folder) are built on the same scenario and advanced alternately by ``--chunk``
seconds of simulated time (the order swapped every chunk), so that this shared machine's
drift is common to both. Printed: each version's real-time factor over the run (simulated
/ summed chunk wall time), the median ratio of the paired chunk times, the CPU seconds
per simulated second of the main process and of the plant's worker (from /proc; a
contention-free figure: what the run costs, not what it waited), the worker's hits, and
the true-tip errors of both logs (equal when only the speed changed).

    python -m tools.bench_run_ab --base 422be4b [--scenario tracking_rigid_1p2] [--chunk 2.5]
        [--duration 112.5]
"""
from __future__ import annotations

import argparse
import gc
import importlib
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from tools.bench_ab import load_base


def _cpu_of(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` so far (Linux /proc), NaN if gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def build(pkg: str, scenario: str, out: Path, duration: float | None):
    S = importlib.import_module(pkg + ".scenario")
    R = importlib.import_module(pkg + ".systems.run")
    sc = S.load_scenario(scenario)
    diagram, station, logger = R.build_run(sc, out / f"{pkg}.log.jsonl")
    sim = Simulator(diagram)
    sim.Initialize()
    T = sc.duration if duration is None else float(duration)
    return {"R": R, "sc": sc, "sim": sim, "logger": logger, "log": out / f"{pkg}.log.jsonl", "T": T,
            "plant": station.GetSubsystemByName("plant_fe") if station.HasSubsystemNamed("plant_fe") else None,
            "wall": [], "cpu": []}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", required=True, help="git revision to compare against")
    ap.add_argument("--scenario", default="tracking_rigid_1p2")
    ap.add_argument("--chunk", type=float, default=2.5, help="simulated seconds per alternation")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default the scenario's)")
    a = ap.parse_args(argv)
    load_base(a.base)
    out = Path(tempfile.mkdtemp(prefix="bench_run_ab_"))
    runs = {name: build(pkg, a.scenario, out, a.duration)
            for name, pkg in (("new", "catheter_drake"), ("base", "catheter_drake_base"))}
    T = runs["new"]["T"]
    k = 0
    gc.freeze()   # as run_scenario (frozen_heap)
    while runs["new"]["sim"].get_context().get_time() < T - 1e-9:
        for name in (("new", "base") if k % 2 else ("base", "new")):
            r = runs[name]
            w, c = time.perf_counter(), time.process_time()
            r["sim"].AdvanceTo(min(T, (k + 1) * a.chunk))
            r["wall"].append(time.perf_counter() - w)
            r["cpu"].append(time.process_time() - c)
        k += 1
    gc.unfreeze()
    print(f"closed loop A/B ({a.scenario}, {T:.1f} s simulated, {a.chunk} s chunks alternated; load "
          f"{os.getloadavg()[0]:.2f} at the end)")
    for name, r in runs.items():
        p = r["plant"]
        worker = getattr(p, "_worker", None) if p is not None else None
        wcpu = _cpu_of(worker[1].pid) if worker else float("nan")
        wall = float(np.sum(r["wall"]))
        print(f"  {name:4s}: real-time factor {T / wall:.2f} (wall {wall:.1f} s); CPU per simulated s: main "
              f"{np.sum(r['cpu']) / T:.3f} s, plant worker {wcpu / T:.3f} s; worker hits {getattr(p, 'parallel_hits', 0)}"
              f" misses {getattr(p, 'parallel_misses', 0)}")
    ratio = np.array(runs["new"]["wall"]) / np.array(runs["base"]["wall"])
    print(f"  wall new/base: total {np.sum(runs['new']['wall']) / np.sum(runs['base']['wall']):.3f}, median of "
          f"paired chunks {np.median(ratio):.3f}")
    for name, r in runs.items():
        r["logger"].close()
        _, samples, _ = r["R"].read_log(r["log"])
        s = r["R"].summarise(r["sc"], samples)["true"]
        print(f"  {name:4s}: true tip error max {s['max_error_mm']:.3f} mm, rms {s['rms_error_mm']:.3f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
