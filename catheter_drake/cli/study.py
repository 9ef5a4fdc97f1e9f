"""Run a study: many closed-loop runs of one scenario over swept or drawn parameters, on Dask.

    catheter-study STUDY.yaml --out DIR [--workers N]                       # LocalCluster, one process per core
    catheter-study STUDY.yaml --out DIR --scheduler tcp://HOST:8786          # a running Dask scheduler
    catheter-study STUDY.yaml --out DIR --jobqueue slurm|pbs --cores N --memory 16GB [--workers N]

STUDY.yaml is a path or the name of a shipped study (models/studies/, without .yaml);
its format is in catheter_drake/studies/spec.py. Writes into DIR: one part file per
finished case (cases/), the table results.parquet (a row per case: parameters, outputs,
status, error, wall time, worker), summary.md and the plots. Re-running the same command
skips the cases already done (and, unless --retry-failed, those that failed); a killed
study loses at most the cases that were running. Every case is checked before anything
runs: a bad study file is one error line, exit 2, nothing written. With --jobqueue, each
batch job runs --cores single-threaded workers; the queue, account and wall time of the
jobs come from dask-jobqueue's configuration (~/.config/dask/jobqueue.yaml; its default
wall time is 30 min per job).
"""
from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from tqdm import tqdm

from catheter_drake.resources import model_path
from catheter_drake.cli.common import guard
from catheter_drake.yamlio import ConfigError

STUDY_DIR = model_path("studies")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (DESIGN.md section 12)
        self.exit(2, f"error: {message}\n")


def find_study(name: str) -> Path:
    """A study path, or the name of a shipped study in models/studies/ (without .yaml)."""
    p = Path(name)
    if not p.exists() and not p.suffix and (STUDY_DIR / f"{name}.yaml").is_file():
        return STUDY_DIR / f"{name}.yaml"
    return p


def _version() -> str:
    try:
        return version("catheter_drake")
    except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
        return "unknown"


@guard
def main(argv=None) -> int:
    ap = _Parser(prog="catheter-study", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", help="study file (YAML) or a shipped study's name")
    ap.add_argument("--out", required=True, help="results folder (created; re-use it to resume)")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", help="address of a running Dask scheduler")
    where.add_argument("--jobqueue", choices=("slurm", "pbs"), help="start workers as batch jobs (dask-jobqueue)")
    ap.add_argument("--cores", type=int, help="with --jobqueue: cores per job (one worker process each)")
    ap.add_argument("--memory", help="with --jobqueue: memory per job, e.g. 16GB")
    ap.add_argument("--workers", type=int, help="worker processes (default: one per core; with --jobqueue: --cores)")
    ap.add_argument("--retry-failed", action="store_true", help="run again the cases recorded as failed")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    a = ap.parse_args(argv)
    if a.workers is not None and a.workers < 1:
        ap.error(f"--workers must be >= 1, got {a.workers}")
    if a.scheduler and a.workers is not None:
        ap.error("--workers does not apply with --scheduler (the scheduler's workers run the cases)")
    if a.jobqueue:
        if a.cores is None or a.cores < 1 or not a.memory:
            ap.error("--jobqueue needs --cores N (>= 1) and --memory M (e.g. 16GB)")
        try:
            import dask_jobqueue  # noqa: F401
        except ImportError:
            ap.error("--jobqueue needs dask-jobqueue: pip install 'catheter_drake[cluster]'")
    elif a.cores is not None or a.memory:
        ap.error("--cores and --memory apply with --jobqueue only")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        ap.error(f"--out {a.out}: exists and is not a folder")

    from catheter_drake.studies.cases import check_cases, expand_cases
    from catheter_drake.studies.spec import load_study
    try:
        spec = load_study(find_study(a.study))
        cases = expand_cases(spec)
        with tqdm(total=len(cases), desc="checking cases", unit="case", disable=a.quiet or len(cases) < 100,
                  leave=False) as bar:
            check_cases(spec, cases, bar)
    except ConfigError as e:
        ap.error(str(e))

    from catheter_drake.studies.runner import ConnectError, connect, run_study

    def client():
        return connect(scheduler=a.scheduler, jobqueue=a.jobqueue, cores=a.cores, memory=a.memory,
                       workers=a.workers)

    try:
        r = run_study(spec, out, client, retry_failed=a.retry_failed, progress=not a.quiet, cases=cases)
    except ConnectError as e:
        ap.error(str(e).replace("\n", " "))
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished cases are kept in {out}; run the same command to resume",
              file=sys.stderr)
        return 130
    for why in r.missing_outputs.values():
        print(f"warning: {why}; fix outputs: in {a.study} and run again (no case re-runs)", file=sys.stderr)
    print(f"{spec.study_name}: {r.cases} cases ({r.skipped} already done, {r.ran} run, {r.failed} failed); "
          f"table {out / 'results.parquet'}, report {out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
