"""Run one scenario in closed loop (simulated robot) with a progress bar.

    catheter-run-scenario tracking_rigid_1p2 [--set robot_loop.feedforward=true]
        [--out out] [--name NAME] [--duration S] [--meshcat [--headless] [--keep-open]] [--realtime R]
    catheter-run-scenario --list

Writes ``<out>/<name>.log.jsonl`` (crash-safe JSON-lines log), ``<name>.summary.json``
and, with ``--meshcat``, ``<name>.html`` (self-contained Meshcat replay); prints the
summary (errors in mm). A scenario is a path or a name in models/scenarios/ (``--list``).
Each file is written under a temporary name and renamed when complete: a failed run
leaves an earlier run's files as they were. Ctrl-C stops the run cleanly: the log is
finished and the summary of what ran written (exit status 130). A bad argument or file:
one ``error:`` line, exit status 2, nothing written.
"""
from __future__ import annotations

import signal
import sys

from catheter_drake.cli.common import (EXIT_INTERRUPTED, Parser, UsageError, guard, number, run_name,
                                       set_item, start_meshcat, wait_for_enter)
from catheter_drake.scenario import load_scenario, shipped_scenarios


def parse_sets(items):
    """{key: value text} from ``--set`` items: (key, value) pairs (``set_item``) or
    ``KEY=VALUE`` strings (a malformed string: SystemExit with an ``error:`` line)."""
    out = {}
    for it in items or []:
        if isinstance(it, str):
            if "=" not in it:
                raise SystemExit(f"error: --set expects KEY=VALUE, got {it!r}")
            it = it.split("=", 1)
        k, v = it
        out[k.strip()] = v
    return out


def format_summary(s: dict) -> str:
    mm = lambda d: " ".join(f"{k.removesuffix('_error_mm')} {v:.3f}" for k, v in d.items())
    lines = [f"{s['scenario']}: {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s "
             f"({s['realtime_factor']:.2f}x real time)" + (" - interrupted" if s.get("interrupted") else "")]
    if "true" not in s:
        return lines[0] + "\n  no samples logged"
    lines += [f"  true error (mm):     {mm(s['true'])}",
              f"  measured error (mm): {mm(s['measured'])}"]
    if "target" in s:
        lines.append(f"  distance to target (mm): {mm(s['target'])}")
    lines.append(f"  contact force final: estimated {1e3 * s['contact_force_estimated_final_N']:.1f} mN, "
                 f"simulated robot {1e3 * s['contact_force_reference_final_N']:.1f} mN"
                 + (f" (its wall friction {1e3 * s['contact_friction_reference_final_N']:.1f} mN, largest "
                    f"{1e3 * s['contact_friction_reference_max_N']:.1f} mN)" if "contact_friction_reference_final_N" in s
                    else "") + "; "
                 f"FE failures {s['fe_failures']}, plant failures {s['plant_failures']}, "
                 f"dropped frames {s['dropped_frames']}")
    return "\n".join(lines)


def build_parser() -> Parser:
    ap = Parser(prog="catheter-run-scenario", description=__doc__)
    ap.add_argument("scenario", nargs="?", help="scenario file, or the name of a shipped one (see --list)")
    ap.add_argument("--list", action="store_true", help="list the shipped scenarios, one a line, and exit")
    ap.add_argument("--set", action="append", type=set_item, metavar="KEY=VALUE",
                    help="override a scenario field (YAML value)")
    ap.add_argument("--name", type=run_name, help="run name (default: the scenario's); a file name, no folders")
    ap.add_argument("--out", default="out")
    ap.add_argument("--duration", type=number(0, lo_open=True, unit="s"), help="simulated seconds")
    ap.add_argument("--meshcat", action="store_true", help="live Meshcat on localhost + HTML replay")
    ap.add_argument("--headless", action="store_true", help="with --meshcat: do not open a browser")
    ap.add_argument("--keep-open", action="store_true", help="with --meshcat: keep the server up until Enter")
    ap.add_argument("--realtime", type=number(0, unit="(0 = as fast as possible)"), default=0.0,
                    help="target real-time rate (0 = as fast as possible)")
    ap.add_argument("--quiet", action="store_true", help="no progress")
    return ap


def list_scenarios() -> str:
    items = shipped_scenarios()
    width = max(map(len, items), default=0)
    return "\n".join(f"{k:<{width}}  {v}" if v else k for k, v in items.items())


@guard
def main(argv=None):
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.list:
        print(list_scenarios())
        return 0
    if a.scenario is None:
        ap.error("a scenario is required (a file, or a name from --list)")
    if (a.headless or a.keep_open) and not a.meshcat:
        raise UsageError("--headless and --keep-open go with --meshcat")
    sc = load_scenario(a.scenario, parse_sets(a.set))
    if a.name:
        sc.name = a.name
    from catheter_drake.systems.run import RunInterrupted, check_run_arguments, run_scenario
    T = sc.duration if a.duration is None else a.duration
    try:
        check_run_arguments(sc.name, T, a.realtime)
    except ValueError as e:
        raise UsageError(str(e)) from e
    meshcat = None
    if a.meshcat:
        meshcat = start_meshcat(f"{sc.name} ({T:g} s simulated)", not a.headless, a.realtime, a.keep_open)
    try:
        r = run_scenario(sc, a.out, meshcat=meshcat, realtime_rate=a.realtime, progress=not a.quiet, duration=T)
        code = 0
    except RunInterrupted as stop:
        r, code = stop.output, EXIT_INTERRUPTED
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # asked to stop: a further Ctrl-C must not break the exit
        print(f"interrupted at t = {r.sim_time_s:.2f} s of {T:g} s; the log and the summary hold what ran",
              file=sys.stderr)
    print(format_summary(r.summary))
    if r.html_path:
        print(f"replay: {r.html_path}")
    print(f"log: {r.log_path}")
    if meshcat is not None and a.keep_open and code == 0:
        wait_for_enter(meshcat)
    return code


if __name__ == "__main__":
    sys.exit(main())
