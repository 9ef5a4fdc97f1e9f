"""Running a scenario: station + insertion source + run logger (+ Meshcat), progress, summary.

:func:`build_run` assembles the top-level Diagram; :func:`run_scenario` simulates it to
the scenario's duration (optionally paced to real time), with progress through tqdm, a
crash-safe JSON-lines log (:mod:`.logger`) and an optional Meshcat recording saved as a
self-contained HTML replay; :func:`summarise` computes the error figures from the log.

Error definitions: ``measured`` = |tip_position - P| from the tracker (what the
controller sees: includes the tracker noise); ``true`` = bending-plane distance of the
simulated robot's true tip to its nearest trajectory point (Algorithm 1, windowed, as
the paper's "distance between the catheter tip and its desired position ... on the
bending plane"), and the 3D distance to the trajectory's end point where the tip has
passed an end (there P is clamped and the bending-plane part alone would hide the
overshoot, see :func:`true_tip_errors`); ``target`` (coupled / Jacobian-rotation
scenarios) = 3D distance of the true tip to ``robot_loop.target``. Statistics over
t >= robot_loop.start_time (and after the first second, before which the loops start).

Summary keys (:func:`summarise`; units in the names): the groups ``true``, ``measured``
and (with a target) ``target`` each hold ``max_error_mm``, ``mean_error_mm``,
``final_error_mm`` (mean over the last second) and ``straight_mean_error_mm`` (mean where
P is on a straight part of the trajectory); ``samples``, ``dropped_frames``,
``fe_failures``, ``plant_failures`` are integer counts; ``start_time_s``,
``fe_solve_time_mean_s``, ``contact_force_estimated_final_N`` (controller FE model) and
``contact_force_reference_final_N`` (simulated robot), both the total normal force of the
last sample. :func:`run_scenario` adds ``wall_time_s``, ``sim_time_s`` and
``realtime_factor`` (simulated seconds per wall-clock second).
"""
from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator, SimulatorStatus
from pydrake.systems.framework import DiagramBuilder, EventStatus

from ..control.projection import Projection
from ..files import partial_path, write_text_atomic
from ..progress import Progress
from ..scenario import Scenario
from .hardware import SafetySupervisor, hardware_session
from .insertion import InsertionSource
from .logger import RunLogger, read_log
from .station import make_station
from .visualizer import replay_html

__all__ = ["RunOutput", "RunInterrupted", "build_run", "run_scenario", "check_run_arguments", "partial_path",
           "summarise", "true_tip_errors", "contact_friction_sums", "ERROR_KEYS", "LOGGED_VECTORS", "LOGGED_CONTACTS",
           "HARDWARE_LOGGED", "build_hardware_run", "run_hardware"]

LOGGED_VECTORS = {"insertion_request": 1, "tip_position": 3, "tip_valid": 1, "measured_cable_displacement": 4,
                  "measured_insertion": 1, "cable_displacement": 4, "tracking_error": 3, "fe_tip_position": 3,
                  "fe_status": 1, "fe_solve_time": 1, "sim_tip_position": 3, "sim_step_failures": 1}
LOGGED_CONTACTS = ("contact_forces", "sim_contact_forces")


@dataclass
class RunOutput:
    scenario: str
    log_path: Path
    wall_time_s: float
    sim_time_s: float
    summary: dict = field(default_factory=dict)
    html_path: Path | None = None

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def build_run(scenario: Scenario, log_path, meshcat=None):
    """(diagram, station, logger) for ``scenario``: the station fed by the scenario's
    insertion source, every logged port into a RunLogger at ``scenario.log_rate``."""
    b = DiagramBuilder()
    station = b.AddNamedSystem("station", make_station(scenario, meshcat=meshcat))
    src = b.AddNamedSystem("insertion_source", InsertionSource(scenario.insertion))
    b.Connect(src.get_output_port(), station.GetInputPort("insertion_request"))
    logger = b.AddNamedSystem("logger", RunLogger(log_path, LOGGED_VECTORS, LOGGED_CONTACTS, scenario.log_rate,
                                                  header={"scenario": scenario.name, "source": scenario.source}))
    b.Connect(src.get_output_port(), logger.GetInputPort("insertion_request"))
    for name in LOGGED_VECTORS:
        if name != "insertion_request":
            b.Connect(station.GetOutputPort(name), logger.GetInputPort(name))
    for name in LOGGED_CONTACTS:
        b.Connect(station.GetOutputPort(name), logger.GetInputPort(name))
    return b.Build(), station, logger


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) stopped :func:`run_scenario` between two simulator steps; the log
    was finished and the summary of what ran written. ``output``: that run's RunOutput."""

    def __init__(self, output: "RunOutput"):
        super().__init__(f"{output.scenario}: interrupted at t = {output.sim_time_s:.2f} s")
        self.output = output


