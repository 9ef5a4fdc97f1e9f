"""Benchmark the Aurora driver: CPU cost per frame and write-to-latch latency at 40 Hz.

    python -m tools.bench_aurora [--seconds 5] [--out BENCHMARKS_aurora.md]
    python -m tools.bench_aurora --devices models/hardware/my_rig.yaml [--seconds 5]

With ``--devices`` the CPU part runs against the rig's own tracker, brought up from its
device file as the hardware plant does (port, baud, TX/BX, time-outs, tool ROMs); the
latency part needs the emulator's clock and is left out.

1. CPU: the emulator runs in a separate process (catheter_drake.cli.aurora_emulator on a pty);
   this process runs only the driver; CPU time (user+sys, time.process_time) is
   divided by the number of new frames (and of polls) received.
2. Latency: the emulator runs in this process on a pty (one monotonic clock); for
   each frame, the time from the emulator writing the first reply carrying it to
   (a) the driver publishing it and (b) an AuroraTracker LeafSystem latching it in
   a real-time Drake Simulator (latch period 25 ms = 40 Hz, and 5 ms).
"""
import argparse
import os
import platform
import subprocess
import sys
import time

import numpy as np

from catheter_drake.devices.aurora.driver import AuroraDriver
from catheter_drake.devices.aurora.emulator import AuroraEmulator, PtyServer


def cpu_run(seconds: float, binary: bool):
    proc = subprocess.Popen([sys.executable, "-m", "catheter_drake.cli.aurora_emulator", "--tools", "1", "--rate", "40"],
                            stdout=subprocess.PIPE, text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        return cpu_of(AuroraDriver(proc.stdout.readline().strip(), binary=binary), seconds)
    finally:
        proc.terminate()
        proc.wait(5)


def cpu_of(driver: AuroraDriver, seconds: float):
    """CPU time of this process per new frame and per poll while ``driver`` streams."""
    with driver as d:
        d.wait_for_pose(1.0)
        c0, f0, p0, t0 = time.process_time(), d.stats["frames"], d.stats["polls"], time.monotonic()
        time.sleep(seconds)
        c1, f1, p1, t1 = time.process_time(), d.stats["frames"], d.stats["polls"], time.monotonic()
    return dict(cpu_s=c1 - c0, frames=f1 - f0, polls=p1 - p0, wall_s=t1 - t0)


def latency_run(seconds: float, latch_period_s: float, binary: bool):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from catheter_drake.devices.aurora.system import AuroraTracker

    emu = AuroraEmulator(1, rate_hz=40.0)
    with PtyServer(emu) as srv:
        b = DiagramBuilder()
        tr = b.AddSystem(AuroraTracker(AuroraDriver(srv.port, binary=binary), None, period_s=latch_period_s,
                                       stale_after_s=0.1))
        published = {}
        tr.driver.add_listener(lambda p: published.setdefault(p.frame_number, p.host_time_s))
        sim = Simulator(b.Build())
        sim.set_target_realtime_rate(1.0)
        sim.Initialize()
        sim.AdvanceTo(seconds)
        tr.driver.close()
    w = emu.write_times
    drv = np.array([published[f] - w[f] for f in published if f in w])
    latch = np.array([t - w[f] for f, t in tr.latch_log if f in w and f is not None])
    return drv, latch, sim.get_actual_realtime_rate()


def ms(a):
    return f"{np.median(a) * 1e3:.2f} / {np.percentile(a, 95) * 1e3:.2f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--out", default="BENCHMARKS_aurora.md")
    ap.add_argument("--devices", help="device file of a rig: measure its own tracker (CPU part only)")
    a = ap.parse_args(argv)
    if a.devices:
        from catheter_drake.systems.hardware_spec import load_devices
        from catheter_drake.yamlio import ConfigError
        try:
            d = load_devices(a.devices)
            drv = d.aurora_driver()
        except (ConfigError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        r = cpu_of(drv, a.seconds)
        print(f"{d.aurora_port} ({'BX' if d.aurora_binary else 'TX'}, {d.aurora_baudrate} baud): CPU per new frame "
              f"{r['cpu_s'] / max(r['frames'], 1) * 1e3:.3f} ms, per poll {r['cpu_s'] / max(r['polls'], 1) * 1e3:.3f} "
              f"ms, {r['frames'] / r['wall_s']:.1f} frames/s, {r['polls'] / r['wall_s']:.1f} polls/s")
        return 0
    lines = ["## NDI Aurora driver (tools/bench_aurora.py)", "",
             f"Command: `python -m tools.bench_aurora --seconds {a.seconds:g}`. Emulator at 40 Hz on a Linux pty, "
             "1 tool, driver at 115200 baud polling every 5 ms.", ""]
    lines += ["| poll | CPU per new frame (ms) | CPU per poll (ms) | frames/s | polls/s |", "|---|---|---|---|---|"]
    for binary in (False, True):
        r = cpu_run(a.seconds, binary)
        lines.append(f"| {'BX:0801' if binary else 'TX:0801'} | {r['cpu_s'] / r['frames'] * 1e3:.3f} | "
                     f"{r['cpu_s'] / r['polls'] * 1e3:.3f} | {r['frames'] / r['wall_s']:.1f} | "
                     f"{r['polls'] / r['wall_s']:.1f} |")
    lines += ["", "Latency from the emulator writing a frame's first reply to the pty, median / p95 (ms):", "",
              "| poll | latch period | write -> driver publish | write -> latched in AuroraTracker | realtime rate |",
              "|---|---|---|---|---|"]
    for binary in (False, True):
        for period in (0.025, 0.005):
            drv, latch, rt = latency_run(a.seconds, period, binary)
            lines.append(f"| {'BX' if binary else 'TX'} | {period * 1e3:g} ms | {ms(drv)} (n={len(drv)}) | "
                         f"{ms(latch)} (n={len(latch)}) | {rt:.2f} |")
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()[:10]
    lines += ["", f"Machine: nproc={os.cpu_count()}, Python {platform.python_version()}; `lscpu | head`:", "", "```"]
    lines += lscpu + ["```", ""]
    text = "\n".join(lines)
    print(text)
    with open(a.out, "w") as f:
        f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
