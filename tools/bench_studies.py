"""Throughput and overhead of studies on Dask (figures for BENCHMARKS.md, "Studies").

    python -m tools.bench_studies [--cases 8] [--duration 2] [--long 20] [--no-separate] [--keep DIR]

Runs the real study path (``catheter_drake.studies.runner.run_study``: one task per case,
part files, Parquet table, report) on a study of ``--cases`` cases of the
``contact_force_rod`` scenario, ``--duration`` s simulated each (tracker noise drawn per
case), with warm workers (each worker first runs one 0.2 s case, so Drake's start-up
and the numba caches are not counted):

1. LocalCluster, 1 worker: study wall time (first submission to last part written),
   cases per hour; the overhead per case = (study wall time - the sum of the cases' task
   times in the worker) / cases: scheduling, serialisation of the task and its result,
   and the driver writing the part file. Then one case of ``--long`` s simulated (the
   issue's 20 s case): its task time, against which the overhead is stated as a fraction.
2. LocalCluster, 2 workers: the same study: cases per hour, scaling efficiency =
   (2-worker throughput) / (2 x 1-worker throughput); and the table against phase 1's,
   bit for bit on every non-timing column.
3. (unless --no-separate) what a cluster does, on one machine: a ``dask scheduler``
   process on loopback, a ``dask worker`` process with 2 single-threaded workers joining
   it by address, and ``catheter-study --scheduler ADDRESS`` run as its own process; the
   table against phase 2's, bit for bit.

The machine load (``os.getloadavg``, as ``uptime`` shows it) is printed before and after
each phase: on a shared machine the 2-worker figure is low when other work holds a core.
Prints a Markdown block for BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from catheter_drake.studies.cases import expand_cases
from catheter_drake.studies.outputs import is_timing
from catheter_drake.studies.results import read_table
from catheter_drake.studies.runner import local_cluster, payload, run_study
from catheter_drake.studies.spec import load_study
from catheter_drake.studies.task import run_case

STUDY = """scenario: contact_force_rod
duration: {duration}
seed: 11
samples: {cases}
parameters:
  plant.tracker.noise_rms: {{uniform: [0.0, 1.0e-3]}}
