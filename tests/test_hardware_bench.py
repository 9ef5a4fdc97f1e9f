"""System-level tests of the hardware plant on the virtual bench (issue 6).

The bench (catheter_drake.systems.bench) runs the emulated CiA 402 drives, the emulated
Aurora on a pty and the scenario's simulated robot in real time; the hardware station
opens them like real devices. Runs are short (about 1-3 s simulated, paced to real
time); the whole module takes about 60 s.

Scenario: models/scenarios/tracking_rigid_1p2.yaml (rigid S-tube, 1.2 mm/s, K_P 0.2,
mismatched robot, tracker noise 0.3 mm RMS) started at insertion 25 mm: the tip is 10 mm
into the first R = 60 mm arc while the catheter is still straight, so the robot starts
sqrt(10^2 + 60^2) - 60 = 0.83 mm off the centreline and must bend onto it.
"""
import json
import math

import numpy as np
import pytest
from pydrake.systems.framework import LeafSystem

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.bench import VirtualBench
from catheter_drake.systems.hardware import FAULT_CODES, FELL_BEHIND, hardware_session
from catheter_drake.systems.logger import read_log
from catheter_drake.systems.ports import PLANT_INPUTS, PLANT_OUTPUTS, check_ports
from catheter_drake.systems.run import run_hardware, run_scenario
from catheter_drake.systems.station import make_plant

START = 0.025


def _scenario(**extra):
    return load_scenario("tracking_rigid_1p2", {"insertion.start": START, **extra})


def test_hardware_plant_has_the_shared_ports_and_limits_commands():
    sc = _scenario()
    with VirtualBench(sc) as bench:
        plant = make_plant(bench.scenario_for(), hardware=True)
        try:
            check_ports(plant, PLANT_INPUTS, PLANT_OUTPUTS, "hardware plant")
            check_ports(make_plant(sc), PLANT_INPUTS, PLANT_OUTPUTS, "simulated plant")
            drives = plant.GetSubsystemByName("hardware_drives")
            lim = hardware_session(plant).devices.limits
            # range: clipped to the device file's limits; rate: max_speed * period per update
            x = np.array([0, 0, 0, 0, 0.02])
            y = drives.limit(x, np.array([0.05, -0.05, 1e-6, 0.0, 0.5]))
            dc, di = lim.cable_max_speed * drives.period, lim.insertion_max_speed * drives.period
            np.testing.assert_allclose(y, [dc, -dc, 1e-6, 0.0, 0.02 + di])
            z = x.copy()
            for _ in range(10_000):
                z = drives.limit(z, np.array([0.05, -0.05, 0, 0, 0.5]))
            np.testing.assert_allclose(z, [lim.cable_max, lim.cable_min, 0, 0, lim.insertion_max])
            # the drives' measured positions are the bench's power-up pose (insertion 25 mm)
            ctx = plant.CreateDefaultContext()
            assert plant.GetOutputPort("measured_insertion").Eval(ctx)[0] == pytest.approx(START, abs=1e-6)
        finally:
            hardware_session(plant).close()


