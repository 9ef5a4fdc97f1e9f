"""Plant variants and their pieces: shared port declaration, stepper drives against the
closed-form step/rate limits, tracker statistics against the configured noise/drop rate."""
import inspect

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Sine

from catheter_drake.scenario import load_scenario
from catheter_drake.systems import station as station_mod
from catheter_drake.systems.controller import make_controller
from catheter_drake.systems.plant import StepperDrives, TrackerModel
from catheter_drake.systems.ports import export_plant_ports
from catheter_drake.systems.station import make_plant
from catheter_drake.systems.ports import (CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, PLANT_INPUTS, PLANT_OUTPUTS,
                                          check_ports, port_names)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("tracking_rigid_1p2")


def test_simulated_plant_has_exactly_the_shared_ports(scenario):
    p = make_plant(scenario, hardware=False)
    check_ports(p, PLANT_INPUTS, PLANT_OUTPUTS, "simulated plant")
    assert port_names(p) == (list(PLANT_INPUTS), list(PLANT_OUTPUTS))


def test_hardware_variant_uses_the_same_declaration(scenario):
    # both variants go through add_plant + export_plant_ports, which accept nothing but the
    # shared declaration (test below); building the hardware variant needs the devices or
    # their emulators (issue 6's tests), so here only the shared path is checked
    src = inspect.getsource(station_mod.make_plant)
    assert "export_plant_ports" in src and "add_plant(builder, scenario, hardware)" in src
    assert "hardware" in inspect.getsource(station_mod.add_plant)


def test_export_rejects_other_port_lists(scenario):
    b = DiagramBuilder()
    ports = station_mod.add_plant(b, scenario)
    ports.outputs["extra"] = ports.extras["sim_tip_position"]
    with pytest.raises(ValueError, match="shared declaration"):
        export_plant_ports(b, ports)


def test_controller_block_ports(scenario):
    c = make_controller(scenario)
    ins, outs = port_names(c)
    assert ins == list(CONTROLLER_INPUTS)
    assert outs[:len(CONTROLLER_OUTPUTS)] == list(CONTROLLER_OUTPUTS)
    for name, n in CONTROLLER_OUTPUTS.items():
        if n is not None:
            assert c.GetOutputPort(name).size() == n


