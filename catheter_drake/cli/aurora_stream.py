"""Connect to an NDI Aurora (real or emulated) and print live poses.

    python -m catheter_drake.cli.aurora_stream /dev/ttyUSB0 [--baud 115200] [--binary] [--seconds 10]

Each line: port handle, frame number, status, position (mm), quaternion, RMS error (mm),
port status flags. Any pyserial URL works as the port. A port that cannot be opened:
one ``error:`` line, exit status 2; a device that does not come up: ``error:``, status 1.
"""
import sys
import time

import serial

from catheter_drake.cli.common import Parser, error, guard, number
from catheter_drake.devices.aurora import protocol as P
from catheter_drake.devices.aurora.driver import AuroraBringUpError, AuroraDriver, AuroraPortError, AuroraTimeout


@guard
def main(argv=None):
    ap = Parser(prog="catheter-aurora-stream", description=__doc__)
    ap.add_argument("port")
    ap.add_argument("--baud", type=int, default=115200, choices=sorted(P.BAUD_TO_CODE))
    ap.add_argument("--binary", action="store_true", help="poll with BX instead of TX")
    ap.add_argument("--seconds", type=number(0, unit="s"), default=0.0, help="stop after this long (0: until Ctrl-C)")
    a = ap.parse_args(argv)
    drv = AuroraDriver(a.port, baudrate=a.baud, binary=a.binary)
    try:
        drv.open()
    except (serial.SerialException, OSError) as e:
        drv.close()
        return error(f"port {a.port!r}: {e}")
    except AuroraPortError as e:   # no such port, no permission, in use: the user's to fix
        drv.close()
        return error(str(e))
    except (AuroraBringUpError, AuroraTimeout, P.AuroraDeviceError) as e:
        drv.close()
        error(f"{a.port}: the tracker did not come up: {e}")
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
