"""The hardware plant: NDI Aurora tracker + five CANopen stepper drives, and its safety.

Built by :func:`add_hardware_plant` (the station's ``add_plant(..., hardware=True)``),
with exactly the shared plant ports (:data:`~.ports.PLANT_INPUTS` ->
:data:`~.ports.PLANT_OUTPUTS`), so the station and the controller block do not know
which plant they drive.

* :class:`HardwareSession` owns the devices (handles live here and on the Systems, never
  in a Context): the :class:`~catheter_drake.devices.canopen_drives.drive.AxisGroup`, the
  :class:`~catheter_drake.devices.aurora.driver.AuroraDriver`, a host-thread tracker watchdog, and the
  fault report.
* :class:`HardwareDrives` (LeafSystem): every ``drives_period`` a discrete update limits
  the command (range, then rate: at most ``max_speed * period`` per update) and latches
  the measured positions of the drives into discrete state; a publish event at the same
  period streams the limited command to the bus (``AxisGroup.send_targets``, which
  clips to the axes' software limits and rate-limits again in wall time). At
  initialisation (``Simulator.Initialize``, the operator's "start") it enables the
  drives and moves them to the initial command.
* :class:`SafetySupervisor` (LeafSystem, added at the top level next to the station by
  :func:`~.run.build_hardware_run`, because the solver status comes from the controller):
  trips on a failed FE-loop step (controller ``fe_status``) and latches the session's
  fault state into its output ``safety_fault`` = [tripped (0/1), code] (codes:
  :data:`FAULT_CODES`).

Safety. Any fault stops all axes by a CiA 402 quick stop sent to every drive at once:

=================================  ==============================================================
fault                              detected by
=================================  ==============================================================
drive EMCY, drive fault bit,       ``AxisGroup`` in its own CAN thread (trips itself in < 1 ms of
following error, heartbeat lost,   the frame, or at its timeout: heartbeat 50 ms, 3 missed SYNC
missing TPDOs, bus silent          answers), reported through ``on_fault``
bus-timing process ended or        ``AxisGroup``'s cycle thread: its end within one SYNC period
silent; this process too late to   (``timing_process_lost``), no SYNC for host_heartbeat_timeout
feed it (heartbeat stopped)        (``timing_stalled``), the heartbeat stopped, when this process
                                   runs again (``host_stalled``; the drives stopped by themselves)
tracker invalid > timeout          the session's watchdog thread (wall clock, every
                                   ``watchdog_period``): no usable Aurora sample for longer than
                                   ``hardware.tracker_invalid_timeout``
solver failure                     ``SafetySupervisor`` publish, the step after ``fe_status``
                                   exceeds ``hardware.max_solver_failures``
non-finite command                 ``HardwareDrives`` update (the command is not forwarded)
Diagram behind real time by more   ``DeadlineMonitor`` publish (wall clock against simulated time)
than ``hardware.max_lag``
=================================  ==============================================================

Real time. :class:`DeadlineMonitor` measures, at the ticks of each loop (FE loop, robot
loop, drives), how late in wall time the Diagram runs: the lateness of a tick at simulated
time t is ``wall - (wall_0 + t)``; a tick later than its loop's period is an overrun. Per
loop: ticks, overruns, worst lateness (``HardwareSession.deadlines``, in the run summary);
the present lateness and the overrun count are the station output ``deadline_status``
(logged). A warning is logged once a loop's overruns reach ``hardware.overrun_warning``.

After a trip the drives hold (quick stop option 6: ramp, then stay in QUICK STOP ACTIVE;
the host repeats the quick-stop controlword every cycle and sends no new set-point).
Only :meth:`HardwareSession.resume` (an explicit operator action: acknowledge, re-enable
holding the present position) lets them move again. Every fault is logged (``logging``
error), kept in :attr:`HardwareSession.faults` and, with a ``fault_log`` path, appended
to a JSON-lines file at once.

Units: SI (m, s), world frame (the tracker calibration maps Aurora to world).
"""
from __future__ import annotations

import collections
import dataclasses
import json
import logging
import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from catheter_drake.devices.aurora.calibration import RigidCalibration
from catheter_drake.devices.aurora.driver import AuroraBringUpError, AuroraDriver, AuroraPortError
from catheter_drake.devices.aurora.system import AuroraTracker
from catheter_drake.devices.canopen_drives import drive as _drive
from catheter_drake.devices.canopen_drives.drive import AxisGroup, FaultRecord

