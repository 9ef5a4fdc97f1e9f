"""Studies on Dask (catheter_drake.studies, catheter-study): the table's rows, resume,
failed cases, a killed study, 1 vs 2 workers bit for bit, bad study files.

Short cases of contact_force_rod (2 s simulated, the quickest scenario). Outputs are
chosen to exist before and after the summary keys' renaming: ``samples`` and the whole
``true`` group (whatever its fields are called).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pyarrow.parquet as pq
import pytest

from catheter_drake.cli.study import main
from catheter_drake.resources import model_path
from catheter_drake.studies.cases import expand_cases
from catheter_drake.studies.outputs import is_timing
from catheter_drake.studies.runner import run_study
from catheter_drake.studies.spec import load_study

DURATION = 2.0
LOG_RATE = 20.0  # contact_force_rod's log_rate, Hz

STUDY = f"""
scenario: contact_force_rod
duration: {DURATION}
seed: 7
samples: 2
parameters:
  robot_loop.K_P: {{grid: [0.1, 0.3]}}
  plant.tracker.noise_rms: {{uniform: [0.0, 1.0e-3]}}
outputs: ["true", samples, realtime_factor]
"""


def _write(tmp: Path, text: str, name: str = "study.yaml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _table(out: Path) -> dict:
    return pq.read_table(out / "results.parquet").to_pydict()


def _bits(values) -> list:
    """Values with floats as their 64-bit patterns (bitwise comparison, NaN included)."""
    return [np.float64(v).view(np.uint64).item() if isinstance(v, float) else v for v in values]


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    study = _write(tmp, STUDY)
    out = tmp / "out2"
    assert main([str(study), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    return study, out


def test_four_cases_on_two_workers_give_the_rows(two_workers):
    study, out = two_workers
    t = _table(out)
    assert t["case"] == [0, 1, 2, 3]
    assert t["status"] == ["done"] * 4 and t["error"] == [None] * 4
    # grid outer, replicates inner; replicate r has the same draw at each grid point
    assert t["robot_loop.K_P"] == [0.1, 0.1, 0.3, 0.3]
    assert t["replicate"] == [0, 1, 0, 1]
    noise = t["plant.tracker.noise_rms"]
    assert noise[0] == noise[2] and noise[1] == noise[3] and noise[0] != noise[1]
    assert all(0.0 <= v <= 1e-3 for v in noise)
    # the documented draw: default_rng(SeedSequence(seed, spawn_key=(r, 0))).uniform(low, high)
    for r in (0, 1):
        rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(r, 0)))
        assert noise[r] == rng.uniform(0.0, 1e-3)
    # the log holds t = 0, 1/20, ..., 2 s: 41 samples
    assert t["samples"] == [int(DURATION * LOG_RATE) + 1] * 4
    true_cols = [c for c in t if c.startswith("true.")]
    assert true_cols and all(np.isfinite(t[c]).all() for c in true_cols)
    # the gain reached the run: a different K_P, a different error (same noise draws)
    assert t[true_cols[0]][0] != t[true_cols[0]][2]
    assert all(v > 0 for v in t["case_wall_time_s"])
    assert len(set(t["worker"])) >= 1 and all(":" in w for w in t["worker"])
    text = (out / "summary.md").read_text()
    assert "4 done, 0 failed" in text and "`robot_loop.K_P`" in text
    for name in ("plot_robot_loop_K_P.png", "plot_plant_tracker_noise_rms.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("heatmap_*.png"))  # one grid axis: no heat map


def test_rerun_skips_done_cases_without_a_cluster(two_workers, capsys):
    study, out = two_workers
    parts = sorted((out / "cases").glob("case-*.json"))
    before = {p: p.stat().st_mtime_ns for p in parts}

    def no_cluster():
        raise AssertionError("a cluster was started although every case is done")

    spec = load_study(study)
    r = run_study(spec, out, no_cluster, progress=False)
    assert (r.cases, r.skipped, r.ran) == (4, 4, 0)
    assert {p: p.stat().st_mtime_ns for p in parts} == before


def test_new_outputs_remake_the_table_without_running_and_missing_ones_warn(two_workers, tmp_path):
    study, out2 = two_workers
    out = tmp_path / "out"
    shutil.copytree(out2, out)
    text = study.read_text().replace('outputs: ["true", samples, realtime_factor]',
                                     'outputs: [samples, "measured", no_such.output]')
    spec = load_study(_write(tmp_path, text))

    def no_cluster():
        raise AssertionError("a cluster was started although every case is done")

    r = run_study(spec, out, no_cluster, progress=False)
    assert r.ran == 0 and list(r.missing_outputs) == ["no_such.output"]
    t = _table(out)
    assert t["samples"] == _table(out2)["samples"]
    assert any(c.startswith("measured.") for c in t) and not any(c.startswith("true.") for c in t)
    assert "no_such.output" in (out / "summary.md").read_text()


def test_one_worker_gives_the_same_table_bit_for_bit(two_workers, tmp_path):
    study, out2 = two_workers
    out1 = tmp_path / "out1"
    assert main([str(study), "--out", str(out1), "--workers", "1", "--quiet"]) == 0
    a, b = _table(out2), _table(out1)
    assert list(a) == list(b)
    timing = {c for c in a if is_timing(c)} | {"case_wall_time_s", "worker"}
    assert "realtime_factor" in timing and "samples" not in timing
    for c in a:
        if c not in timing:
            assert _bits(a[c]) == _bits(b[c]), c


def test_a_failing_case_is_recorded_and_the_others_finish(tmp_path):
    nominal = model_path("catheters", "paper_catheter.yaml").read_text()
    lines = [ln for ln in nominal.splitlines() if not ln.startswith("  - {name: cable_")]
    no_cables = "\n".join("cables: []" if ln.startswith("cables:") else ln for ln in lines)
    _write(tmp_path, no_cables, "no_cables.yaml")
    study = _write(tmp_path, f"""
