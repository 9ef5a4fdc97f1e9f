"""Scenario files: every shipped scenario loads and its station Diagram builds; bad files
get errors naming the file, the field and the value."""

import pytest

from catheter_drake.scenario import SCENARIO_DIR, load_scenario
from catheter_drake.systems.ports import PLANT_OUTPUTS, port_names
from catheter_drake.systems.station import SIM_OUTPUTS, STATION_OUTPUTS, make_station
from catheter_drake.yamlio import ConfigError

SCENARIOS = sorted(SCENARIO_DIR.glob("*.yaml"))
REQUIRED = {"tracking_rigid_0p6", "tracking_rigid_1p2", "tracking_rigid_2p4", "positioning_60mm",
            "positioning_166mm", "contact_force_rod", "jacobian_rotation_coupled", "jacobian_rotation_decoupled",
            "tracking_soft_1p2"}


def test_paper_scenarios_are_shipped():
    assert REQUIRED <= {p.stem for p in SCENARIOS}


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_station_builds_for_each_scenario(path):
    sc = load_scenario(path)
    st = make_station(sc)
    ins, outs = port_names(st)
    assert ins == ["insertion_request"]
    assert outs == STATION_OUTPUTS + SIM_OUTPUTS
    ctx = st.CreateDefaultContext()
    st.GetInputPort("insertion_request").FixValue(ctx, [sc.insertion.value(0.0)])
    # outputs are evaluable from the initial Context (no algebraic loop, no NaN)
    for name in PLANT_OUTPUTS:
        v = st.GetOutputPort(name).Eval(ctx)
        assert all(x == x for x in v), name


def test_paper_parameters():
    for name, speed in (("tracking_rigid_0p6", 0.6e-3), ("tracking_rigid_1p2", 1.2e-3), ("tracking_rigid_2p4", 2.4e-3)):
        sc = load_scenario(name)
        assert sc.insertion.speed == pytest.approx(speed)
        assert (sc.robot_loop.K_P, sc.robot_loop.K_D, sc.plant.tracker.rate) == (0.2, 0.002, 20.0)
        assert sc.fe_loop.rate >= 200
        assert not sc.plant.mismatch.identity
    cf = load_scenario("contact_force_rod")
    assert len(cf.contact_cases) == 9
    # the positioning lengths: tip arc length beyond the entrance = 5 mm + insertion stop
    for name, L in (("positioning_60mm", 0.060), ("positioning_166mm", 0.166)):
        sc = load_scenario(name)
        m = __import__("catheter_drake.fem.model", fromlist=["FEModel"]).FEModel.from_spec(sc.catheter_spec())
        tip_x = m.tip_position(m.rest_state(sc.insertion.stop))[0]
        assert tip_x == pytest.approx(L, abs=1e-9)


def _write(tmp_path, text, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = (SCENARIO_DIR / "tracking_rigid_1p2.yaml").read_text()


def _bad(tmp_path, old, new):
    assert old in BASE
    text = BASE.replace(old, new).replace("../catheters/", str(SCENARIO_DIR.parent / "catheters") + "/") \
        .replace("../environments/", str(SCENARIO_DIR.parent / "environments") + "/")
    return _write(tmp_path, text)


@pytest.mark.parametrize("old,new,field,value", [
    ("log_rate: 20.0", "log_rate: 20.0\nlog_rat: 5", "log_rat", "5"),                       # unknown key
    ("rate: 20.0, latency", "rate: 0.5, latency", "plant.tracker.rate", "0.5"),               # out of range
    ("K_P: 0.2", "K_P: fast", "robot_loop.K_P", "fast"),                                       # wrong type
    ("mode: decoupled", "mode: sideways", "robot_loop.mode", "sideways"),                     # not allowed
    ("rate: 200.0, method", "rate: 50.0, method", "fe_loop.rate", "50"),                      # FE loop < 200 Hz
    ("bending_section: 1.2}", "bending_sectoin: 1.2}", "plant.mismatch.stiffness_scale.bending_sectoin",
     "bending_sectoin"),                                                                         # no such segment
    ("speed: 1.2e-3", "speed: 1.2e-3, sped: 3", "insertion.sped", "3"),                       # unknown nested key
])
def test_bad_scenario_errors_name_file_field_value(tmp_path, old, new, field, value):
    p = _bad(tmp_path, old, new)
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg and field in msg and value in msg, msg


def test_missing_referenced_file(tmp_path):
    p = _write(tmp_path, BASE)  # relative paths now point into tmp_path: not there
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg and "environment" in msg and "paper_rigid_tube.yaml" in msg and "not found" in msg


def test_override_errors_name_field(tmp_path):
    with pytest.raises(ConfigError) as ei:
        load_scenario("tracking_rigid_1p2", {"plant.tracker.noise_rms": "-1"})
    assert "plant.tracker.noise_rms" in str(ei.value) and "-1" in str(ei.value)


def test_plant_environment_is_the_simulated_robots_own():
    """plant.environment gives the simulated robot its own environment (here the S-tube with
    wall friction) while the controller's FE model keeps the scenario's (frictionless); by
    default both are the scenario's; a missing file names the field."""
    from catheter_drake.systems.controller import controller_model
    from catheter_drake.systems.plant import plant_model
    sc = load_scenario("tracking_rigid_1p2_friction_mu0p3")
    robot, ctrl = plant_model(sc).environment, controller_model(sc).environment
    assert robot.frictional and list(robot.friction) == [0.3]
    assert not ctrl.frictional and robot.name == "paper_rigid_tube_mu0p3" and ctrl.name == "paper_rigid_tube"
    base = load_scenario("tracking_rigid_1p2")
    assert plant_model(base).environment.name == "paper_rigid_tube"
    with pytest.raises(ConfigError) as ei:
        load_scenario("tracking_rigid_1p2", {"plant.environment": "no_such_tube.yaml"})
    assert "plant.environment" in str(ei.value) and "no_such_tube.yaml" in str(ei.value) and "not found" in str(ei.value)