class _Interrupts:
    """SIGINT while a run is active (main thread only): the first sets ``requested`` (the
    run stops at the next simulator step); a further one during the run raises
    KeyboardInterrupt (stops the step in progress); once ``finishing`` is set (the log and
    summary being written) further ones are ignored, so the files are completed."""

    def __init__(self):
        self.requested = False
        self.finishing = False

    def _handle(self, signum, frame):
        if self.requested and not self.finishing:
            raise KeyboardInterrupt
        self.requested = True

    @contextlib.contextmanager
    def active(self):
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = signal.signal(signal.SIGINT, self._handle)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


def check_run_arguments(name: str, duration: float, realtime_rate: float) -> None:
    """Raise ValueError for a run name that is not a plain file name, a duration that is not
    a finite number > 0 s, or a real-time rate that is not finite and >= 0."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
        raise ValueError(f"run name {name!r} must be a plain file name (no path separators)")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration {duration!r} must be a finite number of seconds > 0")
    if not (math.isfinite(realtime_rate) and realtime_rate >= 0):
        raise ValueError(f"real-time rate {realtime_rate!r} must be a finite number >= 0 (0 = as fast as possible)")


@contextlib.contextmanager
def frozen_heap():
    """Within the block, the objects alive at its start (Drake's, numba's, the diagram's:
    ~150 000 after a build) are out of reach of the garbage collector's full passes
    (``gc.freeze``), so a full collection during a run looks only at what the run
    allocated: without it one took 90-130 ms in the middle of a closed-loop run, dozens of
    500 Hz control periods, and on the hardware plant a missed deadline for the drives.
    They are handed back (``gc.unfreeze``) when the block ends. No collection first: it
    would itself be such a pause, with the devices of a hardware run already live
    (garbage frozen with the rest is collected after the block)."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run_scenario(scenario: Scenario, out_dir, meshcat=None, realtime_rate: float = 0.0, progress: bool = True,
                 duration: float | None = None, html: bool = True) -> RunOutput:
    """Simulate ``scenario``; writes ``<out_dir>/<name>.log.jsonl``, ``<name>.summary.json``
    and, with ``meshcat``, ``<name>.html`` (replay). Meshcat is only called from this thread.

    Every argument is checked before anything is written (ValueError). Each file is
    written under a temporary name (``<file>.partial``) and renamed when complete, so a run
    that fails leaves the previous run's files as they were (and its own partial log, for
    a post-mortem). Ctrl-C stops the run at the next simulator step: the log is finished,
    the summary of what ran written (``"interrupted": true``), then :class:`RunInterrupted`
    is raised. Progress (``progress``): see :mod:`catheter_drake.progress`."""
    T = scenario.duration if duration is None else float(duration)
    check_run_arguments(scenario.name, T, float(realtime_rate))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / f"{scenario.name}.log.jsonl"
    tmp_log = partial_path(log_path)
    if tmp_log.exists():
        tmp_log.unlink()
    diagram, station, logger = build_run(scenario, tmp_log, meshcat)
    sim = Simulator(diagram)
    sim.set_target_realtime_rate(realtime_rate)
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=20.0, set_visualizations_while_recording=True)
    sim.Initialize()
    t0 = time.perf_counter()
    n = max(20, int(np.ceil(T / 0.5)))  # progress chunks: 0.5 s of simulated time, 20 at least
    interrupted = False
    bar = Progress(T, scenario.name, "s", enabled=progress)
    with _Interrupts().active() as sigint, frozen_heap():
        sim.set_monitor(lambda ctx: EventStatus.ReachedTermination(diagram, "interrupted (SIGINT)")
                        if sigint.requested else EventStatus.Succeeded())
        try:
            for k in range(1, n + 1):
                status = sim.AdvanceTo(min(T, k * T / n))
                t, wall = sim.get_context().get_time(), time.perf_counter() - t0
                bar.update_to(t, f"{t / wall if wall > 0 else 0.0:.2f}x real time")
                if status.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition:
                    interrupted = True
                    break
        except KeyboardInterrupt:  # a second Ctrl-C, raised inside a step
            interrupted = True
        finally:
            sigint.finishing = True
            bar.close()
            sim.clear_monitor()
        wall = time.perf_counter() - t0
        t_end = float(sim.get_context().get_time()) if interrupted else T
        html_path = None
        if meshcat is not None:
            meshcat.StopRecording()
            meshcat.PublishRecording()
            if html:
                html_path = out_dir / f"{scenario.name}.html"
                write_text_atomic(html_path, replay_html(meshcat))
        _, samples, _ = read_log(tmp_log)
        summary = summarise(scenario, samples) if samples else {"scenario": scenario.name, "samples": 0}
        summary.update(wall_time_s=wall, sim_time_s=t_end, realtime_factor=t_end / wall if wall > 0 else 0.0)
        if interrupted:
            summary["interrupted"] = True
        logger.close(**{k: v for k, v in summary.items() if not isinstance(v, list)})
        os.replace(tmp_log, log_path)
        write_text_atomic(out_dir / f"{scenario.name}.summary.json", json.dumps(summary, indent=2))
    out = RunOutput(scenario.name, log_path, wall, t_end, summary, html_path)
    if interrupted:
        raise RunInterrupted(out)
    return out


