"""InsertionInput (teleop/input_system.py) driven by the scripted back-ends in a Drake
Simulator: rate and position modes, deadband, scaling, the speed limit, steps, the
insertion range, the gate's limit input (no wind-up), a silent input (no motion, not
the last rate held) and the stop latch.

References are closed forms from the spec (teleop/spec.py): in rate mode, deflection a
gives speed v = (|a| - db) / (1 - db) * rate_scale (sign of a), clipped to max_speed,
applied once per period h = 1 / rate; updates happen at t = 0, h, 2h, ... and
Simulator.AdvanceTo(T) stops before the update due at T, so after AdvanceTo(T) the
request has moved by v * h * round(T / h).
"""
import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from catheter_drake.teleop.device import InsertionDevice
from catheter_drake.teleop.input_system import InsertionInput, shape_rate
from catheter_drake.teleop.scripted import ConstantSpeed, LogReplay, StepProfile, read_insertion_record
from catheter_drake.teleop.spec import TeleopSpec

SPEC = TeleopSpec(rate=50.0, deadband=0.1, rate_scale=2e-3, max_speed=3e-3, step_size=5e-4, timeout=0.1,
                  min_insertion=0.0, max_insertion=0.2)
H = 1.0 / SPEC.rate


def run(device, spec=SPEC, x0=0.05, T=1.0, limit=None):
    b = DiagramBuilder()
    inp = b.AddSystem(InsertionInput(device, spec, x0))
    if limit is not None:
        src = b.AddSystem(ConstantVectorSource([limit]))
        b.Connect(src.get_output_port(), inp.GetInputPort("insertion_limit"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(T)
    c = inp.GetMyContextFromRoot(sim.get_context())
    return inp, sim, c


def n_updates(T):
    return round(T / H)


def test_deadband_shape_closed_form():
    assert shape_rate(0.1, 0.1) == 0.0 and shape_rate(-0.05, 0.1) == 0.0
    assert shape_rate(1.0, 0.1) == 1.0 and shape_rate(-3.0, 0.1) == -1.0
    assert shape_rate(0.55, 0.1) == pytest.approx(0.5)          # (0.55 - 0.1) / 0.9
    assert shape_rate(-0.325, 0.1) == pytest.approx(-0.25)


@pytest.mark.parametrize("a", [0.55, -0.55, 0.05])
def test_rate_mode_speed_is_scaled_deflection(a):
    inp, sim, c = run(ConstantSpeed(a), T=1.0)
    v = math.copysign(max(0.0, abs(a) - 0.1) / 0.9, a) * SPEC.rate_scale
    assert inp.request(c) == pytest.approx(0.05 + v * H * n_updates(1.0), abs=1e-12)
    assert inp.GetOutputPort("input_status").Eval(c)[3] == pytest.approx(v)


def test_speed_limit_caps_rate():
    spec = dataclasses.replace(SPEC, rate_scale=0.01, max_speed=1e-3)
    inp, sim, c = run(ConstantSpeed(1.0), spec, T=1.0)
    assert inp.request(c) == pytest.approx(0.05 + 1e-3 * H * n_updates(1.0), abs=1e-12)


def test_constant_speed_stops_after_its_duration():
    inp, sim, c = run(ConstantSpeed(1.0, start=0.205, duration=0.4), T=1.0)
    # on for updates at t in [0.205, 0.605): 0.22, 0.24, ..., 0.60 = 20 updates at full speed
    assert inp.request(c) == pytest.approx(0.05 + 20 * H * SPEC.rate_scale, abs=1e-12)


def test_steps_are_step_size_each_and_respect_max_speed():
    inp, sim, c = run(StepProfile([(0.1, 3), (0.5, -1)]), T=1.0)
    assert inp.request(c) == pytest.approx(0.05 + 2 * SPEC.step_size, abs=1e-12)
    # 3 steps = 1.5 mm at most 3 mm/s take 0.5 s: not yet there at t = 0.3
    inp, sim, c = run(StepProfile([(0.1, 3)]), T=0.3)
    moved = inp.request(c) - 0.05
    assert moved == pytest.approx(SPEC.max_speed * H * n_updates(0.3 - 0.1), abs=1e-12)


def test_range_limits_and_gate_limit_do_not_wind_up():
    spec = dataclasses.replace(SPEC, max_insertion=0.051)
    inp, sim, c = run(ConstantSpeed(1.0), spec, T=2.0)
    assert inp.request(c) == pytest.approx(0.051, abs=1e-15)
    # gate limit below the range: the request stops at it, and the target is not
    # ahead of it (reversing the input moves back at once)
    inp, sim, c = run(ConstantSpeed(1.0), SPEC, T=2.0, limit=0.0505)
    assert inp.request(c) == pytest.approx(0.0505, abs=1e-15)
    x = c.get_discrete_state(0).get_value()
    assert x[1] == pytest.approx(0.0505, abs=1e-15)


def test_request_above_limit_is_held_when_no_motion():
    # a silent input never moves, even if the request is above the limit
    dev = LogReplay(times=[0.0], insertions=[0.0], time_offset=-1.0)   # one record 1 s ago, then silence
    spec = dataclasses.replace(SPEC, mode="position")
    inp, sim, c = run(dev, spec, x0=0.06, T=1.0, limit=0.055)
    assert inp.request(c) == 0.06


def test_position_mode_clutch_follows_relative_motion_at_max_speed():
    spec = dataclasses.replace(SPEC, mode="position", position_deadband=0.0)
    # the recorded handle moves 0 -> 2 mm over 1 s; the request starts at 50 mm
    dev = LogReplay(times=np.arange(0, 1.001, 0.02), insertions=np.linspace(0.0, 0.002, 51))
    inp, sim, c = run(dev, spec, x0=0.05, T=1.0)
    assert inp.request(c) == pytest.approx(0.05 + 0.002 * 0.98, abs=1e-9)   # last update at 0.98 s
    # a jump of 10 mm in the device is followed at max_speed, not at once
    t = np.arange(0.0, 2.0, 0.02)
    dev = LogReplay(times=t, insertions=np.where(t > 0.51, 0.01, 0.0))
    inp, sim, c = run(dev, spec, x0=0.05, T=1.0)
    moved = inp.request(c) - 0.05
    assert moved == pytest.approx(SPEC.max_speed * H * n_updates(1.0 - 0.52), abs=1e-12)


def test_position_deadband_ignores_small_changes():
    spec = dataclasses.replace(SPEC, mode="position", position_deadband=1e-4)
    dev = LogReplay(times=np.arange(0, 1.001, 0.02), insertions=np.full(51, 5e-5))
    dev.x[10:] = 9e-5                                        # below the deadband from the start value
    inp, sim, c = run(dev, spec, x0=0.05, T=1.0)
    assert inp.request(c) == 0.05


def test_silent_replay_holds_instead_of_keeping_the_rate():
    """A recorded input that stops reporting (a 0.3 s gap, timeout 0.1 s) holds the
    insertion during the gap, and resumes relative to where it held (clutch)."""
    spec = dataclasses.replace(SPEC, mode="position", position_deadband=0.0)
    t = np.r_[np.arange(0, 0.5, 0.02), np.arange(0.8, 1.5, 0.02)]
    dev = LogReplay(times=t, insertions=1e-3 * t)            # 1 mm/s recorded motion
    b = DiagramBuilder()
    inp = b.AddSystem(InsertionInput(dev, spec, 0.05))
    sim = Simulator(b.Build())
    req = []
    for T in np.arange(0.0, 1.5, 0.02):
        sim.AdvanceTo(T)
        req.append(inp.request(inp.GetMyContextFromRoot(sim.get_context())))
    req = np.array(req)
    ts = np.arange(0.0, 1.5, 0.02)
    gap = (ts > 0.48 + spec.timeout + 0.021) & (ts < 0.8)
    assert gap.sum() >= 8
    assert np.ptp(req[gap]) == 0.0                           # no motion while silent
    moving = np.diff(req[ts >= 0.9]) / 0.02
    assert np.allclose(moving, 1e-3, atol=1e-9)              # resumed at the recorded speed


def test_stop_latches_and_halt_holds():
    class Stopper(ConstantSpeed):
        def poll(self, t):
            r = super().poll(t)
            r.stop = abs(t - 0.5) < 1e-9
            return r

    inp, sim, c = run(Stopper(1.0), T=1.0)
    assert inp.stop_requested(c)
    # moved for updates at t < 0.5 only (0, 0.02, ..., 0.48: 25 updates)
    assert inp.request(c) == pytest.approx(0.05 + 25 * H * SPEC.rate_scale, abs=1e-12)
    inp, sim, c = run(ConstantSpeed(1.0), T=0.2)
    x = inp.request(c)
    inp.halt(c)
    sim.AdvanceTo(1.0)
    assert inp.request(c) == x and inp.stop_requested(c)


def test_replay_reads_run_logs_and_text(tmp_path):
    log = tmp_path / "run.log.jsonl"
    log.write_text('{"kind":"header"}\n{"t":0.0,"insertion_request":[0.01]}\n{"t":0.05,"insertion_request":[0.011]}\n'
                   '{"t":0.1,"insertion_req')                 # cut by a kill mid-write
    t, x = read_insertion_record(log)
    assert t.tolist() == [0.0, 0.05] and x.tolist() == [0.01, 0.011]
    txt = tmp_path / "rec.csv"
    txt.write_text("# t, insertion\n0.0, 0.02\n0.1 0.021\n")
    assert read_insertion_record(txt)[1].tolist() == [0.02, 0.021]
    txt.write_text("0.0, 0.02\n0.1, nope\n")
    with pytest.raises(Exception, match="line 2"):
        read_insertion_record(txt)
    txt.write_text("0.1, 0.02\n0.1, 0.03\n")
    with pytest.raises(Exception, match="times must increase"):
        read_insertion_record(txt)


class Scripted(InsertionDevice):
    """An input whose reading at each poll is ``fn(t)`` (simulation clock), alive throughout."""

    modes = ("rate", "position")
    channel_info = "scripted readings"

    def __init__(self, fn):
        self.fn = fn

    def clock(self, sim_time):
        return sim_time

    def poll(self, sim_time):
        return self.fn(sim_time)


def _reading(t, **kw):
    from catheter_drake.teleop.device import Reading
    return Reading(stamp=t, **kw)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rate_is_rejected_held_and_counted(bad, caplog):
    # full deflection for 0.2 s, a bad reading for 0.2 s, then half deflection again
    a_ok = 0.55
    fn = lambda t: _reading(t, rate=(1.0 if t < 0.195 else bad if t < 0.395 else a_ok))
    with caplog.at_level("WARNING"):
        inp, sim, c = run(Scripted(fn), T=1.0)
    v1 = min(SPEC.rate_scale, SPEC.max_speed)                 # full deflection
    v2 = (a_ok - 0.1) / 0.9 * SPEC.rate_scale
    # updates at 0, h, ..., 0.18 (10) at v1; 0.20 ... 0.38 (10) held; 0.40 ... 0.98 (30) at v2
    assert inp.request(c) == pytest.approx(0.05 + 10 * H * v1 + 30 * H * v2, abs=1e-12)
    assert inp.rejected["non_finite"] == 10
    assert sum("non-finite rate" in r.getMessage() for r in caplog.records) == 1   # one warning per run of them


def test_non_finite_position_from_a_replay_file_is_rejected(tmp_path):
    # the replay back-end's float() reads "inf" and "nan"
    f = tmp_path / "rec.txt"
    f.write_text("0 0.050\n0.3 0.050\n0.31 inf\n0.5 inf\n0.51 0.052\n1.5 0.052\n")
    spec = dataclasses.replace(SPEC, mode="position")
    inp, sim, c = run(LogReplay(f), spec, x0=0.05, T=1.0)
    assert inp.rejected["non_finite"] > 0
    assert math.isfinite(inp.request(c)) and inp.request(c) == pytest.approx(0.05, abs=1e-12)
    # re-clutched on the first good reading after the bad ones: no move toward the limit


def test_position_glitch_does_not_command_a_jump():
    """An encoder spike of +120 mm for one sample, then a real step of the handle's zero
    (a re-plugged encoder): neither moves the target; motion after them is followed."""
    spec = dataclasses.replace(SPEC, mode="position")

    def pos(t):
        if abs(t - 0.30) < 1e-9:
            return 0.120 + 0.001                              # one glitched sample
        if t < 0.5:
            return 0.001
        if t < 0.7:
            return 0.080                                      # the device's zero jumped
        return 0.080 + 0.002                                  # then the operator moves 2 mm
    inp, sim, c = run(Scripted(lambda t: _reading(t, position=pos(t))), spec, x0=0.05, T=1.8)   # 2 mm at 3 mm/s
    assert inp.rejected["position_jump"] == 2
    assert inp.request(c) == pytest.approx(0.05 + 0.002, abs=1e-9)
