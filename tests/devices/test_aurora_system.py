"""AuroraTracker in a Drake Diagram, fed by the emulator over a real pty."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from catheter_drake.devices.aurora.calibration import RigidCalibration
from catheter_drake.devices.aurora.driver import DEFAULT_TIMEOUTS, AuroraDriver
from catheter_drake.devices.aurora.system import AuroraTracker

FAST_TIMEOUTS = {**{k: 0.15 for k in DEFAULT_TIMEOUTS}, "break": 0.1, "comm_settle": 0.02}  # emulator answers at once

R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
T = np.array([0.1, 0.0, 0.05])
P1 = np.array([0.01, 0.02, -0.15])  # tool 1 in the tracker frame (m)


def build(aurora_pty, tmp_path, tool_index=0, stale_after_s=0.1):
    emu, srv = aurora_pty(tools=2, pose_source=lambda t: [((0, 0, -0.1), (1, 0, 0, 0), "ok"),
                                                          (P1, (1, 0, 0, 0), "ok")])
    cal_file = tmp_path / "cal.yaml"
    RigidCalibration(R, T).save(cal_file)
    tr, sim, lp, lv = _wire(AuroraTracker(lambda: AuroraDriver(srv.port, timeouts=FAST_TIMEOUTS),
                                          str(cal_file), period_s=0.025, stale_after_s=stale_after_s,
                                          tool_index=tool_index))
    return emu, tr, sim, lp, lv


def _wire(tracker):
    """The tracker in a Diagram with log sinks on both outputs, initialised, paced to real time."""
    b = DiagramBuilder()
    tr = b.AddSystem(tracker)
    lp, lv = b.AddSystem(VectorLogSink(3)), b.AddSystem(VectorLogSink(1))
    b.Connect(tr.GetOutputPort("tip_position"), lp.get_input_port())
    b.Connect(tr.GetOutputPort("tip_valid"), lv.get_input_port())
    sim = Simulator(b.Build())
    sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    return tr, sim, lp, lv


@pytest.fixture
def closing():
    trackers = []
    yield trackers.append
    for tr in trackers:
        tr.driver.close()


def test_latches_calibrated_tip_and_flags_faults(aurora_pty, tmp_path, closing):
    emu, tr, sim, lp, lv = build(aurora_pty, tmp_path, tool_index=1)
    closing(tr)
    ctx = sim.get_context()
    sim.AdvanceTo(0.3)
    pos = lp.FindLog(ctx).data()[:, -1]
    assert pos == pytest.approx(R @ P1 + T, abs=1e-5)  # world frame, m, calibration from the file
    assert lv.FindLog(ctx).data()[0, -1] == 1.0
    x = tr.GetMyContextFromRoot(ctx).get_discrete_state(0).get_value()
    assert x[5] > 0  # device frame number latched

    emu.faults.tool_status = {1: "missing"}
    sim.AdvanceTo(0.5)
    assert lv.FindLog(ctx).data()[0, -1] == 0.0
    assert lp.FindLog(ctx).data()[:, -1] == pytest.approx(R @ P1 + T, abs=1e-5)  # last good value held

    emu.faults.tool_status = {1: "out_of_volume"}
    sim.AdvanceTo(0.7)
    assert lv.FindLog(ctx).data()[0, -1] == 0.0

    emu.faults.tool_status = {}
    sim.AdvanceTo(0.9)
    assert lv.FindLog(ctx).data()[0, -1] == 1.0

    emu.faults.mute = True  # no more samples: they go stale
    sim.AdvanceTo(1.2)
    assert lv.FindLog(ctx).data()[0, -1] == 0.0


def test_ports_and_bad_arguments(aurora_pty, tmp_path, closing):
    emu, tr, sim, lp, lv = build(aurora_pty, tmp_path, tool_index=0)
    closing(tr)
    assert tr.GetOutputPort("tip_position").size() == 3
    assert tr.GetOutputPort("tip_valid").size() == 1
    assert tr.num_input_ports() == 0
    with pytest.raises(ValueError):
        AuroraTracker(tr.driver, None, period_s=0.0)
    bad = AuroraTracker(tr.driver, None, tool_index=5)
    with pytest.raises(IndexError, match="tool_index 5"):
        bad.handle()


def test_holds_last_good_tip_and_rejects_non_finite_and_faulted_samples(aurora_pty, tmp_path, closing, caplog):
    """tip_position moves only with a usable sample: an out-of-volume pose (reported under
    reply option 0x0800), a NaN transform (BX carries float32 NaN) and a frame whose system
    status flags a hardware failure all give tip_valid 0 with the last good tip held."""
    from catheter_drake.devices.aurora import protocol as P
    src = {"p": P1, "status": "ok"}
    emu, srv = aurora_pty(tools=1, pose_source=lambda t: [(src["p"], (1, 0, 0, 0), src["status"])])
    tr, sim, lp, lv = _wire(AuroraTracker(AuroraDriver(srv.port, binary=True, timeouts=FAST_TIMEOUTS), RigidCalibration(R, T),
                                          period_s=0.025, stale_after_s=0.1))
    closing(tr)
    ctx = sim.get_context()
    last = lambda: (lp.FindLog(ctx).data()[:, -1], lv.FindLog(ctx).data()[0, -1])
    good = R @ P1 + T
    sim.AdvanceTo(0.3)
    pos, valid = last()
    assert valid == 1.0 and pos == pytest.approx(good, abs=1e-5)

    src.update(p=P1 + np.array([0.05, 0.0, 0.0]), status="out_of_volume")
    sim.AdvanceTo(0.5)
    pos, valid = last()
    assert valid == 0.0 and pos == pytest.approx(good, abs=1e-5)
    assert "out of the characterised volume" in tr.invalid_reason

    src.update(p=np.array([np.nan, 0.02, -0.15]), status="ok")
    sim.AdvanceTo(0.7)
    pos, valid = last()
    assert tr.driver.latest().status == P.VALID and np.isnan(tr.driver.latest().position_m[0])
    assert valid == 0.0 and pos == pytest.approx(good, abs=1e-5)
    assert tr.invalid_reason == "non-finite transform"

    P2 = P1 + np.array([0.002, 0.0, 0.0])
    src.update(p=P2)
    sim.AdvanceTo(0.9)
    pos, valid = last()
    assert valid == 1.0 and pos == pytest.approx(R @ P2 + T, abs=1e-5)

    with caplog.at_level("WARNING"):
        emu.faults.system_status = P.SYS_HARDWARE_FAILURE
        sim.AdvanceTo(1.1)
    pos, valid = last()
    assert valid == 0.0 and pos == pytest.approx(R @ P2 + T, abs=1e-5)
    assert "hardware failure" in tr.invalid_reason
    assert tr.driver.system_status == P.SYS_HARDWARE_FAILURE
    assert any("hardware failure" in r.getMessage() for r in caplog.records)