def test_same_controller_same_scenario_on_both_plants(tmp_path):
    """Both plants reach and follow the trajectory; their error figures agree.

    Tolerance. After the first second both runs are in the noise-driven regime of the
    incremental PD (see tests/test_systems_closed_loop.py): per axis the stationary true
    error has sigma_n sqrt(K_P / (2 - K_P)) = 0.17 mm x 0.333 = 0.058 mm, so the mean of
    the bending-plane (2D) error norm is about sqrt(pi/2) x 0.058 = 0.072 mm. Both runs
    see the same noise level (the bench's Aurora adds the scenario's noise), the same
    mismatch and the same gains; they differ in stepper resolution (10 um vs 2 um of
    cable), tracker timing (20 Hz model with 50 ms latency vs a 40 Hz device polled in
    wall time) and the bench robot's 50 Hz update. Over 40 correlated samples the mean
    scatters by about +-30 % (2 sigma), i.e. +-0.03 mm; we allow 0.1 mm between the two
    means and 0.25 mm (3.5x the expected mean) for each, far below the 0.83 mm start.
    """
    T = 3.0
    sc = _scenario()
    with VirtualBench(sc) as bench:
        hw = run_hardware(bench.scenario_for(), tmp_path / "hw", duration=T, truth=bench.truth_system())
        assert bench.step_failures == 0
        max_lag = bench.scenario_for().hardware.max_lag
    _, samples, end = read_log(hw["log_path"])
    tip0 = np.array(samples[0]["sim_tip_position"])
    # the robot starts straight, 0.83 mm off the arc (closed form in the module doc)
    assert abs(np.linalg.norm(tip0[[0, 2]] - [0.020, -0.060]) - 0.060) == pytest.approx(0.00083, abs=1e-4)
    # the run measured itself: summary, end record and the log's last sample agree
    assert end["deadline_overruns"] == hw["deadline_overruns"] == samples[-1]["deadline_status"][1] \
        or samples[-1]["t"] < T - 0.1
    assert set(hw["deadlines"]) == {"fe_loop", "robot_loop", "drives"}
    if hw["worst_lateness_s"] > max_lag:
        # The PC did not keep up (the bench runs in wall time; on a loaded machine the
        # controller falls behind): that must be reported and stop the axes, not pass as
        # tracking. Reported: overruns and the lateness in the summary and the log; stopped:
        # the fell_behind fault, latched in safety_fault.
        assert hw["deadlines"]["fe_loop"]["overruns"] > 0
        falls = [f for f in hw["faults"] if f["kind"] == FELL_BEHIND]
        assert falls and hw["faults"][0]["kind"] == FELL_BEHIND, hw["faults"]
        assert samples[-1]["safety_fault"] == [1.0, float(FAULT_CODES[FELL_BEHIND])]
        assert max(r["deadline_status"][2] for r in samples) > max_lag
        return
    # kept up with real time: the tracking figures are those of the simulated plant
    sim = run_scenario(sc, tmp_path / "sim", duration=T, progress=False).summary
    for s in (sim, hw):
        assert s["true"]["mean_error_mm"] < 0.25 and s["true"]["max_error_mm"] < 0.5, s["true"]
        assert s["fe_failures"] == 0
    assert abs(sim["true"]["mean_error_mm"] - hw["true"]["mean_error_mm"]) < 0.1, (sim["true"], hw["true"])
    assert hw["faults"] == [] and end is not None
    assert all(r["safety_fault"] == [0.0, 0.0] for r in samples)


class GlitchingInsertion(LeafSystem):
    """The operator's insertion device (the scenario's constant-speed request) that emits
    NaN from ``t_glitch`` on: the controller's FE loop fails on it (fe_status counts)."""

    def __init__(self, spec, t_glitch):
        super().__init__()
        self.DeclareVectorOutputPort("insertion_request", 1, lambda c, o: o.SetFromVector(
            [spec.value(c.get_time()) if c.get_time() < t_glitch else math.nan]))


