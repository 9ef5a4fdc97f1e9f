"""The teleoperation application: the station with the chosen plant, driven in real time
by the chosen insertion input through the insertion gate, with operator feedback in
Meshcat and a crash-safe run log.

Diagram (:func:`build_teleop`)::

    input device --insertion_request--> gate --insertion_request--> station
        ^                                 |  ^                          |
        +-------- insertion_limit --------+  +----- contact_forces -----+

plus the run logger (:class:`catheter_drake.systems.logger.RunLogger`: the station's
logged outputs, ``device_request`` = the device's request before the gate,
``insertion_request`` = after it, ``gate_status``, ``input_status``, the contact
forces) and, with Meshcat, the station's visualiser (catheter, contact-force arrows)
and the :class:`catheter_drake.teleop.display.OperatorDisplay` (warning colours and text, tracking
error, insertion).

Plants (``plant``): ``sim`` (the simulated robot), ``bench`` (the hardware plant on the
virtual bench: emulated drives and Aurora backed by a simulated robot,
:mod:`catheter_drake.systems.bench`), ``hardware`` (the real devices named by the
scenario's ``hardware`` section, with ``hardware_overrides`` such as
``{"devices": "rig.yaml", "aurora_port": "/dev/ttyUSB0"}`` applied, :func:`with_hardware`).

:class:`TeleopApp.run` advances the simulator paced to real time in short chunks and
stops, safely, on the first of: Ctrl-C (SIGINT; the handler only sets a flag, checked
between chunks), SIGTERM, the input's stop (Meshcat STOP button, ``q`` key, gamepad
stop button, handle stop bit), a hardware fault (the session has already quick-stopped
every axis), the browser closed (a Meshcat connection had existed and
none is left for ``browser_grace`` s), ``duration``, or an error. Safe stop: the input
is halted (the request holds where it is) and the loop runs ``settle`` s more so the
drives come to rest on the held insertion; the hardware plant's session is closed
(drives held, then disabled by the session). The log's end record gets the reason. The
log and fault log are written under temporary names (``.partial``) and renamed, with the
summary written, when the run ends: a run that cannot start leaves the previous run's
files as they were.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from catheter_drake.files import partial_path, write_text_atomic
from catheter_drake.scenario import Scenario
from catheter_drake.systems.logger import RunLogger
from catheter_drake.systems.run import LOGGED_CONTACTS, LOGGED_VECTORS, frozen_heap
from catheter_drake.systems.station import make_station

from .device import InsertionDevice
from .display import OperatorDisplay
from .gate import InsertionGate
from .input_system import InsertionInput
from .spec import TeleopSpec

__all__ = ["TeleopApp", "TeleopOutcome", "build_teleop", "PLANTS", "effective_spec", "with_hardware"]

PLANTS = ("sim", "bench", "hardware")


@dataclass
class TeleopOutcome:
    reason: str
    log_path: Path
    sim_time_s: float
    wall_time_s: float
    summary: dict = field(default_factory=dict)


def effective_spec(spec: TeleopSpec, scenario: Scenario) -> TeleopSpec:
    """The teleop spec with ``max_speed`` capped by the scenario's insertion drive speed
    (``plant.drives.insertion_max_speed``). Raises ValueError if the scenario's initial
    insertion lies outside [min_insertion, max_insertion]."""
    ins0 = scenario.insertion.value(0.0)
    if not spec.min_insertion <= ins0 <= spec.max_insertion:
        raise ValueError(f"{spec.source}: the scenario {scenario.name!r} starts at insertion {ins0} m, outside "
                         f"[min_insertion, max_insertion] = [{spec.min_insertion}, {spec.max_insertion}] m")
    vmax = min(spec.max_speed, scenario.plant.drives.insertion_max_speed)
    return dataclasses.replace(spec, max_speed=vmax)


def with_hardware(scenario: Scenario, **fields) -> Scenario:
    """A copy of ``scenario`` whose ``hardware`` section has these fields replaced
    (``devices``: device file or name in models/hardware/; ``aurora_port``: serial port
    or pyserial URL; see ``catheter_drake.systems.hardware_spec.HardwareSpec``)."""
    from catheter_drake.systems.hardware_spec import HardwareSpec
    hw = getattr(scenario, "hardware", None) or HardwareSpec()
    names = {f.name for f in dataclasses.fields(hw)}
    bad = sorted(set(fields) - names)
    if bad:
        raise ValueError(f"hardware override {bad[0]!r}: not a field of the scenario's hardware section "
                         f"(fields: {', '.join(sorted(names))})")
    return dataclasses.replace(scenario, hardware=dataclasses.replace(hw, **fields))


@dataclass
class _Built:
    diagram: object
    station: object
    input: InsertionInput
    gate: InsertionGate
    logger: RunLogger
    display: OperatorDisplay | None
    session: object = None
    bench: object = None


def build_teleop(scenario: Scenario, spec: TeleopSpec, device: InsertionDevice, log_path, plant: str = "sim",
                 meshcat=None, hardware_overrides: dict | None = None) -> _Built:
    """Assemble the teleop Diagram (see module doc). The device is owned by the result."""
    if plant not in PLANTS:
        raise ValueError(f"plant {plant!r}: must be one of {PLANTS}")
    if spec.mode not in device.modes:
        raise ValueError(f"input {device.channel_info}: has no {spec.mode} mode (it offers {device.modes})")
    if spec.forces.source == "simulated" and plant != "sim":
        raise ValueError(f"{spec.source}: forces.source = simulated needs the simulated plant (got {plant!r})")
    spec = effective_spec(spec, scenario)
    ins0 = scenario.insertion.value(0.0)
    b = DiagramBuilder()
    session = bench = truth = sup = None
    if plant == "sim":
        station = b.AddNamedSystem("station", make_station(scenario, meshcat=meshcat))
    else:
        from catheter_drake.systems.hardware import SafetySupervisor, hardware_session
        sc = scenario
        if plant == "bench":
            from catheter_drake.systems.bench import VirtualBench
            bench = VirtualBench(scenario).start()
            sc = bench.scenario_for(scenario)
        elif hardware_overrides:
            sc = with_hardware(scenario, **hardware_overrides)
        try:
            station = b.AddNamedSystem("station", make_station(sc, hardware=True, meshcat=meshcat))
        except BaseException:
            if bench is not None:
                bench.close()
            raise
        session = hardware_session(station)
        session.fault_log = Path(log_path).with_suffix("").with_suffix(".faults.jsonl")
        sup = b.AddNamedSystem("safety_supervisor", SafetySupervisor(session, session.devices.supervisor_period,
                                                                     session.spec.max_solver_failures))
        b.Connect(station.GetOutputPort("fe_status"), sup.GetInputPort("fe_status"))
        if bench is not None:
            truth = b.AddNamedSystem("bench_truth", bench.truth_system())
    inp = b.AddNamedSystem("input", InsertionInput(device, spec, ins0))
    gate = b.AddNamedSystem("gate", InsertionGate(spec.forces, 1.0 / spec.rate, ins0))
    b.Connect(inp.GetOutputPort("insertion_request"), gate.GetInputPort("requested_insertion"))
    b.Connect(gate.GetOutputPort("insertion_request"), station.GetInputPort("insertion_request"))
    b.Connect(gate.GetOutputPort("insertion_limit"), inp.GetInputPort("insertion_limit"))
    forces = station.GetOutputPort("sim_contact_forces" if spec.forces.source == "simulated" else "contact_forces")
    b.Connect(forces, gate.GetInputPort("contact_forces"))

    def source(name):
        if station.HasOutputPort(name):
            return station.GetOutputPort(name)
        if truth is not None and truth.HasOutputPort(name):
            return truth.GetOutputPort(name)
        return None

    vectors = {n: k for n, k in LOGGED_VECTORS.items() if n == "insertion_request" or source(n) is not None}
    vectors.update(device_request=1, gate_status=4, input_status=4)
    if sup is not None:
        vectors["safety_fault"] = 2
    contacts = tuple(n for n in LOGGED_CONTACTS if source(n) is not None)
    logger = b.AddNamedSystem("logger", RunLogger(log_path, vectors, contacts, scenario.log_rate, header={
        "scenario": scenario.name, "source": scenario.source, "plant": plant, "input": device.channel_info,
        "teleop": spec.source, "mode": spec.mode, "force_warning": spec.forces.warning,
        "force_limit": spec.forces.limit}))
    b.Connect(gate.GetOutputPort("insertion_request"), logger.GetInputPort("insertion_request"))
    b.Connect(inp.GetOutputPort("insertion_request"), logger.GetInputPort("device_request"))
    b.Connect(gate.GetOutputPort("gate_status"), logger.GetInputPort("gate_status"))
    b.Connect(inp.GetOutputPort("input_status"), logger.GetInputPort("input_status"))
    if sup is not None:
        b.Connect(sup.GetOutputPort("safety_fault"), logger.GetInputPort("safety_fault"))
    for n in list(vectors) + list(contacts):
        if n not in ("insertion_request", "device_request", "gate_status", "input_status", "safety_fault"):
            b.Connect(source(n), logger.GetInputPort(n))
    display = None
    if meshcat is not None:
        display = b.AddNamedSystem("operator_display", OperatorDisplay(
            meshcat, spec, insertion_axis=scenario.catheter_spec().insertion_axis))
        b.Connect(forces, display.GetInputPort("contact_forces"))
        b.Connect(gate.GetOutputPort("gate_status"), display.GetInputPort("gate_status"))
        b.Connect(inp.GetOutputPort("input_status"), display.GetInputPort("input_status"))
        b.Connect(station.GetOutputPort("tracking_error"), display.GetInputPort("tracking_error"))
        b.Connect(station.GetOutputPort("measured_insertion"), display.GetInputPort("measured_insertion"))
        b.Connect(gate.GetOutputPort("insertion_request"), display.GetInputPort("insertion_request"))
    return _Built(b.Build(), station, inp, gate, logger, display, session, bench)


class TeleopApp:
    """Args: scenario, teleop spec, the input device (owned), the plant variant, Meshcat
    (optional; needed for the Meshcat input), the output directory and run name."""

    def __init__(self, scenario: Scenario, spec: TeleopSpec, device: InsertionDevice, plant: str = "sim",
                 meshcat=None, out_dir="out", name: str | None = None, hardware_overrides: dict | None = None,
                 browser_grace: float = 1.0, print_status: bool = True):
        self.scenario, self.device, self.plant, self.meshcat = scenario, device, plant, meshcat
        self.name = name or f"teleop_{scenario.name}"
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.log_path = out / f"{self.name}.log.jsonl"
        self.summary_path = out / f"{self.name}.summary.json"
        self.faults_path = out / f"{self.name}.faults.jsonl"
        # written under temporary names, renamed when the run ends: a run that cannot start
        # leaves the previous run's files as they were
        self._tmp = {p: partial_path(p) for p in (self.log_path, self.faults_path)}
        for p in self._tmp.values():
            if p.exists():
                p.unlink()
        self.browser_grace = float(browser_grace)
        self.print_status = print_status
        self._stop_reason: str | None = None
        try:
            self.built = build_teleop(scenario, spec, device, self._tmp[self.log_path], plant, meshcat,
                                      hardware_overrides)
        except BaseException:
            device.shutdown()
            raise
        if self.built.session is not None:
            self.built.session.fault_log = self._tmp[self.faults_path]
        self.spec = self.built.input.spec
        self.simulator = None

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the run to stop at the next chunk boundary (safe from signal handlers and
        other threads: it only sets a flag)."""
        if self._stop_reason is None:
            self._stop_reason = reason

    def _browser_closed(self, state: dict) -> bool:
        mc = self.meshcat
        if mc is None:
            return False
        n = mc.GetNumActiveConnections()
        now = time.monotonic()
        if n > 0:
            state["seen"], state["zero_since"] = True, None
            return False
        if not state.get("seen"):
            return False
        if state.get("zero_since") is None:
            state["zero_since"] = now
        return now - state["zero_since"] >= self.browser_grace

    def run(self, duration: float | None = None, realtime_rate: float = 1.0, chunk: float = 0.05,
            settle: float = 0.2, on_chunk=None) -> TeleopOutcome:
        """Run until a stop condition (module doc); returns the outcome, log written.
        ``on_chunk(app, t)`` is called after every chunk (tests, scripted demos)."""
        b = self.built
        sim = self.simulator = Simulator(b.diagram)
        sim.set_target_realtime_rate(realtime_rate)
        ctx = sim.get_context()
        in_ctx = b.input.GetMyContextFromRoot(ctx)
        handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig, why in ((signal.SIGINT, "Ctrl-C (SIGINT)"), (signal.SIGTERM, "SIGTERM")):
                handlers[sig] = signal.signal(sig, lambda s, f, why=why: self.request_stop(why))
        t0 = time.perf_counter()
        reason, last_msg, browser = None, None, {}
        error = None
        try:
            sim.Initialize()
            with frozen_heap():   # (run.frozen_heap: no full collection over the start heap)
                while reason is None:
                    t = ctx.get_time()
                    if self._stop_reason is not None:
                        reason = self._stop_reason
                    elif b.input.stop_requested(in_ctx):
                        reason = "stop requested by the operator (input device)"
                    elif b.session is not None and b.session.active_fault() is not None:
                        reason = f"hardware fault: {b.session.active_fault()}"
                    elif self._browser_closed(browser):
                        reason = "browser closed"
                    elif duration is not None and t >= duration - 1e-9:
                        reason = "duration reached"
                    else:
                        sim.AdvanceTo(t + chunk)
                        if on_chunk is not None:
                            on_chunk(self, ctx.get_time())
                        if b.display is not None and self.print_status and b.display.message != last_msg:
                            last_msg = b.display.message
                            print(f"[t = {ctx.get_time():7.2f} s] {last_msg}", file=sys.stderr, flush=True)
                # safe stop: hold the insertion where it is and let the drives come to rest on it
                b.input.halt(in_ctx)
                sim.AdvanceTo(ctx.get_time() + settle)
                if b.session is not None and b.session.active_fault() is not None and "hardware fault" not in reason:
                    reason += f"; hardware fault while stopping: {b.session.active_fault()}"
        except Exception as e:  # noqa: BLE001 - any failure must still stop and log
            error = e
            reason = f"error: {type(e).__name__}: {e}"
        finally:
            for sig, h in handlers.items():
                signal.signal(sig, h)
            wall = time.perf_counter() - t0
            summary = self._summary(reason, ctx, wall)
            b.logger.close(**summary)
            self._commit(summary)
            self.close()
        if error is not None:
            raise error
        return TeleopOutcome(reason, self.log_path, summary["sim_time_s"], wall, summary)

    def _commit(self, summary: dict) -> None:
        """Rename the finished log (and fault log) into place and write the summary."""
        os.replace(self._tmp[self.log_path], self.log_path)
        tmp_faults = self._tmp[self.faults_path]
        if tmp_faults.exists():
            os.replace(tmp_faults, self.faults_path)
        elif self.faults_path.exists():
            self.faults_path.unlink()  # the previous run's: this run had none
        write_text_atomic(self.summary_path, json.dumps(summary, indent=2))

    def _summary(self, reason, ctx, wall) -> dict:
        b = self.built
        s = {"reason": reason, "plant": self.plant, "input": self.device.channel_info,
             "sim_time_s": ctx.get_time(), "wall_time_s": wall,
             "realtime_factor": ctx.get_time() / wall if wall > 0 else 0.0}
        try:
            g = b.gate.GetOutputPort("gate_status").Eval(b.gate.GetMyContextFromRoot(ctx))
            s.update(gate_blocks=int(g[3]), final_gate_state=int(g[0]), final_contact_force=float(g[1]),
                     final_insertion_request=b.input.request(b.input.GetMyContextFromRoot(ctx)),
                     final_measured_insertion=float(b.station.GetOutputPort("measured_insertion").Eval(
                         b.station.GetMyContextFromRoot(ctx))[0]))
        except Exception as e:  # noqa: BLE001 - the summary must not hide the stop
            s["summary_error"] = str(e)
        if b.session is not None:
            s["faults"] = [f.to_dict() for f in b.session.faults]
        return s

    def close(self) -> None:
        """Release the device, the display controls, the hardware session, the bench."""
        b = self.built
        self.device.shutdown()
        if b.display is not None:
            b.display.remove()
        if b.session is not None:
            b.session.close()
        if b.bench is not None:
            b.bench.close()
