"""A non-editable install works as well as an editable one (DESIGN.md section 12): the
wheel holds one namespace, ``catheter_drake`` (devices, teleop and the shipped models
mapped into it), and its console commands run from another directory in a fresh venv."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out), str(ROOT)],
                   check=True, capture_output=True, text=True)
    (whl,) = out.glob("catheter_drake-*.whl")
    return whl


def test_wheel_holds_one_namespace_and_the_models(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"catheter_drake"}
    for must in ("catheter_drake/devices/aurora/driver.py", "catheter_drake/teleop/app.py",
                 "catheter_drake/cli/run_scenario.py", "catheter_drake/devices/canopen_drives/stepper.eds",
                 "catheter_drake/models/scenarios/contact_force_rod.yaml",
                 "catheter_drake/models/catheters/paper_catheter.yaml",
                 "catheter_drake/models/hardware/virtual_bench.yaml",
                 "catheter_drake/models/axes/catheter_robot_axes.yaml",
                 "catheter_drake/models/teleop/default.yaml"):
        assert must in names, must
    shipped = {p.relative_to(ROOT).as_posix() for p in (ROOT / "models").rglob("*.yaml")}
    assert {f"catheter_drake/{s}" for s in shipped} <= set(names)
    (lic,) = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert zipfile.ZipFile(wheel).read(lic).decode() == (ROOT / "LICENSE").read_text()
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "License-Expression: BSD-3-Clause" in text and "Requires-Dist: qpsolvers" not in text


def test_wheel_in_a_fresh_venv_runs_from_another_directory(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", str(wheel)],
                         capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr[-2000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    bin_ = venv / "bin"
    r = subprocess.run([str(bin_ / "catheter-run-scenario"), "--version"], cwd=work, env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().startswith("catheter-run-scenario 0."), r.stdout + r.stderr
    r = subprocess.run([str(bin_ / "catheter-run-scenario"), "contact_force_rod", "--duration", "1",
                        "--out", "runs"], cwd=work, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (work / "runs" / "contact_force_rod.summary.json").is_file()
    r = subprocess.run([str(bin_ / "catheter-static-demo"), "--out", "static.png"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (work / "static.png").stat().st_size > 1000
    # the installed package is the wheel's, not the repository's
    r = subprocess.run([str(bin_ / "python"), "-c", "import catheter_drake, catheter_drake.models as m; "
                        "print(catheter_drake.__file__); print(m.__file__)"], cwd=work, env=env,
                       capture_output=True, text=True, check=True)
    assert all(str(venv) in line for line in r.stdout.split()), r.stdout