from .hardware_spec import CommandLimits, DevicesSpec, HardwareSpec, load_devices
from .ports import N_CABLES, PlantPorts

__all__ = ["HardwareOpenError", "DeadlineMonitor", "FELL_BEHIND", "HardwareFault", "HardwareSession", "HardwareDrives", "SafetySupervisor", "add_hardware_plant",
           "hardware_session", "FAULT_CODES"]

log = logging.getLogger(__name__)

TRACKER_INVALID = "tracker_invalid"
SOLVER_FAILURE = "solver_failure"
BAD_COMMAND = "bad_command"
OPERATOR = "operator_quick_stop"
FELL_BEHIND = "fell_behind"
FAULT_CODES = {"none": 0, "drives": 1, TRACKER_INVALID: 2, SOLVER_FAILURE: 3, BAD_COMMAND: 4, OPERATOR: 5,
               FELL_BEHIND: 6}


class HardwareOpenError(RuntimeError):
    """A device of the hardware plant could not be opened or brought up; the one-line
    message names the device, what failed and what to do. Nothing was left moving."""


@dataclasses.dataclass(frozen=True)
class HardwareFault:
    """One fault. ``t``: ``time.monotonic()`` of the fault itself (for a timeout, the
    instant the allowance ran out), ``t_seen``: when it was acted on; ``source``: a key
    of :data:`FAULT_CODES`; ``kind``: the detailed kind (an AxisGroup kind for drives)."""

    t: float
    t_seen: float
    source: str
    kind: str
    detail: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def __str__(self):
        return f"{self.source}/{self.kind}: {self.detail}"


