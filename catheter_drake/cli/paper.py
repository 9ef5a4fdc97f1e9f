"""Reproduce the paper's simulation experiments in one command: every run its figures need,
then the figures and ``summary.md``.

    catheter-paper [--out out/paper] [--only GROUP_OR_RUN[,...]] [--duration S] [--resume] [--list]

The experiment set (``--list`` prints it; ``--only`` takes group or run names):

* ``tracking``: ``tracking_rigid_0p6`` / ``1p2`` / ``2p4`` (paper Figs. 5-6);
* ``feedforward``: the same three with ``robot_loop.feedforward=true`` (``*_ff``);
* ``positioning``: ``positioning_60mm``, ``positioning_166mm`` (Fig. 7);
* ``coupling``: ``coupled_tracking_rigid_1p2`` (Section III.A; compared with ``tracking_rigid_1p2``);
* ``table1``: the nine cases of ``contact_force_rod`` with the nominal controller model (Table I);
* ``identification``: ``catheter-identify-stiffness contact_force_rod`` (the controller
  model's moduli from tracker-measured deflections of the simulated robot);
* ``table1_identified``: the nine cases with the identified controller model (needs
  ``identification``, added when its file is missing);
* ``friction`` (beyond the paper, issue 15): ``tracking_rigid_1p2_friction_mu0p1`` /
  ``_mu0p3`` (wall and cable friction in the simulated robot, the controller's model
  frictionless) and ``*_model`` (the same wall friction in the controller's model too,
  ``fe_loop.friction``).

Each experiment runs in its own process (``catheter-run-scenario`` /
``catheter-identify-stiffness``; the runner is :mod:`catheter_drake.cli.paper_runs`) writing
into ``<out>/.staging/``; its files are moved into ``<out>`` (Table I cases into
``<out>/table1/``) only when it has finished, so ``<out>`` never holds a half-written run.
One progress bar (tqdm, in simulated seconds; the identification counts as
:data:`IDENTIFICATION_WEIGHT_S`) covers the set. A failed experiment is reported and the
others still run (exit 1 at the end). Ctrl-C stops the running experiment (its partial
files are removed), keeps every finished one and exits 130; ``--resume`` then skips what
is already in ``<out>``. ``--duration S`` shortens every run to S simulated seconds (a
quick check of the pipeline; ``summary.md`` marks such runs as short). The figures are
written by :mod:`catheter_drake.cli.paper_figures` (``catheter-paper-figures`` redoes them
from the runs alone).
"""
from __future__ import annotations

import sys
from pathlib import Path

from catheter_drake.cli.common import Parser, error, guard, number
from catheter_drake.cli.paper_runs import (IDENTIFICATION_WEIGHT_S, IDENTIFIED_CATHETER, Experiment, scenario_duration,
                                           run_experiments, table1_plan)
from catheter_drake.resources import model_path

__all__ = ["GROUPS", "plan", "select", "main"]

GROUPS = ("tracking", "feedforward", "positioning", "coupling", "table1", "identification", "table1_identified",
          "friction")
FRICTION_KEYS = ("0p1", "0p3")
SPEED_KEYS = ("0p6", "1p2", "2p4")