scenario: contact_force_rod
duration: {DURATION}
parameters:
  catheter: {{values: [{model_path('catheters', 'paper_catheter.yaml')}, no_cables.yaml]}}
outputs: [samples]
""")
    out = tmp_path / "out"
    assert main([str(study), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    t = _table(out)
    assert t["status"] == ["done", "failed"]
    assert t["samples"] == [int(DURATION * LOG_RATE) + 1, None]
    assert "no cables" in t["error"][1] and t["error"][0] is None
    assert "## Failed cases" in (out / "summary.md").read_text()


def test_a_killed_study_resumes_and_completes(two_workers, tmp_path):
    study, out2 = two_workers
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "catheter_drake.cli.study", str(study), "--out", str(out),
                             "--workers", "1", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not list((out / "cases").glob("case-*.json")) and proc.poll() is None:
            assert time.monotonic() < deadline, "no case finished in 300 s"
            time.sleep(0.1)
        children = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    _, alive = psutil.wait_procs(children, timeout=60)
    for p in alive:
        p.kill()
    assert not alive, f"worker processes outlived the killed study: {alive}"
    done = len(list((out / "cases").glob("case-*.json")))
    assert 1 <= done < 4
    assert not (out / "results.parquet").exists()  # the table is consolidated at the end only
    assert main([str(study), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    a, b = _table(out2), _table(out)
    assert b["status"] == ["done"] * 4
    for c in a:
        if not is_timing(c) and c not in ("case_wall_time_s", "worker"):
            assert _bits(a[c]) == _bits(b[c]), c


def test_cases_depend_only_on_the_file_and_the_index(tmp_path):
    a = expand_cases(load_study(_write(tmp_path, STUDY)))
    b = expand_cases(load_study(_write(tmp_path, STUDY.replace("samples: 2", "samples: 3"), "more.yaml")))
    assert [(c.params, c.seed) for c in a] == [(c.params, c.seed) for c in expand_cases(load_study(tmp_path / "study.yaml"))]
    # replicate r of grid point g draws the same with 2 or 3 samples
    assert [(c.params, c.seed) for c in a] == [(c.params, c.seed) for c in b if c.replicate < 2]
    assert len({c.seed for c in a}) == 2


BAD = {
    "unknown key": ("parameters:\n  robot_loop.K_X: {grid: [0.1]}\n", "parameters.robot_loop.K_X", "K_X"),
    "unknown nested key": ("parameters:\n  plant.trackr.noise_rms: {grid: [0.0]}\n", "plant.trackr.noise_rms",
                           "trackr"),
    "empty grid": ("parameters:\n  robot_loop.K_P: {grid: []}\n", "parameters.robot_loop.K_P.grid",
                   "non-empty"),
    "negative scale": ("parameters:\n  robot_loop.K_P: {normal: [0.2, -0.05]}\n",
                       "parameters.robot_loop.K_P.normal", ">= 0"),
    "non-integer seed": ("seed: 1.5\n", "seed = 1.5", "integer"),
    "seed as text": ("seed: one\n", "seed = 'one'", "integer"),
    "value out of range": ("parameters:\n  robot_loop.K_P: {grid: [0.2, 5.0]}\n", "parameters.robot_loop.K_P",
                           "case 1"),
    "reserved key": ("parameters:\n  plant.parallel: {values: [true]}\n", "parameters.plant.parallel",
                     "in-process"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_study_file_is_one_error_line_exit_2_nothing_written(name, tmp_path, capsys):
    body, field, rule = BAD[name]
    text = "scenario: contact_force_rod\nduration: 2.0\noutputs: [samples]\n" + body
    study = _write(tmp_path, text)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        main([str(study), "--out", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert str(study) in err and field in err and rule in err, err
    assert not out.exists()


def test_shipped_studies_load_and_check(tmp_path):
    from catheter_drake.cli.study import STUDY_DIR
    from catheter_drake.studies.cases import check_cases
    names = sorted(p.stem for p in STUDY_DIR.glob("*.yaml"))
    assert len(names) == 3, names
    for n in names:
        spec = load_study(STUDY_DIR / f"{n}.yaml")
        cases = expand_cases(spec)
        check_cases(spec, cases[:10])
        assert len(cases) >= 4


@pytest.mark.parametrize("args, rule", [
    (["--workers", "0"], "--workers must be >= 1"),
    (["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"], "does not apply with --scheduler"),
    (["--jobqueue", "slurm", "--memory", "4GB"], "--jobqueue needs --cores"),
    (["--cores", "4"], "apply with --jobqueue only"),
    (["--jobqueue", "lsf"], "invalid choice"),
])
def test_bad_command_line_is_one_error_line_exit_2(args, rule, tmp_path, capsys):
    study = _write(tmp_path, STUDY)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        main([str(study), "--out", str(out), *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1 and rule in err, err
    assert not out.exists()


def test_unreachable_scheduler_is_one_error_line_exit_2_nothing_written(tmp_path, capsys):
    import dask
    study = _write(tmp_path, STUDY)
    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}), pytest.raises(SystemExit) as e:
        main([str(study), "--out", str(out), "--scheduler", "tcp://127.0.0.1:1", "--quiet"])  # nothing listens
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: cannot reach the Dask scheduler") and err.count("\n") == 1
    assert not out.exists()


def test_report_of_a_two_parameter_grid_has_medians_and_heat_maps(tmp_path):
    """The report alone, on part files of known outputs: error = 10 K_P + K_D + replicate
    (three replicates: the median is the replicate-1 value)."""
    from catheter_drake.studies.report import write_report
    from catheter_drake.studies.results import consolidate, write_part
    study = _write(tmp_path, STUDY.replace("samples: 2", "samples: 3").replace(
        "plant.tracker.noise_rms: {uniform: [0.0, 1.0e-3]}", "robot_loop.K_D: {grid: [0.0, 0.01]}").replace(
        'outputs: ["true", samples, realtime_factor]', "outputs: [err]"))
    spec = load_study(study)
    out = tmp_path / "out"
    cases = expand_cases(spec)
    assert len(cases) == 2 * 2 * 3
    for c in cases:
        err = 10 * c.params["robot_loop.K_P"] + c.params["robot_loop.K_D"] + c.replicate
        write_part(out, c, {"status": "done", "summary": {"err": err}, "case_wall_time_s": 1.0, "worker": "h:1"})
    assert consolidate(out, cases, list(spec.parameters), spec.outputs) == {}
    write_report(spec, out)
    text = (out / "summary.md").read_text()
    for kp in (0.1, 0.3):
        for kd in (0.0, 0.01):
            assert f"| {kp} | {kd} | 3 | {10 * kp + kd + 1:.4g} |" in text, text
    assert (out / "heatmap_err.png").read_bytes()[:4] == b"\x89PNG"
    assert {p.name for p in out.glob("plot_*.png")} == {"plot_robot_loop_K_P.png", "plot_robot_loop_K_D.png"}