ERROR_KEYS = ("max_error_mm", "mean_error_mm", "rms_error_mm", "final_error_mm", "straight_mean_error_mm")


def _stats(t, e, t_end, straight):
    """The ERROR_KEYS (mm) of errors ``e`` (m) at times ``t``; ``straight`` marks
    the samples whose P is on a straight part."""
    if e.size == 0:
        return dict.fromkeys(ERROR_KEYS, float("nan"))
    last = t >= t_end - 1.0
    mm = lambda v: 1e3 * float(v)
    return {"max_error_mm": mm(np.max(e)), "mean_error_mm": mm(np.mean(e)), "rms_error_mm": mm(np.sqrt(np.mean(e * e))),
            "final_error_mm": mm(np.mean(e[last])) if np.any(last) else mm(e[-1]),
            "straight_mean_error_mm": mm(np.mean(e[straight])) if np.any(straight) else float("nan")}


def contact_friction_sums(samples: list[dict], port: str) -> np.ndarray:
    """(n,) N: per logged sample, the magnitudes of the contact set ``port``'s friction
    forces summed over its contacts (0 where the set has none)."""
    return np.array([float(np.sum(np.linalg.norm(np.reshape(r[port].get("friction", []), (-1, 3)), axis=1)))
                     for r in samples])


def true_tip_errors(scenario: Scenario, samples: list[dict], trajectory=None):
    """(s, error) of the simulated robot's true tip in every sample, both (n,) in m.

    ``s`` is the arc length of P (Algorithm 1, windowed as the controller does); ``error``
    is the bending-plane distance |[P_y, P_z]^T (tip - P)| where P is inside the
    trajectory, and the 3D distance |tip - P| where P is one of its end points (the tip
    has passed the end: there the along-track part is a real error, not the operator's
    insertion, since no trajectory is left to insert along)."""
    traj = scenario.build_trajectory(scenario.load_environment()) if trajectory is None else trajectory
    proj = Projection(traj, scenario.trajectory.window)
    L, eps = traj.length, 1e-9
    s_hint, err, s_arr = None, [], []
    for r in samples:
        pf = proj.project(np.asarray(r["sim_tip_position"], float), s_hint)
        s_hint = pf.s
        at_end = pf.s <= eps or pf.s >= L - eps
        err.append(float(np.linalg.norm(pf.error_3d if at_end else pf.error_2d)))
        s_arr.append(pf.s)
    return np.array(s_arr), np.array(err)