def plan(out: Path) -> list[Experiment]:
    """The whole experiment set, in running order."""
    track = [(k, f"tracking_rigid_{k}", scenario_duration(f"tracking_rigid_{k}")) for k in SPEED_KEYS]
    exps = [Experiment(n, "tracking", n, d) for _, n, d in track]
    ff = (("robot_loop.feedforward", "true"),)
    exps += [Experiment(f"{n}_ff", "feedforward", n, d, ff) for _, n, d in track]
    exps += [Experiment(n, "positioning", n, scenario_duration(n)) for n in ("positioning_60mm", "positioning_166mm")]
    exps.append(Experiment("coupled_tracking_rigid_1p2", "coupling", "coupled_tracking_rigid_1p2",
                           scenario_duration("coupled_tracking_rigid_1p2")))
    exps += table1_plan(out)
    exps.append(Experiment("identification", "identification", "contact_force_rod", IDENTIFICATION_WEIGHT_S,
                           kind="identify"))
    identified = {"catheter": str((out / IDENTIFIED_CATHETER).resolve()),
                  "plant.catheter": str(model_path("catheters", "paper_catheter.yaml"))}
    exps += table1_plan(out, identified, "_identified", "table1_identified", needs=("identification",))
    for k in FRICTION_KEYS:
        n = f"tracking_rigid_1p2_friction_mu{k}"
        exps.append(Experiment(n, "friction", n, scenario_duration(n)))
        model = (("environment", str(model_path("environments", f"paper_rigid_tube_mu{k}.yaml"))),
                 ("fe_loop.friction", "true"))
        exps.append(Experiment(f"{n}_model", "friction", n, scenario_duration(n), model))
    return exps


def select(exps: list[Experiment], only: list[str], out: Path) -> list[Experiment]:
    """The experiments named by ``only`` (group or run names; all when empty), plus those
    they need whose outputs are missing from ``out``. Raises ValueError on an unknown name."""
    if not only:
        return list(exps)
    names = {e.name for e in exps}
    unknown = [w for w in only if w not in names and w not in GROUPS]
    if unknown:
        raise ValueError(f"--only: unknown experiment or group {unknown[0]!r} "
                         f"(groups: {', '.join(GROUPS)}; runs: see --list)")
    chosen = {e.name for e in exps if e.name in only or e.group in only}
    by_name = {e.name: e for e in exps}
    for e in list(exps):
        if e.name in chosen:
            chosen |= {n for n in e.needs if not by_name[n].done(out)}
    return [e for e in exps if e.name in chosen]


@guard
def main(argv=None) -> int:
    ap = Parser(prog="catheter-paper", description=__doc__)
    ap.add_argument("--out", default="out/paper", help="where the runs, figures and summary.md go")
    ap.add_argument("--only", action="append", default=[], metavar="NAME[,NAME...]",
                    help=f"run only these groups ({', '.join(GROUPS)}) or runs (repeatable)")
    ap.add_argument("--duration", type=number(0, lo_open=True, unit="s"), default=None,
                    help="simulated seconds of every run (a short check; default: each scenario's own)")
    ap.add_argument("--resume", action="store_true", help="skip experiments whose files are already in --out")
    ap.add_argument("--list", action="store_true", help="print the experiment set and exit")
    ap.add_argument("--no-figures", action="store_true", help="run only; no figures or summary.md")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        return error(f"--out {out} exists and is not a folder")
    only = [w.strip() for item in a.only for w in item.split(",") if w.strip()]
    try:
        exps = select(plan(out), only, out)
    except ValueError as e:
        return error(str(e))
    if a.list:
        for e in exps:
            print(f"{e.name:34s} {e.group:18s} {e.duration_s:6.1f} s" + ("  (done)" if e.done(out) else ""))
        return 0
    out.mkdir(parents=True, exist_ok=True)
    report = run_experiments(exps, out, a.duration, a.resume, progress=not a.quiet)
    if report.interrupted:
        print(f"interrupted during {report.interrupted}: {len(report.done)} experiment(s) finished and kept in "
              f"{out}; continue with: catheter-paper --out {out} --resume"
              + "".join(f" --only {w}" for w in only), file=sys.stderr)
        return 130
    code = 0
    if report.failed:
        for name, why in report.failed.items():
            print(f"failed: {name}: {why}", file=sys.stderr)
        code = 1
    if not a.no_figures:
        from catheter_drake.cli.paper_figures import write_outputs
        res = write_outputs(out, out)
        for line in res.notes:
            print(line, file=sys.stderr)
        print(f"wrote {len(res.written)} file(s) to {out}: {', '.join(p.name for p in res.written)}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
