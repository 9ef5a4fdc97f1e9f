"""Teleop files (models/teleop/*.yaml, teleop/spec.py): the shipped files load, unknown
keys and broken rules are rejected with file, field and value named; the app caps the
speed limit by the scenario's insertion drive and refuses a start outside the range."""
import dataclasses

import pytest

from catheter_drake.scenario import load_scenario
from catheter_drake.yamlio import ConfigError
from catheter_drake.teleop.app import effective_spec
from catheter_drake.teleop.spec import TELEOP_DIR, load_teleop


@pytest.mark.parametrize("name", sorted(p.stem for p in TELEOP_DIR.glob("*.yaml")))
def test_shipped_files_load(name):
    spec = load_teleop(name)
    assert spec.forces.limit > spec.forces.warning > 0
    assert spec.source.endswith(f"{name}.yaml")


@pytest.mark.parametrize("text, message", [
    ("mode: rate\nspeed: 1.0\n", "speed = 1.0: unknown key in TeleopSpec"),
    ("keyboard: {first_hold: 0.5, hold: 0.1}\n", "keyboard.hold = 0.1: unknown key in KeyboardSpec"),
    ("mode: velocity\n", "mode = 'velocity': must be one of ['rate', 'position']"),
    ("deadband: 1.0\n", "deadband = 1.0: must be in [0, 1)"),
    ("rate: 50.0\ntimeout: 0.02\n", "timeout = 0.02: must be >= two input periods"),
    ("forces: {warning: 0.3, limit: 0.2}\n", "forces.limit = 0.2: must be > warning (0.3 N)"),
    ("gamepad: {axis: BTN_A}\n", "gamepad.axis = 'BTN_A': must be an absolute axis code"),
    ("serial: {baudrate: 1234}\n", "serial.baudrate = 1234: must be a standard baud rate"),
    ("min_insertion: 0.1\nmax_insertion: 0.05\n", "max_insertion = 0.05: must be > min_insertion"),
])
def test_bad_files_name_file_field_and_value(tmp_path, text, message):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_teleop(p)
    assert str(e.value).startswith(f"{p}: ") and message in str(e.value)


def test_speed_capped_by_the_insertion_drive_and_range_checked():
    sc = load_scenario("contact_force_rod", {"plant.drives.insertion_max_speed": 1e-3})
    spec = load_teleop("default")
    assert spec.max_speed == 3e-3
    assert effective_spec(spec, sc).max_speed == 1e-3
    with pytest.raises(ValueError, match="starts at insertion 0.085 m, outside"):
        effective_spec(dataclasses.replace(spec, max_insertion=0.08), sc)
