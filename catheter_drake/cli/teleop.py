"""Teleoperate the catheter's insertion (the controller bends it), in real time.

    catheter-teleop SCENARIO [--teleop default] [--input meshcat|keyboard|gamepad|serial|constant|replay]
        [--device PATH] [--plant sim|bench|hardware] [--devices FILE] [--aurora-port PORT]
        [--duration S] [--out out] [--name NAME] [--no-meshcat] [--set KEY=VALUE ...]

Inputs: ``meshcat`` (default; sliders and buttons in the browser page printed at start),
``keyboard`` (this terminal: arrows / w s hold to move, + - step, space halt, q stop),
``gamepad`` (``--device /dev/input/eventN``; the first pad found otherwise),
``serial`` (``--device /dev/ttyUSB0``: the handle line protocol of teleop/serial_handle.py),
``constant`` (``--fraction F`` of full scale), ``replay`` (``--device LOG``: a run log or
a ``t, insertion`` text file, position mode).

Plants: ``sim`` (simulated robot), ``bench`` (virtual bench: emulated drives and Aurora),
``hardware`` (the devices of the scenario's ``hardware`` section, or ``--devices FILE`` /
``--aurora-port PORT``).

Stop with Ctrl-C, the STOP button, ``q`` (keyboard), the gamepad's stop button, or by
closing the browser: the insertion holds, the drives come to rest and the run log
``<out>/<name>.log.jsonl`` (+ ``.summary.json``) is written. Exit status 0 on a stop,
1 on an error, 2 on bad arguments or files.
"""
from __future__ import annotations

import sys
from pathlib import Path

from catheter_drake.cli.common import Parser, UsageError, guard, number, quiet_meshcat, run_name, set_item
from catheter_drake.yamlio import ConfigError


def _device(a, spec, meshcat):
    from catheter_drake.teleop.device import open_device
    kind = a.input
    if kind == "meshcat":
        return open_device("meshcat", meshcat, spec)
    if kind == "keyboard":
        return open_device("keyboard", spec.keyboard)
    if kind == "gamepad":
        path = a.device
        if path is None:
            from catheter_drake.teleop.gamepad import find_gamepads
            pads = find_gamepads()
            if not pads:
                raise UsageError("no gamepad found under /dev/input (give --device)")
            path = pads[0]
        return open_device("gamepad", path, spec.gamepad, mode=spec.mode)
    if kind == "serial":
        if a.device is None:
            raise UsageError("--input serial needs --device PORT")
        return open_device("serial", a.device, spec.serial, mode=spec.mode)
    if kind == "constant":
        return open_device("constant", a.fraction)
    if kind == "replay":
        if a.device is None:
            raise UsageError("--input replay needs --device LOG")
        return open_device("replay", a.device)
    raise UsageError(f"unknown input {kind!r}")


def format_outcome(summary: dict) -> str:
    """The teleop summary as a short table (the full JSON is in the summary file)."""
    rows = [("stopped", summary.get("reason", "?")), ("plant", summary.get("plant", "?")),
            ("input", summary.get("input", "?")),
            ("time", f"{summary.get('sim_time_s', 0.0):.2f} s simulated in {summary.get('wall_time_s', 0.0):.2f} s "
                     f"wall ({summary.get('realtime_factor', 0.0):.2f}x real time)")]
    if "final_measured_insertion" in summary:
        rows.append(("insertion", f"{1e3 * summary['final_measured_insertion']:.2f} mm measured, "
                                  f"{1e3 * summary['final_insertion_request']:.2f} mm requested"))
    if "final_contact_force" in summary:
        rows.append(("contact force", f"{1e3 * summary['final_contact_force']:.1f} mN at the end; force gate "
                                      f"blocked {summary.get('gate_blocks', 0)} time(s)"))
    faults = summary.get("faults") or []
    if faults:
        rows.append(("faults", "; ".join(f"{f.get('source', '?')}/{f.get('kind', '?')}" for f in faults)))
    if "summary_error" in summary:
        rows.append(("summary error", summary["summary_error"]))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


