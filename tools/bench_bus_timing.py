"""Benchmark of SYNC and host-heartbeat timing: the host's cycle thread vs the bus-timing process.

    python -m tools.bench_bus_timing                      # 8 s per case, all cases
    python -m tools.bench_bus_timing --seconds 20 --repeat 2

Three processes share a ``udp_host`` bus (frames between the processes of this machine, as
SocketCAN carries them): the host (AxisGroup, enabled, streaming targets at 100 Hz as the
Drake publish event does), the five emulated drives (a process of their own at SCHED_FIFO
30 where permitted: they stand for hardware), and a listener (SCHED_FIFO 50 where
permitted) that timestamps every SYNC and host heartbeat frame on arrival, as a drive
would (the kernel's arrival stamp, so the listener's own scheduling does not count). Cases, interleaved (thread, process, thread, process, ...):

* ``idle``: nothing else runs (besides what the machine runs anyway);
* ``cpu``: one CPU-spinning process per core (a ``stress``-like load);
* ``cpu+gil``: as ``cpu``, and a thread of the host process holds the GIL for
  ``--gil-hold`` s every ``--gil-every`` s (a C call that never releases it, as numba's
  compiler and Drake's simulator do).

Reported per case: inter-frame gaps of SYNC and heartbeat at the listener (median, p99,
max, in ms), drive EMCY 0x8130 (consumer heartbeat expired) seen on the bus, the host's
faults, and for the process: its worst wake-up lateness and the oldest keep-alive it saw
(the host's worst stall). The drives' consumer-heartbeat time is set to 1 s here so that a
case is not cut short by a trip: the gaps say what a timeout would have to tolerate.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import select
import statistics
import subprocess
import sys
import threading
import time

HOST_NODE = 127


def hold_gil(seconds: float, burn: bool = True) -> float:
    """Hold the GIL for about ``seconds`` s in one C call and return the time it took (s).
    ``burn``: on the CPU, as numba's compiler and Drake's simulator do (a sum over a range,
    which never releases it; its length is calibrated, so under load it runs longer);
    else asleep in libc's usleep called through ctypes.PyDLL (which keeps the GIL): exact."""
    if not burn:
        import ctypes
        t = time.perf_counter()
        ctypes.PyDLL(None).usleep(int(1e6 * seconds))
        return time.perf_counter() - t
    n = 2_000_000
    t = time.perf_counter()
    sum(range(n))
    n = max(1, int(n * seconds / max(time.perf_counter() - t, 1e-6)))
    t = time.perf_counter()
    sum(range(n))
    return time.perf_counter() - t


def _fifo(priority: int) -> str:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (AttributeError, OSError) as e:
        return f"normal ({e})"


def _spin():
    x = 0
    while True:
        x += 1


def listen(channel: str, bitrate: int) -> int:
    """Listener process: timestamps of SYNC and heartbeat frames and EMCY 0x8130 count, as
    JSON on stdout when stdin closes."""
    import can
    sched = _fifo(50)
    bus = can.Bus(interface="udp_host", channel=channel, bitrate=bitrate)
    sync, beat, emcy = [], [], 0
    print("ready", flush=True)
    stdin = sys.stdin.buffer
    while True:
        m = bus.recv(0.05)
        if m is not None:
            now = m.timestamp           # kernel arrival time: what a drive on the wire would see
            if m.arbitration_id == 0x80:
                sync.append(now)
            elif m.arbitration_id == 0x700 + HOST_NODE:
                beat.append(now)
            elif 0x81 <= m.arbitration_id <= 0xFF and len(m.data) >= 2 and m.data[0] == 0x30 and m.data[1] == 0x81:
                emcy += 1
        if select.select([stdin], [], [], 0)[0] and not stdin.read1(64):
            break
    bus.shutdown()
    print(json.dumps({"sync": sync, "beat": beat, "emcy_8130": emcy, "sched": sched}), flush=True)
    return 0


def drives(channel: str, bitrate: int) -> int:
    """Emulated drives' process (until stdin closes)."""
    from catheter_drake.devices.canopen_drives.axes import load_axes
    from catheter_drake.devices.canopen_drives.emulator import DriveEmulator
    with DriveEmulator.from_axes(load_axes(), channel, "udp_host", realtime_priority=30, bitrate=bitrate):
        print("ready", flush=True)
        sys.stdin.buffer.read()
    return 0


def _child(*args) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "tools.bench_bus_timing", *args], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE)
    line = p.stdout.readline().decode().strip()
    if line != "ready":
        raise RuntimeError(f"bench child {args} did not start: {line!r}")
    return p


def gaps_ms(ts: list[float]) -> dict:
    g = sorted(1e3 * (b - a) for a, b in zip(ts, ts[1:]))
    if not g:
        return {"n": 0, "median": math.nan, "p99": math.nan, "max": math.nan}
    return {"n": len(g), "median": statistics.median(g), "p99": g[min(len(g) - 1, int(0.99 * len(g)))],
            "max": g[-1]}


