"""The console commands, run as a user runs them (the installed entry points, in a
subprocess): a user mistake ends with one ``error: ...`` line on stderr (after the usage
line for an argument error, as argparse does), exit status 2, no traceback and nothing
written; ``--version`` answers on every command; a failed re-run leaves the previous
run's files as they were; an unknown scenario name lists the shipped ones."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

from catheter_drake.resources import model_path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
# catheter-paper-figures' parser is the paper-reproduction work's (issue 14, another section)
OTHERS = {name for name, target in SCRIPTS.items() if target.startswith("catheter_drake.cli.paper_figures")}


def run(*args, cwd=None, timeout=120):
    """Run a console command with an empty numba cache (a fresh install, as CI's first run):
    a user mistake must be reported before any kernel compiles, whatever ran before."""
    exe = BIN / args[0]
    assert exe.exists(), f"console script {exe} is not installed"
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        return subprocess.run([str(exe), *args[1:]], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                              env=env)


def assert_user_error(p, *needles, usage=False):
    assert p.returncode == 2, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], p.stderr
    if usage:
        assert lines[0].startswith("usage: "), p.stderr
    else:
        assert len(lines) == 1, p.stderr
    for n in needles:
        assert n in errors[0], (n, errors[0])
    return errors[0]


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - OTHERS))
def test_every_command_has_version(name):
    p = run(name, "--version")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == f"{name} {version('catheter_drake')}"


@pytest.mark.parametrize("args, needles", [
    (("--cable", "7"), ("--cable 7", "cables 0..3")),
    (("--insertion", "60"), ("--insertion 60", "metres", "0.06")),
    (("--tension", "5"), ("--tension 5", "[0, 3] N")),
])
def test_static_demo_rejects_bad_values_before_running(tmp_path, args, needles):
    out = tmp_path / "fig" / "demo.png"
    p = run("catheter-static-demo", *args, "--out", str(out))
    assert_user_error(p, *needles)
    assert not out.parent.exists()


def test_static_demo_rejects_a_negative_tension_with_usage(tmp_path):
    out = tmp_path / "fig" / "demo.png"
    p = run("catheter-static-demo", "--tension", "-1", "--out", str(out))
    assert_user_error(p, "--tension", "-1", ">= 0", usage=True)
    assert not out.parent.exists()


@pytest.mark.parametrize("args, needles", [
    (("--duration", "-5"), ("--duration", "-5", "> 0")),
    (("--duration", "nan"), ("--duration", "finite")),
    (("--realtime", "-1"), ("--realtime", ">= 0")),
    (("--set", "robot_loop.K_P=[1,"), ("--set", "robot_loop.K_P=[1,", "not valid YAML")),
    (("--set", "robot_loop.K_P"), ("--set", "KEY=VALUE", "robot_loop.K_P")),
    (("--name", "../escape"), ("--name", "../escape", "path separators")),
    (("--name", "a/b"), ("--name", "a/b", "path separators")),
])
def test_run_scenario_rejects_bad_arguments_with_usage(tmp_path, args, needles):
    out = tmp_path / "runs"
    p = run("catheter-run-scenario", "contact_force_rod", "--out", str(out), *args)
    assert_user_error(p, *needles, usage=True)
    assert not out.exists() and not (tmp_path / "escape.log.jsonl").exists()


def test_bad_field_value_names_the_field(tmp_path):
    out = tmp_path / "runs"
    p = run("catheter-run-scenario", "contact_force_rod", "--out", str(out), "--set", "robot_loop.K_P=7")
    assert_user_error(p, "contact_force_rod.yaml", "robot_loop.K_P", "7", "must be in [0, 2]")
    assert not out.exists()


def test_unknown_scenario_lists_the_shipped_ones(tmp_path):
    shipped = sorted(p.stem for p in model_path("scenarios").glob("*.yaml"))
    p = run("catheter-run-scenario", "no_such_scenario", "--out", str(tmp_path / "runs"))
    line = assert_user_error(p, "no_such_scenario")
    assert all(name in line for name in shipped), line
    assert not (tmp_path / "runs").exists()


def test_list_prints_one_shipped_scenario_a_line():
    shipped = sorted(p.stem for p in model_path("scenarios").glob("*.yaml"))
    p = run("catheter-run-scenario", "--list")
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == shipped
    assert all(len(ln.split()) > 1 for ln in lines)  # each with its description


def test_failed_rerun_keeps_the_previous_log(tmp_path):
    """A previous run's files are left as they were by a re-run that fails its checks
    (before this change the log was deleted before the arguments were checked)."""
    out = tmp_path / "runs"
    out.mkdir()
    old = {out / "contact_force_rod.log.jsonl": '{"kind": "header"}\n', out / "contact_force_rod.summary.json": "{}"}
    for f, text in old.items():
        f.write_text(text)
    for bad in (("--duration", "-5"), ("--set", "robot_loop.K_P=9"), ("--realtime", "nan")):
        p = run("catheter-run-scenario", "contact_force_rod", "--out", str(out), *bad)
        assert p.returncode == 2, p.stderr
    assert {f: f.read_text() for f in old} == old
    assert sorted(out.iterdir()) == sorted(old)


def test_aurora_stream_missing_port():
    p = run("catheter-aurora-stream", "/dev/no_such_tracker_port")
    assert_user_error(p, "/dev/no_such_tracker_port")


def test_aurora_calibrate_missing_csv(tmp_path):
    out = tmp_path / "cal.yaml"
    p = run("catheter-aurora-calibrate", str(tmp_path / "missing.csv"), str(out))
    assert_user_error(p, "missing.csv", "cannot be read")
    assert not out.exists()


def test_aurora_calibrate_bad_row_and_collinear_points(tmp_path):
    out = tmp_path / "cal.yaml"
    bad = tmp_path / "bad.csv"
    bad.write_text("tx,ty,tz,wx,wy,wz\n1,2,3,4,5,6\n1,2,3,4,5\n")
    assert_user_error(run("catheter-aurora-calibrate", str(bad), str(out)), "bad.csv:3", "expected 6 values")
    line = tmp_path / "line.csv"
    line.write_text("".join(f"{i},0,0,{i},0,0\n" for i in range(4)))
    assert_user_error(run("catheter-aurora-calibrate", str(line), str(out)), "collinear")
    assert not out.exists()


def test_drives_emulator_unknown_node():
    p = run("catheter-drives-emulator", "--demo", "--inject", "9:emcy@1.0")
    assert_user_error(p, "--inject 9:emcy@1", "node id 9", "1, 2, 3, 4, 5")


def test_drives_emulator_bad_injection_syntax_with_usage():
    p = run("catheter-drives-emulator", "--demo", "--inject", "3:meltdown@1.0")
    assert_user_error(p, "--inject", "meltdown", "emcy", usage=True)


def test_teleop_input_without_its_device(tmp_path):
    p = run("catheter-teleop", "contact_force_rod", "--input", "serial", "--no-meshcat", "--out", str(tmp_path / "t"))
    assert_user_error(p, "--input serial needs --device PORT")
    assert not (tmp_path / "t").exists()


def test_teleop_rejects_a_name_with_a_path(tmp_path):
    p = run("catheter-teleop", "contact_force_rod", "--input", "constant", "--no-meshcat", "--name", "../x",
            "--out", str(tmp_path / "t"))
    assert_user_error(p, "--name", "path separators", usage=True)


@pytest.mark.parametrize("name", ["catheter-paper", "catheter-run-scenario"])
def test_list_into_a_closed_pipe_stops_quietly(name):
    """`catheter-paper --list | head -1`: the reader closes the pipe; the command ends with
    128 + SIGPIPE and prints nothing, as a shell tool does (it printed a BrokenPipeError
    traceback)."""
    p = subprocess.Popen([str(BIN / name), "--list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()                     # before the command writes (it takes ~1 s to import)
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141 and err == "", err
