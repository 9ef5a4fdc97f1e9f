"""Study files: many closed-loop runs of one scenario over swept or drawn parameters.

A study file (YAML) is loaded with :func:`load_study` into :class:`StudySpec`, typed and
checked like the scenarios (:mod:`catheter_drake.yamlio`): every failure raises
:class:`~catheter_drake.yamlio.ConfigError` naming the study file, the field and the value.

.. code-block:: yaml

    scenario: tracking_rigid_1p2        # a shipped name, or a path (relative to this file)
    duration: 20.0                      # optional override of the scenario's, s
    seed: 1                             # integer >= 0
    samples: 50                         # draws of the random parameters per grid point
    parameters:                         # dotted scenario keys, as `--set` takes them
      robot_loop.K_P: {grid: [0.1, 0.2, 0.3]}
      plant.tracker.noise_rms: {uniform: [0.0, 1.0e-3]}
    set: {plant.tracker.latency: 0.1}   # optional fixed overrides, every case
    outputs: [true.max_error_mm, true.mean_error_mm, measured.max_error_mm]
    keep_logs: false

Parameter kinds: ``grid`` (a list of numbers) and ``values`` (a list of any YAML values,
e.g. file names or booleans) are axes that multiply; ``uniform: [low, high]``,
``normal: [mean, std]`` and ``loguniform: [low, high]`` (0 < low) are drawn ``samples``
times per grid point (:mod:`.cases`). A parameter key must name a field of the scenario
(:class:`catheter_drake.scenario.Scenario`); ``study.controller_model`` (``nominal`` or
``identified``) is the one key of the study itself (:mod:`.task`). File fields given as
relative paths (``catheter``, ``environment``, ``plant.catheter``, ``plant.environment``) are taken relative to
the study file. Outputs are dotted paths into the run's summary dict (a group such as
``true`` keeps all its fields), or a derived output of :mod:`.outputs`.
Every case is checked before any runs (:func:`.cases.check_cases`, the scenario loader's
rules): a value a case would give a field outside its range (a ``normal`` draw below 0
for a noise level, say) is an error of the study file; narrow the distribution.
Note that YAML reads a bare ``true`` as a boolean: quote the output group, ``"true"``.
Units: those of the scenario fields (SI).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, get_args, get_origin, get_type_hints

from ..scenario import Scenario, find_scenario
from ..yamlio import Where, _is_optional, check, load_dataclass
from .results import META_COLUMNS, TAIL_COLUMNS

__all__ = ["ParameterSpec", "StudySpec", "load_study", "scenario_key_type", "STUDY_KEYS", "FILE_KEYS",
           "CONTROLLER_MODELS"]

KINDS = ("grid", "values", "uniform", "normal", "loguniform")
RANDOM_KINDS = ("uniform", "normal", "loguniform")
CONTROLLER_MODELS = ("nominal", "identified")
STUDY_KEYS = {"study.controller_model"}           # keys of the study itself, not of the scenario
FILE_KEYS = {"catheter", "environment", "plant.catheter", "plant.environment"}
# Set by the study for every case (one process per core, the plant in-process; see runner doc)
# or by the loader: not parameters.
RESERVED_KEYS = {"plant.parallel", "source", "name"}


@dataclass
class ParameterSpec:
    """One swept or drawn parameter: exactly one of the kinds."""

    grid: list[Any] | None = None
    values: list[Optional[Any]] | None = None
    uniform: list[float] | None = None
    normal: list[float] | None = None
    loguniform: list[float] | None = None

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k) is not None)

    @property
    def random(self) -> bool:
        return self.kind in RANDOM_KINDS

    def validate(self, where: Where) -> None:
        given = [k for k in KINDS if getattr(self, k) is not None]
        check(len(given) == 1, where, {k: getattr(self, k) for k in given},
              f"must give exactly one of {', '.join(KINDS)}")
        kind = given[0]
        v = getattr(self, kind)
        w = where.child(kind)
        if kind in ("grid", "values"):
            check(len(v) >= 1, w, v, "must be a non-empty list")
            if kind == "grid":
                for i, x in enumerate(v):
                    check(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x),
                          w.child(i), x, "must be a finite number (use values: for other kinds of value)")
            return
        check(len(v) == 2, w, v, "must be a list of 2 numbers")
        a, b = v
        if kind == "normal":
            check(b >= 0, w, v, f"standard deviation (second number) must be >= 0, got {b}")
        else:
            check(a <= b, w, v, "must be [low, high] with low <= high")
            if kind == "loguniform":
                check(a > 0, w, v, "low must be > 0 for a log-uniform distribution")


@dataclass
class StudySpec:
    """A study file (see module doc). ``source``, ``scenario_path`` are set by the loader."""

    scenario: str
    outputs: list[str]
    parameters: dict[str, ParameterSpec] = field(default_factory=dict)
    name: str | None = None
    description: str = ""
    duration: float | None = None       # s
    seed: int = 0
    samples: int = 1
    set: dict[str, Optional[Any]] = field(default_factory=dict)
    keep_logs: bool = False
    source: str = field(default="<study>", init=False)
    scenario_path: str = field(default="", init=False)

    def validate(self, where: Where) -> None:
        check(self.seed >= 0, where.child("seed"), self.seed, "must be an integer >= 0")
        check(1 <= self.samples <= 1_000_000, where.child("samples"), self.samples, "must be in [1, 1000000]")
        if self.duration is not None:
            check(0 < self.duration <= 36000, where.child("duration"), self.duration, "must be in (0, 10 h] s")
        check(len(self.outputs) >= 1, where.child("outputs"), self.outputs, "must name at least one output")
        for i, o in enumerate(self.outputs):
            check(bool(o) and all(o.split(".")), where.child("outputs").child(i), o,
                  "must be a dotted path into the run summary, e.g. true.max_error_mm")
        check(len(set(self.outputs)) == len(self.outputs), where.child("outputs"), self.outputs,
              "must not repeat a name")
        for section in ("parameters", "set"):
            for key, value in getattr(self, section).items():
                _check_key(key, value, where.child(section).child(key))
        taken = set(self.parameters) | set(META_COLUMNS) | set(TAIL_COLUMNS)
        for i, o in enumerate(self.outputs):
            check(o not in taken, where.child("outputs").child(i), o,
                  "is already a column of the table (a parameter or a case field)")
        both = sorted(set(self.parameters) & set(self.set))
        check(not both, where.child("set").child(both[0]) if both else where, self.set.get(both[0]) if both else None,
              "is also a parameter (give it in one place)")
        if self.duration is not None and "duration" in {**self.parameters, **self.set}:
            raise where.child("duration").fail(self.duration, "duration is also a parameter or set")
        p = self.parameters.get("study.controller_model")
        if p is not None:
            vals = p.grid if p.grid is not None else p.values
            check(vals is not None and all(v in CONTROLLER_MODELS for v in vals),
                  where.child("parameters").child("study.controller_model"), vals,
                  f"must be values: from {list(CONTROLLER_MODELS)}")
        if self.set.get("study.controller_model") not in (None, *CONTROLLER_MODELS):
            raise where.child("set").child("study.controller_model").fail(
                self.set["study.controller_model"], f"must be one of {list(CONTROLLER_MODELS)}")

    @property
    def study_name(self) -> str:
        return self.name or Path(self.source).stem

    @property
    def random_parameters(self) -> list[str]:
        return [k for k, p in self.parameters.items() if p.random]

    @property
    def axes(self) -> list[str]:
        """The grid/values parameters, in file order (the first varies slowest)."""
        return [k for k, p in self.parameters.items() if not p.random]


def scenario_key_type(key: str, where: Where):
    """The type of scenario field ``key`` (dotted, as ``--set`` takes it), or a ConfigError
    at ``where`` naming the first part that is not a field."""
    tp: Any = Scenario
    parts = key.split(".")
    for i, part in enumerate(parts):
        _, tp = _is_optional(tp)
        if dataclasses.is_dataclass(tp):
            fields = {f.name for f in dataclasses.fields(tp) if f.init}
            if part not in fields:
                at = ".".join(parts[:i]) or "the scenario"
                raise where.fail(key, f"unknown scenario key: {part!r} is not a field of {at} "
                                      f"({tp.__name__}; fields: {', '.join(sorted(fields))})")
            tp = get_type_hints(tp)[part]
        elif get_origin(tp) is dict or tp is dict:
            tp = (get_args(tp) or (Any, Any))[1]
        else:
            raise where.fail(key, f"unknown scenario key: {'.'.join(parts[:i])!r} is a value, not a mapping")
    return tp


def _check_key(key: str, value, where: Where) -> None:
    check(bool(key) and all(key.split(".")), where, key, "must be a dotted scenario key")
    if key in STUDY_KEYS:
        return
    check(key not in RESERVED_KEYS, where, value,
          "is set by the study runner (the plant runs in-process in each worker), not a parameter")
    if key.startswith("study."):
        raise where.fail(key, f"unknown study key (study keys: {', '.join(sorted(STUDY_KEYS))})")
    scenario_key_type(key, where)


def _resolve_scenario(name: str, study_path: Path, where: Where) -> Path:
    p = Path(name)
    if not p.is_absolute() and (study_path.parent / p).is_file():
        return (study_path.parent / p).resolve()
    found = find_scenario(name)
    if found.is_file():
        return found.resolve()
    raise where.fail(name, "is neither a shipped scenario (models/scenarios/) nor a file "
                           f"(looked beside the study file, in {study_path.parent})")


def _absolute_files(spec: StudySpec, study_path: Path) -> None:
    """File fields given relative to the study file, made absolute."""
    base = study_path.resolve().parent
    for key in FILE_KEYS:
        if key in spec.set and isinstance(spec.set[key], str):
            spec.set[key] = str(base / spec.set[key])
        p = spec.parameters.get(key)
        if p is not None and p.values is not None:
            p.values = [str(base / v) if isinstance(v, str) else v for v in p.values]


def load_study(path: str | Path) -> StudySpec:
    """Load and check a study file (keys against the scenario schema; the values of every
    case are checked by :func:`catheter_drake.studies.cases.check_cases`)."""
    path = Path(path)
    spec = load_dataclass(StudySpec, path)
    spec.source = str(path)
    spec.scenario_path = str(_resolve_scenario(spec.scenario, path, Where(str(path), "scenario")))
    _absolute_files(spec, path)
    return spec

