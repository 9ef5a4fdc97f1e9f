"""Running a scenario: station + insertion source + run logger (+ Meshcat), progress, summary.

:func:`build_run` assembles the top-level Diagram; :func:`run_scenario` simulates it to
the scenario's duration (optionally paced to real time), with a text progress bar, a
crash-safe JSON-lines log (:mod:`.logger`) and an optional Meshcat recording saved as a
self-contained HTML replay; :func:`summarise` computes the error figures from the log.

Error definitions (m): ``measured`` = |tip_position - P| from the tracker (what the
controller sees: includes the tracker noise); ``true`` = bending-plane distance of the
simulated robot's true tip to its nearest trajectory point (Algorithm 1, windowed, as
the paper's "distance between the catheter tip and its desired position ... on the
bending plane"); ``target`` (coupled / Jacobian-rotation scenarios) = 3D distance of the
true tip to ``robot_loop.target``. Statistics over t >= robot_loop.start_time (and after
the first second, before which the loops start); ``final`` = mean over the last second;
``straight_mean`` = mean where P is on a straight part of the trajectory.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ..control.projection import Projection
from ..scenario import Scenario
from .hardware import SafetySupervisor, hardware_session
from .insertion import InsertionSource
from .logger import RunLogger, read_log
from .station import make_station

__all__ = ["RunOutput", "build_run", "run_scenario", "summarise", "LOGGED_VECTORS", "LOGGED_CONTACTS",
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


def _progress(frac: float, t: float, wall: float, width: int = 30) -> None:
    n = int(frac * width)
    rate = t / wall if wall > 0 else 0.0
    sys.stderr.write(f"\r[{'#' * n}{'.' * (width - n)}] {100 * frac:5.1f}%  t = {t:7.2f} s  "
                     f"wall {wall:7.1f} s  ({rate:.2f}x real time)")
    sys.stderr.flush()


def run_scenario(scenario: Scenario, out_dir, meshcat=None, realtime_rate: float = 0.0, progress: bool = True,
                 duration: float | None = None, html: bool = True) -> RunOutput:
    """Simulate ``scenario``; writes ``<out_dir>/<name>.log.jsonl``, ``<name>.summary.json``
    and, with ``meshcat``, ``<name>.html`` (replay). Meshcat is only called from this thread."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / f"{scenario.name}.log.jsonl"
    if log_path.exists():
        log_path.unlink()
    diagram, station, logger = build_run(scenario, log_path, meshcat)
    T = scenario.duration if duration is None else float(duration)
    sim = Simulator(diagram)
    sim.set_target_realtime_rate(realtime_rate)
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=20.0, set_visualizations_while_recording=True)
    sim.Initialize()
    t0 = time.perf_counter()
    n = max(1, int(np.ceil(T / 0.5)))
    for k in range(1, n + 1):
        sim.AdvanceTo(min(T, k * T / n))
        if progress:
            _progress(k / n, sim.get_context().get_time(), time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    if progress:
        sys.stderr.write("\n")
    html_path = None
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        if html:
            html_path = out_dir / f"{scenario.name}.html"
            html_path.write_text(meshcat.StaticHtml())
    _, samples, _ = read_log(log_path)
    summary = summarise(scenario, samples)
    summary.update(wall_time_s=wall, sim_time_s=T, realtime_factor=T / wall)
    logger.close(**{k: v for k, v in summary.items() if not isinstance(v, list)})
    (out_dir / f"{scenario.name}.summary.json").write_text(json.dumps(summary, indent=2))
    return RunOutput(scenario.name, log_path, wall, T, summary, html_path)


def _stats(t, e, t_end):
    if e.size == 0:
        return {"max": float("nan"), "mean": float("nan"), "final": float("nan")}
    last = t >= t_end - 1.0
    return {"max": float(np.max(e)), "mean": float(np.mean(e)),
            "final": float(np.mean(e[last])) if np.any(last) else float(e[-1])}


def summarise(scenario: Scenario, samples: list[dict]) -> dict:
    """Error statistics (m) of a run from its log samples (see module doc)."""
    env = scenario.load_environment()
    traj = scenario.build_trajectory(env)
    proj = Projection(traj, scenario.trajectory.window)
    t = np.array([r["t"] for r in samples])
    start = max(scenario.robot_loop.start_time, 1.0)
    keep = t >= start - 1e-9
    tip = np.array([r["sim_tip_position"] for r in samples])
    s_hint, true2d, s_arr = None, [], []
    for x in tip:
        pf = proj.project(x, s_hint)
        s_hint = pf.s
        true2d.append(np.linalg.norm(pf.error_2d))
        s_arr.append(pf.s)
    true2d, s_arr = np.array(true2d), np.array(s_arr)
    valid = np.array([r["tip_valid"][0] > 0.5 for r in samples])
    meas = np.linalg.norm(np.array([r["tracking_error"] for r in samples]), axis=1)
    t_end = float(t[-1]) if t.size else 0.0
    out = {"scenario": scenario.name, "samples": int(t.size), "start_time": start,
           "true": _stats(t[keep], true2d[keep], t_end),
           "measured": _stats(t[keep & valid], meas[keep & valid], t_end)}
    straight = keep & (np.asarray(traj.curvature(np.clip(s_arr, 0, traj.length))) < 1e-9)
    out["true"]["straight_mean"] = float(np.mean(true2d[straight])) if np.any(straight) else float("nan")
    if scenario.robot_loop.target is not None:
        d = np.linalg.norm(tip - np.asarray(scenario.robot_loop.target), axis=1)
        out["target"] = _stats(t[keep], d[keep], t_end)
    est = [r["contact_forces"]["magnitudes"] for r in samples]
    ref = [r["sim_contact_forces"]["magnitudes"] for r in samples]
    out["contact_force_estimated_final"] = float(np.sum(est[-1])) if est else 0.0
    out["contact_force_reference_final"] = float(np.sum(ref[-1])) if ref else 0.0
    out["fe_failures"] = float(samples[-1]["fe_status"][0]) if samples else 0.0
    out["plant_failures"] = float(samples[-1]["sim_step_failures"][0]) if samples else 0.0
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
    for p in (log_path, log_path.with_suffix("").with_suffix(".faults.jsonl")):
        if p.exists():
            p.unlink()
    diagram, station, logger, session = build_hardware_run(scenario, log_path, truth, insertion_source)
    T = scenario.duration if duration is None else float(duration)
    try:
        sim = Simulator(diagram)
        sim.set_target_realtime_rate(realtime_rate)
        sim.Initialize()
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
        _, samples, _ = read_log(log_path)
        if truth is not None and samples:
            summary.update(summarise(scenario, samples))
        logger.close(**{k: v for k, v in summary.items() if not isinstance(v, (list, dict))},
                     faults=summary["faults"])
        (out_dir / f"{scenario.name}.summary.json").write_text(json.dumps(summary, indent=2))
        summary["log_path"] = str(log_path)
        summary["drives_send_log"] = list(station.GetSubsystemByName("hardware_drives").send_log)
        summary["tracker_latch_log"] = list(station.GetSubsystemByName("hardware_tracker").latch_log)
        return summary
    finally:
        session.close()
