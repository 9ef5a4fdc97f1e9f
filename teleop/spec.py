"""Teleoperation settings (``models/teleop/*.yaml``): how an input device's readings
become an insertion request, the speed and range limits, the silence timeout, and the
contact-force warning and hard limit of the insertion gate.

Loaded with :func:`load_teleop` (``catheter_drake.yamlio.load_dataclass``): unknown keys
are rejected and every rule failure raises :class:`~catheter_drake.yamlio.ConfigError`
naming the file, the dotted field and the value.

Units: SI (m, m/s, s, Hz, N). Insertion is the catheter's advance along its base axis
(the ``insertion`` port of DESIGN.md section 5), positive = into the patient.

Modes (``mode``):

* ``rate``: a device's continuous input (a fraction in [-1, 1] of full deflection: a
  gamepad axis, the Meshcat rate slider, a held key) sets the insertion *speed*:
  after the ``deadband`` (fraction of full scale; the remaining range is stretched back
  to [0, 1] so the speed is continuous at the deadband's edge) the speed is
  ``fraction * rate_scale`` m/s.
* ``position``: the device's position (m of insertion, relative to its own zero: an
  encoder's counts times ``serial.metres_per_count``, a gamepad axis times
  ``gamepad.position_range``, the Meshcat position slider in insertion mm) sets the
  insertion *target* through a clutch: when the input becomes live and enabled, the
  offset between the device and the current request is captured, so engaging never
  jumps. Changes smaller than ``position_deadband`` (m) are ignored (hysteresis).

In both modes step inputs (step keys, step buttons) move the request by ``step_size`` m,
the request moves at most ``max_speed`` m/s and stays in [``min_insertion``,
``max_insertion``], and an input that gives no sign of life for ``timeout`` s, that is
disconnected or whose dead-man switch is released means *no motion*: the request holds
where it is (it never keeps the last rate).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from catheter_drake.resources import model_path
from catheter_drake.yamlio import Where, check, load_dataclass

__all__ = ["KeyboardSpec", "GamepadSpec", "SerialSpec", "MeshcatInputSpec", "ForceLimitSpec", "TeleopSpec",
           "load_teleop", "TELEOP_DIR", "find_teleop"]

TELEOP_DIR = model_path("teleop")


@dataclass
class KeyboardSpec:
    """Keys in a terminal. Hold-to-move: a key press moves for ``first_hold`` s (longer
    than the terminal's auto-repeat delay, typically 0.25-0.6 s); once auto-repeat is
    seen (a second press within that window) each repeat extends motion by
    ``repeat_hold`` s (longer than the repeat interval, typically 0.03-0.05 s), so a
    released key stops within ``repeat_hold`` s."""

    first_hold: float = 0.6      # s
    repeat_hold: float = 0.12    # s
    speed_fraction: float = 1.0  # fraction of rate_scale while a move key is held

    def validate(self, where: Where) -> None:
        check(0 < self.first_hold <= 2.0, where.child("first_hold"), self.first_hold, "must be in (0, 2] s")
        check(0 < self.repeat_hold <= self.first_hold, where.child("repeat_hold"), self.repeat_hold,
              f"must be in (0, first_hold = {self.first_hold}] s")
        check(0 < self.speed_fraction <= 1, where.child("speed_fraction"), self.speed_fraction, "must be in (0, 1]")


@dataclass
class GamepadSpec:
    """A Linux evdev joystick or gamepad: ``axis`` (event code name, e.g. ABS_Y) for the
    rate or position, ``deadman`` (key code name, e.g. BTN_TL) that must be held for any
    motion (none = no dead-man), ``stop_button`` latches a stop, ``step_forward`` /
    ``step_back`` buttons step. ``invert``: pushing the stick forward (negative ABS_Y on
    most pads) inserts. ``position_range``: m of insertion at full deflection (position
    mode)."""

    axis: str = "ABS_Y"
    invert: bool = True
    deadman: str | None = "BTN_TL"
    stop_button: str | None = "BTN_SOUTH"
    step_forward: str | None = None
    step_back: str | None = None
    position_range: float = 0.02  # m

    def validate(self, where: Where) -> None:
        check(self.axis.startswith("ABS_"), where.child("axis"), self.axis, "must be an absolute axis code (ABS_*)")
        for name in ("deadman", "stop_button", "step_forward", "step_back"):
            v = getattr(self, name)
            if v is not None:
                check(v.startswith(("BTN_", "KEY_")), where.child(name), v, "must be a key code (BTN_* or KEY_*)")
        check(0 < self.position_range <= 0.5, where.child("position_range"), self.position_range,
              "must be in (0, 0.5] m")


@dataclass
class SerialSpec:
    """A serial handle or encoder speaking the line protocol of :mod:`catheter_drake.teleop.serial_handle`.
    ``metres_per_count``: insertion per encoder count (position mode);
    ``full_scale``: counts at full deflection (rate mode, a spring-centred handle)."""

    baudrate: int = 115200
    metres_per_count: float = 1.0e-5
    full_scale: int = 1000

    def validate(self, where: Where) -> None:
        check(self.baudrate in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600), where.child("baudrate"),
              self.baudrate, "must be a standard baud rate (9600 ... 921600)")
        check(0 < self.metres_per_count <= 1e-3, where.child("metres_per_count"), self.metres_per_count,
              "must be in (0, 1 mm] per count")
        check(self.full_scale >= 1, where.child("full_scale"), self.full_scale, "must be >= 1 count")


@dataclass
class MeshcatInputSpec:
    """Meshcat controls: the rate or position slider, step buttons, the stop button and
    their keyboard shortcuts in the browser (``KeyboardEvent.code`` names)."""

    step_forward_key: str | None = "ArrowUp"
    step_back_key: str | None = "ArrowDown"
    stop_key: str | None = "Space"


@dataclass
class ForceLimitSpec:
    """The insertion gate. ``measure``: ``sum`` (total of the estimated contact force
    magnitudes; a physical contact is spread over several sample rows of the FE model)
    or ``max`` (largest single contact). At ``warning`` N the operator is warned; at
    ``limit`` N further insertion is blocked until the operator has retracted at least
    ``retract_release`` m below the point where it blocked and the force is below the
    limit again. ``source``: the controller FE model's estimate (what a real robot has)
    or, in simulation only, the simulated robot's true contact forces."""

    warning: float = 0.15    # N
    limit: float = 0.3       # N
    retract_release: float = 1.0e-3  # m
    measure: Literal["sum", "max"] = "sum"
    source: Literal["estimated", "simulated"] = "estimated"

    def validate(self, where: Where) -> None:
        check(self.warning > 0, where.child("warning"), self.warning, "must be > 0 N")
        check(self.limit > self.warning, where.child("limit"), self.limit, f"must be > warning ({self.warning} N)")
        check(0 < self.retract_release <= 0.05, where.child("retract_release"), self.retract_release,
              "must be in (0, 50 mm] (m)")


@dataclass
class TeleopSpec:
    """See the module docstring for the meaning of each field."""

    name: str = "teleop"
    mode: Literal["rate", "position"] = "rate"
    rate: float = 50.0            # Hz, input sampling / request update
    deadband: float = 0.05        # fraction of full scale (rate mode)
    position_deadband: float = 2.0e-5  # m (position mode)
    rate_scale: float = 2.0e-3    # m/s at full deflection
    max_speed: float = 3.0e-3     # m/s, hard limit on the request's speed (both modes)
    step_size: float = 5.0e-4     # m per step input
    min_insertion: float = 0.0    # m
    max_insertion: float = 0.2    # m
    timeout: float = 0.25         # s without a sign of life = silent = no motion
    forces: ForceLimitSpec = field(default_factory=ForceLimitSpec)
    keyboard: KeyboardSpec = field(default_factory=KeyboardSpec)
    gamepad: GamepadSpec = field(default_factory=GamepadSpec)
    serial: SerialSpec = field(default_factory=SerialSpec)
    meshcat: MeshcatInputSpec = field(default_factory=MeshcatInputSpec)
    source: str = "<teleop>"      # set by the loader

    def validate(self, where: Where) -> None:
        check(1 <= self.rate <= 1000, where.child("rate"), self.rate, "must be in [1, 1000] Hz")
        check(0 <= self.deadband < 1, where.child("deadband"), self.deadband, "must be in [0, 1)")
        check(0 <= self.position_deadband < 0.01, where.child("position_deadband"), self.position_deadband,
              "must be in [0, 10 mm) (m)")
        check(0 < self.rate_scale <= 0.05, where.child("rate_scale"), self.rate_scale, "must be in (0, 50 mm/s] (m/s)")
        check(0 < self.max_speed <= 0.05, where.child("max_speed"), self.max_speed, "must be in (0, 50 mm/s] (m/s)")
        check(0 < self.step_size <= 0.01, where.child("step_size"), self.step_size, "must be in (0, 10 mm] (m)")
        check(self.min_insertion < self.max_insertion, where.child("max_insertion"), self.max_insertion,
              f"must be > min_insertion ({self.min_insertion} m)")
        check(0 < self.timeout <= 5, where.child("timeout"), self.timeout, "must be in (0, 5] s")
        check(self.timeout >= 2.0 / self.rate, where.child("timeout"), self.timeout,
              f"must be >= two input periods (2 / rate = {2.0 / self.rate:g} s)")


def find_teleop(name: str | Path) -> Path:
    """A teleop file path, or the name of a file in models/teleop/ (without .yaml)."""
    path = Path(name)
    if not path.exists() and not path.suffix and (TELEOP_DIR / f"{path}.yaml").exists():
        path = TELEOP_DIR / f"{path}.yaml"
    return path


def load_teleop(path: str | Path = "default") -> TeleopSpec:
    """Load and check a teleop file (a path or a name in models/teleop/)."""
    path = find_teleop(path)
    spec = load_dataclass(TeleopSpec, path)
    spec.source = str(path)
    return spec
