"""A CANopen host (AxisGroup on a ``udp_host`` bus) in a process of its own, for
tests/devices/test_bus_timing.py: the test process plays the drives and the operator.

    python bus_host_child.py '{"channel": ..., "bus": {...bus overrides}}'

Prints ``ready <timing mode> <timing pid>`` once enabled, ``fault <kind> <text>`` for each
fault as it happens; reads commands on stdin: ``gil S`` (hold the GIL S s in one C call,
then print ``held <s> overruns <n>``), ``resume`` (acknowledge_fault and
enable, then print ``resumed``), ``faults`` (print ``faults <json list of [kind,
detail]>``, the whole fault log); stdin closed: close the group and exit.
"""
import dataclasses
import json
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))     # the repository, for tools/

from catheter_drake.devices.canopen_drives.axes import load_axes          # noqa: E402
from catheter_drake.devices.canopen_drives.drive import AxisGroup         # noqa: E402
from tools.bench_bus_timing import hold_gil                               # noqa: E402


def main() -> int:
    args = json.loads(sys.argv[1])
    cfg = load_axes()
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, **args.get("bus", {})))

    lock = threading.Lock()

    def say(*words):
        with lock:                      # one whole line at a time from any thread
            sys.stdout.write(" ".join(map(str, words)) + "\n")
            sys.stdout.flush()

    def report(rec):
        say("fault", rec.kind, str(rec).replace("\n", " "))
    g = AxisGroup(cfg, args["channel"], "udp_host", on_fault=report).start()
    try:
        g.enable()
        say("ready", g.timing_mode, g.timing.pid if g.timing else 0)
        for line in sys.stdin:
            cmd = line.split()
            if cmd and cmd[0] == "gil":
                held = hold_gil(float(cmd[1]), burn=False)
                say("held", f"{held:.3f}", "overruns", g.overruns)
            elif cmd and cmd[0] == "resume":
                g.acknowledge_fault()
                g.enable()
                say("resumed", g.timing.expired if g.timing else None)
            elif cmd and cmd[0] == "faults":
                say("faults", json.dumps([[f.kind, f.detail] for f in g.fault_log]))
    finally:
        g.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
