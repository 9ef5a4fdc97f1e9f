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
  ``identification``, added when its file is missing).

Each experiment runs in its own process (``catheter-run-scenario`` / ``catheter-identify-stiffness``)
writing into ``<out>/.staging/``; its files are moved into ``<out>`` (Table I cases into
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

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from catheter_drake.resources import model_path

__all__ = ["Experiment", "GROUPS", "plan", "select", "table1_plan", "run_experiments", "main"]

IDENTIFICATION_WEIGHT_S = 20.0   # progress weight of the identification (simulated-second equivalent)
IDENTIFIED_CATHETER = "paper_catheter_identified.yaml"   # written by identify_stiffness into --out
GROUPS = ("tracking", "feedforward", "positioning", "coupling", "table1", "identification", "table1_identified")
SPEED_KEYS = ("0p6", "1p2", "2p4")


@dataclass(frozen=True)
class Experiment:
    """One process of the set: a scenario run (``kind="scenario"``) or the stiffness
    identification (``kind="identify"``)."""

    name: str
    group: str
    scenario: str
    duration_s: float                       # simulated seconds (the progress bar's weight)
    overrides: tuple[tuple[str, str], ...] = ()
    subdir: str = ""                        # where its files go below --out
    kind: str = "scenario"
    needs: tuple[str, ...] = ()             # experiments whose outputs it reads

    def outputs(self, out: Path) -> list[Path]:
        """The files this experiment leaves in ``out`` when it has finished."""
        d = out / self.subdir
        if self.kind == "identify":
            return [d / IDENTIFIED_CATHETER, d / "paper_catheter_identified.json",
                    d / "paper_catheter_calibration_data.yaml"]
        return [d / f"{self.name}.log.jsonl", d / f"{self.name}.summary.json"]

    def done(self, out: Path) -> bool:
        return all(p.exists() for p in self.outputs(out))


def _duration(scenario: str, overrides=()) -> float:
    from catheter_drake.scenario import load_scenario
    return float(load_scenario(scenario, dict(overrides) or None).duration)


def table1_plan(out: Path, overrides: dict | None = None, tag: str = "", group: str = "table1",
                needs: tuple[str, ...] = ()) -> list[Experiment]:
    """The nine Table I cases of ``contact_force_rod`` (``overrides`` applied to each), runs
    ``contact_force<tag>_<case>`` in ``<out>/table1/``."""
    from catheter_drake.scenario import load_scenario
    base_ov = {k: str(v) for k, v in (overrides or {}).items()}
    # the cases and duration from the file (the overrides may name files made later, e.g.
    # the identified catheter; each run checks them when it starts)
    base = load_scenario("contact_force_rod")
    duration = float(base_ov.get("duration", base.duration))
    exps = []
    for case in base.contact_cases:
        ov = {**base_ov, "insertion.start": repr(case.insertion), "insertion.stop": repr(case.insertion),
              "trajectory.start": f"[0.0, 0.0, {case.target_z!r}]"}
        exps.append(Experiment(f"contact_force{tag}_{case.name}", group, "contact_force_rod", duration,
                               tuple(ov.items()), "table1", needs=needs))
    return exps


def plan(out: Path) -> list[Experiment]:
    """The whole experiment set, in running order."""
    exps = [Experiment(f"tracking_rigid_{k}", "tracking", f"tracking_rigid_{k}", _duration(f"tracking_rigid_{k}"))
            for k in SPEED_KEYS]
    ff = (("robot_loop.feedforward", "true"),)
    exps += [Experiment(f"tracking_rigid_{k}_ff", "feedforward", f"tracking_rigid_{k}", _duration(f"tracking_rigid_{k}"),
                        ff) for k in SPEED_KEYS]
    exps += [Experiment(n, "positioning", n, _duration(n)) for n in ("positioning_60mm", "positioning_166mm")]
    exps.append(Experiment("coupled_tracking_rigid_1p2", "coupling", "coupled_tracking_rigid_1p2",
                           _duration("coupled_tracking_rigid_1p2")))
    exps += table1_plan(out)
    exps.append(Experiment("identification", "identification", "contact_force_rod", IDENTIFICATION_WEIGHT_S,
                           kind="identify"))
    identified = {"catheter": str((out / IDENTIFIED_CATHETER).resolve()),
                  "plant.catheter": str(model_path("catheters", "paper_catheter.yaml"))}
    exps += table1_plan(out, identified, "_identified", "table1_identified", needs=("identification",))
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


# ------------------------------------------------------------------------------ running
def _command(e: Experiment, staging: Path, duration: float | None) -> list[str]:
    py = [sys.executable, "-m"]
    if e.kind == "identify":
        return py + ["catheter_drake.cli.identify_stiffness", e.scenario, "--out", str(staging)]
    cmd = py + ["catheter_drake.cli.run_scenario", e.scenario, "--out", str(staging), "--name", e.name, "--quiet"]
    for k, v in e.overrides:
        cmd += ["--set", f"{k}={v}"]
    if duration is not None:
        cmd += ["--duration", repr(float(duration))]
    return cmd


def _last_time(log: Path, tail: int = 4096) -> float:
    """Simulated time (s) of the last complete record of a run log being written (0 if none)."""
    try:
        with open(log, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - tail))
            lines = f.read().splitlines()
    except OSError:
        return 0.0
    for line in reversed(lines):
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if "t" in rec:
            return float(rec["t"])
    return 0.0