class HardwareSession:
    """The devices of one hardware plant and their fault report.

    ``devices``: the device file's settings; ``spec``: the scenario's hardware field;
    ``aurora_port`` overrides ``devices.aurora_port``; ``fault_log``: JSON-lines file
    every fault is appended to as it happens.
    """

    def __init__(self, devices: DevicesSpec, spec: HardwareSpec | None = None, aurora_port: str | None = None,
                 fault_log: str | Path | None = None):
        self.devices = devices
        self.spec = spec or HardwareSpec()
        self.aurora_port = aurora_port or self.spec.aurora_port or devices.aurora_port
        self.axes = devices.load_axes()
        self.calibration = RigidCalibration.identity()
        if devices.calibration:
            cal = devices.path(devices.calibration)
            try:
                self.calibration = RigidCalibration.load(cal)
            except (OSError, ValueError) as e:
                why = "not found" if isinstance(e, FileNotFoundError) else f"unreadable ({e})"
                raise HardwareOpenError(f"tracker calibration {cal} ({devices.source}: calibration) {why}; make it "
                                        f"with: catheter-aurora-calibrate pairs.csv {cal}") from e
        self.fault_log = Path(fault_log) if fault_log else None
        self.group: Optional[AxisGroup] = None
        self.driver: Optional[AuroraDriver] = None
        self.faults: list[HardwareFault] = []
        self._lock = threading.RLock()
        self._tripping = False
        self._closing = False
        self._armed = False
        self._armed_once = False            # the operator's start has happened
        self._last_good = 0.0
        self._stop = threading.Event()
        self._watchdog: Optional[threading.Thread] = None
        self.watchdog_late_max = 0.0        # s, worst wake-up lateness of the watchdog thread
        self.deadlines: dict[str, dict] = {}  # loop name -> ticks, overruns, worst_lateness_s (DeadlineMonitor)

    # ------------------------------------------------------------------ life cycle
    def open(self) -> "HardwareSession":
        """Connect the drives (NMT start, configured, disabled) and bring the Aurora to tracking."""
        d = self.devices
        what = f"drives ({d.source})"
        try:
            eds = {"eds": d.path(d.drive_eds)} if d.drive_eds else {}
            self.group = AxisGroup(self.axes, d.can_channel, d.can_interface, on_fault=self._on_drive_fault, **eds)
            self.group.start()
            what = f"Aurora ({d.source})"
            self.driver = d.aurora_driver(self.aurora_port)
            self.driver.open()
        except (_drive.DriveError, AuroraBringUpError) as e:
            self.close()
            hint = ""
            if isinstance(e, AuroraBringUpError) and not isinstance(e, AuroraPortError):
                hint = (f"; is the Aurora's system control unit on, and is {self.aurora_port} its port "
                        f"(ls -l /dev/serial/by-id/)?")
            raise HardwareOpenError(f"{what}: {e}{hint}") from e
        except BaseException:
            self.close()
            raise
        self._stop.clear()
        self._watchdog = threading.Thread(target=self._watch, name="tracker-watchdog", daemon=True)
        self._watchdog.start()
        return self

    def close(self) -> None:
        """Stop the watchdog, quick-stop and disconnect the drives, close the Aurora. Safe twice."""
        self._stop.set()
        if self._watchdog is not None and self._watchdog is not threading.current_thread():
            self._watchdog.join(1.0)
        self._watchdog = None
        self._armed = False
        self._closing = True
        if self.group is not None:
            try:
                self.group.close()
            except Exception:
                log.exception("closing the drives failed")
            self.group = None
        if self.driver is not None:
            try:
                self.driver.close()
            except Exception:
                log.exception("closing the Aurora failed")
            self.driver = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ operator actions
    def prepare(self, cable_displacement, insertion: float, timeout: float = 20.0) -> None:
        """Operator start: reset drives left in FAULT by an earlier run, enable the drives,
        move (profile position) to the start pose, arm the tracker watchdog. Raises (nothing
        moves) if a fault of this session is active."""
        f = self.active_fault()
        if f is not None:
            if self._armed_once or f.source != "drives":
                raise _drive.FaultActive(f"cannot start: fault {f} (call resume())")
            # drives found in FAULT while opening (left so by an earlier run): the operator's
            # start acknowledges them (acknowledge_fault refuses while a drive is silent)
            log.warning("drive fault found at start (%s): the operator's start resets it", f)
            self.group.acknowledge_fault()
            now = time.monotonic()
            with self._lock:
                self.faults.append(HardwareFault(now, now, "none", "start_acknowledged",
                                                 "operator start reset the drive faults found when opening"))
                self._write(self.faults[-1])
        self.group.enable()
        lim = self.devices.limits
        c = np.clip(np.asarray(cable_displacement, float), lim.cable_min, lim.cable_max)
        self.group.move_to(c, float(np.clip(insertion, lim.insertion_min, lim.insertion_max)), timeout=timeout)
        self.arm()

    def arm(self) -> None:
        """(Re)start the tracker watchdog's clock now."""
        with self._lock:
            self._last_good = time.monotonic()
            self._armed = True
            self._armed_once = True

    def resume(self) -> None:
        """Explicit operator action after a fault: acknowledge (the cause must be gone),
        enable holding the present position, re-arm the watchdog. The fault history stays."""
        with self._lock:
            self._armed = False
        self.group.acknowledge_fault()
        self.group.enable()
        with self._lock:
            self.faults.append(HardwareFault(time.monotonic(), time.monotonic(), "none", "resumed",
                                             "operator acknowledged and re-enabled"))
            self._write(self.faults[-1])
        self.arm()

    def quick_stop(self, reason: str = "operator request") -> None:
        self.trip(OPERATOR, OPERATOR, reason)

    # ------------------------------------------------------------------ faults
    def active_fault(self) -> Optional[HardwareFault]:
        """The first fault since the last resume() while the axes are stopped."""
        with self._lock:
            if self.group is None or self.group.fault is None:
                return None
            since = []
            for f in self.faults:
                since = [] if f.source == "none" else since + [f]
            return since[0] if since else None

    def trip(self, source: str, kind: str, detail: str, t: float | None = None) -> None:
        """Record a fault and quick-stop every axis (a no-op for the bus if already stopped)."""
        now = time.monotonic()
        f = HardwareFault(now if t is None else t, now, source, kind, detail)
        with self._lock:
            self.faults.append(f)
            self._write(f)
            self._tripping = True
            try:
                if self.group is not None:
                    self.group.quick_stop(f"{source}: {detail}")
            finally:
                self._tripping = False
        log.error("hardware fault, all axes stopped: %s", f)

    def _on_drive_fault(self, rec: FaultRecord) -> None:
        if rec.kind == _drive.OPERATOR and (self._tripping or self._closing):
            return                          # our own quick stop (recorded) or the stop on close
        f = HardwareFault(rec.t, time.monotonic(), "drives", rec.kind, str(rec))
        with self._lock:
            self.faults.append(f)
            self._write(f)
        log.error("hardware fault, all axes stopped: %s", f)

    def _write(self, f: HardwareFault) -> None:
        if self.fault_log is None:
            return
        with open(self.fault_log, "a") as fh:
            fh.write(json.dumps({"kind": "fault", **f.to_dict()}) + "\n")

    def _watch(self) -> None:
        """Tracker watchdog (host clock): no usable sample for longer than the allowance trips."""
        period = self.devices.watchdog_period
        timeout = self.spec.tracker_invalid_timeout
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            self.watchdog_late_max = max(self.watchdog_late_max, now - next_t)
            drv = self.driver
            if drv is not None and self._armed:
                handles = drv.handles
                h = handles[self.devices.tool_index] if len(handles) > self.devices.tool_index else None
                pose = drv.latest(h) if h is not None else None
                with self._lock:
                    if pose is not None and pose.usable and drv.state != "failed":
                        self._last_good = max(self._last_good, pose.host_time_s)
                    if now - self._last_good > timeout and self.active_fault() is None:
                        self._armed = False
                        why = f"driver {drv.state}: {drv.last_error}" if drv.state == "failed" else (
                            "no sample" if pose is None else f"last sample: {pose.invalid_reason or 'usable'}")
                        self.trip(TRACKER_INVALID, TRACKER_INVALID,
                                  f"no usable Aurora sample for {1e3 * (now - self._last_good):.0f} ms "
                                  f"(allowed {1e3 * timeout:.0f} ms; {why})", t=self._last_good + timeout)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()


