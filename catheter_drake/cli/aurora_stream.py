"""Connect to an NDI Aurora (real or emulated) and print live poses.

    catheter-aurora-stream PORT [--baud 115200] [--binary] [--seconds 10]
    catheter-aurora-stream --devices models/hardware/my_rig.yaml [PORT] [--seconds 10]

With ``--devices`` the tracker is brought up exactly as the hardware plant brings it up:
the device file's port, baud rate, TX/BX, per-command time-outs and tool ROM files (a PORT
given as well overrides the file's). Each line: port handle, frame number, status,
position (mm), quaternion, RMS error (mm), port status flags. Any pyserial URL works as the
port. A bad device file or a port that cannot be opened: one ``error:`` line, exit status 2;
a device that does not come up: ``error:``, status 1.
"""
import sys
import time

import serial

from catheter_drake.cli.common import Parser, UsageError, error, guard, number
from catheter_drake.devices.aurora import protocol as P
from catheter_drake.devices.aurora.driver import AuroraBringUpError, AuroraDriver, AuroraPortError, AuroraTimeout


def _driver(a) -> tuple[AuroraDriver, str]:
    """The unopened driver and its port, from the command line or the device file."""
    if a.devices is None:
        if a.port is None:
            raise UsageError("give the tracker's serial PORT or --devices FILE")
        return AuroraDriver(a.port, baudrate=a.baud or 115200, binary=a.binary), a.port
    if a.baud is not None or a.binary:
        raise UsageError("--baud / --binary come from the device file with --devices (its aurora_baudrate, "
                         "aurora_binary)")
    from catheter_drake.systems.hardware_spec import load_devices
    d = load_devices(a.devices)
    try:
        return d.aurora_driver(a.port), a.port or d.aurora_port
    except ValueError as e:                 # an unreadable or malformed tool ROM file
        raise UsageError(f"{a.devices}: aurora_tool_roms: {e}") from None


@guard
def main(argv=None):
    ap = Parser(prog="catheter-aurora-stream", description=__doc__)
    ap.add_argument("port", nargs="?", help="serial port or pyserial URL (with --devices: overrides the file's)")
    ap.add_argument("--devices", help="device file of the rig (models/hardware/real_rig_*.yaml)")
    ap.add_argument("--baud", type=int, default=None, choices=sorted(P.BAUD_TO_CODE), help="default 115200")
    ap.add_argument("--binary", action="store_true", help="poll with BX instead of TX")
    ap.add_argument("--seconds", type=number(0, unit="s"), default=0.0, help="stop after this long (0: until Ctrl-C)")
    a = ap.parse_args(argv)
    drv, port = _driver(a)
    try:
        drv.open()
    except (serial.SerialException, OSError) as e:
        drv.close()
        return error(f"port {port!r}: {e}")
    except AuroraPortError as e:   # no such port, no permission, in use: the user's to fix
        drv.close()
        return error(str(e))
    except (AuroraBringUpError, AuroraTimeout, P.AuroraDeviceError) as e:
        drv.close()
        error(f"{port}: the tracker did not come up: {e}")
        return 1

    def show(p):
        pos = "      ---       " if p.position_m is None else " ".join("%8.2f" % (v * 1e3) for v in p.position_m)
        q = "" if p.quaternion is None else " ".join("%+.4f" % v for v in p.quaternion)
        err = "" if p.rms_error_m is None else "%.3f" % (p.rms_error_m * 1e3)
        flags = ("OOV " if p.out_of_volume else "") + ("POOV" if p.partially_out_of_volume else "")
        print(f"{p.handle:02X} {p.frame_number} {p.status:9s} {pos} | {q} | {err} {flags}", flush=True)

    with drv:
        t_end = time.monotonic() + a.seconds if a.seconds > 0 else float("inf")
        print(f"tools {[f'{h:02X}' for h in drv.handles]}; {drv.version.splitlines()[:1]}", flush=True)
        drv.add_listener(show)
        try:
            while time.monotonic() < t_end and drv.state != "failed":
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        print(f"stats: {drv.stats}; state {drv.state} {drv.last_error}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