def run_case(cfg, timing: str, load: str, seconds: float, gil_hold: float, gil_every: float, tag: str) -> dict:
    from catheter_drake.devices.canopen_drives.drive import AxisGroup
    channel = f"bench-bus-timing-{os.getpid()}-{tag}"
    bus = dataclasses.replace(cfg.bus, timing=timing, host_heartbeat_timeout=1.0)
    cfg = dataclasses.replace(cfg, bus=bus)
    drv = _child("--drives", channel, str(cfg.bus.bitrate))
    burners = []
    stop = threading.Event()
    try:
        g = AxisGroup(cfg, channel, "udp_host").start()
        g.enable()
        lis = _child("--listen", channel, str(cfg.bus.bitrate))
        if load.startswith("cpu"):
            import multiprocessing
            ctx = multiprocessing.get_context("spawn")
            burners = [ctx.Process(target=_spin, daemon=True) for _ in range(os.cpu_count() or 2)]
            for p in burners:
                p.start()
        holds = []

        def gil_load():
            while not stop.wait(gil_every):
                holds.append(hold_gil(gil_hold))

        def publisher():
            t0, k = time.monotonic(), 0
            while not stop.is_set():
                a = 0.004 * math.sin(2 * math.pi * 0.5 * (time.monotonic() - t0))
                g.send_targets([a, -a, 0.5 * a, -0.5 * a], 0.01 + 0.5 * a)
                k += 1
                time.sleep(max(0.0, t0 + 0.01 * k - time.monotonic()))
        threads = [threading.Thread(target=publisher, daemon=True)]
        if load == "cpu+gil":
            threads.append(threading.Thread(target=gil_load, daemon=True))
        for t in threads:
            t.start()
        time.sleep(seconds)
        stop.set()
        for t in threads:
            t.join()
        lis.stdin.close()
        res = json.loads(lis.stdout.readline())
        lis.wait()
        out = {"timing": timing, "load": load, "sync": gaps_ms(res["sync"]), "beat": gaps_ms(res["beat"]),
               "emcy_8130": res["emcy_8130"], "listener": res["sched"],
               "faults": [str(f) for f in g.fault_log], "overruns": g.overruns,
               "gil_holds_ms": [round(1e3 * h, 1) for h in holds]}
        if g.timing is not None:
            out.update(process_late_max_ms=1e3 * g.timing.late_max, keepalive_age_max_ms=1e3 * g.timing.keepalive_age_max,
                       process_sync_gap_max_ms=1e3 * g.timing.sync_gap_max, scheduling=g.timing.scheduling)
        out["rx_postponed"] = g.rx_postponed
        g.close()
        return out
    finally:
        stop.set()
        for p in burners:
            p.kill()
        drv.stdin.close()
        drv.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--cases", default="idle,cpu,cpu+gil")
    ap.add_argument("--gil-hold", type=float, default=0.12, help="s the GIL is held each time (cpu+gil)")
    ap.add_argument("--gil-every", type=float, default=0.3, help="s between GIL holds (cpu+gil)")
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the host's cycle and "
                    "receive threads (bus.realtime_priority; default: the axes file's)")
    ap.add_argument("--axes", default=None, help="axes file (default: the shipped catheter_robot_axes.yaml)")
    ap.add_argument("--json", help="also write the results to this file")
    ap.add_argument("--listen", nargs=2, metavar=("CHANNEL", "BITRATE"), help=argparse.SUPPRESS)
    ap.add_argument("--drives", nargs=2, metavar=("CHANNEL", "BITRATE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.listen:
        return listen(args.listen[0], int(args.listen[1]))
    if args.drives:
        return drives(args.drives[0], int(args.drives[1]))
    import logging
    logging.basicConfig(level=logging.CRITICAL)
    from catheter_drake.devices.canopen_drives.axes import load_axes
    cfg = load_axes(args.axes) if args.axes else load_axes()
    if args.rt_priority is not None:
        cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, realtime_priority=args.rt_priority))
    print(f"host cycle/receive threads: SCHED_FIFO {cfg.bus.realtime_priority or 'off'}; "
          f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}", flush=True)
    results = []
    for r in range(args.repeat):
        for load in args.cases.split(","):
            for timing in ("thread", "process"):
                res = run_case(cfg, timing, load, args.seconds, args.gil_hold, args.gil_every, f"{r}-{load}-{timing}")
                results.append(res)
                s, b = res["sync"], res["beat"]
                print(f"{load:8s} {timing:8s} SYNC gap ms median {s['median']:6.2f} p99 {s['p99']:6.2f} max "
                      f"{s['max']:7.2f} (n={s['n']}) | heartbeat median {b['median']:6.2f} p99 {b['p99']:6.2f} "
                      f"max {b['max']:7.2f} | EMCY 0x8130 {res['emcy_8130']} | host faults {len(res['faults'])}"
                      + f" | checks postponed {res['rx_postponed']}"
                      + (f" | process: late max {res['process_late_max_ms']:.2f} ms, own SYNC gap max "
                         f"{res['process_sync_gap_max_ms']:.2f} ms, keep-alive age max "
                         f"{res['keepalive_age_max_ms']:.1f} ms ({res['scheduling']})" if timing == "process" else "")
                      + (f" | GIL held {min(res['gil_holds_ms'])}-{max(res['gil_holds_ms'])} ms x"
                         f"{len(res['gil_holds_ms'])}" if res["gil_holds_ms"] else ""), flush=True)
                for f in res["faults"][:3]:
                    print(f"    host fault: {f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
