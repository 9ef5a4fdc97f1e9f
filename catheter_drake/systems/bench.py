"""The virtual bench: the hardware variant end to end with no hardware.

:class:`VirtualBench` runs, in real (wall-clock) time,

* the five emulated CiA 402 drives (:class:`catheter_drake.devices.canopen_drives.emulator.DriveEmulator`)
  on the device file's CAN channel (python-can ``virtual`` bus, in this process);
* a simulated robot: the scenario's plant FE model (:func:`~.plant.plant_model`, the same
  mismatched catheter the simulated plant uses) stepped at ``robot_rate`` with
  position-controlled cables at the drives' *actual* positions (``FEModel.step``, as
  :class:`~.plant.FEPlantSystem` does) — the drives' position actual values (counts)
  move its cables and its insertion through the axes file's conversion. The FE step runs
  in a forked child process (a bench thread sends it the positions and waits for the
  tip): a numpy/LAPACK step holds this process's GIL for milliseconds at a time, which
  would starve the emulated drives that must answer every SYNC;
* the emulated NDI Aurora (:class:`catheter_drake.devices.aurora.emulator.AuroraEmulator`, 40 Hz,
  served on a pty like a USB serial port): its pose source is the simulated robot's tip,
  taken into the tracker frame with the inverse of the device file's calibration (the
  field generator is "mounted" where the calibration says), with the scenario tracker's
  noise (per axis sigma = ``noise_rms / sqrt 3``).

The hardware station then opens these devices like real ones
(:meth:`VirtualBench.scenario_for` points the scenario's ``hardware.aurora_port`` at the
pty). :class:`BenchTruth` is a LeafSystem giving the run logger the simulated robot's
truth (``sim_tip_position``, ``sim_step_failures``, ``sim_contact_forces``), so
:func:`~.run.summarise` computes the same error figures for both plant variants.

Faults on demand: :meth:`inject_drive` (the emulator's fault kinds), :meth:`inject_tracker`
(tool status: missing, out of volume, unplugged), :meth:`mute_tracker`. :meth:`stop_report`
measures, on the drives' side, when each drive entered its quick stop / fault reaction
and when it stood still.

Units: SI (m, s); drive positions in counts; times ``time.monotonic()``.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import sys
import threading
import time
from typing import Optional

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from catheter_drake.devices.aurora.emulator import AuroraEmulator, PtyServer
from catheter_drake.devices.canopen_drives.emulator import DriveEmulator

from ..fem.model import Inputs, ModelError
from .hardware_spec import HardwareSpec, load_devices
from .plant import plant_model
from .ports import ContactSet
from .worker import start_worker, stop_worker

__all__ = ["VirtualBench", "BenchTruth", "StopReport"]

log = logging.getLogger(__name__)

BENCH_DEVICES = "virtual_bench"
EMULATOR_RT_PRIORITY = 30          # SCHED_FIFO of the emulated drives' threads where permitted (they are hardware)     # device file of models/hardware/ unless the scenario names one

STOP_STATES = ("QUICK STOP ACTIVE", "FAULT REACTION ACTIVE", "FAULT", "SWITCH ON DISABLED")


@dataclasses.dataclass
class StopReport:
    """Per drive (node id): when it entered quick stop / fault reaction (``t_stop_cmd``)
    and when it stood still (``t_still``), in s after ``t_fault``; set-points accepted
    after the fault; and the largest position change (counts) after standing still."""

    t_fault: float
    t_stop_cmd: dict
    t_still: dict
    set_points_after: int
    moved_after_still: dict

    @property
    def worst_stop(self) -> float:
        return max(self.t_stop_cmd.values()) if self.t_stop_cmd else math.inf

    @property
    def worst_still(self) -> float:
        return max(self.t_still.values()) if self.t_still else math.inf


BENCH_MAX_LAG = 3600.0  # s: the largest hardware.max_lag allowed (see VirtualBench.scenario_for)


class VirtualBench:
    """Emulated drives + emulated Aurora + simulated robot (see module doc).

    ``scenario``: the run's scenario (plant model, tracker noise, device file through
    ``scenario.hardware``); ``robot_rate`` (Hz, wall clock); ``start_insertion`` (m): the
    carriage position the drives are powered up at (default: the scenario's initial
    insertion, so the start move is short); ``switch_interval`` (s): Python's thread
    switch interval while the bench runs (the emulators share this process and its GIL
    with the controller; a short interval bounds how long they wait for it).
    """

    def __init__(self, scenario, robot_rate: float = 50.0, start_insertion: float | None = None,
                 aurora_rate: float = 40.0, noise: bool = True, seed: int = 0, switch_interval: float = 0.001):
        spec = getattr(scenario, "hardware", None) or HardwareSpec()
        self.scenario = scenario
        self.devices_file = spec.devices_path(scenario.source, default=BENCH_DEVICES)
        self.devices = load_devices(self.devices_file)
        self.axes = self.devices.load_axes()
        from catheter_drake.devices.aurora.calibration import RigidCalibration
        self.calibration = (RigidCalibration.load(self.devices.path(self.devices.calibration))
                            if self.devices.calibration else RigidCalibration.identity())
        self.robot_rate = float(robot_rate)
        self.start_insertion = scenario.insertion.value(0.0) if start_insertion is None else float(start_insertion)
        self.aurora_rate = float(aurora_rate)
        self.noise_mm = (scenario.plant.tracker.noise_rms / math.sqrt(3.0) * 1e3) if noise else 0.0
        self.seed = int(seed)
        self.switch_interval = float(switch_interval)
        self.model = plant_model(scenario)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.state = None
        self.tip = np.zeros(3)
        self.contacts = ContactSet()
        self.step_failures = 0
        self.steps = 0
        self.history: collections.deque = collections.deque(maxlen=200_000)   # (t, counts (5,), tip (3,))
        self.step_time_max = 0.0
        self.late_max = 0.0
        self.drives: Optional[DriveEmulator] = None
        self.aurora: Optional[AuroraEmulator] = None
        self.pty: Optional[PtyServer] = None
        self._old_switch = None
        self._conn = None
        self._proc = None

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "VirtualBench":
        self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(self.switch_interval)
        try:
            self.state = self.model.rest_state(self.start_insertion)
            self.tip = self.model.tip_position(self.state)
            self._conn, self._proc = start_worker(_RobotStepper(self.model, self.state), "bench-robot-fe")
            self.drives = DriveEmulator.from_axes(self.axes, self.devices.can_channel,
                                                  self.devices.can_interface,
                                                  realtime_priority=EMULATOR_RT_PRIORITY).start()
            with self.drives.lock:
                for a in self.axes.axes:
                    d = self.drives.drives[a.node_id]
                    v = self.start_insertion if a.kind == "insertion" else 0.0
                    d.p_act = d.p_dem = float(a.to_counts(v))
                    d.target = int(d.p_act)
            self.aurora = AuroraEmulator(tools=1, pose_source=self._pose, rate_hz=self.aurora_rate,
                                         noise_mm=self.noise_mm, seed=self.seed)
            self.pty = PtyServer(self.aurora).start()
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="bench-robot", daemon=True)
            self._thread.start()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._proc is not None:
            stop_worker(self._conn, self._proc, 2.0)
            self._proc = None
        if self.pty is not None:
            self.pty.stop()
            self.pty = None
        if self.drives is not None:
            self.drives.close()
            self.drives = None
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    @property
    def aurora_port(self) -> str:
        return self.pty.port

    def scenario_for(self, scenario=None, max_lag: float | None = None):
        """A copy of the scenario whose hardware field points at this bench's Aurora pty.

        The bench's robot is an FE model on the controller's own machine: on a small one
        the Diagram runs below real time, and the real rig's lag stop (``hardware.max_lag``,
        0.25 s) would end every run within a second. Unless the scenario sets another value
        (or ``max_lag`` is given, s), a bench run is not stopped for lag
        (:data:`BENCH_MAX_LAG`); the deadline monitor still counts and reports it."""
        sc = scenario or self.scenario
        hw = getattr(sc, "hardware", None) or HardwareSpec()
        if max_lag is None:
            max_lag = BENCH_MAX_LAG if hw.max_lag == HardwareSpec.max_lag else hw.max_lag
        return dataclasses.replace(sc, hardware=dataclasses.replace(hw, aurora_port=self.aurora_port,
                                                                    devices=str(self.devices_file),
                                                                    max_lag=max_lag))

    # ------------------------------------------------------------------ the simulated robot
    def counts(self) -> np.ndarray:
        """Position actual values of the five drives (counts, axis order)."""
        with self.drives.lock:
            return np.array([self.drives.drives[a.node_id].p_act for a in self.axes.axes])

    def _run(self) -> None:
        period = 1.0 / self.robot_rate
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            self.late_max = max(self.late_max, now - next_t)
            counts = self.counts()
            cable, ins = self.axes.counts_to_si(np.round(counts))
            t0 = time.perf_counter()
            try:
                self._conn.send((cable, ins))
                ok, tip, points, normals, lam = self._conn.recv()
            except (EOFError, OSError):
                log.error("bench robot process ended")
                return
            self.step_time_max = max(self.step_time_max, time.perf_counter() - t0)
            with self._lock:
                self.steps += 1
                if ok:
                    self.tip = tip
                    self.contacts = ContactSet(points, normals, lam)
                else:
                    self.step_failures += 1
                self.history.append((now, counts, self.tip.copy()))
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    def true_tip(self) -> np.ndarray:
        """The simulated robot's tip (3, m, world) after its latest step."""
        with self._lock:
            return self.tip.copy()

    def _pose(self, t):
        p_world = self.true_tip()
        R, tr = self.calibration.rotation, self.calibration.translation_m
        return [(R.T @ (p_world - tr), (1.0, 0.0, 0.0, 0.0), "ok")]

    # ------------------------------------------------------------------ faults
    def inject_drive(self, kind: str, axis: str | None = "cable_1", code: int = 0xFF00) -> float:
        """Inject an emulator fault (``limit``, ``following_error``, ``power_loss``,
        ``heartbeat_loss``, ``emcy``, ``bus_silent``) on ``axis``; returns its time."""
        nid = None if axis is None else next(a.node_id for a in self.axes.axes if a.name == axis)
        return self.drives.inject(nid, kind, code)

    def inject_tracker(self, status: str = "missing") -> float:
        """From the next frame the tool reports ``status``; returns the time of the last
        frame that still reported it usable (frame boundary before the injection)."""
        now = time.monotonic()
        self.aurora.faults.tool_status[0] = status
        return now

    def clear_tracker(self) -> None:
        self.aurora.faults.tool_status.pop(0, None)

    def stop_report(self, t_fault: float, settle: float = 0.3) -> StopReport:
        """When each drive stopped after ``t_fault`` (emulator events) and whether anything
        moved afterwards (the robot thread's position samples, up to now)."""
        emu = self.drives
        t_cmd, t_still, moved = {}, {}, {}
        for a in self.axes.axes:
            nid = a.node_id
            st = [e for e in emu.events_of("state", nid, after=t_fault) if e.detail in STOP_STATES]
            if st:
                t_cmd[a.name] = st[0].t - t_fault
                reached = emu.events_of("target_reached", nid, after=st[0].t)
                faults = [e for e in emu.events_of("state", nid, after=st[0].t) if e.detail == "FAULT"]
                ends = [e.t for e in reached[:1] + faults[:1]]
                t_end = min(ends) if ends else st[0].t
                t_still[a.name] = t_end - t_fault
        sp = sum(len(emu.events_of("set_point", a.node_id, after=t_fault)) for a in self.axes.axes)
        t_all_still = t_fault + (max(t_still.values()) if t_still else 0.0)
        with self._lock:
            after = [c for (t, c, _) in self.history if t >= t_all_still + 0.002]
        if after:
            span = np.max(after, axis=0) - np.min(after, axis=0)
            moved = {a.name: float(span[i]) for i, a in enumerate(self.axes.axes)}
        return StopReport(t_fault, t_cmd, t_still, sp, moved)

    # ------------------------------------------------------------------ truth for the logger
    def truth_system(self) -> "BenchTruth":
        return BenchTruth(self)


