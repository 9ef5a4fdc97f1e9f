"""Benchmark of the CAN cycle: 5 axes at 100 Hz SYNC, lost PDOs, cycle timing, CPU, fault reaction.

    python -m tools.bench_can                 # 10 s streaming + 5 trials per fault kind
    python -m tools.bench_can --seconds 30 --trials 10
    python -m tools.bench_can --seconds 10 --trials 0 --load 2 --rt-priority 20   # jitter under load

    python -m tools.bench_can --lag                # streamed-ramp lag, profile position vs CSP

``--load N`` runs N processes that spin on the CPU (a ``stress``-like load; use the number
of cores) during streaming; ``--rt-priority P`` gives the host's cycle thread SCHED_FIFO
and receive threads priority P (bus.realtime_priority) where permitted;
``--emulator-rt-priority`` does the same for the emulated drives' threads, which stand for
drives that do not share the PC's scheduler.

Host (AxisGroup) and emulated drives run in this one process on python-can's virtual bus;
a third thread streams sinusoidal targets with send_targets() at 100 Hz as a Drake publish
event would. Reported:

* SYNCs sent, TPDOs received per axis, lost TPDOs (= SYNCs - received, one in flight allowed);
* cycle-thread wake-up lateness and busy time per cycle (median, p95, max);
* CPU: the cycle thread's own CPU time, and the whole process (host + emulator + streamer);
* fault -> quick-stop frame at the drives (emulator clock), per fault kind (median, max).

SYNC and heartbeat timing seen from another process, the host's cycle thread against the
bus-timing process, with the host's GIL held: ``tools/bench_bus_timing.py``.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import multiprocessing
import statistics
import threading
import time

from catheter_drake.devices.canopen_drives.axes import load_axes
from catheter_drake.devices.canopen_drives.drive import AxisGroup, FaultActive
from catheter_drake.devices.canopen_drives.emulator import DriveEmulator


def _spin(stop):
    x = 0
    while not stop.is_set():
        for _ in range(10000):
            x += 1


def stream(group: AxisGroup, seconds: float) -> dict:
    stop = threading.Event()

    def publisher():
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            t = time.monotonic() - t0
            a = 0.004 * math.sin(2 * math.pi * 0.5 * t)
            group.send_targets([a, -a, 0.5 * a, -0.5 * a], 0.01 + 0.5 * a)
            k += 1
            time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))

    group.cycle_stats.late.clear()
    group.cycle_stats.busy.clear()
    s0 = group.pdo_stats()
    cpu0, cyc_cpu0, w0 = time.process_time(), group.cycle_cpu, time.monotonic()
    th = threading.Thread(target=publisher, daemon=True)
    th.start()
    time.sleep(seconds)
    stop.set()
    th.join()
    wall = time.monotonic() - w0
    s1 = group.pdo_stats()
    syncs = s1["syncs"] - s0["syncs"]
    lost = {k: max(0, syncs - (s1["received"][k] - s0["received"][k]) - 1) for k in s1["received"]}
    return {"wall": wall, "syncs": syncs, "lost": lost, "rate": syncs / wall,
            "cpu_process": (time.process_time() - cpu0) / wall,
            "cpu_cycle_thread": (group.cycle_cpu - cyc_cpu0) / wall,
            "cycle": group.cycle_stats.summary(), "fault": group.fault, "overruns": group.overruns}


def ramp_lag(cfg, channel: str, eds=None, speed: float = 0.005, seconds: float = 1.0) -> list[float]:
    """Lag (s) of cable_1's position actual value behind a streamed ramp at ``speed`` m/s:
    (commanded - actual) / speed, sampled at 100 Hz after the first 0.2 s."""
    kw = {"eds": eds} if eds else {}
    lags = []
    with DriveEmulator.from_axes(cfg, channel, **kw) as emu:
        g = AxisGroup(cfg, channel, **kw).start()
        try:
            g.enable()
            cable, ins, _ = g.read_positions()
            t0 = time.monotonic()
            a = cfg.axes[0]
            while (t := time.monotonic() - t0) < seconds:
                cmd = cable[0] + speed * t
                g.send_targets(cable + [speed * t, 0, 0, 0], ins)
                if t > 0.2:
                    lags.append((cmd - a.to_metres(int(round(emu.drives[1].p_act)))) / speed)
                time.sleep(0.01)
        finally:
            g.close()
    return lags


def csp_eds(tmpdir) -> str:
    """The shipped EDS with CSP added to 0x6502 (a drive that offers mode 8)."""
    from catheter_drake.devices.canopen_drives.emulator import EDS_FILE
    import pathlib
    text = EDS_FILE.read_text()
    i = text.index("[6502]")
    j = text.index("DefaultValue=0x00000021", i)
    p = pathlib.Path(tmpdir) / "csp.eds"
    p.write_text(text[:j] + "DefaultValue=0x000000A1" + text[j + len("DefaultValue=0x00000021"):])
    return str(p)


def fault_trials(cfg, channel: str, trials: int) -> dict:
    out = {}
    kinds = [("emcy", 4), ("heartbeat_loss", 3), ("power_loss", 2), ("bus_silent", None)]
    with DriveEmulator.from_axes(cfg, channel) as emu:
        g = AxisGroup(cfg, channel).start()
        try:
            for kind, node in kinds:
                lat = []
                for _ in range(trials):
                    g.enable()
                    time.sleep(0.05 + 0.02 * len(lat) / max(trials, 1))   # vary the heartbeat phase
                    t = emu.inject(node, kind, code=0x2310)
                    end = time.monotonic() + 2.0
                    alive = [d.id for d in emu.drives.values() if d.powered]
                    while time.monotonic() < end and not all(emu.events_of("cw_quick_stop", n, after=t) for n in alive):
                        time.sleep(0.002)
                    qs = [emu.events_of("cw_quick_stop", n, after=t) for n in alive]
                    if all(qs):
                        lat.append(max(e[0].t for e in qs) - t)
                    emu.clear(node)
                    for attempt in range(20):          # the rebooted drive's boot-up may still be in flight
                        time.sleep(0.05)
                        try:
                            g.acknowledge_fault()
                            break
                        except FaultActive:
                            if attempt == 19:
                                raise
                out[kind] = lat
        finally:
            g.close()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--load", type=int, default=0, help="CPU-spinning processes during streaming")
    ap.add_argument("--lag", action="store_true", help="only: lag behind a streamed ramp, pp vs csp")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of the host's cycle and "
                                                                "receive threads")
    ap.add_argument("--emulator-rt-priority", type=int, default=0, help="SCHED_FIFO priority of the emulated "
                                                                         "drives' threads (they stand for hardware)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.CRITICAL)   # the fault trials trip on purpose
    cfg = load_axes()
    if args.lag:
        import tempfile
        with tempfile.TemporaryDirectory() as d:
            for name, eds in (("profile position (mode 1, handshake)", None), ("cyclic sync. position (mode 8)",
                                                                                csp_eds(d))):
                xs = ramp_lag(cfg, f"bench-lag-{len(name)}", eds)
                print(f"{name:38s}: lag behind a 5 mm/s streamed ramp median {statistics.median(xs) * 1e3:.1f} ms, "
                      f"p95 {sorted(xs)[int(0.95 * len(xs))] * 1e3:.1f} ms (n={len(xs)})")
        return 0
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, realtime_priority=args.rt_priority))
    stop = multiprocessing.Event()
    load = [multiprocessing.Process(target=_spin, args=(stop,), daemon=True) for _ in range(args.load)]
    with DriveEmulator.from_axes(cfg, "bench-can", realtime_priority=args.emulator_rt_priority):
        g = AxisGroup(cfg, "bench-can").start()
        g.enable()
        for p in load:
            p.start()
        try:
            r = stream(g, args.seconds)
        finally:
            stop.set()
            for p in load:
                p.join()
        late = sorted(g.cycle_stats.late)
        g.close()
    c = r["cycle"]
    q = lambda p: late[min(len(late) - 1, int(p * len(late)))] * 1e3
    print(f"load: {args.load} spinning processes; cycle thread SCHED_FIFO: {g.realtime} "
          f"(priority {args.rt_priority})")
    print(f"lateness quantiles (ms): p50 {q(0.5):.3f}  p90 {q(0.9):.3f}  p99 {q(0.99):.3f}  p99.9 {q(0.999):.3f}  "
          f"max {late[-1] * 1e3:.3f}; cycles > 10 ms late: {sum(x > 0.01 for x in late)}, "
          f"> 30 ms: {sum(x > 0.03 for x in late)} of {len(late)}")
    print(f"streaming {r['wall']:.1f} s: {r['syncs']} SYNCs ({r['rate']:.2f} Hz), 5 axes")
    print(f"lost TPDOs per axis: {r['lost']}   fault during run: {r['fault'] or 'none'}")
    print(f"cycle wake-up lateness: median {c['late_median'] * 1e3:.3f} ms, p95 {c['late_p95'] * 1e3:.3f} ms, "
          f"max {c['late_max'] * 1e3:.3f} ms; cycles woken > 2 periods late: {r['overruns']}")
    print(f"cycle busy time: median {c['busy_median'] * 1e3:.3f} ms, p95 {c['busy_p95'] * 1e3:.3f} ms")
    print(f"CPU: cycle thread {100 * r['cpu_cycle_thread']:.1f} % of one core; whole process "
          f"(host + 5 emulated drives + streamer) {100 * r['cpu_process']:.1f} %")
    if args.trials:
        lat = fault_trials(cfg, "bench-can-faults", args.trials)
        for kind, xs in lat.items():
            if xs:
                print(f"fault {kind:15s} -> quick-stop frame at all drives: median {statistics.median(xs) * 1e3:.1f} ms,"
                      f" max {max(xs) * 1e3:.1f} ms (n={len(xs)})")
            else:
                print(f"fault {kind}: no quick stop observed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
