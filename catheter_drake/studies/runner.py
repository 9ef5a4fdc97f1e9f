"""Running a study on Dask distributed.

Each case is one task (:func:`.task.run_case`) on a Dask worker; workers are processes
with one thread each, so a case has a core to itself (``LocalCluster(processes=True,
threads_per_worker=1)``, one worker per core by default; or the scheduler at an address;
or a SLURM / PBS cluster through dask-jobqueue). The driver writes each finished case's
part file as it arrives (:mod:`.results`), then consolidates the table and the report.
Re-running skips the cases whose part file matches; a failed case is recorded (its
error), never fatal; a worker lost under a task (killed, out of memory) fails that case
once Dask gives up retrying it.
"""
from __future__ import annotations

import contextlib
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from ..scenario import SCENARIO_DIR
from .cases import Case, expand_cases, scenario_overrides
from .results import consolidate, finished, write_atomic, write_part
from .spec import StudySpec
from .task import run_case

__all__ = ["ConnectError", "StudyRun", "run_study", "payload", "local_cluster", "connect", "default_workers"]


class ConnectError(RuntimeError):
    """No Dask client could be had (a wrong scheduler address, a cluster that did not start)."""


@dataclass
class StudyRun:
    cases: int
    skipped: int       # already in the results
    ran: int
    failed: int        # among all cases of the table
    out: Path
    loop_s: float = 0.0     # s from the first submission to the last part written (0: nothing ran)
    finish_s: float = 0.0   # s to consolidate the table and write the report
    missing_outputs: dict = field(default_factory=dict)   # output -> why it is not in the summaries


def default_workers() -> int:
    """One worker per core available to this process."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _scenario_for_workers(path: str) -> str:
    """A shipped scenario by name (workers on other machines find it in their own install),
    any other by its absolute path (a file system shared with the workers)."""
    p = Path(path)
    return p.stem if p.parent == SCENARIO_DIR.resolve() else path


def payload(spec: StudySpec, case: Case, out: Path) -> dict:
    """What a worker needs to run ``case`` (plain data: it crosses the network)."""
    return {"index": case.index, "key": case.key, "name": case.name, "seed": case.seed,
            "scenario": _scenario_for_workers(spec.scenario_path), "overrides": scenario_overrides(case, spec),
            "options": case.study_options(spec),
            "log_dir": str((out / "logs").resolve()) if spec.keep_logs else None}


def local_cluster(workers: int | None = None):
    """A LocalCluster of ``workers`` processes (default one per core), one thread each, on loopback."""
    from distributed import LocalCluster
    return LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                        host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR)


def _jobqueue_cluster(kind: str, cores: int, memory: str, workers: int | None):
    try:
        import dask_jobqueue
    except ImportError as e:
        raise RuntimeError("--jobqueue needs dask-jobqueue: pip install 'catheter_drake[cluster]'") from e
    cls = {"slurm": dask_jobqueue.SLURMCluster, "pbs": dask_jobqueue.PBSCluster}[kind]
    cluster = cls(cores=cores, processes=cores, memory=memory)  # one single-threaded worker per core
    cluster.scale(n=workers or cores)
    return cluster


@contextlib.contextmanager
def connect(scheduler: str | None = None, jobqueue: str | None = None, cores: int | None = None,
            memory: str | None = None, workers: int | None = None):
    """A Dask Client: to ``scheduler`` (an address), on a jobqueue cluster, or on a new LocalCluster."""
    from distributed import Client
    with contextlib.ExitStack() as stack:
        if scheduler:
            client = stack.enter_context(Client(scheduler))
        else:
            cluster = (_jobqueue_cluster(jobqueue, cores, memory, workers) if jobqueue else local_cluster(workers))
            stack.enter_context(cluster)
            client = stack.enter_context(Client(cluster))
        yield client


def run_study(spec: StudySpec, out: Path, connect_client: Callable = connect, retry_failed: bool = False,
              progress: bool = True, cases: list[Case] | None = None) -> StudyRun:
    """Run the cases of ``spec`` not yet in ``out``; write parts, the table and the report.

    ``connect_client()``: a context manager giving a Dask Client, entered only when a case
    is left to run. ``cases``: the expanded (and checked) cases, default ``expand_cases(spec)``.
    """
    from distributed import as_completed

    from .report import write_report

    cases = expand_cases(spec) if cases is None else cases
    done = finished(out, cases, retry_failed) if out.is_dir() else {}
    todo = [c for c in cases if c.index not in done]
    failed = sum(r["status"] != "done" for r in done.values())
    loop_s = 0.0
    with contextlib.ExitStack() as stack:
        if todo:  # connect before anything is written: a wrong address leaves no trace
            try:
                client = stack.enter_context(connect_client())
            except (OSError, TimeoutError) as e:
                raise ConnectError(f"cannot reach the Dask scheduler or cluster: {e}") from e
        out.mkdir(parents=True, exist_ok=True)
        write_atomic(out / "study.yaml", Path(spec.source).read_text())
        bar = stack.enter_context(tqdm(total=len(cases), initial=len(done), desc=spec.study_name, unit="case",
                                       disable=not progress, dynamic_ncols=True))
        try:
            if todo:
                t0 = time.perf_counter()
                by_key = {f"{c.name}-{c.key}": c for c in todo}
                futures = [client.submit(run_case, payload(spec, c, out), key=k, pure=False) for k, c in by_key.items()]
                for fut in as_completed(futures):
                    c = by_key[fut.key]
                    try:
                        result = fut.result()
                    except Exception as e:  # the task itself was lost (e.g. KilledWorker)
                        result = {"status": "failed", "error": f"{type(e).__name__}: {e}".replace("\n", " ")}
                    fut.release()
                    write_part(out, c, result)
                    failed += result["status"] != "done"
                    bar.update(1)
                    bar.set_postfix(failed=failed)
                loop_s = time.perf_counter() - t0
        finally:  # also on Ctrl-C: the table and the report of what finished
            bar.close()
            t1 = time.perf_counter()
            missing = consolidate(out, cases, list(spec.parameters), spec.outputs)
            write_report(spec, out, missing)
    return StudyRun(len(cases), len(done), len(todo), failed, out, loop_s, time.perf_counter() - t1, missing)
