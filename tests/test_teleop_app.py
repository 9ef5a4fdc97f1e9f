"""The teleop application (teleop/app.py, catheter_drake/cli/teleop.py): the insertion-force gate in a
simulated closed-loop run, and clean starts and stops with each plant variant
available here (simulated; virtual bench) and each way of stopping (duration, the
Meshcat STOP button, the browser closed, Ctrl-C to the console command).

Force-gate set-up: the paper catheter (radius 3.5 mm) inserted along +x towards a rigid
post (capsule, radius 3 mm, axis along y at x = 94 mm, z = -4 mm): its axis is 4 mm
below the insertion path, closer than the 6.5 mm of the two radii, so advancing the tip
(at x = 89 mm at the start) presses the catheter on the post harder and harder while the
controller holds the tip on the line z = 0. The operator's input (a replayed
recording, position mode) advances 3 mm/s for 1 s then retracts at 3 mm/s. The gate's
thresholds (1.5 and 3 mN, summed estimated contact force) are set inside the range that
run reaches.
"""
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.logger import read_log
from catheter_drake.teleop.app import TeleopApp
from catheter_drake.teleop.display import STATUS_PREFIX
from catheter_drake.teleop.gate import GATE_BLOCKED, GATE_WARNING
from catheter_drake.teleop.meshcat_controls import STOP_BUTTON, MeshcatControls
from catheter_drake.teleop.scripted import ConstantSpeed, LogReplay
from catheter_drake.teleop.spec import ForceLimitSpec, TeleopSpec
from catheter_drake.teleop.wsclient import MeshcatPeer, wait_until

ROOT = Path(__file__).resolve().parents[1]
CATHETER = ROOT / "models" / "catheters" / "paper_catheter.yaml"


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat(MeshcatParams(host="localhost"))


@pytest.fixture(scope="module")
def post_scenario(tmp_path_factory):
    d = tmp_path_factory.mktemp("post")
    (d / "env.yaml").write_text(
        "name: post_ahead\ndescription: a rigid post just below the insertion path, ahead of the tip\n"
        "obstacles:\n  - {kind: capsule, a: [0.094, -0.03, -0.004], b: [0.094, 0.03, -0.004], radius: 0.003,"
        " stiffness: null}\n")
    (d / "sc.yaml").write_text(
        f"name: post_ahead\ncatheter: {CATHETER}\nenvironment: env.yaml\nduration: 10.0\n"
        "trajectory: {source: line, start: [0.0, 0.0, 0.0], direction: [1.0, 0.0, 0.0], length: 0.2, window: 0.02}\n"
        "insertion: {kind: constant_speed, speed: 0.0, start: 0.084, stop: 0.084}\n"
        "plant:\n  tracker: {rate: 20.0, latency: 0.0, noise_rms: 0.0, drop_probability: 0.0, seed: 1}\n")
    return load_scenario(d / "sc.yaml")



