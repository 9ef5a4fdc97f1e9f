"""AuroraTracker in a Drake Diagram, fed by the emulator over a real pty."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from catheter_drake.devices.aurora.calibration import RigidCalibration
from catheter_drake.devices.aurora.driver import AuroraDriver
from catheter_drake.devices.aurora.system import AuroraTracker

R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
T = np.array([0.1, 0.0, 0.05])
P1 = np.array([0.01, 0.02, -0.15])  # tool 1 in the tracker frame (m)


def build(aurora_pty, tmp_path, tool_index=0, stale_after_s=0.1):
    emu, srv = aurora_pty(tools=2, pose_source=lambda t: [((0, 0, -0.1), (1, 0, 0, 0), "ok"),
                                                          (P1, (1, 0, 0, 0), "ok")])
    cal_file = tmp_path / "cal.yaml"
    RigidCalibration(R, T).save(cal_file)
    b = DiagramBuilder()
    tr = b.AddSystem(AuroraTracker(lambda: AuroraDriver(srv.port, reply_timeout_s=0.15, break_timeout_s=0.1),
                                   str(cal_file), period_s=0.025, stale_after_s=stale_after_s,
                                   tool_index=tool_index))
    lp, lv = b.AddSystem(VectorLogSink(3)), b.AddSystem(VectorLogSink(1))
    b.Connect(tr.GetOutputPort("tip_position"), lp.get_input_port())
    b.Connect(tr.GetOutputPort("tip_valid"), lv.get_input_port())
    sim = Simulator(b.Build())
    sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    return emu, tr, sim, lp, lv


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