def _stop(proc: subprocess.Popen, grace: float = 10.0) -> None:
    """Stop a child started in its own session (with its own workers): SIGTERM to its
    process group, SIGKILL after ``grace`` s."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:
        pass


class _Lines:
    """A file for tqdm when stderr is not a terminal (a log, a pipe): each redraw of the
    bar becomes one line instead of a carriage-return overwrite."""

    def __init__(self, f):
        self.f = f

    def write(self, text: str) -> None:
        for part in text.replace("\r", "\n").split("\n"):
            if part.strip():
                self.f.write(part.rstrip() + "\n")

    def flush(self) -> None:
        self.f.flush()


@dataclass
class RunReport:
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: str | None = None


def run_experiments(exps: list[Experiment], out: Path, duration: float | None = None, resume: bool = False,
                    progress: bool = True, poll: float = 0.5) -> RunReport:
    """Run ``exps`` one process at a time (see module doc); returns what was done.
    A KeyboardInterrupt stops the running experiment and returns with ``interrupted`` set."""
    from tqdm import tqdm
    out = Path(out)
    staging = out / ".staging"
    report = RunReport()
    todo = [e for e in exps if not (resume and e.done(out))]
    report.skipped = [e.name for e in exps if e not in todo]
    weight = {e.name: (IDENTIFICATION_WEIGHT_S if e.kind == "identify" else
                       (e.duration_s if duration is None else min(duration, e.duration_s))) for e in todo}
    tty = sys.stderr.isatty()
    fp = sys.stderr if tty else _Lines(sys.stderr)
    bar = tqdm(total=sum(weight.values()), unit="s", desc="paper set", disable=not progress,
               mininterval=1.0 if tty else 30.0, file=fp,
               bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s simulated [{elapsed}<{remaining}]{postfix}")
    proc, current = None, None
    # SIGTERM / SIGHUP (a kill, a closed terminal) stop the set like Ctrl-C: the experiment's
    # process runs in its own session and would otherwise outlive this one
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        for i, e in enumerate(todo):
            current = e.name
            if any(n in report.failed for n in e.needs):
                report.failed[e.name] = f"needs {', '.join(e.needs)}, which failed"
                _advance(bar, weight[e.name])
                continue
            bar.set_postfix_str(f"{i + 1}/{len(todo)} {e.name}", refresh=False)
            shutil.rmtree(staging, ignore_errors=True)
            staging.mkdir(parents=True)
            console = staging / "console.txt"
            t0 = time.perf_counter()
            with open(console, "wb") as con:
                proc = subprocess.Popen(_command(e, staging, duration), stdout=con, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True)
                shown = 0.0
                while proc.poll() is None:
                    time.sleep(poll)
                    if e.kind == "scenario":
                        now = min(_last_time(staging / f"{e.name}.log.jsonl"), weight[e.name])
                        if now > shown:
                            _advance(bar, now - shown)
                            shown = now
            rc, proc = proc.returncode, None
            _advance(bar, weight[e.name] - shown)
            if rc != 0:
                text = console.read_text(errors="replace").strip().splitlines()
                report.failed[e.name] = (text[-1] if text else f"exit code {rc}")
                bar.write(f"{e.name}: failed (exit {rc}): {report.failed[e.name]}", file=fp)
                continue
            dest = out / e.subdir
            dest.mkdir(parents=True, exist_ok=True)
            for p in e.outputs(out):
                os.replace(staging / p.name, p)
            report.done.append(e.name)
            if progress:
                bar.write(f"{e.name}: done in {time.perf_counter() - t0:.0f} s", file=fp)
    except KeyboardInterrupt:
        report.interrupted = current or "(before the first experiment)"
    finally:
        if proc is not None:
            _stop(proc)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bar.close()
        shutil.rmtree(staging, ignore_errors=True)
    return report


def _advance(bar, amount: float) -> None:
    """bar.update, never past the total (the float sum of the parts may exceed it by an ulp)."""
    bar.update(max(0.0, min(amount, bar.total - bar.n)))


def _interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("catheter_drake")
    except PackageNotFoundError:
        return "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="catheter-paper", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/paper", help="where the runs, figures and summary.md go")
    ap.add_argument("--only", action="append", default=[], metavar="NAME[,NAME...]",
                    help=f"run only these groups ({', '.join(GROUPS)}) or runs (repeatable)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds of every run (a short check; default: each scenario's own)")
    ap.add_argument("--resume", action="store_true", help="skip experiments whose files are already in --out")
    ap.add_argument("--list", action="store_true", help="print the experiment set and exit")
    ap.add_argument("--no-figures", action="store_true", help="run only; no figures or summary.md")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    a = ap.parse_args(argv)
    if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
        return _error(f"--duration must be a finite number of seconds > 0, got {a.duration}")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        return _error(f"--out {out} exists and is not a folder")
    only = [w.strip() for item in a.only for w in item.split(",") if w.strip()]
    try:
        exps = select(plan(out), only, out)
    except ValueError as e:
        return _error(str(e))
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


def _error(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
