"""A study's results on disk.

Each finished case is written, as it arrives, as one small JSON part file
``<out>/cases/case-NNNNNN.json`` (its parameters, seed, status, error and the run's whole
summary) (written to a temporary name, then renamed: a killed
study loses at most the cases in flight, never a half-written part). The parts are what
resume reads; :func:`consolidate` gathers those of the current study into one Parquet
table ``<out>/results.parquet`` (pyarrow), the study's outputs picked from each summary
(so changing ``outputs:`` re-makes the table without running a case), a row per case:

``case``, ``replicate``, ``seed``, the parameters (columns named by their dotted keys),
the outputs (dotted summary paths), ``status`` (``done`` / ``failed``), ``error``,
``case_wall_time_s`` (s, the task in its worker), ``worker`` (host:pid), ``key`` (the
case digest, :class:`.cases.Case`).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .outputs import extract_each

__all__ = ["PART_DIR", "TABLE", "write_part", "read_parts", "finished", "consolidate", "read_table", "TAIL_COLUMNS",
           "write_atomic", "META_COLUMNS"]

PART_DIR = "cases"
TABLE = "results.parquet"
META_COLUMNS = ("case", "replicate", "seed")
TAIL_COLUMNS = ("status", "error", "case_wall_time_s", "worker", "key")


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``path`` through a temporary name in the same folder, then rename."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    (tmp.write_bytes if isinstance(data, bytes) else tmp.write_text)(data)
    os.replace(tmp, path)


def write_part(out: Path, case, result: dict) -> dict:
    """The row of a finished case (``result`` from :func:`.task.run_case`), written as its part file."""
    row = {"case": case.index, "replicate": case.replicate, "seed": case.seed, "params": case.params,
           "summary": result.get("summary") or {}, "status": result["status"], "error": result.get("error"),
           "case_wall_time_s": result.get("case_wall_time_s"), "worker": result.get("worker"), "key": case.key}
    d = out / PART_DIR
    d.mkdir(parents=True, exist_ok=True)
    write_atomic(d / f"{case.name}.json", json.dumps(row))
    return row


def read_parts(out: Path) -> dict[int, dict]:
    """{case index: row} of the part files in ``out`` (unreadable ones are skipped: they
    would be re-run)."""
    rows = {}
    for p in sorted((out / PART_DIR).glob("case-*.json")):
        try:
            row = json.loads(p.read_text())
            rows[int(row["case"])] = row
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return rows


def finished(out: Path, cases, retry_failed: bool = False) -> dict[int, dict]:
    """The rows of ``cases`` already in ``out`` with a matching digest (failed ones too,
    unless ``retry_failed``)."""
    parts = read_parts(out)
    done = {}
    for c in cases:
        row = parts.get(c.index)
        if row is not None and row.get("key") == c.key and (row["status"] == "done" or not retry_failed):
            done[c.index] = row
    return done


def _column(values: list):
    if any(isinstance(v, (list, dict)) for v in values):
        return pa.array([None if v is None else json.dumps(v) for v in values], pa.string())
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds (e.g. a number and a file name)
        return pa.array([None if v is None else json.dumps(v) for v in values], pa.string())


def consolidate(out: Path, cases, param_keys: list[str], outputs: list[str]) -> dict[str, str]:
    """Write ``<out>/results.parquet`` from the part files of ``cases`` (rows by case index),
    the ``outputs`` picked from each done case's summary. Returns {output: why} of the
    outputs missing from some done case's summary (their cells are null there)."""
    rows = [r for i, r in sorted(finished(out, cases).items())]
    values, missing = [], {}
    for r in rows:
        v, miss = extract_each(r.get("summary") or {}, outputs) if r["status"] == "done" else ({}, {})
        values.append(v)
        for k, why in miss.items():
            missing.setdefault(k, why)
    out_cols: list[str] = []
    for v in values:
        out_cols += [k for k in v if k not in out_cols]
    data = {k: [r[k] for r in rows] for k in META_COLUMNS}
    data.update({k: [r["params"].get(k) for r in rows] for k in param_keys})
    data.update({k: [v.get(k) for v in values] for k in out_cols})
    data.update({k: [r.get(k) for r in rows] for k in TAIL_COLUMNS})
    table = pa.table({k: _column(v) for k, v in data.items()})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    write_atomic(out / TABLE, sink.getvalue().to_pybytes())
    return missing


def read_table(out: Path) -> pa.Table:
    return pq.read_table(out / TABLE)