class _RobotStepper:
    """Worker side: the bench robot's state, one FEModel.step per (cable displacements (4,)
    m, insertion m); replies (ok, tip (3,), contact points (c,3), normals (c,3), forces (c,))."""

    def __init__(self, model, state):
        self.model, self.state = model, state

    def __call__(self, msg):
        cable, ins = msg
        model = self.model
        try:
            r = model.step(self.state, Inputs(insertion=float(ins), cable_displacements=np.asarray(cable, float)))
            ok = bool(np.all(np.isfinite(r.state.p))) and bool(np.all(np.isfinite(r.state.R)))
        except (ModelError, np.linalg.LinAlgError, ValueError, ArithmeticError):
            ok = False
        if not ok:
            return (False, None, None, None, None)
        self.state = r.state
        return (True, model.tip_position(r.state), np.asarray(r.contacts.point, float).reshape(-1, 3),
                np.asarray(r.contacts.normal, float).reshape(-1, 3), np.asarray(r.lam_c, float).ravel())


class BenchTruth(LeafSystem):
    """The bench robot's truth as of the wall-clock moment the output is evaluated:
    ``sim_tip_position`` (3, m, world), ``sim_step_failures`` (1), ``sim_contact_forces``
    (ContactSet). Recomputed whenever the time changes."""

    def __init__(self, bench: VirtualBench):
        super().__init__()
        self.bench = bench
        t = {self.time_ticket()}
        self.DeclareVectorOutputPort("sim_tip_position", 3, lambda c, o: o.SetFromVector(bench.true_tip()), t)
        self.DeclareVectorOutputPort("sim_step_failures", 1,
                                     lambda c, o: o.SetFromVector([float(bench.step_failures)]), t)
        self.DeclareAbstractOutputPort("sim_contact_forces", lambda: Value(ContactSet()),
                                       lambda c, o: o.set_value(bench.contacts), t)
