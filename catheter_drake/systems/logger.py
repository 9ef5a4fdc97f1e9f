"""Crash-safe run log: one JSON object per line, appended and flushed as the run goes.

:class:`RunLogger` is a LeafSystem with a periodic publish event (``rate`` Hz). Each
record is ``{"t": s, "<input name>": [...], ...}`` written with a single ``write`` of a
complete line and flushed to the OS at once, so a process killed with SIGKILL leaves
every record up to the last publish (the kernel keeps written data of a killed process);
``os.fsync`` runs at most once per ``fsync_period`` s of wall time (default 1 s), so a
machine crash loses at most that much. The first line is a header (``"kind": "header"``:
scenario, inputs, units), the last, when the run ends normally, ``"kind": "end"``.
Abstract ``ContactSet`` inputs are logged as their magnitudes (N) and points (m), and
when the set has them (a frictional environment) their friction forces (c, 3) N, world.

:func:`read_log` parses a log, tolerating a truncated last line (a kill mid-write).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from .ports import ContactSet

__all__ = ["RunLogger", "read_log"]


class RunLogger(LeafSystem):
    """Args: path of the log (created; parents made), vector inputs {name: size},
    abstract ContactSet inputs (names), publish rate (Hz), header extras (JSON-able)."""

    def __init__(self, path, vector_inputs: dict[str, int], contact_inputs: tuple[str, ...] = (),
                 rate: float = 20.0, header: dict | None = None, fsync_period: float = 1.0):
        super().__init__()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a", buffering=1)
        self._fsync_period = float(fsync_period)
        self._last_sync = time.monotonic()
        self._vec = {n: self.DeclareVectorInputPort(n, int(k)) for n, k in vector_inputs.items()}
        self._con = {n: self.DeclareAbstractInputPort(n, AbstractValue.Make(ContactSet())) for n in contact_inputs}
        self.DeclarePeriodicPublishEvent(1.0 / float(rate), 0.0, self._publish)
        self._write({"kind": "header", "wall_time": time.time(), "vector_inputs": dict(vector_inputs),
                     "contact_inputs": list(contact_inputs), "units": "SI (m, N, s), world frame",
                     **(header or {})})
        self.closed = False

    def _write(self, rec: dict) -> None:
        self._f.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self._f.flush()
        now = time.monotonic()
        if now - self._last_sync >= self._fsync_period:
            os.fsync(self._f.fileno())
            self._last_sync = now

    def _publish(self, context):
        rec = {"t": round(context.get_time(), 9)}
        for n, port in self._vec.items():
            if port.HasValue(context):
                rec[n] = [float(x) for x in port.Eval(context)]
        for n, port in self._con.items():
            if port.HasValue(context):
                cs = port.Eval(context)
                rec[n] = {"magnitudes": np.round(cs.magnitudes, 9).tolist(),
                          "points": np.round(cs.points, 6).tolist()}
                if len(cs.friction) and len(cs.friction) == cs.count:
                    rec[n]["friction"] = np.round(cs.friction, 9).tolist()
        self._write(rec)
        return EventStatus.Succeeded()

    def close(self, **summary) -> None:
        """Write the end record (with ``summary``), fsync and close."""
        if self.closed:
            return
        self._write({"kind": "end", "wall_time": time.time(), **summary})
        os.fsync(self._f.fileno())
        self._f.close()
        self.closed = True


def read_log(path) -> tuple[dict, list[dict], dict | None]:
    """(header, samples, end record or None); a truncated last line is ignored."""
    header, samples, end = {}, [], None
    with open(path) as f:
        lines = f.read().split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i >= len(lines) - 2:
                break  # a line cut by a kill mid-write
            raise ValueError(f"{path}: line {i + 1} is not valid JSON")
        kind = rec.get("kind")
        if kind == "header":
            header = rec
        elif kind == "end":
            end = rec
        else:
            samples.append(rec)
    return header, samples, end