def _run_drives(cmd, h, step, vmax, T):
    b = DiagramBuilder()
    d = b.AddSystem(StepperDrives(h, step, vmax, step, vmax, 0.0, 4))
    src = b.AddSystem(ConstantVectorSource(np.asarray(cmd[:4], float)))
    srci = b.AddSystem(ConstantVectorSource(np.asarray(cmd[4:], float)))
    b.Connect(src.get_output_port(), d.GetInputPort("cable_displacement"))
    b.Connect(srci.get_output_port(), d.GetInputPort("insertion"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(T)
    ctx = d.GetMyContextFromRoot(sim.get_context())
    return np.concatenate([d.GetOutputPort("cable_displacement").Eval(ctx), d.GetOutputPort("insertion").Eval(ctx)])


def test_stepper_drives_quantise_and_rate_limit():
    h, step, vmax = 0.005, 1e-5, 2e-3   # 2 mm/s = 0.4 steps... per period: 1e-5 m = 1 step
    cmd = [3.3333e-4, -1.23456e-3, 0.0, 3e-3, 5e-4]
    # long enough to arrive: the position is the command rounded to whole steps
    x = _run_drives(cmd, h, step, vmax, 2.0)
    np.testing.assert_allclose(x, np.round(np.array(cmd) / step) * step, atol=1e-12)
    # rate limit: floor(vmax h / step) = 1 step per period; after k periods (one step per event)
    T = 0.1
    k = int(round(T / h))  # events at 0, h, ..., T - h (the one at T is not yet processed)
    x = _run_drives(cmd, h, step, vmax, T)
    expect = np.sign(cmd) * np.minimum(np.abs(np.round(np.array(cmd) / step)), k) * step
    np.testing.assert_allclose(x, expect, atol=1e-12)


def test_tracker_noise_rms_latency_and_drops():
    rate, rms, p_drop, lat = 40.0, 3e-4, 0.1, 0.05
    b = DiagramBuilder()
    tr = b.AddSystem(TrackerModel(rate, lat, rms, p_drop, seed=7))
    # a tip moving at constant speed: the delayed sample lags by latency * speed
    v = 1e-3
    from pydrake.systems.framework import LeafSystem

    class Ramp(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("x", 3, lambda c, o: o.SetFromVector([v * c.get_time(), 0.0, 0.0]))

    r = b.AddSystem(Ramp())
    b.Connect(r.get_output_port(), tr.GetInputPort("true_tip_position"))
    sim = Simulator(b.Build())
    ctx = tr.GetMyContextFromRoot(sim.get_context())
    xs, valid = [], []
    n = 4000
    for k in range(1, n + 1):
        sim.AdvanceTo((k - 1) / rate + 0.5 / rate)   # between the k-th and (k+1)-th frame
        xs.append(np.array(tr.GetOutputPort("tip_position").Eval(ctx)))
        valid.append(tr.GetOutputPort("tip_valid").Eval(ctx)[0])
    xs, valid = np.array(xs), np.array(valid) > 0.5
    t_frame = np.arange(n) / rate
    delay = round(lat * rate) / rate
    ok = valid & (t_frame >= delay)
    err = xs[ok] - np.column_stack([v * (t_frame[ok] - delay), np.zeros(ok.sum()), np.zeros(ok.sum())])
    rms_meas = np.sqrt(np.mean(np.sum(err ** 2, axis=1)))
    # chi-square: the 3D RMS of ~3600 samples is within 3 % of its expectation
    assert rms_meas == pytest.approx(rms, rel=0.03)
    drop = 1.0 - valid[t_frame >= delay].mean()
    assert drop == pytest.approx(p_drop, abs=4 * np.sqrt(p_drop * (1 - p_drop) / n))


def _plant_run(parallel, T, perturb_at=None):
    """Simulated plant under a sinusoidal cable command; returns (tip samples, FE plant system)."""
    sc = load_scenario("tracking_rigid_1p2", {"plant.parallel": parallel})
    b = DiagramBuilder()
    ports = station_mod.add_plant(b, sc)
    cmd = b.AddSystem(Sine(np.array([0.0, 2e-3, 0.0, 0.0]), np.full(4, 2.0), np.zeros(4)))
    ins = b.AddSystem(ConstantVectorSource(np.array([0.03])))
    b.Connect(cmd.get_output_port(0), ports.inputs["cable_displacement"])
    b.Connect(ins.get_output_port(), ports.inputs["insertion"])
    d = b.Build()
    fe = d.GetSubsystemByName("plant_fe")
    sim = Simulator(d)
    sim.Initialize()
    tips = []
    for k in range(1, int(round(T / 0.005)) + 1):
        sim.AdvanceTo(k * 0.005)
        if perturb_at is not None and k == perturb_at:  # move the beam state behind the worker's back
            ctx = fe.GetMyMutableContextFromRoot(sim.get_mutable_context())
            v = np.array(ctx.get_discrete_state(0).get_value())
            v[1:1 + 3 * fe.model.n_nodes] += 1e-6
            ctx.SetDiscreteState(0, v)
        tips.append(ports.extras["sim_tip_position"].Eval(ports.extras["sim_tip_position"].get_system()
                    .GetMyContextFromRoot(sim.get_context())).copy())
    return np.array(tips), fe


def test_parallel_plant_step_is_the_inline_step_one_period_ahead():
    """The worker computes step k+1 from the state and drive positions after step k (the
    drives' next state predicted from their command): every step it is used for must be
    the one the plant computes in line, and a state changed behind its back (a miss) must
    be recomputed, not taken."""
    T = 0.4
    ref, fe0 = _plant_run(False, T)
    par, fe1 = _plant_run(True, T)
    assert fe0.parallel_hits == 0 and fe1.parallel_hits >= int(T / 0.005) - 2
    assert np.array_equal(ref, par)
    ref_p, _ = _plant_run(False, T, perturb_at=40)
    par_p, fe2 = _plant_run(True, T, perturb_at=40)
    assert fe2.parallel_misses == 1
    assert np.array_equal(ref_p, par_p) and not np.array_equal(ref_p, ref)


def test_controller_block_counts_a_failed_step_and_holds_its_state(scenario):
    # A corrupted FE state (two nodes at one point: their cable guides coincide, the cable
    # pass raises FloatingPointError) must not escape the controller block: the step counts
    # as failed (fe_status + 1) and the state and outputs are held, finite.
    c = make_controller(scenario)
    fe = c.GetSubsystemByName("fe_loop")
    ctx = c.CreateDefaultContext()
    c.GetInputPort("insertion_request").FixValue(ctx, [0.0])
    c.GetInputPort("tip_position").FixValue(ctx, [0.0, 0.0, 0.0])
    c.GetInputPort("tip_valid").FixValue(ctx, [0.0])
    sim = Simulator(c, ctx)
    sim.AdvanceTo(0.02)
    fctx = fe.GetMyContextFromRoot(ctx)
    assert fe.GetOutputPort("fe_status").Eval(fctx)[0] == 0
    v = np.array(fctx.get_discrete_state(fe._xi).get_value())
    st = fe.codec.state(v)
    st.p[5] = st.p[4]
    fe.codec.pack_state(v, st)
    fctx.get_mutable_discrete_state(fe._xi).SetFromVector(v)
    with pytest.raises(FloatingPointError, match="two guides coincide"):
        fe.model.linearise(fe.codec.state(v))           # the fault is real, in the cable pass
    steps = 5
    sim.AdvanceTo(0.02 + steps * fe.period)
    assert fe.GetOutputPort("fe_status").Eval(fctx)[0] == steps
    held = np.array(fctx.get_discrete_state(fe._xi).get_value())
    assert np.array_equal(held[:fe.o_f], v[:fe.o_f])      # state, memory, J, W, d_a held
    assert np.all(np.isfinite(c.GetOutputPort("cable_displacement").Eval(ctx)))


def test_simulated_plant_counts_a_failed_step_and_holds_its_state(scenario):
    # The same corrupted state in the simulated robot (FEPlantSystem without the parallel
    # worker): step_failures + 1 per step, the state held.
    from catheter_drake.systems.controller import controller_model
    from catheter_drake.systems.plant import FEPlantSystem
    model = controller_model(scenario)
    b = DiagramBuilder()
    fe = b.AddSystem(FEPlantSystem(model, 0.01))
    b.Connect(b.AddSystem(ConstantVectorSource(np.zeros(model.n_cables))).get_output_port(),
              fe.GetInputPort("cable_displacement"))
    b.Connect(b.AddSystem(ConstantVectorSource([0.0])).get_output_port(), fe.GetInputPort("insertion"))
    d = b.Build()
    sim = Simulator(d)
    ctx = fe.GetMyContextFromRoot(sim.get_mutable_context())
    v = np.array(ctx.get_discrete_state(0).get_value())
    st = fe.codec.state(v)
    st.p[5] = st.p[4]
    fe.codec.pack_state(v, st)
    ctx.get_mutable_discrete_state(0).SetFromVector(v)
    sim.AdvanceTo(0.035)                                   # updates at 0, 0.01, 0.02, 0.03
    assert fe.GetOutputPort("step_failures").Eval(ctx)[0] == 4
    assert np.array_equal(np.array(ctx.get_discrete_state(0).get_value())[:-1], v[:-1])


@pytest.mark.parametrize("frictional", [False, True])
def test_codec_keeps_the_largest_contacts_and_clears_the_rest(frictional):
    from types import SimpleNamespace
    from catheter_drake.systems.codec import BeamCodec
    env = SimpleNamespace(frictional=frictional)
    codec = BeamCodec(SimpleNamespace(n_nodes=2, n_cables=4, state_vector_size=5, environment=env), 3)
    v = np.full(codec.size, 7.0)                 # stale values everywhere
    mag = np.array([1.0, 5.0, 2.0, 4.0, 3.0])
    pts = np.arange(15.0).reshape(5, 3)
    nrm = -np.arange(15.0).reshape(5, 3)
    fr = 0.1 * np.arange(15.0).reshape(5, 3)
    assert codec.pack_contacts(v, pts, nrm, mag, fr if frictional else None) == 2
    c = codec.contacts(v)
    assert c.magnitudes.tolist() == [5.0, 4.0, 3.0]   # the three largest, largest first
    assert np.array_equal(c.points, pts[[1, 3, 4]]) and np.array_equal(c.normals, nrm[[1, 3, 4]])
    if frictional:
        assert np.array_equal(c.friction, fr[[1, 3, 4]])
    assert np.all(v[:5] == 7.0)                      # the state part untouched
    # fewer contacts next time: in their order, the rest of the block zero
    assert codec.pack_contacts(v, pts[:1], nrm[:1], mag[:1]) == 0
    c = codec.contacts(v)
    assert c.count == 1 and c.magnitudes.tolist() == [1.0] and np.array_equal(c.points, pts[:1])
    assert np.all(v[codec.o_c + 1 + codec.w:] == 0.0)
    if frictional:
        assert np.all(c.friction == 0.0)             # none given
    assert codec.pack_contacts(v, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)) == 0
    assert codec.contacts(v).count == 0 and np.all(v[codec.o_c + 1:] == 0.0)
