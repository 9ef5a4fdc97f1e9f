"""Pretension of opposite cables in the robot loop (slack of one-way cables)."""
import math

import numpy as np
import pytest

from catheter_drake.control.robot_controller import RobotController
from catheter_drake.fem.model import FEModel
from catheter_drake.scenario import load_scenario
from catheter_drake.systems.controller import opposite_cables
from catheter_drake.yamlio import ConfigError

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
K, C = 10.0, 0.55e-3     # tip m per m of differential cable displacement (each cable), slack (m)
J = np.array([[0.0, 0.0], [K, -K], [0.0, 0.0]])   # tip y per cable displacement, cables 0 and 1 opposite


def slack_pair_tip(d):
    """A pair of one-way opposite cables on a catheter whose shortening is C: the tip moves
    towards cable 0 by 2 K x once cable 0 is pulled x beyond C and cable 1 paid out x below
    it (both taut at the bend), and not at all while either is slack."""
    x0 = max(0.0, min(d[0] - C, C - d[1]))
    x1 = max(0.0, min(d[1] - C, C - d[0]))
    return np.array([0.0, 2 * K * (x0 - x1), 0.0])


def run(rc, n, target_y=0.4e-3, taut=None):
    errs = []
    for _ in range(n):
        tip = slack_pair_tip(rc.cable_displacement)
        e = tip[1] - target_y
        errs.append(e)
        rc.update(tip, np.array([0.0, target_y, 0.0]), np.eye(3), J, taut=taut)
    return np.array(errs)


def test_pretension_removes_the_slack_wind_up():
    """Without pretension the paper's law (u = -K_P J^+ e, differential on the pair) winds
    the pair by K_P e0 / (2K) per update with the tip still (until x > C: here over 27
    updates); with the pair's mean held at the shortening (t = C, margin 0) the plant is
    linear from the first update: e_n = e0 (1 - K_P g)^n. (The decoupled J is rank 1 - the
    pair acts along y only - so sigma_min = 0 and the law takes the damped least squares
    with mu = damping = 1e-2: g = 2 K^2 / (2 K^2 + mu^2) on the acting direction.)"""
    e0 = -0.4e-3
    plain = run(RobotController(2, K_P=0.2, K_D=0.0), 30)
    still = int(math.ceil(C / (0.2 * abs(e0) / (2 * K))))
    assert still > 27
    assert np.all(plain[:28] == e0)
    pre = run(RobotController(2, K_P=0.2, K_D=0.0, pairs=[(0, 1)], slack_margin=0.0), 30, taut=np.array([C, C]))
    g = 2 * K ** 2 / (2 * K ** 2 + 1e-4)
    assert pre == pytest.approx(e0 * (1 - 0.2 * g) ** np.arange(30), rel=1e-12)


def test_pretension_keeps_the_differential_and_reports_its_offset():
    rc = RobotController(4, K_P=0.2, K_D=0.0, pairs=[(0, 2), (1, 3)], slack_margin=1e-4)
    rc.cable_displacement = np.array([0.1e-3, -0.2e-3, 0.3e-3, 0.0])
    J4 = np.array([[0.0] * 4, [K, 0.0, -K, 0.0], [0.0, K, 0.0, -K]])
    taut = np.array([0.5e-3, 0.9e-3, 0.7e-3, 0.3e-3])
    ref = RobotController(4, K_P=0.2, K_D=0.0)
    ref.cable_displacement = rc.cable_displacement.copy()
    args = (np.array([0.0, 1e-4, -2e-4]), np.zeros(3), np.eye(3), J4)
    d_ref = ref.update(*args)
    d = rc.update(*args, taut=taut)
    # pair means at the model's shortening minus the margin; differences as the plain law's
    assert (d[0] + d[2]) / 2 == pytest.approx(0.6e-3 - 1e-4, abs=1e-18)
    assert (d[1] + d[3]) / 2 == pytest.approx(0.6e-3 - 1e-4, abs=1e-18)
    assert d[0] - d[2] == pytest.approx(d_ref[0] - d_ref[2], abs=1e-18)
    assert d[1] - d[3] == pytest.approx(d_ref[1] - d_ref[3], abs=1e-18)
    assert rc.last_slack == pytest.approx([0.3e-3, 0.6e-3, 0.3e-3, 0.6e-3], abs=1e-18)


def test_without_pretension_taut_changes_nothing():
    a, b = RobotController(4), RobotController(4)
    args = (np.array([0.0, 1e-3, -2e-3]), np.zeros(3), np.eye(3),
            np.array([[0.0] * 4, [K, 0.0, -K, 0.0], [0.0, K, 0.0, -K]]))
    assert np.array_equal(a.update(*args), b.update(*args, taut=np.full(4, 1e-3)))


@pytest.mark.parametrize("kw, match", [({"pairs": [(0, 2)]}, "go together"), ({"slack_margin": 1e-4}, "go together"),
                                       ({"pairs": [(0, 4)], "slack_margin": 0.0}, "index two different"),
                                       ({"pairs": [(1, 1)], "slack_margin": 0.0}, "index two different"),
                                       ({"pairs": [(0, 2)], "slack_margin": -1e-4}, ">= 0"),
                                       ({"pairs": [(0, 2)], "slack_margin": float("nan")}, ">= 0")])
def test_bad_pretension_arguments_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        RobotController(4, **kw)


def test_bad_taut_is_rejected():
    rc = RobotController(2, pairs=[(0, 1)], slack_margin=0.0)
    with pytest.raises(ValueError, match="taut"):
        rc.update(np.zeros(3), np.zeros(3), np.eye(3), J, taut=np.array([np.nan, 0.0]))


def test_opposite_cables_of_the_paper_catheter():
    m = FEModel.from_files(ROOT / "models" / "catheters" / "paper_catheter.yaml")
    assert opposite_cables(m) == [(0, 2), (1, 3)]


@pytest.mark.parametrize("key, value, rule", [
    ("slack_margin", "-1.0e-4", r"must be in \[0, 5 mm\]"), ("slack_margin", ".nan", "must be a finite number"),
    ("slack_margin", "wide", "must be a number"),
    ("backlash_play", "-1.0e-4", r"must be in \[0, 5 mm\]"), ("backlash_play", ".nan", "must be a finite number"),
    ("backlash_play", ".inf", "must be a finite number"), ("backlash_play", "wide", "must be a number"),
    ("drive_step", "-1.0e-4", r"must be in \[0, 10 mm\]"), ("drive_step", ".nan", "must be a finite number"),
    ("drive_step", ".inf", "must be a finite number")])
def test_bad_robot_loop_lengths_in_a_scenario_file(tmp_path, key, value, rule):
    """slack_margin, and the drive compensations of tests/test_robot_compensation.py."""
    src = (ROOT / "models" / "scenarios" / "positioning_60mm.yaml").read_text()
    p = tmp_path / "pre.yaml"
    p.write_text(src.replace("start_time: 5.5,", f"start_time: 5.5, pretension: true, {key}: {value},")
                 .replace("../catheters", str(ROOT / "models" / "catheters"))
                 .replace("../environments", str(ROOT / "models" / "environments")))
    with pytest.raises(ConfigError, match=rf"pre\.yaml: robot_loop\.{key} = .*: {rule}"):
        load_scenario(p)
