"""Scenario files: one closed-loop experiment (catheter, environment, trajectory, insertion,
loop rates, gains, simulated-robot mismatch, drives and tracker models).

Loaded from YAML with :func:`load_scenario` into the typed dataclasses below; unknown keys
are rejected and every rule failure raises :class:`catheter_drake.yamlio.ConfigError`
naming the file, the dotted field and the value. Relative file paths (``catheter``,
``environment``, ``plant.catheter``, ``plant.environment``) are resolved against the scenario
file's directory.

Units: SI everywhere (m, m/s, s, Hz, N, Pa, rad). World frame. Lengths have plausibility
bounds (:data:`LENGTH_BOUNDS`; the insertion also at most the catheter's length) so that
millimetres written for metres are caught with a message that says so.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .control.fem_controller import LEAST_TENSION_WEIGHT
from .fem.catheter import CatheterSpec, load_catheter
from .geometry.centreline import Centreline, PieceSpec
from .geometry.environment import Environment, load_environment
from .resources import model_path
from .systems.hardware_spec import HardwareSpec
from .yamlio import ConfigError, Where, check, check_metres, from_dict, load_dataclass, load_yaml

__all__ = ["MismatchSpec", "DrivesSpec", "TrackerSpec", "PlantSpec", "TrajectorySpec", "InsertionSpec",
           "FELoopSpec", "RobotLoopSpec", "ContactCase", "Scenario", "load_scenario", "find_scenario",
           "shipped_scenarios", "SCENARIO_DIR"]

SCENARIO_DIR = model_path("scenarios")

LENGTH_BOUNDS = {                 # m: plausible range of each length of a scenario file
    "insertion": (-0.5, 3.0),          # insertion start / stop / profile values, contact-case insertions
    "trajectory_length": (0.0, 3.0),   # a line trajectory (> 0)
    "extension": (0.0, 1.0),
    "window": (0.0, 0.1),              # > 0
    "robot_step": (0.0, 0.01),         # robot_loop.max_step (> 0)
    "cable_travel": (-0.1, 0.1),       # robot_loop.d_min / d_max
    "position": (-5.0, 5.0),           # each coordinate of a point
}


def _vec3(v, where: Where, unit: bool = False) -> None:
    check(v is not None and len(v) == 3, where, v, "must be a list of 3 numbers")
    if unit:
        check(float(np.linalg.norm(v)) > 0, where, v, "must be a non-zero direction")
    else:
        for i, x in enumerate(v):
            check_metres(x, where.child(i), *LENGTH_BOUNDS["position"])


@dataclass
class MismatchSpec:
    """How the simulated "real" robot differs from the controller's FE model.

    Young's moduli of the named segments (all segments when a key is absent) are multiplied
    by ``stiffness_scale``; cable offsets are multiplied by ``cable_offset_scale`` and every
    cable's angle shifted by ``cable_angle_offset`` (rad). ``identity`` = no mismatch.
    """

    stiffness_scale: dict[str, float] = field(default_factory=dict)  # segment name -> factor
    cable_offset_scale: float = 1.0
    cable_angle_offset: float = 0.0   # rad

    def validate(self, where: Where) -> None:
        for k, v in self.stiffness_scale.items():
            check(v > 0, where.child("stiffness_scale").child(k), v, "must be > 0")
        check(0 < self.cable_offset_scale <= 2, where.child("cable_offset_scale"), self.cable_offset_scale,
              "must be in (0, 2]")
        check(abs(self.cable_angle_offset) < math.pi, where.child("cable_angle_offset"),
              self.cable_angle_offset, "must be in (-pi, pi) rad")

    @property
    def identity(self) -> bool:
        return (all(v == 1.0 for v in self.stiffness_scale.values()) and self.cable_offset_scale == 1.0
                and self.cable_angle_offset == 0.0)

    def apply(self, spec: CatheterSpec, where: Where | None = None) -> CatheterSpec:
        """A new CatheterSpec with this mismatch applied (``spec`` is not modified)."""
        names = {s.name for s in spec.segments}
        for k in self.stiffness_scale:
            if k not in names:
                w = where.child("stiffness_scale").child(k) if where else Where("<mismatch>", k)
                raise w.fail(k, f"is not a segment of catheter {spec.name!r} (segments: {sorted(names)})")
        segs = [dataclasses.replace(s, youngs_modulus=s.youngs_modulus * self.stiffness_scale.get(s.name, 1.0))
                for s in spec.segments]
        cables = [dataclasses.replace(c, offset_radius=c.offset_radius * self.cable_offset_scale,
                                      angle=c.angle + self.cable_angle_offset) for c in spec.cables]
        return dataclasses.replace(spec, segments=segs, cables=cables)


@dataclass
class DrivesSpec:
    """Stepper drives of the simulated robot: position quantisation and speed limits."""

    cable_step: float = 5e-6         # m of cable per motor step (quantisation)
    cable_max_speed: float = 5e-3    # m/s
    insertion_step: float = 5e-6     # m per step
    insertion_max_speed: float = 1e-2  # m/s

    def validate(self, where: Where) -> None:
        for name in ("cable_step", "insertion_step"):
            v = getattr(self, name)
            check(0 <= v < 1e-3, where.child(name), v, "must be in [0, 1 mm) (0 = no quantisation)")
        for name in ("cable_max_speed", "insertion_max_speed"):
            v = getattr(self, name)
            check(v > 0, where.child(name), v, "must be > 0 m/s")


@dataclass
class TrackerSpec:
    """Electromagnetic tracker model (Aurora-like)."""

    rate: float = 20.0             # Hz
    latency: float = 0.0           # s, rounded to whole tracker periods
    noise_rms: float = 3e-4        # m, 3D RMS of the position noise
    drop_probability: float = 0.0  # per frame: the frame is lost (tip_valid = 0)
    seed: int = 0

    def validate(self, where: Where) -> None:
        check(1 <= self.rate <= 1000, where.child("rate"), self.rate, "must be in [1, 1000] Hz")
        check(0 <= self.latency <= 1, where.child("latency"), self.latency, "must be in [0, 1] s")
        check(0 <= self.noise_rms < 0.01, where.child("noise_rms"), self.noise_rms, "must be in [0, 10 mm) (m)")
        check(0 <= self.drop_probability < 1, where.child("drop_probability"), self.drop_probability,
              "must be in [0, 1)")


@dataclass
class PlantSpec:
    """The simulated robot: its own FE model (mismatched), drives and tracker."""

    rate: float = 200.0                  # Hz, FE step rate of the simulated robot
    catheter: str | None = None          # default: the scenario's catheter
    # The simulated robot's environment (default: the scenario's): e.g. the same tube with
    # wall friction the controller's model does not know of.
    environment: str | None = None
    mismatch: MismatchSpec = field(default_factory=MismatchSpec)
    drives: DrivesSpec = field(default_factory=DrivesSpec)
    tracker: TrackerSpec = field(default_factory=TrackerSpec)
    max_contacts: int = 32               # capacity of the contact-force output
    # Step the FE model one period ahead in a worker process (the second core), from the
    # state and drive positions it will have: same result, sooner (FEPlantSystem doc).
    parallel: bool = True

    def validate(self, where: Where) -> None:
        check(20 <= self.rate <= 5000, where.child("rate"), self.rate, "must be in [20, 5000] Hz")
        check(1 <= self.max_contacts <= 1000, where.child("max_contacts"), self.max_contacts, "must be in [1, 1000]")


@dataclass
class TrajectorySpec:
    """The desired trajectory of the tip.

    ``source: tube``: the environment tube's centreline, optionally extended by a straight
    piece of ``extension`` (m) beyond its end. ``source: line``: the segment from ``start``
    along ``direction`` for ``length`` (m).
    """

    source: Literal["tube", "line"] = "tube"
    extension: float = 0.0
    start: list[float] | None = None
    direction: list[float] | None = None
    length: float | None = None
    window: float = 0.01                 # m, projection search half-width

    def validate(self, where: Where) -> None:
        check_metres(self.extension, where.child("extension"), *LENGTH_BOUNDS["extension"])
        check(self.window > 0, where.child("window"), self.window, "must be > 0 m")
        check_metres(self.window, where.child("window"), *LENGTH_BOUNDS["window"], lo_open=True)
        if self.source == "line":
            _vec3(self.start, where.child("start"))
            _vec3(self.direction, where.child("direction"), unit=True)
            check(self.length is not None and self.length > 0, where.child("length"), self.length,
                  "must be > 0 m for a line trajectory")
            check_metres(self.length, where.child("length"), *LENGTH_BOUNDS["trajectory_length"], lo_open=True)

    def build(self, environment: Environment | None, where: Where) -> Centreline:
        if self.source == "line":
            return Centreline.straight(np.asarray(self.start, float), np.asarray(self.direction, float),
                                       float(self.length))
        c = environment.centreline if environment is not None else None
        if c is None:
            raise where.child("source").fail(self.source, "the environment has no tube (use source: line)")
        if self.extension > 0:
            spec = c.spec
            if spec is None:
                raise where.child("extension").fail(self.extension, "the tube centreline is not made of pieces")
            pieces = list(spec.pieces) + [PieceSpec(kind="straight", length=self.extension)]
            return Centreline.from_pieces(spec.start, spec.direction, pieces, up=spec.up)
        return c


@dataclass
class InsertionSpec:
    """The operator's insertion request (m) over time.

    ``constant_speed``: ``start`` until ``delay`` (s), then ``speed`` (m/s) until it reaches
    ``stop`` (m; none = never stops). ``profile``: piecewise linear through (``times`` s,
    ``values`` m), held after the last point.
    """

    kind: Literal["constant_speed", "profile"] = "constant_speed"
    speed: float = 1.2e-3
    start: float = 0.0
    stop: float | None = None
    delay: float = 0.0
    times: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)

    def validate(self, where: Where) -> None:
        if self.kind == "constant_speed":
            check(0 <= self.speed <= 0.05, where.child("speed"), self.speed, "must be in [0, 50 mm/s] (m/s)")
            check(self.delay >= 0, where.child("delay"), self.delay, "must be >= 0 s")
            check_metres(self.start, where.child("start"), *LENGTH_BOUNDS["insertion"])
            if self.stop is not None:
                check_metres(self.stop, where.child("stop"), *LENGTH_BOUNDS["insertion"])
                check(self.stop >= self.start, where.child("stop"), self.stop,
                      f"must be >= start ({self.start} m)")
        else:
            check(len(self.times) >= 1 and len(self.times) == len(self.values), where.child("times"), self.times,
                  f"must be a non-empty list as long as values ({len(self.values)})")
            check(all(b > a for a, b in zip(self.times, self.times[1:])), where.child("times"), self.times,
                  "must be strictly increasing")
            for i, v in enumerate(self.values):
                check_metres(v, where.child("values").child(i), *LENGTH_BOUNDS["insertion"])

    def reach(self, duration: float) -> float:
        """The largest insertion (m) requested over [0, ``duration``] s."""
        return max(self.values) if self.kind == "profile" else self.value(duration)

    def value(self, t: float) -> float:
        """Insertion request (m) at time t (s)."""
        if self.kind == "profile":
            return float(np.interp(t, self.times, self.values))
        x = self.start + self.speed * max(0.0, t - self.delay)
        return min(x, self.stop) if self.stop is not None else x

    def end_time(self) -> float | None:
        """Time (s) the insertion stops moving, or None."""
        if self.kind == "profile":
            return self.times[-1]
        if self.stop is None:
            return None
        return self.delay + (self.stop - self.start) / self.speed if self.speed > 0 else self.delay


@dataclass
class FELoopSpec:
    """The controller-side FE loop (FE model + FEM controller + projection)."""

    rate: float = 200.0                # Hz (>= 200)
    method: Literal["modes", "converted", "enumerate"] = "modes"
    max_contacts: int = 32             # capacity of the contact-force output
    # Tikhonov weight on the cable forces (scaled units; FEControlLoop doc): picks the
    # least-tension solution among those the paper's objective cannot tell apart
    # (antagonist co-contraction); 0 = the paper's objective alone.
    effort_weight: float = LEAST_TENSION_WEIGHT
    max_tip_step: float | None = None  # m per FE step; default the contact margin (FEControlLoop doc)
    # The environment's wall friction in the controller's model (FEControlLoop friction);
    # false = the paper's frictionless model (the simulated robot has the friction anyway).
    friction: bool = False

    def validate(self, where: Where) -> None:
        check(200 <= self.rate <= 5000, where.child("rate"), self.rate, "must be in [200, 5000] Hz")
        check(not self.friction or self.method == "modes", where.child("friction"), self.friction,
              f"needs method 'modes' (got {self.method!r})")
        check(0 <= self.effort_weight <= 1e-2, where.child("effort_weight"), self.effort_weight,
              "must be in [0, 1e-2] (scaled units)")
        if self.max_tip_step is not None:
            check(0 < self.max_tip_step <= 0.01, where.child("max_tip_step"), self.max_tip_step,
                  "must be in (0, 10 mm] (m)")
        check(1 <= self.max_contacts <= 1000, where.child("max_contacts"), self.max_contacts, "must be in [1, 1000]")


@dataclass
class RobotLoopSpec:
    """The robot controller (PD law, eqs. 21-23), run at the tracker's rate.

    ``feedforward``: the command is the FE model's cable displacement plus the PD
    correction (the paper's suggestion to use the model beyond its Jacobian); false = the
    paper's pure incremental PD. ``start_time``: the controller holds zero cables before.
    ``mode: coupled`` drives the tip to ``target`` (3, m; default P) with the 3D Jacobian.
    """

    K_P: float = 0.2
    K_D: float = 0.002
    mode: Literal["decoupled", "coupled"] = "decoupled"
    feedforward: bool = False
    start_time: float = 0.0
    target: list[float] | None = None
    max_step: float = 1e-3             # m per update
    d_min: float = -0.01               # m
    d_max: float = 0.01                # m
    # Pretension of opposite cables (control/robot_controller.py): each pair's mean held at
    # the FE model's shortening minus slack_margin (m). Off: the paper's law.
    pretension: bool = False
    slack_margin: float = 5e-5
    # Dead-band inverse on the command (control/robot_controller.py backlash_inverse): the
    # drive's dead band (m, total width) estimate; 0: off, the law's command as is.
    backlash_play: float = 0.0
    # Largest change of a cable's command per update, pretension included (m; the drives'
    # speed times the tracker period); 0: off. Not with feedforward.
    drive_step: float = 0.0

    def validate(self, where: Where) -> None:
        check(0 <= self.slack_margin <= 0.005, where.child("slack_margin"), self.slack_margin,
              "must be in [0, 5 mm] (m)")
        check(0 <= self.backlash_play <= 0.005, where.child("backlash_play"), self.backlash_play,
              "must be in [0, 5 mm] (m)")
        check(0 <= self.drive_step <= 0.01, where.child("drive_step"), self.drive_step,
              "must be in [0, 10 mm] (m; 0: off)")
        check(0 <= self.K_P <= 2, where.child("K_P"), self.K_P, "must be in [0, 2]")
        check(0 <= self.K_D <= 2, where.child("K_D"), self.K_D, "must be in [0, 2]")
        check(self.start_time >= 0, where.child("start_time"), self.start_time, "must be >= 0 s")
        check(self.max_step > 0, where.child("max_step"), self.max_step, "must be > 0 m")
        check_metres(self.max_step, where.child("max_step"), *LENGTH_BOUNDS["robot_step"], lo_open=True)
        for name in ("d_min", "d_max"):
            check_metres(getattr(self, name), where.child(name), *LENGTH_BOUNDS["cable_travel"])
        check(self.d_min < self.d_max, where.child("d_max"), self.d_max, f"must be > d_min ({self.d_min})")
        if self.target is not None:
            _vec3(self.target, where.child("target"))


@dataclass
class ContactCase:
    """One target/contact combination of the contact-force validation (Table I)."""

    name: str
    insertion: float      # m: where the insertion stops (sets the contact location)
    target_z: float       # m: the tip target line z (along +x), i.e. the bending target

    def validate(self, where: Where) -> None:
        check_metres(self.insertion, where.child("insertion"), 0.0, 0.5)
        check_metres(self.target_z, where.child("target_z"), *LENGTH_BOUNDS["position"])


@dataclass
class Scenario:
    name: str
    catheter: str
    duration: float                    # s
    description: str = ""
    environment: str | None = None
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)
    insertion: InsertionSpec = field(default_factory=InsertionSpec)
    fe_loop: FELoopSpec = field(default_factory=FELoopSpec)
    robot_loop: RobotLoopSpec = field(default_factory=RobotLoopSpec)
    plant: PlantSpec = field(default_factory=PlantSpec)
    contact_cases: list[ContactCase] = field(default_factory=list)
    log_rate: float = 20.0             # Hz
    source: str = "<scenario>"         # set by the loader: the file it came from
    hardware: HardwareSpec | None = None  # hardware plant settings (systems/hardware_spec.py)

    def validate(self, where: Where) -> None:
        check(0 < self.duration <= 36000, where.child("duration"), self.duration, "must be in (0, 10 h] s")
        check(0 < self.log_rate <= 1000, where.child("log_rate"), self.log_rate, "must be in (0, 1000] Hz")
        if self.robot_loop.mode == "coupled" and self.robot_loop.target is None:
            pass  # coupled without target drives the tip to P in 3D

    # ------------------------------------------------------------------ resolution
    def _path(self, p: str) -> Path:
        q = Path(p)
        if not q.is_absolute():
            q = Path(self.source).resolve().parent / q
        return q

    def _load_file(self, name: str, loader):
        where = Where(self.source, name)
        value = getattr(self, name) if "." not in name else getattr(self.plant, name.split(".", 1)[1])
        path = self._path(value)
        if not path.exists():
            raise where.fail(value, f"file not found ({path})")
        return loader(path)

    def catheter_path(self) -> Path:
        """The controller's catheter file (``catheter``, resolved against the scenario's folder)."""
        return self._path(self.catheter)

    def catheter_spec(self) -> CatheterSpec:
        """The controller's catheter (file ``catheter``)."""
        return self._load_file("catheter", load_catheter)

    def plant_catheter_spec(self) -> CatheterSpec:
        """The simulated robot's catheter: ``plant.catheter`` (or ``catheter``) with the mismatch."""
        spec = self._load_file("plant.catheter", load_catheter) if self.plant.catheter else self.catheter_spec()
        return self.plant.mismatch.apply(spec, Where(self.source, "plant.mismatch"))

    def load_environment(self) -> Environment | None:
        """The controller's environment (file ``environment``), or None."""
        return None if self.environment is None else self._load_file("environment", load_environment)

    def plant_environment(self) -> Environment | None:
        """The simulated robot's environment: ``plant.environment`` (or ``environment``)."""
        if self.plant.environment is None:
            return self.load_environment()
        return self._load_file("plant.environment", load_environment)

    def build_trajectory(self, environment: Environment | None) -> Centreline:
        return self.trajectory.build(environment, Where(self.source, "trajectory"))

    def resolve(self) -> None:
        """Load every referenced file now, so a bad reference fails with its field name; the
        insertion must stay within the catheter's length."""
        env = self.load_environment()
        spec = self.catheter_spec()
        self.plant_catheter_spec()
        self.plant_environment()
        self.build_trajectory(env)
        length = sum(seg.length for seg in spec.segments)
        ins = self.insertion
        field_name = "values" if ins.kind == "profile" else ("stop" if ins.stop is not None else "start")
        reach = ins.reach(self.duration)
        if reach > length:
            where = Where(self.source, f"insertion.{field_name}")
            raise where.fail(getattr(ins, field_name),
                             f"the insertion reaches {reach:g} m, more than the catheter's length ({length:g} m; "
                             f"lengths are in metres)")
        for i, case in enumerate(self.contact_cases):
            check(case.insertion <= length, Where(self.source, f"contact_cases[{i}].insertion"), case.insertion,
                  f"must not exceed the catheter's length ({length:g} m; lengths are in metres)")