def test_force_limit_blocks_insertion_until_the_operator_retracts(post_scenario, meshcat, tmp_path):
    forces = ForceLimitSpec(warning=0.0015, limit=0.003, retract_release=1e-3)
    spec = TeleopSpec(mode="position", rate=50.0, max_speed=3e-3, position_deadband=0.0, timeout=0.1, forces=forces)
    t = np.arange(0.0, 3.0, 0.02)
    rec = np.where(t < 1.0, 3e-3 * t, 3e-3 - 3e-3 * (t - 1.0))        # relative insertion, m
    app = TeleopApp(post_scenario, spec, LogReplay(times=t, insertions=rec), meshcat=meshcat, out_dir=tmp_path,
                    print_status=False)
    display = app.built.display
    seen_buttons = set()
    out = app.run(duration=2.6, realtime_rate=0.0,
                  on_chunk=lambda a, tt: seen_buttons.update(meshcat.GetButtonNames()))
    assert out.reason == "duration reached"
    _, s, end = read_log(out.log_path)
    dev = np.array([r["device_request"][0] for r in s])
    req = np.array([r["insertion_request"][0] for r in s])
    meas = np.array([r["measured_insertion"][0] for r in s])
    state = np.array([r["gate_status"][0] for r in s])
    force = np.array([r["gate_status"][1] for r in s])
    blocked = state == GATE_BLOCKED
    assert blocked.any() and end["gate_blocks"] == 1
    k = int(np.argmax(blocked))                       # first logged sample while blocked
    point = s[k]["gate_status"][2]
    # it warned first and blocked at the limit
    assert (state[:k] == GATE_WARNING).any() and force[k] >= forces.limit
    assert np.all(force[:k][state[:k] != GATE_BLOCKED] < forces.limit)
    # while the operator keeps pushing (recording rises to 1 s), nothing advances past the point
    assert rec.max() + 0.084 > point + 0.5e-3         # the operator asked for > 0.5 mm more
    assert np.all(req[blocked] <= point + 1e-12)
    # the device's request does not wind up: it hears of the block one input period after
    # the gate (the logged sample where the gate blocks may hold one more device step,
    # max_speed / rate), and holds at the point from then on
    assert dev[blocked][0] <= point + spec.max_speed / spec.rate + 1e-12
    assert np.all(dev[blocked][1:] <= point + 1e-12)
    assert meas.max() <= point + 1e-5                 # the drive (1 um steps) never went past it
    # released only after retracting retract_release below the point, with the force below the limit
    released = np.flatnonzero(blocked[:-1] & ~blocked[1:])
    assert released.size >= 1
    j = released[0] + 1
    assert req[j] <= point - forces.retract_release + 3e-3 / 20 and force[j] < forces.limit
    assert req[-1] < point - forces.retract_release
    # the operator saw it: levels in order, status text in Meshcat
    levels = [lv for _, lv, _ in display.history]
    assert levels.index("warning") < levels.index("blocked") < len(levels) - 1 - levels[::-1].index("ok")
    assert any(b.startswith(STATUS_PREFIX + "INSERTION BLOCKED") for b in seen_buttons)
    assert not any(b.startswith(STATUS_PREFIX) for b in meshcat.GetButtonNames())   # removed at the end


def test_stop_button_stops_and_writes_the_log(post_scenario, meshcat, tmp_path):
    spec = TeleopSpec(rate_scale=2e-3, timeout=0.25)
    peer = MeshcatPeer(meshcat.ws_url())
    assert wait_until(lambda: meshcat.GetNumActiveConnections() >= 1)
    app = TeleopApp(post_scenario, spec, MeshcatControls(meshcat, spec), meshcat=meshcat, out_dir=tmp_path,
                    print_status=False)
    clicked = []

    def operator(a, t):
        if t >= 0.2 and not clicked:
            clicked.append(t)
            peer.click(STOP_BUTTON)
            assert wait_until(lambda: meshcat.GetButtonClicks(STOP_BUTTON) >= 1)

    out = app.run(duration=5.0, realtime_rate=0.0, on_chunk=operator)
    peer.close()
    assert out.reason.startswith("stop requested by the operator")
    assert out.sim_time_s < 1.0
    header, s, end = read_log(out.log_path)
    assert header["plant"] == "sim" and end["reason"] == out.reason
    assert s[-1]["input_status"][0] == 1.0           # stop latched in the log
    assert STOP_BUTTON not in meshcat.GetButtonNames()


def test_browser_closed_stops(post_scenario, meshcat, tmp_path):
    spec = TeleopSpec(timeout=0.25)
    peer = MeshcatPeer(meshcat.ws_url())
    assert wait_until(lambda: meshcat.GetNumActiveConnections() >= 1)
    app = TeleopApp(post_scenario, spec, ConstantSpeed(0.5), meshcat=meshcat, out_dir=tmp_path,
                    browser_grace=0.2, print_status=False)
    out = app.run(duration=20.0, realtime_rate=0.0,
                  on_chunk=lambda a, t: peer.close() if t >= 0.2 else None)
    assert out.reason == "browser closed"
    assert read_log(out.log_path)[2]["reason"] == "browser closed"


def test_the_loop_runs_with_the_start_heap_frozen(post_scenario, tmp_path):
    """(systems.run.frozen_heap, tests/test_frozen_heap.py) no full garbage collection over
    the ~150 000 objects alive at the start can pause the operator's loop; handed back after."""
    import gc
    app = TeleopApp(post_scenario, TeleopSpec(timeout=0.25), ConstantSpeed(0.5), out_dir=tmp_path, print_status=False)
    frozen = []
    out = app.run(duration=0.3, realtime_rate=0.0, on_chunk=lambda a, t: frozen.append(gc.get_freeze_count()))
    assert out.reason == "duration reached"
    assert frozen and min(frozen) > 10_000, frozen
    assert gc.get_freeze_count() == 0