class HardwareDrives(LeafSystem):
    """The five drives as a Drake block (handles on the System via ``session``).

    Inputs ``cable_displacement`` (4, m) and ``insertion`` (1, m): commands. Outputs
    ``measured_cable_displacement`` (4, m), ``measured_insertion`` (1, m): the drives'
    position actual values latched at each update; ``limited_command`` (5, m): what is
    streamed to the bus; ``bad_commands`` (1): non-finite commands refused so far.

    Discrete state: [limited command (5), measured (5), bad commands (1)].
    """

    def __init__(self, session: HardwareSession, period: float, limits: CommandLimits,
                 initial_cable=None, initial_insertion: float = 0.0, move_to_start: bool = True):
        super().__init__()
        self.session = session
        self.period = float(period)
        self.move_to_start = bool(move_to_start)
        n = N_CABLES
        self.lo = np.array([limits.cable_min] * n + [limits.insertion_min])
        self.hi = np.array([limits.cable_max] * n + [limits.insertion_max])
        self.vmax = np.array([limits.cable_max_speed] * n + [limits.insertion_max_speed])
        c0 = np.zeros(n) if initial_cable is None else np.asarray(initial_cable, float)
        x0 = np.zeros(11)
        x0[:5] = np.clip(np.concatenate([c0, [initial_insertion]]), self.lo, self.hi)
        cable, ins, _ = session.group.read_positions()
        x0[5:10] = np.concatenate([cable, [ins]])
        self._u = self.DeclareVectorInputPort("cable_displacement", n)
        self._ins = self.DeclareVectorInputPort("insertion", 1)
        self._x = self.DeclareDiscreteState(x0)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(self.period, 0.0, self._send)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("measured_cable_displacement", n,
                                     lambda c, o: o.SetFromVector(self._xv(c)[5:9]), xd)
        self.DeclareVectorOutputPort("measured_insertion", 1, lambda c, o: o.SetFromVector(self._xv(c)[9:10]), xd)
        self.DeclareVectorOutputPort("limited_command", 5, lambda c, o: o.SetFromVector(self._xv(c)[:5]), xd)
        self.DeclareVectorOutputPort("bad_commands", 1, lambda c, o: o.SetFromVector(self._xv(c)[10:]), xd)
        self.send_log: collections.deque = collections.deque(maxlen=100_000)   # (wall s, sim s, sent?)

    def _xv(self, context):
        return context.get_discrete_state(self._x).get_value()

    def _start(self, context, state):
        x = np.array(self._xv(context))
        if self.move_to_start:
            self.session.prepare(x[:4], x[4])
        else:
            self.session.group.enable()
            self.session.arm()
        cable, ins, _ = self.session.group.read_positions()
        x[5:10] = np.concatenate([cable, [ins]])
        state.get_mutable_discrete_state().get_mutable_vector(0).SetFromVector(x)
        return EventStatus.Succeeded()

    def limit(self, x_prev: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Range, then rate limit (per period) of a 5-vector command (m)."""
        target = np.clip(command, self.lo, self.hi)
        step = self.vmax * self.period
        return x_prev + np.clip(target - x_prev, -step, step)

    def _update(self, context, discrete_state):
        x = np.array(self._xv(context))
        cmd = np.concatenate([self._u.Eval(context), self._ins.Eval(context)])
        if np.all(np.isfinite(cmd)):
            x[:5] = self.limit(x[:5], cmd)
        else:
            x[10] += 1
            if x[10] == 1 or self.session.active_fault() is None:
                self.session.trip(BAD_COMMAND, BAD_COMMAND, f"non-finite command {cmd.tolist()} at t = "
                                                            f"{context.get_time():.3f} s (not sent)")
        cable, ins, _ = self.session.group.read_positions()
        x[5:10] = np.concatenate([cable, [ins]])
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
        return EventStatus.Succeeded()

    def _send(self, context):
        x = self._xv(context)
        sent = self.session.group.send_targets(x[:4], float(x[4]))
        self.send_log.append((time.monotonic(), context.get_time(), sent))
        return EventStatus.Succeeded()


class SafetySupervisor(LeafSystem):
    """Trips the session on solver failures and reports its fault state.

    Input ``fe_status`` (1: failed FE-loop steps so far, from the controller). Output
    ``safety_fault`` (2): [1 if the axes are stopped by a fault else 0, code of the first
    fault (:data:`FAULT_CODES`)], latched each ``period`` (s).
    """

    def __init__(self, session: HardwareSession, period: float, max_solver_failures: int = 0):
        super().__init__()
        self.session = session
        self.period = float(period)
        self.max_failures = int(max_solver_failures)
        self._fe = self.DeclareVectorInputPort("fe_status", 1)
        self._x = self.DeclareDiscreteState(2)
        self.DeclarePeriodicPublishEvent(self.period, 0.0, self._check)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._latch)
        self.DeclareVectorOutputPort("safety_fault", 2, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._x).get_value()), {self.xd_ticket()})
        self._reported = 0.0

    def _check(self, context):
        n = float(self._fe.Eval(context)[0])
        if n > self.max_failures and n > self._reported:
            first = self._reported <= self.max_failures
            self._reported = n
            if first or self.session.active_fault() is None:
                self.session.trip(SOLVER_FAILURE, SOLVER_FAILURE,
                                  f"{n:.0f} failed FE-loop steps (allowed {self.max_failures}) at t = "
                                  f"{context.get_time():.3f} s")
        return EventStatus.Succeeded()

    def _latch(self, context, discrete_state):
        f = self.session.active_fault()
        discrete_state.get_mutable_vector(self._x).SetFromVector(
            [0.0, 0.0] if f is None else [1.0, float(FAULT_CODES.get(f.source, 1))])
        return EventStatus.Succeeded()


class DeadlineMonitor(LeafSystem):
    """Real-time deadlines of the hardware Diagram (see module doc). ``loops``: name ->
    period (s); one periodic publish per loop. Output ``deadline_status`` (3): [present
    lateness (s), overruns of all loops so far, worst lateness so far (s)]. Lateness is
    measured against real time (the hardware runs at real-time rate 1); the reference
    ``wall_0`` is taken at the first tick, after the operator's start (initialisation)."""

    def __init__(self, session: HardwareSession, loops: dict[str, float]):
        super().__init__()
        self.session = session
        self.loops = {k: float(v) for k, v in loops.items()}
        self._wall0: float | None = None
        self._now = 0.0
        self._warned: set[str] = set()
        self._stopped = False
        session.deadlines = {k: {"period_s": v, "ticks": 0, "overruns": 0, "worst_lateness_s": 0.0}
                             for k, v in self.loops.items()}
        for name, period in self.loops.items():
            self.DeclarePeriodicPublishEvent(period, 0.0, lambda c, name=name: self._tick(c, name))
        self.DeclareVectorOutputPort("deadline_status", 3, self._status, {self.time_ticket()})

    def lateness(self, context) -> float:
        now = time.monotonic()
        t = context.get_time()
        if self._wall0 is None:
            self._wall0 = now - t
        return now - (self._wall0 + t)

    def _tick(self, context, name):
        late = self.lateness(context)
        self._now = late
        d = self.session.deadlines[name]
        d["ticks"] += 1
        d["worst_lateness_s"] = max(d["worst_lateness_s"], late)
        if late > d["period_s"]:
            d["overruns"] += 1
            if d["overruns"] >= self.session.spec.overrun_warning and name not in self._warned:
                self._warned.add(name)
                log.warning("%s: %d deadline overruns (worst %.0f ms late, period %.0f ms): the PC does not "
                            "keep up with real time", name, d["overruns"], 1e3 * d["worst_lateness_s"],
                            1e3 * d["period_s"])
        max_lag = self.session.spec.max_lag
        if late > max_lag and not self._stopped:        # recorded even if another fault stopped the axes first
            self._stopped = True
            self.session.trip(FELL_BEHIND, FELL_BEHIND,
                              f"the hardware loop is {1e3 * late:.0f} ms behind real time at t = "
                              f"{context.get_time():.3f} s ({name}; allowed {1e3 * max_lag:.0f} ms)")
        return EventStatus.Succeeded()

    def _status(self, context, output):
        dl = self.session.deadlines.values()
        output.SetFromVector([self._now, float(sum(d["overruns"] for d in dl)),
                              max((d["worst_lateness_s"] for d in dl), default=0.0)])


# ---------------------------------------------------------------------- builders
def hardware_devices(scenario) -> DevicesSpec:
    """The device file named by ``scenario.hardware``, loaded and checked (a ConfigError
    naming the file and field when it is missing or wrong); opens nothing."""
    spec = getattr(scenario, "hardware", None) or HardwareSpec()
    return load_devices(spec.devices_path(scenario.source))


def add_hardware_plant(builder: DiagramBuilder, scenario, initial_insertion: float,
                       fault_log: str | Path | None = None):
    """Open the devices named by ``scenario.hardware`` and add the hardware plant to
    ``builder``: ``hardware_tracker`` (AuroraTracker) and ``hardware_drives``
    (HardwareDrives). Returns :class:`~.plant.PlantPorts` by the shared names."""
    spec = getattr(scenario, "hardware", None) or HardwareSpec()
    devices = hardware_devices(scenario)
    session = HardwareSession(devices, spec, fault_log=fault_log).open()
    try:
        tracker = builder.AddNamedSystem("hardware_tracker", AuroraTracker(
            session.driver, session.calibration, devices.tracker_period, devices.tracker_stale_after,
            devices.tool_index))
        drives = builder.AddNamedSystem("hardware_drives", HardwareDrives(
            session, devices.drives_period, devices.limits, None, initial_insertion))
        monitor = builder.AddNamedSystem("deadline_monitor", DeadlineMonitor(session, {
            "fe_loop": 1.0 / scenario.fe_loop.rate, "robot_loop": 1.0 / scenario.plant.tracker.rate,
            "drives": devices.drives_period}))
    except BaseException:
        session.close()
        raise
    return PlantPorts(
        inputs={"cable_displacement": drives.GetInputPort("cable_displacement"),
                "insertion": drives.GetInputPort("insertion")},
        outputs={"tip_position": tracker.GetOutputPort("tip_position"),
                 "tip_valid": tracker.GetOutputPort("tip_valid"),
                 "measured_cable_displacement": drives.GetOutputPort("measured_cable_displacement"),
                 "measured_insertion": drives.GetOutputPort("measured_insertion")},
        extras={"deadline_status": monitor.GetOutputPort("deadline_status")})


def hardware_session(station) -> HardwareSession:
    """The HardwareSession of a hardware station (or plant) Diagram."""
    return station.GetSubsystemByName("hardware_drives").session
