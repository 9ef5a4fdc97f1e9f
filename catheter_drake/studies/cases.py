"""The cases of a study: the grid points times ``samples`` draws, each a pure function of
the study file and its index.

Case ``i`` is grid point ``g = i // samples`` (the product of the ``grid``/``values``
axes in file order, the first slowest) and replicate ``r = i % samples``. Its random
parameters are drawn, in file order, from ``numpy.random.default_rng(SeedSequence(seed,
spawn_key=(r, 0)))`` and its own seed is the first word of ``SeedSequence(seed,
spawn_key=(r, 1))`` (31 bits): a case never depends on which cases ran before it, on
which worker, or on how many. Replicate ``r`` has the same draws and seed at every grid
point (common random numbers: the grid points are compared on the same noise). The case
seed is the simulated tracker's (``plant.tracker.seed``) unless the study sets that key.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..scenario import load_scenario
from ..yamlio import ConfigError, Where
from .spec import STUDY_KEYS, StudySpec

__all__ = ["Case", "expand_cases", "check_cases", "n_cases"]

SEED_KEY = "plant.tracker.seed"


@dataclass(frozen=True)
class Case:
    """One run of a study. ``params``: {key: value} of the study's parameters (file order);
    ``key``: a digest of the scenario file's text, the study's fixed overrides, duration,
    the case's parameters and seed (resume skips a case only when its stored
    digest matches; files the scenario refers to are not in it: after editing a catheter
    file, start a new --out folder)."""

    index: int
    replicate: int
    seed: int
    params: dict
    key: str

    def overrides(self, spec: StudySpec) -> dict:
        """The scenario overrides of this case (study keys left out)."""
        ov = {k: v for k, v in {**spec.set, **self.params}.items() if k not in STUDY_KEYS}
        if spec.duration is not None:
            ov["duration"] = spec.duration
        ov.setdefault(SEED_KEY, self.seed)
        ov["plant.parallel"] = False
        return ov

    def study_options(self, spec: StudySpec) -> dict:
        """The study keys of this case, e.g. {"study.controller_model": "identified"}."""
        return {k: v for k, v in {**spec.set, **self.params}.items() if k in STUDY_KEYS}

    @property
    def name(self) -> str:
        return f"case-{self.index:06d}"


def n_cases(spec: StudySpec) -> int:
    return math.prod(len(_axis_values(spec.parameters[k])) for k in spec.axes) * spec.samples


def _axis_values(p) -> list:
    return p.grid if p.grid is not None else p.values


def _draw(rng: np.random.Generator, p) -> float:
    if p.uniform is not None:
        return float(rng.uniform(*p.uniform))
    if p.normal is not None:
        return float(rng.normal(*p.normal))
    lo, hi = p.loguniform
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _digest(spec: StudySpec, scenario_text: str, params: dict, seed: int) -> str:
    blob = json.dumps({"scenario": scenario_text, "set": spec.set, "duration": spec.duration,
                       "params": params, "seed": seed}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def expand_cases(spec: StudySpec) -> list[Case]:
    """Every case of ``spec``, in index order."""
    scenario_text = Path(spec.scenario_path).read_text()
    axes = [(k, _axis_values(spec.parameters[k])) for k in spec.axes]
    draws = []
    for r in range(spec.samples):
        rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(r, 0)))
        values = {k: _draw(rng, spec.parameters[k]) for k in spec.random_parameters}
        seed = int(np.random.SeedSequence(spec.seed, spawn_key=(r, 1)).generate_state(1)[0] & 0x7FFFFFFF)
        draws.append((values, seed))
    cases = []
    for point in itertools.product(*[v for _, v in axes]):
        grid = dict(zip([k for k, _ in axes], point))
        for r, (values, seed) in enumerate(draws):
            params = {k: grid[k] if k in grid else values[k] for k in spec.parameters}
            cases.append(Case(len(cases), r, seed, params, _digest(spec, scenario_text, params, seed)))
    return cases


def _to_yaml(value) -> str:
    """A value as YAML text that ``load_scenario`` parses back to exactly it (JSON is YAML;
    floats keep their shortest round-trip repr)."""
    return json.dumps(value)


def scenario_overrides(case: Case, spec: StudySpec) -> dict[str, str]:
    """``case``'s overrides as ``load_scenario`` takes them."""
    return {k: _to_yaml(v) for k, v in case.overrides(spec).items()}


def check_cases(spec: StudySpec, cases: list[Case], progress=None) -> None:
    """Load every case's scenario (types, rules, file references) before anything runs.
    A failure raises ConfigError at the study file's parameter (or ``set``) that caused it."""
    for case in cases:
        try:
            load_scenario(spec.scenario_path, scenario_overrides(case, spec))
        except ConfigError as e:
            raise _blame(spec, case, e) from e
        if progress is not None:
            progress.update(1)


def _blame(spec: StudySpec, case: Case, e: ConfigError) -> ConfigError:
    src = Where(spec.source)
    for key, value in {**case.params, **spec.set}.items():
        if e.field == key or e.field.startswith(key + ".") or e.field.startswith(key + "["):
            section = "parameters" if key in case.params else "set"
            at = f" (case {case.index})" if section == "parameters" else ""
            return src.child(section).child(key).fail(value, f"{e.rule}{at}")
    if e.field == "duration" and spec.duration is not None:
        return src.child("duration").fail(spec.duration, e.rule)
    return src.child("scenario").fail(spec.scenario, f"case {case.index}: {e}")