def test_virtual_bench_starts_and_stops_cleanly(tmp_path):
    pytest.importorskip("catheter_drake.systems.bench")
    sc = load_scenario("tracking_rigid_1p2", {"insertion.start": 0.025})
    spec = TeleopSpec(rate_scale=2e-3, max_speed=3e-3)
    app = TeleopApp(sc, spec, ConstantSpeed(1.0, duration=0.5), plant="bench", out_dir=tmp_path,
                    print_status=False)
    out = app.run(duration=0.8)
    header, s, end = read_log(out.log_path)
    assert header["plant"] == "bench" and end is not None and end["reason"] == out.reason
    assert app.built.bench.drives is None             # emulators closed with the app
    if out.summary["faults"]:
        # a loaded 2-core machine can starve the emulated drives' heartbeats: the session
        # then quick-stops every axis, and the app must stop on it and log it
        assert "hardware fault" in out.reason and end["faults"] == out.summary["faults"]
        pytest.xfail(f"bench fault on a loaded machine (clean stop checked): {out.reason}")
    assert out.reason == "duration reached"
    # 0.5 s at (1 - deadband) / (1 - deadband) * 2 mm/s = 1 mm, then held (25 updates of 20 ms)
    assert s[-1]["insertion_request"][0] == pytest.approx(0.025 + 25 * 0.02 * 2e-3, abs=1e-9)
    assert s[-1]["measured_insertion"][0] == pytest.approx(s[-1]["insertion_request"][0], abs=2e-5)
    assert all(r["safety_fault"][0] == 0.0 for r in s)


