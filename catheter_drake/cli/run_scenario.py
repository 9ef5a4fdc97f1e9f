"""Run one scenario in closed loop (simulated robot) with a progress bar.

    python -m catheter_drake.cli.run_scenario tracking_rigid_1p2 [--set robot_loop.feedforward=true]
        [--out out] [--name NAME] [--duration S] [--meshcat] [--realtime R]

Writes ``<out>/<name>.log.jsonl`` (crash-safe JSON-lines log), ``<name>.summary.json``
and, with ``--meshcat``, ``<name>.html`` (self-contained Meshcat replay); prints the
summary (errors in mm). A scenario is a path or a name in models/scenarios/.
"""
from __future__ import annotations

import argparse
import sys

from catheter_drake.scenario import load_scenario
from catheter_drake.yamlio import ConfigError


def parse_sets(items):
    out = {}
    for it in items or []:
        if "=" not in it:
            raise SystemExit(f"--set expects key=value, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v
    return out


def format_summary(s: dict) -> str:
    mm = lambda d: " ".join(f"{k.removesuffix('_error_mm')} {v:.3f}" for k, v in d.items())
    lines = [f"{s['scenario']}: {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s "
             f"({s['realtime_factor']:.2f}x real time)",
             f"  true error (mm):     {mm(s['true'])}",
             f"  measured error (mm): {mm(s['measured'])}"]
    if "target" in s:
        lines.append(f"  distance to target (mm): {mm(s['target'])}")
    lines.append(f"  contact force final: estimated {1e3 * s['contact_force_estimated_final_N']:.1f} mN, "
                 f"simulated robot {1e3 * s['contact_force_reference_final_N']:.1f} mN; "
                 f"FE failures {s['fe_failures']}, plant failures {s['plant_failures']}, "
                 f"dropped frames {s['dropped_frames']}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario field (YAML value)")
    ap.add_argument("--name", help="run name (default: the scenario's)")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=float)
    ap.add_argument("--meshcat", action="store_true", help="live Meshcat on localhost + HTML replay")
    ap.add_argument("--realtime", type=float, default=0.0, help="target real-time rate (0 = as fast as possible)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    try:
        sc = load_scenario(a.scenario, parse_sets(a.set))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.name:
        sc.name = a.name
    from catheter_drake.systems.run import run_scenario
    meshcat = None
    if a.meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams
        meshcat = Meshcat(MeshcatParams(host="localhost"))
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    r = run_scenario(sc, a.out, meshcat=meshcat, realtime_rate=a.realtime, progress=not a.quiet,
                     duration=a.duration)
    print(format_summary(r.summary))
    if r.html_path:
        print(f"replay: {r.html_path}")
    print(f"log: {r.log_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