def summarise(scenario: Scenario, samples: list[dict]) -> dict:
    """Error statistics of a run from its log samples (keys and units: see module doc)."""
    traj = scenario.build_trajectory(scenario.load_environment())
    t = np.array([r["t"] for r in samples])
    start = max(scenario.robot_loop.start_time, 1.0)
    keep = t >= start - 1e-9
    tip = np.array([r["sim_tip_position"] for r in samples]).reshape(-1, 3)
    s_arr, true_e = true_tip_errors(scenario, samples, traj)
    valid = np.array([r["tip_valid"][0] > 0.5 for r in samples], dtype=bool)
    meas = np.linalg.norm(np.array([r["tracking_error"] for r in samples]).reshape(-1, 3), axis=1)
    measured = valid & (meas > 0)   # the controller's error is exactly 0 until its first update
    t_end = float(t[-1]) if t.size else 0.0
    straight = np.asarray(traj.curvature(np.clip(s_arr, 0, traj.length)) < 1e-9, dtype=bool).reshape(-1)
    out = {"scenario": scenario.name, "samples": int(t.size), "start_time_s": float(start),
           "true": _stats(t[keep], true_e[keep], t_end, straight[keep]),
           "measured": _stats(t[keep & measured], meas[keep & measured], t_end, straight[keep & measured])}
    if scenario.robot_loop.target is not None:
        d = np.linalg.norm(tip - np.asarray(scenario.robot_loop.target), axis=1)
        out["target"] = _stats(t[keep], d[keep], t_end, straight[keep])
    est = [r["contact_forces"]["magnitudes"] for r in samples]
    ref = [r["sim_contact_forces"]["magnitudes"] for r in samples]
    out["contact_force_estimated_final_N"] = float(np.sum(est[-1])) if est else 0.0
    out["contact_force_reference_final_N"] = float(np.sum(ref[-1])) if ref else 0.0
    if any(r["sim_contact_forces"].get("friction") for r in samples):   # the simulated robot's wall friction
        mags = contact_friction_sums(samples, "sim_contact_forces")
        out["contact_friction_reference_final_N"] = float(mags[-1])
        out["contact_friction_reference_max_N"] = float(mags.max())
    out["fe_failures"] = int(round(samples[-1]["fe_status"][0])) if samples else 0
    out["plant_failures"] = int(round(samples[-1]["sim_step_failures"][0])) if samples else 0
    out["fe_solve_time_mean_s"] = float(np.mean([r["fe_solve_time"][0] for r in samples])) if samples else 0.0
    out["dropped_frames"] = int(np.sum(~valid))
    return out


# ---------------------------------------------------------------------- hardware runs
HARDWARE_LOGGED = {"insertion_request": 1, "tip_position": 3, "tip_valid": 1, "measured_cable_displacement": 4,
                   "measured_insertion": 1, "cable_displacement": 4, "tracking_error": 3, "fe_tip_position": 3,
                   "fe_status": 1, "fe_solve_time": 1, "safety_fault": 2, "deadline_status": 3}


def build_hardware_run(scenario, log_path, truth=None, insertion_source=None, meshcat=None):
    """(diagram, station, logger, session): the hardware station fed by the scenario's
    insertion source (or ``insertion_source``, a System with one output), the
    SafetySupervisor on the controller's ``fe_status``, and a RunLogger of
    :data:`HARDWARE_LOGGED` (+ ``truth``'s outputs when given, e.g. the virtual bench's
    ``sim_tip_position``, ``sim_step_failures``, ``sim_contact_forces``)."""
    log_path = Path(log_path)
    b = DiagramBuilder()
    station = b.AddNamedSystem("station", make_station(scenario, hardware=True, meshcat=meshcat))
    session = hardware_session(station)
    session.fault_log = log_path.with_suffix("").with_suffix(".faults.jsonl")
    try:
        src = b.AddNamedSystem("insertion_source", insertion_source or InsertionSource(scenario.insertion))
        hw = session.spec
        sup = b.AddNamedSystem("safety_supervisor", SafetySupervisor(session, session.devices.supervisor_period,
                                                                     hw.max_solver_failures))
        b.Connect(station.GetOutputPort("fe_status"), sup.GetInputPort("fe_status"))
        b.Connect(src.get_output_port(), station.GetInputPort("insertion_request"))
        vectors = dict(HARDWARE_LOGGED)
        contacts = ["contact_forces"]
        if truth is not None:
            b.AddNamedSystem("bench_truth", truth)
            vectors.update(sim_tip_position=3, sim_step_failures=1)
            contacts.append("sim_contact_forces")
        logger = b.AddNamedSystem("logger", RunLogger(log_path, vectors, tuple(contacts), scenario.log_rate,
                                                      header={"scenario": scenario.name, "source": scenario.source,
                                                              "plant": "hardware"}))
        b.Connect(src.get_output_port(), logger.GetInputPort("insertion_request"))
        b.Connect(sup.GetOutputPort("safety_fault"), logger.GetInputPort("safety_fault"))
        for name in vectors:
            if name in ("insertion_request", "safety_fault"):
                continue
            if name.startswith("sim_"):
                b.Connect(truth.GetOutputPort(name), logger.GetInputPort(name))
            else:
                b.Connect(station.GetOutputPort(name), logger.GetInputPort(name))
        b.Connect(station.GetOutputPort("contact_forces"), logger.GetInputPort("contact_forces"))
        if truth is not None:
            b.Connect(truth.GetOutputPort("sim_contact_forces"), logger.GetInputPort("sim_contact_forces"))
        diagram = b.Build()
    except BaseException:
        session.close()
        raise
    return diagram, station, logger, session