def test_console_command_stops_on_ctrl_c(tmp_path):
    cmd = [sys.executable, "-m", "catheter_drake.cli.teleop", "contact_force_rod", "--input", "constant", "--fraction", "0.5",
           "--no-meshcat", "--out", str(tmp_path), "--name", "cli"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            ln = p.stdout.readline()
            lines.append(ln)
            if "Ctrl-C to stop" in ln or not ln:
                break
        assert any("Ctrl-C to stop" in ln for ln in lines), "".join(lines)
        log = tmp_path / "cli.log.jsonl.partial"  # the log's name until the run ends
        assert wait_until(lambda: log.exists() and len(read_log(log)[1]) >= 3, timeout=60)
        p.send_signal(signal.SIGINT)
        rest, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, "".join(lines) + rest
    # a short table (the JSON is in the summary file)
    assert re.search(r"^  stopped\s+Ctrl-C \(SIGINT\)$", rest, re.M), rest
    assert re.search(r"^  time\s+[0-9.]+ s simulated in [0-9.]+ s wall", rest, re.M), rest
    assert "{" not in rest, rest
    assert not (tmp_path / "cli.log.jsonl.partial").exists()
    header, s, end = read_log(tmp_path / "cli.log.jsonl")
    assert end["reason"] == "Ctrl-C (SIGINT)"
    assert json.loads((tmp_path / "cli.summary.json").read_text())["reason"] == "Ctrl-C (SIGINT)"


def test_bad_teleop_file_is_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mode: rate\nforces: {warning: 0.3, limit: 0.2}\n")
    p = subprocess.run([sys.executable, "-m", "catheter_drake.cli.teleop", "contact_force_rod", "--teleop", str(bad),
                        "--no-meshcat", "--input", "constant"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2
    assert f"{bad}: forces.limit = 0.2: must be > warning (0.3 N)" in p.stderr


def test_hardware_plant_with_ports_given_runs_on_the_bench_devices(tmp_path):
    """The ``hardware`` variant opens the devices it is told to: here the virtual bench's
    emulated drives (the device file's CAN channel) and its Aurora pty given as the
    port, as ``catheter-teleop --plant hardware --aurora-port PORT`` would."""
    bench_mod = pytest.importorskip("catheter_drake.systems.bench")
    sc = load_scenario("tracking_rigid_1p2", {"insertion.start": 0.025})
    with bench_mod.VirtualBench(sc) as bench:
        app = TeleopApp(sc, TeleopSpec(), ConstantSpeed(0.0), plant="hardware", out_dir=tmp_path,
                        hardware_overrides={"aurora_port": bench.aurora_port, "devices": "virtual_bench"},
                        print_status=False)
        out = app.run(duration=0.5)
    header, s, end = read_log(out.log_path)
    assert header["plant"] == "hardware" and end["reason"] == out.reason
    if out.summary["faults"]:        # (also during the safe stop after the duration)
        assert "hardware fault" in out.reason
        pytest.xfail(f"bench fault on a loaded machine (clean stop checked): {out.reason}")
    assert out.reason == "duration reached"
    assert any(r["tip_valid"][0] == 1.0 for r in s)            # the Aurora pty was read
    assert s[-1]["measured_insertion"][0] == pytest.approx(0.025, abs=2e-5)


def test_unknown_hardware_override_is_named(post_scenario):
    from catheter_drake.teleop.app import with_hardware
    with pytest.raises(ValueError, match="'port'"):
        with_hardware(post_scenario, port="/dev/ttyUSB0")



def test_axial_friction_is_minus_the_friction_along_the_insertion_axis():
    from catheter_drake.systems.ports import ContactSet
    from catheter_drake.teleop.display import axial_friction
    pts, nrm = np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (2, 1))
    cs = ContactSet(pts, nrm, np.array([0.05, 0.02]), np.array([[-0.010, 0.002, 0.0], [-0.005, 0.0, 0.001]]))
    assert axial_friction(cs, [1.0, 0.0, 0.0]) == pytest.approx(0.015, abs=1e-15)   # resists insertion along +x
    assert axial_friction(cs, [2.0, 0.0, 0.0]) == pytest.approx(0.015, abs=1e-15)   # the axis is normalised
    assert axial_friction(cs, [0.0, 1.0, 0.0]) == pytest.approx(-0.002, abs=1e-15)
    assert axial_friction(ContactSet(pts, nrm, np.array([0.05, 0.02])), [1.0, 0.0, 0.0]) == 0.0  # frictionless


def test_friction_gauge_shows_the_axial_friction_of_a_rough_post(post_scenario, meshcat, tmp_path):
    """The post with Coulomb mu = 0.3 in the simulated robot, the gate and the display on
    its contact forces: while the catheter slides along the post the gauge reads the axial
    friction, which is at most mu times the normal force (the gate's sum), and resists the
    motion (insertion: > 0)."""
    import copy
    from catheter_drake.teleop.display import FRICTION_GAUGE
    sc = copy.deepcopy(post_scenario)
    rough = Path(sc.source).parent / "rough_env.yaml"
    rough.write_text((Path(sc.source).parent / "env.yaml").read_text().replace("stiffness: null}",
                                                                               "stiffness: null, friction: 0.3}"))
    sc.environment = str(rough)
    forces = ForceLimitSpec(warning=0.1, limit=0.2, retract_release=1e-3, source="simulated")
    spec = TeleopSpec(mode="position", rate=50.0, max_speed=3e-3, position_deadband=0.0, timeout=0.1, forces=forces)
    t = np.arange(0.0, 2.0, 0.02)
    app = TeleopApp(sc, spec, LogReplay(times=t, insertions=2e-3 * t), meshcat=meshcat, out_dir=tmp_path,
                    print_status=False)
    seen = []
    out = app.run(duration=1.5, realtime_rate=0.0,
                  on_chunk=lambda a, tt: seen.append((meshcat.GetSliderValue(FRICTION_GAUGE), a.built.display.friction_N,
                                                      a.built.gate.GetOutputPort("gate_status").Eval(
                                                          a.built.gate.GetMyContextFromRoot(a.simulator.get_context()))[1])))
    assert out.reason == "duration reached"
    g = np.array(seen)
    pressed = g[:, 2] > 1e-3
    assert pressed.sum() >= 5, g
    assert np.all(g[pressed, 1] > 0.0) and np.all(g[:, 1] <= 0.3 * g[:, 2] + 1e-9), g
    assert np.abs(g[:, 0] - g[:, 1]).max() <= spec.forces.limit / 1000.0, g     # the gauge, to its step