outputs: ["true", samples, contact_force_agreement, wall_time_s]
"""


def load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.2f}, {b:.2f}, {c:.2f}"


def cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def write_study(d: Path, name: str, cases: int, duration: float) -> Path:
    p = d / f"{name}.yaml"
    p.write_text(STUDY.format(cases=cases, duration=duration))
    return p


def warm(client, d: Path) -> None:
    """One 0.2 s case on every worker (imports, Drake, numba caches)."""
    spec = load_study(write_study(d, "warm", 1, 0.2))
    case = expand_cases(spec)[0]
    futs = [client.submit(run_case, payload(spec, case, d), workers=[w], allow_other_workers=False, pure=False,
                          key=f"warm-{i}") for i, w in enumerate(client.scheduler_info()["workers"])]
    for f in futs:
        r = f.result()
        assert r["status"] == "done", r


def timed(study: Path, out: Path, client):
    spec = load_study(study)
    r = run_study(spec, out, lambda: contextlib.nullcontext(client), progress=False)
    return r, read_table(out).to_pydict()


def same_table(a: dict, b: dict) -> bool:
    keep = [c for c in a if not is_timing(c) and c not in ("case_wall_time_s", "worker")]
    bits = lambda v: [np.float64(x).view(np.uint64).item() if isinstance(x, float) else x for x in v]
    return list(a) == list(b) and all(bits(a[c]) == bits(b[c]) for c in keep)


def local_phase(workers: int, study: Path, d: Path, long_study: Path | None):
    from distributed import Client
    before = load()
    with local_cluster(workers) as cluster, Client(cluster) as client:
        warm(client, d)
        r, table = timed(study, d / f"out{workers}", client)
        long_task = None
        if long_study is not None:
            _, lt = timed(long_study, d / "out_long", client)
            long_task = lt["case_wall_time_s"][0]
    return dict(workers=workers, run=r, table=table, long_task=long_task, load_before=before, load_after=load())


def separate_phase(study: Path, d: Path):
    """Scheduler and workers as their own processes, joined by address; the study as a CLI process."""
    before = load()
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"
    sched_file = d / "scheduler.json"
    procs = []
    try:
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                       "--scheduler-file", str(sched_file)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        deadline = time.monotonic() + 60
        while not sched_file.exists():
            if time.monotonic() > deadline:
                raise RuntimeError("the dask scheduler did not start in 60 s")
            time.sleep(0.2)
        import json
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "2", "--nthreads", "1",
                                       "--host", "127.0.0.1", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(address) as client:
            client.wait_for_workers(2, timeout=120)
            warm(client, d)
        t0 = time.perf_counter()
        out = d / "out_separate"
        subprocess.run([sys.executable, "-m", "catheter_drake.cli.study", str(study), "--out", str(out),
                        "--scheduler", address, "--quiet"], check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        return dict(address=address, table=read_table(out).to_pydict(), wall=wall, load_before=before,
                    load_after=load())
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(30)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench_studies", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=8, help="cases per study (default 8)")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated s per case (default 2)")
    ap.add_argument("--long", type=float, default=20.0, help="simulated s of the case the overhead is set against")
    ap.add_argument("--no-separate", action="store_true", help="skip the separate scheduler + workers phase")
    ap.add_argument("--keep", help="keep the studies' folders here (default: a temporary folder, removed)")
    a = ap.parse_args(argv)
    if a.cases < 2 or a.duration <= 0 or a.long <= 0:
        ap.error("--cases must be >= 2, --duration and --long > 0")
    with contextlib.ExitStack() as stack:
        if a.keep:
            d = Path(a.keep)
            d.mkdir(parents=True, exist_ok=True)
        else:
            d = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-studies-")))
        study = write_study(d, "short", a.cases, a.duration)
        long_study = write_study(d, "long", 1, a.long)
        one = local_phase(1, study, d, long_study)
        two = local_phase(2, study, d, None)
        sep = None if a.no_separate else separate_phase(study, d)

    thr = {p["workers"]: p["run"].cases / p["run"].loop_s * 3600 for p in (one, two)}
    task_sum = float(np.sum(one["table"]["case_wall_time_s"]))
    overhead = (one["run"].loop_s - task_sum) / a.cases
    run_s = np.asarray(one["table"]["wall_time_s"], float)
    task = np.asarray(one["table"]["case_wall_time_s"], float)
    print(f"## Studies on Dask (issue 16): `python -m tools.bench_studies --cases {a.cases} --duration {a.duration:g}"
          f" --long {a.long:g}`\n")
    print(f"{cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"contact_force_rod cases of {a.duration:g} s simulated, warm workers.\n")
    print("| | 1 worker | 2 workers |\n|---|---|---|")
    print(f"| study wall time (s), {a.cases} cases | {one['run'].loop_s:.1f} | {two['run'].loop_s:.1f} |")
    print(f"| cases per hour | {thr[1]:.0f} | {thr[2]:.0f} |")
    print(f"| median task time per case (s) | {np.median(task):.2f} | "
          f"{np.median(two['table']['case_wall_time_s']):.2f} |")
    print(f"| load average (1, 5, 15 min) before / after | {one['load_before']} / {one['load_after']} | "
          f"{two['load_before']} / {two['load_after']} |\n")
    print(f"- scaling efficiency (2 workers / (2 x 1 worker)): **{thr[2] / (2 * thr[1]):.2f}** (target >= 0.8)")
    print(f"- overhead per case (1 worker: study wall time - sum of task times, per case): {1e3 * overhead:.0f} ms; "
          f"a {a.long:g} s case's task time {one['long_task']:.1f} s: **{100 * overhead / one['long_task']:.2f} %** "
          f"(target <= 2 %)")
    print(f"- inside the task, besides the simulation (scenario load, Diagram build, log read and summary): "
          f"median {np.median(task - run_s):.2f} s per case")
    print(f"- table report after the last case (consolidate the Parquet table, summary.md, plots): "
          f"{one['run'].finish_s:.1f} s per study")
    print(f"- 1 worker vs 2 workers, every non-timing column bit for bit: "
          f"{'identical' if same_table(one['table'], two['table']) else 'DIFFERENT'}")
    if sep is not None:
        print(f"- separate `dask scheduler` + `dask worker --nworkers 2` processes on loopback, "
              f"`catheter-study --scheduler {sep['address']}` (a process of its own, {sep['wall']:.1f} s with its "
              f"start-up; {sep['load_before']} / {sep['load_after']}): table "
              f"{'identical' if same_table(two['table'], sep['table']) else 'DIFFERENT'} to the LocalCluster's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