def run_hardware(scenario, out_dir, duration: float | None = None, truth=None, insertion_source=None,
                 realtime_rate: float = 1.0, on_step=None, step: float = 0.1) -> dict:
    """Run ``scenario`` on the hardware plant paced to real time (it cannot run faster;
    when the controller is slower, the devices simply see a slower run). Writes
    ``<out_dir>/<name>.log.jsonl``, ``.faults.jsonl`` and ``.summary.json``; closes the
    devices. ``on_step(sim, session)`` is called every ``step`` s of simulated time.
    Returns the summary (``run.summarise`` error figures when ``truth`` is given,
    real-time factor, faults)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / f"{scenario.name}.log.jsonl"
    faults_path = log_path.with_suffix("").with_suffix(".faults.jsonl")
    # written under temporary names and renamed at the end: a run that fails to start or
    # crashes leaves the previous run's files as they were (and its own .partial files)
    tmp_log, tmp_faults = partial_path(log_path), partial_path(faults_path)
    for p in (tmp_log, tmp_faults):
        if p.exists():
            p.unlink()
    diagram, station, logger, session = build_hardware_run(scenario, tmp_log, truth, insertion_source)
    session.fault_log = tmp_faults
    T = scenario.duration if duration is None else float(duration)
    try:
        sim = Simulator(diagram)
        sim.set_target_realtime_rate(realtime_rate)
        sim.Initialize()
        with frozen_heap():
            t0 = time.perf_counter()
            n = max(1, int(math.ceil(T / step)))
            for k in range(1, n + 1):
                sim.AdvanceTo(min(T, k * step))
                if on_step is not None:
                    on_step(sim, session)
            wall = time.perf_counter() - t0
        summary = {"scenario": scenario.name, "sim_time_s": T, "wall_time_s": wall, "realtime_factor": T / wall,
                   "faults": [f.to_dict() for f in session.faults], "deadlines": session.deadlines,
                   "deadline_overruns": sum(d["overruns"] for d in session.deadlines.values()),
                   "worst_lateness_s": max((d["worst_lateness_s"] for d in session.deadlines.values()), default=0.0)}
        _, samples, _ = read_log(tmp_log)
        if truth is not None and samples:
            summary.update(summarise(scenario, samples))
        logger.close(**{k: v for k, v in summary.items() if not isinstance(v, (list, dict))},
                     faults=summary["faults"])
        os.replace(tmp_log, log_path)
        if tmp_faults.exists():
            os.replace(tmp_faults, faults_path)
        elif faults_path.exists():          # a previous run's faults are not this run's
            faults_path.unlink()
        write_text_atomic(out_dir / f"{scenario.name}.summary.json", json.dumps(summary, indent=2))
        summary["log_path"] = str(log_path)
        summary["drives_send_log"] = list(station.GetSubsystemByName("hardware_drives").send_log)
        summary["tracker_latch_log"] = list(station.GetSubsystemByName("hardware_tracker").latch_log)
        return summary
    finally:
        session.close()