FAULTS = {  # name -> (expected session fault source, expected kind)
    "emcy": ("drives", "emcy"),
    "heartbeat_loss": ("drives", "heartbeat_lost"),
    "bus_silent": ("drives", "bus_silent"),
    "tracker_invalid": ("tracker_invalid", "tracker_invalid"),
    "solver_failure": ("solver_failure", "solver_failure"),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_fault_stops_all_axes_and_holds(tmp_path, fault):
    """Inject one fault at t = 0.5 s of a 1.5 s run: every drive is in quick stop (or its
    own fault reaction) within 100 ms of the fault on the drives' clock, stands still,
    no set-point is accepted afterwards although the controller keeps commanding, and
    the fault is in the fault log and in the run log's safety_fault column."""
    sc = _scenario(**{"insertion.speed": 2.0e-3})
    t_inj = 0.5
    injected = {}
    with VirtualBench(sc) as bench:
        def on_step(sim, session):
            if "t" in injected or sim.get_context().get_time() < t_inj - 1e-9:
                return
            if fault == "emcy":
                injected["t"] = bench.inject_drive("emcy", "cable_3", 0x5530)
            elif fault == "heartbeat_loss":
                injected["t"] = bench.inject_drive("heartbeat_loss", "cable_2")
            elif fault == "bus_silent":
                injected["t"] = bench.inject_drive("bus_silent", None)
            elif fault == "tracker_invalid":
                injected["t"] = bench.inject_tracker("missing")
            else:
                injected["t"] = None
        src = GlitchingInsertion(sc.insertion, t_inj) if fault == "solver_failure" else None
        hw = run_hardware(bench.scenario_for(), tmp_path, duration=1.5, truth=bench.truth_system(),
                          insertion_source=src, on_step=on_step, step=0.05)
        source, kind = FAULTS[fault]
        # how long after the injection its own detection may take (tracker: the allowance)
        allowance = {"tracker_invalid": bench.scenario_for().hardware.tracker_invalid_timeout + 0.03}.get(fault, 0.1)
        first_fault = hw["faults"][0] if hw["faults"] else None
        if first_fault and (first_fault["source"], first_fault["kind"]) != (source, kind) and (
                first_fault["kind"] == FELL_BEHIND or first_fault["kind"] == "tracker_invalid") and (
                injected.get("t") is None or first_fault["t"] < injected["t"] + allowance):
            # the loaded PC fell behind real time, or starved the emulated tracker into
            # missing frames, before the injected fault was due to be seen: stopped for that
            # (reported, every axis quick-stopped within 100 ms), which is what this run means
            rep = bench.stop_report(hw["faults"][0]["t"])
            assert set(rep.t_stop_cmd) == {a.name for a in bench.axes.axes} and rep.worst_stop < 0.100, rep
            assert all(v == 0.0 for v in rep.moved_after_still.values()), rep
            return
        faults = [f for f in hw["faults"] if f["source"] == source and f["kind"] == kind]
        assert faults, (injected, hw["faults"])
        if fault in ("tracker_invalid", "solver_failure"):
            t_fault = faults[0]["t"]           # allowance ran out / failed step seen
            if fault == "tracker_invalid":
                allowed = bench.scenario_for().hardware.tracker_invalid_timeout
                assert faults[0]["t"] - injected["t"] <= allowed + 0.03 + 1e-9    # <= one 40 Hz frame
        else:
            t_fault = injected["t"]
        first = min(f["t"] for f in hw["faults"])
        assert first >= t_fault - 0.03 or fault == "solver_failure"   # no earlier, unrelated fault
        rep = bench.stop_report(min(t_fault, first))
        assert set(rep.t_stop_cmd) == {a.name for a in bench.axes.axes}, rep
        assert rep.worst_stop < 0.100, rep
        # held: nothing moved once every drive stood still, and no set-point after the stop
        assert all(v == 0.0 for v in rep.moved_after_still.values()), rep
        t_stopped = rep.t_fault + rep.worst_stop
        assert sum(len(bench.drives.events_of("set_point", a.node_id, after=t_stopped))
                   for a in bench.axes.axes) == 0
    _, samples, end = read_log(hw["log_path"])
    code = FAULT_CODES[source if source != "drives" else "drives"]
    assert samples[-1]["safety_fault"] == [1.0, float(FAULT_CODES[hw["faults"][0]["source"]])]
    assert any(r["safety_fault"][1] == code for r in samples) or hw["faults"][0]["source"] != source
    lines = [json.loads(x) for x in open(hw["log_path"].replace(".log.jsonl", ".faults.jsonl"))]
    assert any(r["source"] == source and r["kind"] == kind for r in lines)
    assert any(f["kind"] == kind for f in end["faults"])


class BusyPC(LeafSystem):
    """The scenario's insertion request, from a block that also takes ``busy_s`` of wall
    time at every ``period`` from ``t_busy`` on (the PC is busy elsewhere)."""

    def __init__(self, spec, t_busy, period=0.01, busy_s=0.03):
        super().__init__()
        import time as _time
        self.DeclareVectorOutputPort("insertion_request", 1, lambda c, o: o.SetFromVector([spec.value(c.get_time())]))
        self.DeclarePeriodicPublishEvent(period, 0.0, lambda c: _time.sleep(busy_s) if c.get_time() >= t_busy
                                         else None)


def test_falling_behind_real_time_is_measured_reported_and_stops_the_axes(tmp_path):
    """From t = 0.5 s the loop needs 3x real time: its lateness grows by 20 ms per 10 ms
    step, past max_lag (0.25 s) about 0.13 s of simulated time later. The monitor counts the
    overruns of each loop, the summary and the log carry them, and the fell_behind fault
    stops every axis within 100 ms (drives' clock) and holds."""
    sc = _scenario()
    with VirtualBench(sc) as bench:
        hw = run_hardware(bench.scenario_for(max_lag=0.25), tmp_path, duration=1.0, truth=bench.truth_system(),
                          insertion_source=BusyPC(sc.insertion, 0.5), step=0.05)
        falls = [f for f in hw["faults"] if f["kind"] == FELL_BEHIND]
        assert falls and "behind real time" in falls[0]["detail"], hw["faults"]
        rep = bench.stop_report(min(f["t"] for f in hw["faults"]))   # (a loaded PC may trip on timing first)
        assert set(rep.t_stop_cmd) == {a.name for a in bench.axes.axes} and rep.worst_stop < 0.100, rep
        assert all(v == 0.0 for v in rep.moved_after_still.values()), rep
    for name in ("fe_loop", "robot_loop", "drives"):
        d = hw["deadlines"][name]
        assert d["overruns"] > 0 and d["worst_lateness_s"] > 0.25, (name, d)
    assert hw["worst_lateness_s"] > 0.25 and hw["deadline_overruns"] > 0
    _, samples, end = read_log(hw["log_path"])
    assert end["worst_lateness_s"] == pytest.approx(hw["worst_lateness_s"])
    late = [r for r in samples if r["deadline_status"][0] > 0.25]
    assert late and all(r["safety_fault"][0] == 1.0 for r in late[1:])      # stopped from then on


def test_start_resets_a_drive_left_in_fault_by_an_earlier_run(tmp_path):
    """A drive still in FAULT (here: an EMCY before the run) is reset by the operator's
    start; the run then tracks without faults."""
    sc = _scenario()
    with VirtualBench(sc) as bench:
        bench.inject_drive("emcy", "cable_2", 0x5530)
        d2 = bench.drives.drives[2]
        import time as _time
        t_end = _time.monotonic() + 1.0
        while d2.state.value != "FAULT" and _time.monotonic() < t_end:
            _time.sleep(0.01)
        assert d2.state.value == "FAULT"
        seen = set()
        hw = run_hardware(bench.scenario_for(), tmp_path, duration=0.3, truth=bench.truth_system(),
                          on_step=lambda sim, session: seen.add(d2.state.value), step=0.05)
        kinds = [f["kind"] for f in hw["faults"]]
        assert kinds[:2] == ["drive_fault", "start_acknowledged"], hw["faults"]   # seen at open, reset at start
        assert "OPERATION ENABLED" in seen, (seen, hw["faults"])             # enabled after the reset


def test_a_hardware_run_that_cannot_start_keeps_the_previous_files(tmp_path):
    """The log and fault log of the last good run survive a re-run that fails before it
    starts (here: its device file does not exist); a run writes under temporary names and
    renames at the end."""
    import dataclasses
    from catheter_drake.systems.hardware_spec import HardwareSpec
    sc = _scenario()
    log = tmp_path / f"{sc.name}.log.jsonl"
    faults = tmp_path / f"{sc.name}.faults.jsonl"
    log.write_text('{"previous": true}\n')
    faults.write_text('{"previous": true}\n')
    bad = dataclasses.replace(sc, hardware=HardwareSpec(devices=str(tmp_path / "no_such_devices.yaml")))
    with pytest.raises(Exception, match="no_such_devices"):
        run_hardware(bad, tmp_path, duration=0.1)
    assert log.read_text() == '{"previous": true}\n'
    assert faults.read_text() == '{"previous": true}\n'
