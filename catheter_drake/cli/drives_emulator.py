"""Run emulated CiA 402 stepper drives (the robot's five axes) on a python-can bus.

    python -m catheter_drake.cli.drives_emulator --interface socketcan --channel can0
    python -m catheter_drake.cli.drives_emulator --demo            # virtual bus + host in this process
    python -m catheter_drake.cli.drives_emulator --demo --inject 3:heartbeat_loss@1.0

python-can's ``virtual`` interface only links buses inside one process, so with it the
tool is useful with ``--demo`` (the host AxisGroup runs alongside, moves the axes, and
prints what it measures); with a real interface (socketcan, pcan, ...) the drives answer
a host elsewhere on that bus. A bad ``--inject`` (unknown fault, a node the axes file does
not have) or axes file: one ``error:`` line, exit status 2, before any bus is opened.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

from catheter_drake.cli.common import Parser, UsageError, guard, number
from catheter_drake.devices.canopen_drives.axes import DEFAULT_AXES_FILE, load_axes
from catheter_drake.devices.canopen_drives.emulator import FAULT_KINDS, DriveEmulator


def _parse_inject(text: str):
    try:
        who, rest = text.split(":", 1)
        kind, at = rest.split("@", 1)
        node = None if who in ("", "all") else int(who)
        at = float(at)
        if kind not in FAULT_KINDS or not (at >= 0 and at != float("inf")):
            raise ValueError
        return node, kind, at
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NODE:KIND@SECONDS (SECONDS a finite number >= 0) with KIND one of "
            f"{', '.join(FAULT_KINDS)}")


@guard
def main(argv=None) -> int:
    ap = Parser(prog="catheter-drives-emulator", description=__doc__)
    ap.add_argument("--interface", default="virtual", help="python-can interface (default virtual)")
    ap.add_argument("--channel", default="catheter-can", help="python-can channel")
    ap.add_argument("--bitrate", type=int, default=None, help="bit rate for real interfaces")
    ap.add_argument("--axes", default=str(DEFAULT_AXES_FILE), help="axes YAML file")
    ap.add_argument("--duration", type=number(0, unit="s"), default=0.0, help="seconds to run (0 = until Ctrl-C)")
    ap.add_argument("--demo", action="store_true", help="also run the host in-process and move the axes")
    ap.add_argument("--inject", type=_parse_inject, action="append", default=[],
                    help="NODE:KIND@SECONDS fault to inject (e.g. 3:following_error@1.5, all:bus_silent@2)")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = load_axes(args.axes)
    nodes = sorted(ax.node_id for ax in cfg.axes)
    for node, kind, at in args.inject:
        if node is not None and node not in nodes:
            raise UsageError(f"--inject {node}:{kind}@{at:g}: no drive with node id {node} in {args.axes} "
                             f"(nodes {', '.join(map(str, nodes))}, or 'all')")
    kw = {"bitrate": args.bitrate} if args.bitrate else {}
    emu = DriveEmulator.from_axes(cfg, args.channel, args.interface, **kw).start()
    print(f"emulating nodes {sorted(emu.drives)} on {args.interface}:{args.channel}", flush=True)
    group = None
    t0 = time.monotonic()
    pending = sorted(args.inject, key=lambda x: x[2])
    try:
        if args.demo:
            from catheter_drake.devices.canopen_drives.drive import AxisGroup
            group = AxisGroup(cfg, args.channel, args.interface, **kw).start()
            group.enable()
            group.move_to([0.003, -0.003, 0.003, -0.003], 0.02, wait=False)
        duration = args.duration or (3.0 if args.demo else float("inf"))
        while time.monotonic() - t0 < duration:
            now = time.monotonic() - t0
            while pending and pending[0][2] <= now:
                node, kind, _ = pending.pop(0)
                emu.inject(node, kind, code=0xFF01)
                print(f"{now:7.3f} s  injected {kind} on node {node}", flush=True)
            if group is not None:
                c, i, _ = group.read_positions()
                print(f"{now:7.3f} s  cables [mm] {', '.join(f'{x * 1e3:7.3f}' for x in c)}  insertion "
                      f"{i * 1e3:7.3f} mm  fault: {group.fault or '-'}", flush=True)
            time.sleep(0.25)
    except KeyboardInterrupt:
        pass
    finally:
        if group is not None:
            for rec in group.fault_log:
                print(f"fault log: {rec}")
            group.close()
        emu.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
