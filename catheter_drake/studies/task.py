"""One case, run inside a worker process: load the scenario with the case's overrides,
run it (:func:`catheter_drake.systems.run.run_scenario`) and send back its summary (the
study's outputs are picked from it by the driver, :mod:`.results`, so naming another
output later needs no new run).

The simulated plant runs in-process (``plant.parallel: false``, set by
:meth:`.cases.Case.overrides`): a Dask worker already has a core to itself, the forked FE
helper would only take another worker's core; Dask's worker processes are daemonic, and
a daemonic process may not start children (``multiprocessing`` refuses); and ``fork()``
of a process that runs threads (the worker's event loop and executor) is unsafe.
``FEPlantSystem`` computes the same steps either way, so study results stand beside
single runs.

``study.controller_model: identified`` runs, before the case, the virtual stiffness
calibration of ``catheter-identify-stiffness`` (:mod:`catheter_drake.identification`)
on the case's simulated robot (its mismatched catheter, the tracker noise
``plant.tracker.noise_rms``, the case seed) and gives the controller the identified
catheter; the simulated robot keeps the nominal catheter with its mismatch. The
identified factors appear in the summary as ``controller_scales.<segment>`` (1 for
the nominal model).
"""
from __future__ import annotations

import json
import os
import socket
import tempfile
import time
import traceback
from pathlib import Path

__all__ = ["run_case", "CALIBRATION"]

# The virtual calibration's settings: catheter-identify-stiffness's defaults.
CALIBRATION = {"protrusions_m": (0.020, 0.040, 0.070, 0.100), "force_N": 0.01, "frames": 200}


def _identified_catheter(sc, overrides: dict, seed: int, work: Path) -> tuple[dict, dict]:
    """Overrides giving the controller an identified catheter; the identified scales."""
    import numpy as np

    from ..cli.identify_stiffness import SHEATH, insertion_for, measure, write_catheter
    from ..geometry.environment import load_environment
    from ..identification import LoadCase, identify_stiffness

    nominal = sc.catheter_spec()
    env = load_environment(SHEATH)
    loads = [LoadCase(insertion_for(nominal, p), (0.0, 0.0, -CALIBRATION["force_N"]))
             for p in CALIBRATION["protrusions_m"]]
    meas = measure(sc.plant_catheter_spec(), env, loads, CALIBRATION["frames"], sc.plant.tracker.noise_rms,
                   np.random.default_rng(seed))
    fit = identify_stiffness(nominal, env, loads, meas)
    note = ", ".join(f"{k} x{v:.4f}" for k, v in fit.scales.items())
    path = write_catheter(sc.catheter_path(), fit.scales, work / f"{nominal.name}_identified.yaml", note)
    ov = dict(overrides, catheter=json.dumps(str(path)))
    ov.setdefault("plant.catheter", json.dumps(str(sc.catheter_path())))
    return ov, {k: float(v) for k, v in fit.scales.items()}


def _run(payload: dict, work: Path) -> dict:
    from ..scenario import load_scenario
    from ..systems.run import run_scenario

    overrides = dict(payload["overrides"])
    sc = load_scenario(payload["scenario"], overrides)
    scales = {s.name: 1.0 for s in sc.catheter_spec().segments}
    if payload["options"].get("study.controller_model") == "identified":
        overrides, fitted = _identified_catheter(sc, overrides, payload["seed"], work)
        sc = load_scenario(payload["scenario"], overrides)
        scales.update(fitted)
    sc.name = payload["name"]
    r = run_scenario(sc, work, progress=False, html=False)
    return dict(r.summary, controller_scales=scales)


def _where(e: BaseException) -> str:
    tb = traceback.extract_tb(e.__traceback__)
    return f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""


def run_case(payload: dict) -> dict:
    """Run one case (``payload`` from :func:`.runner.payload`); never raises: a failure
    comes back as ``status: failed`` with its error. Keys: index, key, status, error,
    summary (the run's, :func:`catheter_drake.systems.run.summarise`), case_wall_time_s (s, the whole task in the worker), worker (host:pid)."""
    t0 = time.perf_counter()
    out = {"index": payload["index"], "key": payload["key"], "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        if payload["log_dir"]:
            work = Path(payload["log_dir"]) / payload["name"]
            work.mkdir(parents=True, exist_ok=True)
            summary = _run(payload, work)
        else:
            with tempfile.TemporaryDirectory(prefix=f"catheter-study-{payload['name']}-") as d:
                summary = _run(payload, Path(d))
        out.update(status="done", error=None, summary=summary)
    except Exception as e:  # recorded, never fatal to the study
        out.update(status="failed", error=f"{type(e).__name__}: {e}{_where(e)}".replace("\n", " "), summary={})
    out["case_wall_time_s"] = time.perf_counter() - t0
    return out
