"""Plausibility bounds on the lengths of catheter, environment and scenario files: a
length written in millimetres where metres are expected is rejected with a message that
names file, field and value, says the rule in metres and what the value would be in
metres. Every shipped model passes them."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from catheter_drake.fem.catheter import load_catheter
from catheter_drake.geometry.environment import load_environment
from catheter_drake.resources import model_path
from catheter_drake.scenario import load_scenario
from catheter_drake.yamlio import ConfigError

PAPER = model_path("catheters", "paper_catheter.yaml")
RIGID_TUBE = model_path("environments", "paper_rigid_tube.yaml")
ROD = model_path("environments", "soft_rod.yaml")


def dump(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def raises(loader, path, *needles):
    with pytest.raises(ConfigError) as e:
        loader(path)
    msg = str(e.value)
    for n in (str(path), *needles):
        assert n in msg, (n, msg)
    return msg


def test_every_shipped_model_is_within_the_bounds():
    for p in model_path("catheters").glob("*.yaml"):
        load_catheter(p)
    for p in model_path("environments").glob("*.yaml"):
        load_environment(p)
    for p in model_path("scenarios").glob("*.yaml"):
        load_scenario(p)


def _set(d, keys, value):
    for k in keys[:-1]:
        d = d[k]
    d[keys[-1]] = value


CAT, ENV = (load_catheter, PAPER), (load_environment, RIGID_TUBE)


@pytest.mark.parametrize("file, edits, needles", [
    # 150 and 50 (mm) made a 200 m catheter that ran without complaint
    (CAT, [(("segments", 0, "length"), 150), (("segments", 1, "length"), 50)],
     ("segments[0].length = 150", "metres", "(0, 3] m", "write 0.15")),
    # each segment plausible, 5 m together
    (CAT, [(("segments", 0, "length"), 2.5), (("segments", 1, "length"), 2.5)],
     ("segments = 5.0", "catheter's length", "[0.005, 3] m")),
    (CAT, [(("segments", 0, "length"), 0.002), (("segments", 1, "length"), 0.001)],
     ("segments = 0.003", "[0.005, 3] m")),
    (CAT, [(("segments", 0, "outer_diameter"), 7)], ("segments[0].outer_diameter = 7", "metres", "write 0.007")),
    (CAT, [(("cables", 1, "offset_radius"), 2.5)], ("cables[1].offset_radius = 2.5", "metres", "write 0.0025")),
    # the wall of the paper's section is 1.5 mm to 3.5 mm from the axis; the message printed it
    # as '(0.0015 < r < 0.0035 m)', and as '(1.5 < r < 3.5 m)' for a catheter written in mm
    (CAT, [(("cables", 2, "offset_radius"), 0.004)],
     ("cables[2].offset_radius = 0.004", "(0.0015 m < r < 0.0035 m, i.e. 1.5 to 3.5 mm)")),
    (ENV, [(("tube", "inner_radius"), 14)], ("tube.inner_radius = 14", "metres", "write 0.014")),
    (ENV, [(("tube", "centreline", "pieces", 0, "length"), 20)], ("tube.centreline.pieces[0].length = 20", "metres")),
    (ENV, [(("tube", "centreline", "pieces", 1, "radius"), 60)], ("tube.centreline.pieces[1].radius = 60", "metres")),
    (ENV, [(("tube", "inner_radius"), None), (("tube", "radius_profile"), [[0.0, 0.014], [0.1, 14.0]])],
     ("tube.radius_profile[1][1] = 14.0", "r must be in")),
    ((load_environment, ROD), [(("obstacles", 0, "radius"), 3)], ("obstacles[0].radius = 3", "metres", "write 0.003")),
    ((load_environment, ROD), [(("obstacles", 0, "a"), [85.0, -30.0, -10.0])], ("obstacles[0].a[0] = 85.0", "metres")),
])
def test_model_lengths_in_mm_are_rejected(tmp_path, file, edits, needles):
    loader, src = file
    d = yaml.safe_load(src.read_text())
    for keys, value in edits:
        _set(d, keys, value)
    raises(loader, dump(tmp_path / src.name, d), *needles)


def _scenario_copy(tmp_path, name="contact_force_rod", env=None, **changes):
    """A copy of a shipped scenario in tmp_path (file references made absolute)."""
    src = model_path("scenarios", f"{name}.yaml")
    d = yaml.safe_load(src.read_text())
    d["catheter"] = str((src.parent / d["catheter"]).resolve())
    d["environment"] = str(env) if env else str((src.parent / d["environment"]).resolve())
    for key, value in changes.items():
        node = d
        *parents, last = key.split(".")
        for p in parents:
            node = node[p]
        node[last] = value
    return dump(tmp_path / f"{name}.yaml", d)


@pytest.mark.parametrize("key, value, needles", [
    ("insertion.stop", 85.0, ("insertion.stop = 85.0", "metres", "write 0.085")),
    ("insertion.start", 60.0, ("insertion.start = 60.0", "metres")),
    ("trajectory.length", 200.0, ("trajectory.length = 200.0", "metres")),
    ("trajectory.start", [0.0, 0.0, -18.0], ("trajectory.start[2] = -18.0", "metres")),
    ("trajectory.window", 20.0, ("trajectory.window = 20.0", "metres")),
    ("robot_loop.max_step", 1.0, ("robot_loop.max_step = 1.0", "metres", "write 0.001")),
])
def test_scenario_lengths_in_mm_are_rejected(tmp_path, key, value, needles):
    raises(load_scenario, _scenario_copy(tmp_path, **{key: value}), *needles)


def test_insertion_beyond_the_catheter_is_rejected(tmp_path):
    """Within the file's bounds but longer than the 0.2 m catheter."""
    p = _scenario_copy(tmp_path, **{"insertion.start": 0.25, "insertion.stop": 0.25})
    raises(load_scenario, p, "insertion.stop = 0.25", "catheter's length (0.2 m")
    # no stop: 2.4 mm/s for the scenario's 112.5 s reaches 0.27 m
    p = _scenario_copy(tmp_path, "tracking_rigid_1p2", **{"insertion.stop": None, "insertion.speed": 2.4e-3})
    raises(load_scenario, p, "insertion.start", "reaches 0.27 m")


def test_contact_force_rod_with_a_3_m_post_fails_fast(tmp_path):
    """The capsule's radius written as 3 (mm meant) made the run hang for over a minute;
    now the command stops at the file check with one error line."""
    d = yaml.safe_load(ROD.read_text())
    d["obstacles"][0]["radius"] = 3
    env = dump(tmp_path / "rod_mm.yaml", d)
    scenario = _scenario_copy(tmp_path, env=env)
    exe = Path(sys.executable).parent / "catheter-run-scenario"
    t0 = time.monotonic()
    p = subprocess.run([str(exe), str(scenario), "--out", str(tmp_path / "runs"), "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr[-2000:]
    assert p.stderr.strip().splitlines() == [p.stderr.strip()]
    assert p.stderr.startswith("error: ") and "obstacles[0].radius = 3" in p.stderr and "metres" in p.stderr
    assert not (tmp_path / "runs").exists()
    print(f"rejected after {time.monotonic() - t0:.1f} s")
