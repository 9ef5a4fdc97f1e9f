"""Start an NDI Aurora emulator on a pseudo-terminal and print its path.

    python -m catheter_drake.cli.aurora_emulator --tools 2 --rate 40 --noise-mm 0.1 [--crc-error-rate 0.01]

Connect any NDI client (or ``python -m catheter_drake.cli.aurora_stream <path>``) to the printed
path. The tools move on small circles (radius 10 mm, 0.5 Hz) around fixed points.
Ctrl-C stops it.
"""
import math
import signal
import sys
import threading

from catheter_drake.cli.common import Parser, guard, number
from catheter_drake.devices.aurora.emulator import AuroraEmulator, Faults, PtyServer


def circle_source(n_tools: int):
    def source(t):
        w = 2 * math.pi * 0.5
        return [((0.01 * math.cos(w * t) + 0.03 * i, 0.01 * math.sin(w * t), -0.15), (1.0, 0.0, 0.0, 0.0), "ok")
                for i in range(n_tools)]
    return source


@guard
def main(argv=None):
    ap = Parser(prog="catheter-aurora-emulator", description=__doc__)
    ap.add_argument("--tools", type=number(1, 12, integer=True), default=1)
    ap.add_argument("--rate", type=number(1, 1000, unit="Hz"), default=40.0, help="measurement rate, Hz")
    ap.add_argument("--noise-mm", type=number(0, 10, unit="mm"), default=0.0)
    ap.add_argument("--crc-error-rate", type=number(0, 1), default=0.0)
    ap.add_argument("--drop-byte-rate", type=number(0, 1), default=0.0)
    ap.add_argument("--garbage-rate", type=number(0, 1), default=0.0)
    ap.add_argument("--reply-delay-s", type=number(0, 10, unit="s"), default=0.0)
    a = ap.parse_args(argv)
    faults = Faults(crc_error_rate=a.crc_error_rate, drop_byte_rate=a.drop_byte_rate, garbage_rate=a.garbage_rate,
                    reply_delay_s=a.reply_delay_s)
    emu = AuroraEmulator(a.tools, circle_source(a.tools), rate_hz=a.rate, noise_mm=a.noise_mm, faults=faults)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with PtyServer(emu) as srv:
        print(srv.port, flush=True)
        try:
            while not stop.wait(1.0):
                pass
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
