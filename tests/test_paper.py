"""The paper-reproduction commands (catheter-paper, catheter-paper-figures), the run
summary's keys and units, and the tracking scenarios' insertion stop.

References: the S-tube's end point from the trigonometry of its pieces (straight 20 mm,
arc R = 60 mm over 40 deg down, straight 18.553 mm, arc back up, straight 20 mm, as in
models/environments/paper_rigid_tube.yaml), its 28 mm inner diameter, and the paper's
numbers (Zhang et al., RA-L 2019, Section V: largest tracking errors 2 / 3.2 / 4.8 mm,
positioning ~0.2 mm, Table I 97.1 %)."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from catheter_drake.cli import paper, paper_figures
from catheter_drake.scenario import load_scenario
from catheter_drake.systems.run import ERROR_KEYS, summarise, true_tip_errors

DEG40 = math.radians(40.0)
R, S_MID = 0.060, 0.018553
TUBE_END = np.array([0.020 + 2 * R * math.sin(DEG40) + S_MID * math.cos(DEG40) + 0.020, 0.0,
                     -(2 * R * (1 - math.cos(DEG40)) + S_MID * math.sin(DEG40))])
TUBE_LENGTH = 0.020 + 2 * R * DEG40 + S_MID + 0.020
TRACKING = ("tracking_rigid_0p6", "tracking_rigid_1p2", "tracking_rigid_2p4", "tracking_soft_1p2",
            "coupled_tracking_rigid_1p2")


def _samples(tips, dt=0.05, valid=None, meas=None):
    """Log records as RunLogger writes them, the true tip at ``tips`` (m)."""
    out = []
    for k, tip in enumerate(tips):
        ok = True if valid is None else bool(valid[k])
        out.append({"t": round(k * dt, 9), "sim_tip_position": list(map(float, tip)), "tip_valid": [1.0 if ok else 0.0],
                    "tracking_error": [0.0, 0.0, 5e-4] if meas is None else list(meas[k]),
                    "contact_forces": {"magnitudes": [0.01, 0.002], "points": []},
                    "sim_contact_forces": {"magnitudes": [0.015], "points": []},
                    "fe_status": [2.0], "sim_step_failures": [1.0], "fe_solve_time": [0.002]})
    return out


def test_tube_reference_matches_the_scenario():
    sc = load_scenario("tracking_rigid_1p2")
    traj = sc.build_trajectory(sc.load_environment())
    assert traj.length == pytest.approx(TUBE_LENGTH, abs=1e-9)
    assert np.asarray(traj.point(traj.length)) == pytest.approx(TUBE_END, abs=1e-6)


def test_final_error_past_the_trajectory_end_is_the_3d_distance():
    """A tip 0.4 mm beyond the end along the end tangent (+x) and 0.2 mm off it: P is
    clamped at the end, so the error is the 3D distance sqrt(0.4^2 + 0.2^2) mm, not the
    0.2 mm bending-plane part."""
    sc = load_scenario("tracking_rigid_1p2")
    beyond = TUBE_END + [0.4e-3, 0.0, 0.2e-3]
    s = summarise(sc, _samples([beyond] * 60))
    assert s["true"]["final_error_mm"] == pytest.approx(math.hypot(0.4, 0.2), abs=1e-6)
    assert s["true"]["max_error_mm"] == pytest.approx(math.hypot(0.4, 0.2), abs=1e-6)
    # inside the trajectory (10 mm before the end, on the last straight) the along-track
    # offset is the operator's insertion: only the 0.3 mm normal part counts
    inside = TUBE_END + [-10e-3, 0.0, 0.3e-3]
    s = summarise(sc, _samples([inside] * 60))
    assert s["true"]["final_error_mm"] == pytest.approx(0.3, abs=1e-6)
    # RMS of alternating 0.3 / 0.4 mm normal offsets: sqrt((0.09 + 0.16) / 2) mm; mean 0.35
    other = TUBE_END + [-10e-3, 0.0, 0.4e-3]
    s = summarise(sc, _samples([inside, other] * 30))
    assert s["true"]["rms_error_mm"] == pytest.approx(math.sqrt(0.125), abs=1e-6)
    assert s["true"]["mean_error_mm"] == pytest.approx(0.35, abs=1e-6)
    s_arr, e = true_tip_errors(sc, _samples([inside, beyond]))
    assert s_arr == pytest.approx([TUBE_LENGTH - 10e-3, TUBE_LENGTH], abs=1e-7)
    assert e == pytest.approx([0.3e-3, math.hypot(0.4e-3, 0.2e-3)], abs=1e-9)


def test_summary_keys_carry_units_and_counts_are_integers():
    sc = load_scenario("positioning_166mm")   # trajectory extended 40 mm beyond the tube
    n = 100
    valid = np.ones(n, bool)
    valid[[30, 31, 70]] = False
    meas = np.tile([0.0, 3e-4, 4e-4], (n, 1))          # 0.5 mm
    s = summarise(sc, _samples([TUBE_END + [5e-3, 0.0, 1e-3]] * n, dt=0.25, valid=valid, meas=meas))
    assert set(s["true"]) == set(ERROR_KEYS) == set(s["measured"])
    assert {"max_error_mm", "mean_error_mm", "rms_error_mm", "final_error_mm", "straight_mean_error_mm"} == set(ERROR_KEYS)
    assert s["true"]["mean_error_mm"] == pytest.approx(1.0, abs=1e-6)          # on the straight extension
    assert s["true"]["straight_mean_error_mm"] == pytest.approx(1.0, abs=1e-6)
    assert s["measured"]["max_error_mm"] == pytest.approx(0.5, abs=1e-9)
    for k in ("samples", "dropped_frames", "fe_failures", "plant_failures"):
        assert type(s[k]) is int, k
    assert (s["samples"], s["dropped_frames"], s["fe_failures"], s["plant_failures"]) == (n, 3, 2, 1)
    assert s["contact_force_estimated_final_N"] == pytest.approx(0.012)
    assert s["contact_force_reference_final_N"] == pytest.approx(0.015)
    assert s["start_time_s"] == pytest.approx(sc.robot_loop.start_time)
    assert s["fe_solve_time_mean_s"] == pytest.approx(0.002)
    assert not {"max", "mean", "final", "start_time", "contact_force_estimated_final"} & (set(s) | set(s["true"]))


@pytest.mark.parametrize("name", TRACKING)
def test_tracking_insertion_stops_before_the_tube_end(name):
    """The tip's arc length beyond the entrance (insertion + 5 mm) stays well short of the
    tube: the catheter cuts the bends, so the tip runs ahead of it (see the slow test)."""
    sc = load_scenario(name)
    assert sc.insertion.stop + 0.005 + 0.0053 < TUBE_LENGTH - 0.004
    assert sc.insertion.end_time() < sc.duration


@pytest.mark.slow
def test_tracking_insertion_stop_keeps_the_tip_on_the_trajectory(tmp_path):
    """The whole 2.4 mm/s run: P, the nearest trajectory point of the robot's true tip,
    never reaches the trajectory's end, so its final error is a bending-plane one."""
    from catheter_drake.systems.logger import read_log
    from catheter_drake.systems.run import run_scenario
    sc = load_scenario("tracking_rigid_2p4")
    r = run_scenario(sc, tmp_path, progress=False)
    _, samples, _ = read_log(r.log_path)
    s, e = true_tip_errors(sc, samples)
    assert s.max() < TUBE_LENGTH - 2e-3, 1e3 * (TUBE_LENGTH - s.max())
    tip = np.array(samples[-1]["sim_tip_position"])
    assert np.linalg.norm(tip - TUBE_END) > 3e-3         # the 3D distance to the end: several mm
    assert r.summary["true"]["final_error_mm"] < 0.5


