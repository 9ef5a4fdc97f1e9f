"""Device files of the hardware plant (catheter_drake.systems.hardware_spec): the rules
their fields obey and the shipped files and templates."""
import pytest

from catheter_drake.fem._jit import MESSAGE as COMPILE_MESSAGE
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


# ------------------------------------------------------------------ templates
@pytest.mark.parametrize("name,interface", [("real_rig_socketcan", "socketcan"), ("real_rig_pcan", "pcan")])
def test_templates_load_and_name_every_rig_setting(name, interface):
    path = HARDWARE_DIR / f"{name}.yaml"
    text = path.read_text()
    d = load_devices(path)
    axes = d.load_axes()                                      # the axes template they point to
    assert d.can_interface == interface and d.can_channel
    assert d.aurora_port.startswith("/dev/serial/by-id/") and d.aurora_baudrate == 115200
    assert axes.bus.bitrate == 1_000_000 and [a.node_id for a in axes.axes] == [1, 2, 3, 4, 5]
    assert d.calibration == "real_rig_calibration.yaml"
    for words in ("ROM", "node_id", "catheter-aurora-calibrate", "dialout"):
        assert words in text + d.path(d.axes).read_text(), words
    if interface == "socketcan":
        assert "sudo ip link set can0 up type can bitrate 1000000" in text


# ------------------------------------------------------------------ the hardware CLI: one line, exit 2, nothing written
def _teleop(tmp_path, capsys, *extra):
    from catheter_drake.cli.teleop import main
    out = tmp_path / "out"
    rc = main(["tracking_rigid_1p2", "--plant", "hardware", "--input", "constant", "--no-meshcat",
               "--duration", "0.2", "--out", str(out), *extra])
    err = capsys.readouterr().err.strip()
    written = sorted(p.name for p in out.glob("*")) if out.exists() else []
    return rc, err, written


def _rig(tmp_path, **fields):
    text = (HARDWARE_DIR / "real_rig_socketcan.yaml").read_text()
    text = text.replace("axes: ../axes/real_rig_axes.yaml", f"axes: {HARDWARE_DIR.parent / 'axes' / 'real_rig_axes.yaml'}")
    for k, v in fields.items():
        lines = [ln for ln in text.splitlines() if not ln.startswith(f"{k}:")]
        text = "\n".join(lines + [f"{k}: {v}"]) + "\n"
    p = tmp_path / "my_rig.yaml"
    p.write_text(text)
    (tmp_path / "real_rig_calibration.yaml").write_text((HARDWARE_DIR / "bench_calibration.yaml").read_text())
    return p


def test_real_plant_requires_a_device_file(tmp_path, capsys):
    rc, err, written = _teleop(tmp_path, capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("error: ")
    assert "hardware.devices" in err and "needs a device file" in err and "real_rig_socketcan.yaml" in err
    assert written == []


def test_device_failures_end_in_one_line_naming_the_remedy(tmp_path, capsys):
    from catheter_drake.devices.canopen_drives.axes import load_axes
    from catheter_drake.devices.canopen_drives.emulator import DriveEmulator
    # SocketCAN on a machine without it (here: no PF_CAN), or without can0
    rc, err, written = _teleop(tmp_path, capsys, "--devices", str(_rig(tmp_path)))
    # the bus opens after the kernels are loaded, so a first run prints the compile line before
    err = "\n".join(ln for ln in err.splitlines() if ln != COMPILE_MESSAGE)
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "cannot open the CAN bus (interface socketcan, channel can0" in err
    assert ("modprobe" in err or "sudo ip link set can0 up type can bitrate 1000000" in err) and written == []
    # a bus without drives: no boot-up
    rig = _rig(tmp_path, can_interface="virtual_rated", can_channel="nobody-home")
    rc, err, written = _teleop(tmp_path, capsys, "--devices", str(rig))
    assert rc == 2 and "cable_1 (node 1) sent no boot-up message" in err and "termination" in err and written == []
    # drives there, but no Aurora at the port
    axes = load_axes(HARDWARE_DIR.parent / "axes" / "real_rig_axes.yaml")
    rig = _rig(tmp_path, can_interface="virtual_rated", can_channel="drives-here", aurora_port="/dev/ttyNOSUCH")
    emu = DriveEmulator.from_axes(axes, "drives-here", "virtual_rated").start()
    try:
        rc, err, written = _teleop(tmp_path, capsys, "--devices", str(rig))
    finally:
        emu.close()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "Aurora" in err and "/dev/ttyNOSUCH" in err and "no such port" in err and written == []
    # no calibration file yet
    (tmp_path / "real_rig_calibration.yaml").unlink()
    rc, err, written = _teleop(tmp_path, capsys, "--devices", str(_rig(tmp_path, calibration="missing_cal.yaml")))
    assert rc == 2 and "missing_cal.yaml" in err and "catheter-aurora-calibrate" in err and written == []

