"""Running a set of experiments, one process each, under one progress bar: the machinery
of ``catheter-paper`` (:mod:`catheter_drake.cli.paper`) and of ``catheter-paper-figures
--table1``.

An :class:`Experiment` is a ``catheter-run-scenario`` run (scenario, ``--set`` overrides,
run name) or the stiffness identification; :func:`run_experiments` runs each in its own
process and session writing into ``<out>/.staging/``, moves its files into ``<out>`` (or
``<out>/<subdir>``) only when it has finished, shows one tqdm bar in simulated seconds
(lines instead of redraws when stderr is not a terminal), records failures and goes on,
and on Ctrl-C, SIGTERM or SIGHUP stops the running process group, removes its partial
files and returns with ``interrupted`` set. :func:`table1_plan` gives the nine Table I
cases of ``contact_force_rod``.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Experiment", "RunReport", "table1_plan", "run_experiments", "IDENTIFIED_CATHETER",
           "IDENTIFICATION_WEIGHT_S", "scenario_duration"]

IDENTIFICATION_WEIGHT_S = 20.0   # progress weight of the identification (simulated-second equivalent)
IDENTIFIED_CATHETER = "paper_catheter_identified.yaml"   # written by identify_stiffness into --out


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


def scenario_duration(scenario: str, overrides=()) -> float:
    """A scenario's ``duration`` (s), with ``overrides`` ((field, YAML value), ...)."""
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