def shipped_scenarios() -> dict[str, str]:
    """{name: description} of the scenarios shipped in models/scenarios/, sorted by name."""
    out = {}
    for p in sorted(SCENARIO_DIR.glob("*.yaml")):
        try:
            data = load_yaml(p.read_text())
            out[p.stem] = " ".join(str(data.get("description", "")).split()) if isinstance(data, dict) else ""
        except Exception:  # noqa: BLE001 - a listing must not fail on one file
            out[p.stem] = ""
    return out


def find_scenario(name: str | Path) -> Path:
    """A scenario path, or the name of a file in models/scenarios/ (without .yaml).
    Raises ConfigError listing the shipped scenarios for a name that is neither."""
    path = Path(name)
    if path.exists():
        return path
    if not path.suffix and (SCENARIO_DIR / f"{path}.yaml").exists():
        return SCENARIO_DIR / f"{path}.yaml"
    if not path.suffix and len(path.parts) == 1:
        raise ConfigError(str(name), "", None, "is neither a scenario file nor a shipped scenario (shipped: "
                                               + ", ".join(shipped_scenarios()) + ")")
    return path


def load_scenario(path: str | Path, overrides: dict[str, object] | None = None) -> Scenario:
    """Load and check a scenario file (file references resolved relative to it).

    ``overrides``: {"dotted.field": value} applied to the file's data before it is
    checked (e.g. {"robot_loop.feedforward": True}); a string value is parsed as YAML.
    Errors name the file and the field either way.
    """
    path = find_scenario(path)
    if not overrides:
        sc = load_dataclass(Scenario, path)
    else:
        try:
            data = load_yaml(path.read_text())
        except OSError as e:
            raise ConfigError(str(path), "", None, f"cannot be read ({e.strerror})") from e
        if not isinstance(data, dict):
            raise ConfigError(str(path), "", data, "must be a mapping")
        for key, value in overrides.items():
            if isinstance(value, str):
                text = value
                try:
                    value = load_yaml(text)
                except Exception as e:  # noqa: BLE001 - yaml's errors, reported on one line
                    problem = getattr(e, "problem", None) or str(e).splitlines()[0]
                    raise ConfigError(str(path) + " (with overrides)", key, text,
                                      f"the override is not valid YAML ({problem})") from e
            node, parts = data, key.split(".")
            for p in parts[:-1]:
                node = node.setdefault(p, {})
                if not isinstance(node, dict):
                    raise ConfigError(str(path), key, value, f"cannot override: {p!r} is not a mapping")
            node[parts[-1]] = value
        sc = from_dict(Scenario, data, str(path) + " (with overrides)")
    sc.source = str(path)
    sc.resolve()
    return sc