@guard
def main(argv=None):
    from catheter_drake.cli.run_scenario import parse_sets
    ap = Parser(prog="catheter-teleop", description=__doc__)
    ap.add_argument("scenario", help="scenario file or name in models/scenarios/")
    ap.add_argument("--teleop", default="default", help="teleop file or name in models/teleop/")
    ap.add_argument("--input", default="meshcat", choices=["meshcat", "keyboard", "gamepad", "serial", "constant",
                                                           "replay"])
    ap.add_argument("--device", help="device path / serial port / replay log")
    ap.add_argument("--fraction", type=number(0, 1), default=0.5, help="constant input: fraction of full scale")
    ap.add_argument("--mode", choices=["rate", "position"], help="override the teleop file's mode")
    ap.add_argument("--plant", default="sim", choices=["sim", "bench", "hardware"])
    ap.add_argument("--devices", help="hardware: device file (scenario hardware.devices)")
    ap.add_argument("--aurora-port", help="hardware: Aurora serial port (scenario hardware.aurora_port)")
    ap.add_argument("--set", action="append", type=set_item, metavar="KEY=VALUE", help="override a scenario field")
    ap.add_argument("--duration", type=number(0, lo_open=True, unit="s"),
                    help="stop after this many simulated seconds")
    ap.add_argument("--realtime", type=number(0, lo_open=True), default=1.0, help="target real-time rate (default 1)")
    ap.add_argument("--out", default="out")
    ap.add_argument("--name", type=run_name)
    ap.add_argument("--no-meshcat", action="store_true", help="no Meshcat (not with --input meshcat)")
    a = ap.parse_args(argv)
    from catheter_drake.scenario import load_scenario
    from catheter_drake.teleop.device import DeviceError
    from catheter_drake.teleop.spec import load_teleop
    try:
        sc = load_scenario(a.scenario, parse_sets(a.set))
        spec = load_teleop(a.teleop)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.mode:
        import dataclasses
        spec = dataclasses.replace(spec, mode=a.mode)
    if a.input == "replay" and spec.mode != "position":
        import dataclasses
        spec = dataclasses.replace(spec, mode="position")
    if a.no_meshcat and a.input == "meshcat":
        print("error: --no-meshcat with --input meshcat", file=sys.stderr)
        return 2
    overrides = {}
    if a.devices:
        overrides["devices"] = str(Path(a.devices).resolve()) if Path(a.devices).exists() else a.devices
    if a.aurora_port:
        overrides["aurora_port"] = a.aurora_port
    if overrides and a.plant != "hardware":
        print("error: --devices / --aurora-port are for --plant hardware", file=sys.stderr)
        return 2
    meshcat = None
    if not a.no_meshcat:
        meshcat = quiet_meshcat()
        print(f"Meshcat for teleop of {sc.name}: {meshcat.web_url()}", flush=True)
    from catheter_drake.systems.hardware import HardwareOpenError
    from catheter_drake.teleop.app import TeleopApp
    try:
        dev = _device(a, spec, meshcat)
        app = TeleopApp(sc, spec, dev, plant=a.plant, meshcat=meshcat, out_dir=a.out, name=a.name,
                        hardware_overrides=overrides or None)
    except (DeviceError, ValueError, ConfigError, HardwareOpenError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"teleop: {a.plant} plant, input {dev.channel_info}, {spec.mode} mode; Ctrl-C to stop", flush=True)
    try:
        out = app.run(duration=a.duration, realtime_rate=a.realtime)
    except Exception as e:  # noqa: BLE001 - the app has already stopped and logged
        print(f"error: {type(e).__name__}: {e}\nlog: {app.log_path}", file=sys.stderr)
        return 1
    print(format_outcome(out.summary))
    print(f"log: {out.log_path}\nsummary: {app.summary_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
