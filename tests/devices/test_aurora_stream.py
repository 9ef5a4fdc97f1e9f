"""catheter-aurora-stream, the first check of a rig's tracker, against the Aurora emulator on
a real pseudo-terminal: with ``--devices`` it brings the tracker up from the device file
(port, baud rate, BX/TX) as the hardware plant does, and prints the emulated poses in mm."""
import pytest

from catheter_drake.cli.aurora_stream import main
from catheter_drake.systems.hardware_spec import HARDWARE_DIR

POSE_M = (0.0123, -0.0456, -0.1789)


def _rig(tmp_path, port, **fields):
    text = f"axes: {HARDWARE_DIR.parent / 'axes' / 'real_rig_axes.yaml'}\naurora_port: {port}\n"
    text += "".join(f"{k}: {v}\n" for k, v in fields.items())
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    return p


def _poses(out):
    rows = [ln.split("|")[0].split() for ln in out.splitlines() if ln[:2] == "0A"]
    return [tuple(float(v) for v in r[3:6]) for r in rows if r[2] == "valid"]


def test_stream_from_the_device_file(tmp_path, aurora_pty, capsys):
    emu, srv = aurora_pty(tools=1, pose_source=lambda t: [(POSE_M, (1, 0, 0, 0), "ok")])
    rig = _rig(tmp_path, srv.port, aurora_baudrate=230400, aurora_binary="true")
    assert main(["--devices", str(rig), "--seconds", "1.0"]) == 0
    out = capsys.readouterr().out
    poses = _poses(out)
    assert len(poses) >= 5, out
    assert all(p == pytest.approx([v * 1e3 for v in POSE_M], abs=0.006) for p in poses), poses   # mm, 2 decimals
    lines = [line.decode("ascii", "replace").strip() for _, line in emu.log]
    assert any(ln.startswith(("COMM:A", "COMM A")) for ln in lines), lines    # 230400 baud: NDI code A
    cmds = [ln.replace(":", " ").split()[0] for ln in lines if ln]
    assert "BX" in cmds and "TX" not in cmds, cmds                       # the file's aurora_binary


def test_port_on_the_command_line_overrides_the_file(tmp_path, aurora_pty, capsys):
    emu, srv = aurora_pty(tools=1, pose_source=lambda t: [(POSE_M, (1, 0, 0, 0), "ok")])
    rig = _rig(tmp_path, "/dev/ttyNOSUCH")
    assert main(["--devices", str(rig), srv.port, "--seconds", "0.5"]) == 0
    assert _poses(capsys.readouterr().out)


@pytest.mark.parametrize("args, needle", [
    ([], "give the tracker's serial PORT or --devices FILE"),
    (["--devices", "{rig}", "--baud", "9600"], "--baud / --binary come from the device file"),
    (["--devices", "{missing}"], "missing.yaml"),
    (["--devices", "{bad}"], "aurora_baudrate"),
    (["--devices", "{rom}"], "aurora_tool_roms"),
])
def test_bad_arguments_and_files_are_one_line(tmp_path, capsys, args, needle):
    rig = _rig(tmp_path, "/dev/ttyNOSUCH")
    bad = tmp_path / "bad.yaml"
    bad.write_text(rig.read_text() + "aurora_baudrate: .nan\n")
    rom = tmp_path / "rom.yaml"
    rom.write_text(rig.read_text() + f"aurora_tool_roms: {{'01': {tmp_path / 'no.rom'}}}\n")
    fill = dict(rig=rig, missing=tmp_path / "missing.yaml", bad=bad, rom=rom)
    assert main([a.format(**fill) for a in args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and len(err.splitlines()) == 1 and needle in err, err
