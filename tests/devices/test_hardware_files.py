"""Device files of the hardware plant (catheter_drake.systems.hardware_spec): the rules
their fields obey and the shipped files and templates."""
import pytest

from catheter_drake.systems.hardware_spec import HARDWARE_DIR, load_devices
from catheter_drake.yamlio import ConfigError


def _devices(tmp_path, text):
    p = tmp_path / "rig.yaml"
    p.write_text(f"axes: {HARDWARE_DIR.parent / 'axes' / 'catheter_robot_axes.yaml'}\n" + text)
    return p


def test_aurora_timeouts_from_the_device_file(tmp_path):
    d = load_devices(_devices(tmp_path, "aurora_timeouts: {INIT: 8.0, break: 6.5}\n"))
    assert d.aurora_timeouts == {"INIT": 8.0, "break": 6.5}
    for bad, what in (("{init: 8.0}", "aurora_timeouts.init"), ("{PINIT: -1}", "aurora_timeouts.PINIT"),
                      ("{PINIT: .nan}", "aurora_timeouts.PINIT")):
        with pytest.raises(ConfigError, match=rf"rig.yaml: {what} = "):
            load_devices(_devices(tmp_path, f"aurora_timeouts: {bad}\n"))