# ------------------------------------------------------------------------------ CLI
def test_figures_without_runs_exit_2_and_write_nothing(tmp_path, capsys):
    runs = tmp_path / "none"
    assert paper_figures.main(["--runs", str(runs)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "catheter-paper" in err[0], err
    assert not runs.exists()
    runs.mkdir()
    assert paper_figures.main(["--runs", str(runs)]) == 2
    assert list(runs.iterdir()) == []


@pytest.mark.parametrize("args, word", [(["--only", "tracking,nosuch"], "nosuch"), (["--duration", "nan"], "duration"),
                                        (["--duration", "-1"], "duration")])
def test_paper_bad_arguments(tmp_path, capsys, args, word):
    # one error line, exit 2, nothing written (an argument's type error follows the usage
    # line, as argparse prints it: DESIGN.md section 12)
    out = tmp_path / "o"
    try:
        code = paper.main(["--out", str(out), *args])
    except SystemExit as e:
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("error: ")]
    assert len(errors) == 1 and word in errors[0], err
    assert all(line.startswith(("usage:", "error: ", " ")) for line in err), err
    assert not out.exists()


def test_plan_covers_the_paper_set(tmp_path):
    names = [e.name for e in paper.plan(tmp_path)]
    for n in ("tracking_rigid_0p6", "tracking_rigid_1p2", "tracking_rigid_2p4", "tracking_rigid_0p6_ff",
              "tracking_rigid_1p2_ff", "tracking_rigid_2p4_ff", "positioning_60mm", "positioning_166mm",
              "coupled_tracking_rigid_1p2", "identification"):
        assert n in names
    cases = [c.name for c in load_scenario("contact_force_rod").contact_cases]
    assert [n for n in names if n.startswith("contact_force_A")] == [f"contact_force_{c}" for c in cases]
    assert [n for n in names if n.startswith("contact_force_identified_")] == \
        [f"contact_force_identified_{c}" for c in cases]
    # the identified Table I brings the identification along when its file is missing
    sel = [e.name for e in paper.select(paper.plan(tmp_path), ["table1_identified"], tmp_path)]
    assert sel[0] == "identification" and len(sel) == 10


def _lines(fig):
    return [ln for ax in fig.axes for ln in ax.get_lines()]


def _caption_text(fig):
    return " ".join(t.get_text() for t in fig.texts if t.get_gid() == "caption")


def test_short_subset_writes_figures_with_the_papers_values(tmp_path):
    out = tmp_path / "paper"
    rc = paper.main(["--out", str(out), "--only", "tracking,positioning_60mm", "--duration", "2", "--quiet"])
    assert rc == 0
    for stem in ("fig5_tracking_xz_xy", "fig6_tracking_error", "fig7_positioning"):
        for ext in ("png", "pdf"):
            assert (out / f"{stem}.{ext}").stat().st_size > 1000
    assert not (out / "fig1_coupling.png").exists() and not (out / "fig_table1_contact_force.png").exists()
    assert not (out / ".staging").exists()
    text = (out / "summary.md").read_text()
    for ref in ("| 0.6 mm/s | 2 mm |", "| 1.2 mm/s | 3.2 mm |", "| 2.4 mm/s | 4.8 mm |", "~0.2 mm", "97.1 %",
                "short: 2 of 57 s", "fig1_coupling"):
        assert ref in text, ref
    for k in ("tracking_rigid_0p6", "tracking_rigid_1p2", "tracking_rigid_2p4", "positioning_60mm"):
        s = json.loads((out / f"{k}.summary.json").read_text())
        assert s["sim_time_s"] == 2.0 and "max_error_mm" in s["true"]

    f6 = paper_figures.fig6(out)
    paper_lines = {round(float(ln.get_ydata()[0]), 3): ln for ln in _lines(f6)
                   if ln.get_label().startswith("paper's largest error")}
    assert set(paper_lines) == {2.0, 3.2, 4.8}
    assert "curvilinear abscissa" in f6.axes[0].get_xlabel() + f6.axes[-1].get_xlabel()
    labels = [ln.get_label() for ln in _lines(f6)]
    for _, lab, _ in paper_figures.SPEEDS:
        assert f"true, {lab}" in labels and f"measured (tracker), {lab}" in labels
    cap = _caption_text(f6)
    assert "cable step" in cap and "0.0975 mm" in cap
    # one colour per speed: the true error (Fig. 6), the paper's line and the tip path (Fig. 5)
    f5 = paper_figures.fig5(out)
    for k, lab, _ in paper_figures.SPEEDS:
        c6 = next(ln.get_color() for ln in _lines(f6) if ln.get_label() == f"true, {lab}")
        c5 = next(ln.get_color() for ln in _lines(f5) if ln.get_label() == f"tip, {lab}")
        assert c5 == c6 == paper_lines[paper_figures.PAPER["max_error_mm"][k]].get_color()
    # the tube walls: 14 mm (28 mm diameter) either side of the centreline at the entrance
    walls = [ln for ln in f5.axes[0].get_lines() if ln.get_color() == next(
        w.get_color() for w in f5.axes[0].get_lines() if w.get_label().startswith("tube walls"))]
    assert sorted(round(float(w.get_ydata()[0]), 6) for w in walls) == [-14.0, 14.0]
    f7 = paper_figures.fig7(out)
    floor = [ln for ln in _lines(f7) if ln.get_label().startswith("paper")]
    assert len(floor) == 1 and float(floor[0].get_ydata()[0]) == pytest.approx(0.2)
    for f in (f5, f6, f7):
        paper_figures._plt().close(f)


def _fake_table1(runs: Path, tag: str, ref_N: float, est_N: float):
    d = runs / "table1"
    d.mkdir(parents=True, exist_ok=True)
    for case in load_scenario("contact_force_rod").contact_cases:
        name = f"contact_force{tag}_{case.name}"
        recs = [{"kind": "header", "scenario": name}]
        recs += [{"t": 0.1 * k, "contact_forces": {"magnitudes": [est_N / 2, est_N / 2], "points": []},
                  "sim_contact_forces": {"magnitudes": [ref_N], "points": []}} for k in range(30)]
        (d / f"{name}.log.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
        (d / f"{name}.summary.json").write_text(json.dumps({"true": {"final_error_mm": 0.05}}))


def test_table1_beside_the_paper_names_the_controller_model(tmp_path):
    """Agreement 1 - |E - R| / R by hand: R = 10 mN, E = 8 mN -> 80.0 %; 9.9 mN -> 99.0 %."""
    _fake_table1(tmp_path, "", 0.010, 0.008)
    rows = paper_figures.table1_rows(tmp_path, "")
    assert [r["agreement"] for r in rows] == pytest.approx([0.8] * 9)
    md = paper_figures.table1_markdown(tmp_path, rows, "")
    assert "controller model: nominal" in md and "**80.0 %**" in md and "97.1 %" in md
    assert paper_figures.table1_rows(tmp_path, "_identified") is None
    _fake_table1(tmp_path, "_identified", 0.010, 0.0099)
    fig = paper_figures.fig_table1(tmp_path)
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("nominal" in t and "80.0 %" in t for t in legend), legend
    assert any("identified" in t and "99.0 %" in t for t in legend), legend
    assert any("paper" in t and "97.1 %" in t for t in legend), legend
    cap = _caption_text(fig)
    assert "Nominal: controller model: nominal" in cap and "Identified: controller model: identified" in cap
    paper_figures._plt().close(fig)


def _procs_with(word: str) -> list[int]:
    found = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if word in (p / "cmdline").read_bytes().decode(errors="replace"):
                    found.append(int(p.name))
            except OSError:
                pass
    return found


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_stops_cleanly_and_keeps_what_ran(tmp_path, how):
    """Ctrl-C in a shell signals the whole foreground process group; a kill (SIGTERM)
    reaches only catheter-paper, which must still end the experiment it runs."""
    out = tmp_path / "paper"
    cmd = [sys.executable, "-m", "catheter_drake.cli.paper", "--out", str(out), "--only",
           "tracking_rigid_2p4,tracking_rigid_1p2", "--duration", "20"]
    # (20 s each: the second run must still be running when its log has begun, whatever
    # the machine's speed)
    # its own process group, as a shell's foreground job: Ctrl-C signals the whole group
    # with SIGINT at its default, as a foreground job has it whoever started the test run
    # (a runner started in the background by a non-interactive shell ignores SIGINT, and
    # an ignored signal stays ignored across exec)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240
        # the second run under way (the set's order: 1p2, then 2p4): its log is written
        # under the partial name until the run ends
        second = out / ".staging" / "tracking_rigid_2p4.log.jsonl.partial"
        while not (second.exists() and second.stat().st_size > 2000):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.2)
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "--resume" in stderr, stderr
    # not a terminal: the progress bar is written as lines, never redrawn with carriage returns
    assert "\r" not in stderr and "paper set" in stderr and "tracking_rigid_1p2: done" in stderr, stderr
    assert (out / "tracking_rigid_1p2.summary.json").exists()
    assert not (out / "tracking_rigid_2p4.log.jsonl").exists() and not (out / ".staging").exists()
    time.sleep(0.5)
    assert _procs_with(str(out)) == []       # the experiment's process (and its workers) ended


def test_friction_group_runs_and_draws_its_figure(tmp_path):
    """catheter-paper --only friction (with the frictionless tracking run it is compared
    with): the four friction runs, (b) with the wall friction in the controller's model,
    their figure and summary section."""
    out = tmp_path / "paper"
    rc = paper.main(["--out", str(out), "--only", "tracking_rigid_1p2,friction", "--duration", "1", "--quiet"])
    assert rc == 0
    names = ["tracking_rigid_1p2_friction_mu0p1", "tracking_rigid_1p2_friction_mu0p1_model",
             "tracking_rigid_1p2_friction_mu0p3", "tracking_rigid_1p2_friction_mu0p3_model"]
    for n in names:
        assert json.loads((out / f"{n}.summary.json").read_text())["sim_time_s"] == 1.0
    model_b = {e.name: dict(e.overrides) for e in paper.plan(out)}["tracking_rigid_1p2_friction_mu0p3_model"]
    assert model_b["fe_loop.friction"] == "true" and Path(model_b["environment"]).name == "paper_rigid_tube_mu0p3.yaml"
    assert load_scenario("tracking_rigid_1p2_friction_mu0p3", model_b).load_environment().frictional
    for ext in ("png", "pdf"):
        assert (out / f"fig_friction_tracking.{ext}").stat().st_size > 1000
    fig = paper_figures.fig_friction(out)
    labels = [ln.get_label() for ln in _lines(fig)]
    assert sum(lb.startswith("true error") for lb in labels) == 5
    assert any(round(float(ln.get_ydata()[0]), 3) == 3.2 for ln in _lines(fig) if ln.get_label().startswith("paper's"))
    text = (out / "summary.md").read_text()
    assert "## Friction in the simulated robot" in text and all(f"| {n} (" in text for n in names)
