"""Scripted insertion inputs: constant speed, step sequences, a recorded log replayed.

They live in simulation time (:meth:`clock` returns the simulator's time), so a run with
a scripted input is reproducible whatever the machine's speed.

* :class:`ConstantSpeed`: rate mode, a fixed deflection ``fraction`` (of full scale,
  see ``TeleopSpec.rate_scale``) from ``start`` for ``duration`` s, then 0.
* :class:`StepProfile`: ``(time s, steps)`` pairs: at each time, that many step inputs
  (each ``TeleopSpec.step_size`` m; negative = back).
* :class:`LogReplay`: position mode, replays a recorded insertion (m) against time:
  a run log (JSON lines of :class:`catheter_drake.systems.logger.RunLogger`, field
  ``insertion_request`` by default) or a CSV/whitespace text file of ``t, insertion``
  rows (s, m; ``#`` comments). The position is interpolated between records; the sign
  of life is the last record at or before the current time, so a gap in the recording
  longer than ``TeleopSpec.timeout``, or the end of the recording, is silence (no
  motion) exactly as it was for the recorded device.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .device import DeviceError, InsertionDevice, Reading

__all__ = ["ConstantSpeed", "StepProfile", "LogReplay", "read_insertion_record"]


class _SimClock(InsertionDevice):
    def clock(self, sim_time: float) -> float:
        return float(sim_time)


class ConstantSpeed(_SimClock):
    modes = ("rate",)

    def __init__(self, fraction: float = 1.0, start: float = 0.0, duration: float | None = None):
        if not -1.0 <= fraction <= 1.0:
            raise DeviceError(f"constant speed: fraction = {fraction} must be in [-1, 1] of full scale")
        self.fraction, self.start, self.duration = float(fraction), float(start), duration
        self.channel_info = f"constant {fraction:+g} of full scale from t = {start:g} s" + (
            f" for {duration:g} s" if duration is not None else "")

    def poll(self, sim_time: float) -> Reading:
        on = sim_time >= self.start and (self.duration is None or sim_time < self.start + self.duration)
        return Reading(rate=self.fraction if on else 0.0, stamp=sim_time)


class StepProfile(_SimClock):
    modes = ("rate", "position")

    def __init__(self, steps):
        self.steps = sorted((float(t), int(n)) for t, n in steps)
        self._next = 0
        self.channel_info = f"{len(self.steps)} timed steps"

    def poll(self, sim_time: float) -> Reading:
        n = 0
        while self._next < len(self.steps) and self.steps[self._next][0] <= sim_time + 1e-12:
            n += self.steps[self._next][1]
            self._next += 1
        return Reading(steps=n, stamp=sim_time)


def read_insertion_record(path, field: str = "insertion_request") -> tuple[np.ndarray, np.ndarray]:
    """(times s, insertions m) of a recording: a JSON-lines run log (``field``) or a text
    file of ``t, insertion`` rows. Errors name the file and the line."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DeviceError(f"replay: cannot read {path} ({e.strerror})") from e
    t, x = [], []
    lines = text.splitlines()
    is_json = any(ln.lstrip().startswith("{") for ln in lines[:3])
    for i, ln in enumerate(lines, 1):
        s = ln.strip()
        if not s or s.startswith("#"):
            continue
        if is_json:
            try:
                rec = json.loads(s)
            except json.JSONDecodeError:
                if i == len(lines):
                    break          # a line cut by a kill mid-write
                raise DeviceError(f"replay: {path}: line {i} is not valid JSON")
            if "t" not in rec or rec.get("kind"):
                continue
            if field not in rec:
                raise DeviceError(f"replay: {path}: line {i} has no field {field!r}")
            t.append(float(rec["t"]))
            x.append(float(rec[field][0]))
        else:
            parts = s.replace(",", " ").split()
            try:
                t.append(float(parts[0]))
                x.append(float(parts[1]))
            except (IndexError, ValueError):
                raise DeviceError(f"replay: {path}: line {i} = {s!r}: expected 't, insertion' (s, m)") from None
    if not t:
        raise DeviceError(f"replay: {path}: no records")
    t, x = np.asarray(t), np.asarray(x)
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 1
        raise DeviceError(f"replay: {path}: times must increase (record {k + 1}: t = {t[k]} after {t[k - 1]})")
    return t, x


class LogReplay(_SimClock):
    modes = ("position",)

    def __init__(self, path=None, field: str = "insertion_request", times=None, insertions=None,
                 time_offset: float = 0.0):
        if path is not None:
            self.t, self.x = read_insertion_record(path, field)
            self.channel_info = f"replay of {path}"
        else:
            self.t, self.x = np.asarray(times, float), np.asarray(insertions, float)
            if self.t.size == 0 or self.t.shape != self.x.shape or np.any(np.diff(self.t) <= 0):
                raise DeviceError("replay: times must be a non-empty increasing list as long as insertions")
            self.channel_info = f"replay of {self.t.size} records"
        self.t = self.t - self.t[0] + float(time_offset)

    def poll(self, sim_time: float) -> Reading:
        k = int(np.searchsorted(self.t, sim_time + 1e-12, side="right")) - 1
        if k < 0:
            return Reading(stamp=None)
        return Reading(position=float(np.interp(sim_time, self.t, self.x)), stamp=float(self.t[k]))
