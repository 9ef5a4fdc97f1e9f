"""The outputs kept per case: dotted paths into a run's summary dict
(:func:`catheter_drake.systems.run.summarise` plus the run's timings), or a derived output.

A path that names a group (e.g. ``true``) keeps every field of it, as ``true.<field>``
columns. Derived outputs (:data:`DERIVED`) are computed from the summary:

* ``contact_force_agreement``: 1 - |estimated - reference| / reference of the final
  contact force (the controller FE model's estimate against the simulated robot's, as
  Table I states agreement); NaN without contact (reference 0).

Timing outputs (:func:`is_timing`: wall time, real-time factor, solve times) vary from run
to run and machine to machine; all others are a pure function of the case.
"""
from __future__ import annotations

import math
import re

__all__ = ["extract", "extract_each", "is_timing", "DERIVED", "MissingOutput"]

_TIMING = re.compile(r"(^|\.)(wall_time_s|realtime_factor|[a-z_]*solve_time[a-z_]*)$")


class MissingOutput(KeyError):
    """A named output is not in the run's summary."""

    def __str__(self) -> str:
        return str(self.args[0])


def _agreement(s: dict) -> float:
    est, ref = float(s["contact_force_estimated_final_N"]), float(s["contact_force_reference_final_N"])
    return 1.0 - abs(est - ref) / ref if ref > 0 else math.nan


DERIVED = {"contact_force_agreement": _agreement}


def is_timing(column: str) -> bool:
    """Whether an output column is a timing (not reproducible bit for bit)."""
    return bool(_TIMING.search(column))


def _flatten(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}", v, out)
    elif isinstance(value, (bool, int, float, str)) or value is None:
        out[prefix] = value
    # lists (e.g. a run's fault log) are not table cells


def extract(summary: dict, paths: list[str]) -> dict:
    """{column: value} of ``paths`` in ``summary``; MissingOutput names a path it lacks."""
    out: dict = {}
    for path in paths:
        if path in DERIVED:
            try:
                out[path] = DERIVED[path](summary)
            except KeyError as e:
                raise MissingOutput(f"derived output {path!r} needs summary field {e.args[0]!r}") from None
            continue
        node = summary
        for i, part in enumerate(path.split(".")):
            if not isinstance(node, dict) or part not in node:
                have = sorted(node) if isinstance(node, dict) else []
                at = ".".join(path.split(".")[:i]) or "the summary"
                raise MissingOutput(f"output {path!r} is not in the run summary ({at} has: {', '.join(have)})")
            node = node[part]
        _flatten(path, node, out)
    return out


def extract_each(summary: dict, paths: list[str]) -> tuple[dict, dict[str, str]]:
    """({column: value} of the paths found in ``summary``, {path: why} of those missing)."""
    out, missing = {}, {}
    for path in paths:
        try:
            out.update(extract(summary, [path]))
        except MissingOutput as e:
            missing[path] = str(e)
    return out, missing
