"""Settings of the hardware plant (Aurora tracker + CANopen stepper drives).

Two levels:

* :class:`HardwareSpec` is the scenario's optional ``hardware:`` field (what a run on
  the robot allows): which device file to use, how long the tracker may be invalid,
  how many FE solver failures are tolerated. Missing in a scenario = the defaults.
* :class:`DevicesSpec` is a device file under ``models/hardware/`` (how the robot is
  wired): the axes file, the CAN interface and channel, the Aurora port, the
  tracker-to-world calibration, the block periods and the command limits applied
  before anything reaches the bus.

Loaded with :func:`catheter_drake.yamlio.load_dataclass` (unknown keys rejected; every
rule failure names file, field and value). Relative paths in a device file are resolved
against that file's directory. Units: SI (m, m/s, s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..resources import model_path
from ..yamlio import ConfigError, Where, check, load_dataclass

__all__ = ["HardwareSpec", "DevicesSpec", "CommandLimits", "load_devices", "HARDWARE_DIR"]

HARDWARE_DIR = model_path("hardware")


@dataclass
class HardwareSpec:
    """The scenario's ``hardware:`` field.

    ``devices``: device file (relative to the scenario file, or a bare name in
    models/hardware/ without ``.yaml``); required for the real robot (no default: a run
    on hardware must say which devices it drives; the virtual bench uses its own file). ``aurora_port``: overrides the device file's
    port (a serial device, a pyserial URL; the virtual bench passes its pty here).
    ``tracker_invalid_timeout`` (s, host clock): longest time the tip may be invalid
    (no fresh usable Aurora sample) before all axes are stopped.
    ``max_solver_failures``: failed FE-loop steps (controller ``fe_status``) tolerated.
    ``max_lag`` (s, wall clock): how far the Diagram may fall behind real time before all
    axes are stopped (the controller's commands would be that stale); ``overrun_warning``:
    deadline overruns of a loop after which a warning is logged (see ``DeadlineMonitor``).
    """

    devices: str | None = None
    aurora_port: str | None = None
    tracker_invalid_timeout: float = 0.25
    max_solver_failures: int = 0
    max_lag: float = 0.25
    overrun_warning: int = 10

    def validate(self, where: Where) -> None:
        check(0.02 <= self.max_lag <= 3600.0, where.child("max_lag"), self.max_lag, "must be in [0.02, 3600] s")
        check(self.overrun_warning >= 1, where.child("overrun_warning"), self.overrun_warning, "must be >= 1")
        check(0.02 <= self.tracker_invalid_timeout <= 5.0, where.child("tracker_invalid_timeout"),
              self.tracker_invalid_timeout, "must be in [0.02, 5] s")
        check(self.max_solver_failures >= 0, where.child("max_solver_failures"), self.max_solver_failures,
              "must be >= 0")

    def devices_path(self, scenario_source: str, default: str | None = None) -> Path:
        """The device file's path; without one (and no ``default``) a ConfigError that names
        the templates."""
        name = self.devices or default
        if name is None:
            raise ConfigError(scenario_source, "hardware.devices", None,
                              "the real robot needs a device file: give --devices FILE (or set hardware.devices "
                              "in the scenario); start from models/hardware/real_rig_socketcan.yaml or "
                              "real_rig_pcan.yaml")
        p = Path(name)
        if not p.suffix and not p.is_absolute() and (HARDWARE_DIR / f"{p}.yaml").exists():
            return HARDWARE_DIR / f"{p}.yaml"
        if not p.is_absolute():
            p = Path(scenario_source).resolve().parent / p
        return p


@dataclass
class CommandLimits:
    """Range (m) and rate (m/s) of the commands sent to the drives (applied in SI before
    the bus; the drives' own software limits and the host's rate limit act as well)."""

    cable_min: float = -0.008
    cable_max: float = 0.008
    cable_max_speed: float = 0.005
    insertion_min: float = 0.0
    insertion_max: float = 0.15
    insertion_max_speed: float = 0.005

    def validate(self, where: Where) -> None:
        check(self.cable_min < self.cable_max, where.child("cable_max"), self.cable_max,
              f"must be > cable_min ({self.cable_min} m)")
        check(self.insertion_min < self.insertion_max, where.child("insertion_max"), self.insertion_max,
              f"must be > insertion_min ({self.insertion_min} m)")
        for name in ("cable_max_speed", "insertion_max_speed"):
            check(getattr(self, name) > 0, where.child(name), getattr(self, name), "must be > 0 m/s")


@dataclass
class DevicesSpec:
    """A device file (see module doc). Periods in s."""

    axes: str = "../axes/catheter_robot_axes.yaml"
    can_interface: str | None = None        # python-can interface; None: python-can's configuration
    can_channel: str | None = None          # (~/.canrc, CAN_INTERFACE / CAN_CHANNEL) supplies it
    drive_eds: str | None = None            # the drives' EDS file (None: the shipped stepper.eds)
    aurora_port: str = "/dev/ttyUSB0"
    aurora_baudrate: int = 115200
    aurora_binary: bool = False
    aurora_timeouts: dict[str, float] = field(default_factory=dict)   # s by command (driver.DEFAULT_TIMEOUTS)
    aurora_tool_roms: dict[str, str] = field(default_factory=dict)    # port ("01".."12") -> .rom file
    calibration: str | None = None          # tracker -> world (devices.aurora.calibration file)
    tool_index: int = 0
    tracker_period: float = 0.01            # AuroraTracker latch period
    tracker_stale_after: float = 0.1        # sample age (host clock) beyond which tip_valid = 0
    drives_period: float = 0.01             # HardwareDrives latch/publish period
    supervisor_period: float = 0.01         # SafetySupervisor check period (sim clock)
    watchdog_period: float = 0.005          # host-thread tracker watchdog period (wall clock)
    limits: CommandLimits = field(default_factory=CommandLimits)
    bus: dict[str, Any] = field(default_factory=dict)   # overrides of the axes file's bus timing (numbers, words)
    source: str = "<devices>"

    def validate(self, where: Where) -> None:
        for name in ("tracker_period", "drives_period", "supervisor_period", "watchdog_period"):
            v = getattr(self, name)
            check(0.001 <= v <= 0.05, where.child(name), v, "must be in [1, 50] ms (100 ms stop budget)")
        check(self.tracker_stale_after > 0, where.child("tracker_stale_after"), self.tracker_stale_after,
              "must be > 0 s")
        check(self.tool_index >= 0, where.child("tool_index"), self.tool_index, "must be >= 0")
        from catheter_drake.devices.aurora.driver import timeout_table
        for k, v in self.aurora_timeouts.items():
            try:
                timeout_table({k: v})
            except ValueError as e:
                raise where.child("aurora_timeouts").child(k).fail(v, str(e).split(": ", 1)[-1]) from None

    def aurora_driver(self, port: str | None = None):
        """An unopened :class:`~catheter_drake.devices.aurora.driver.AuroraDriver` with this
        file's tracker settings (baud, TX/BX, per-command time-outs, tool ROMs); ``port``
        overrides ``aurora_port``."""
        from catheter_drake.devices.aurora.driver import AuroraDriver
        return AuroraDriver(port or self.aurora_port, baudrate=self.aurora_baudrate, binary=self.aurora_binary,
                            timeouts=self.aurora_timeouts,
                            tool_roms={k: self.path(v) for k, v in self.aurora_tool_roms.items()})

    def load_axes(self):
        """The axes file (:mod:`catheter_drake.devices.canopen_drives.axes`) with ``bus`` overrides applied
        and checked by the axes file's own rules."""
        import dataclasses
        from catheter_drake.devices.canopen_drives.axes import BusConfig, load_axes
        axes = load_axes(self.path(self.axes))
        where = Where(self.source, "bus")
        for k in self.bus:
            if k not in {f.name for f in dataclasses.fields(BusConfig)}:
                raise where.child(k).fail(self.bus[k], "is not a bus timing field of the axes file")
        values = {}
        for k, v in self.bus.items():
            kind = type(getattr(axes.bus, k))
            if kind is str:
                check(isinstance(v, str), where.child(k), v, "must be a word")
            else:
                check(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), where.child(k),
                      v, "must be a finite number")
            values[k] = v if kind is str else (int(v) if kind is int else float(v))
        bus = dataclasses.replace(axes.bus, **values)
        bus.validate(where)
        axes.bus = bus
        return axes

    def path(self, p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else Path(self.source).resolve().parent / q


def load_devices(path) -> DevicesSpec:
    """Load a device file (errors name file, field, value)."""
    d = load_dataclass(DevicesSpec, path)
    d.source = str(path)
    return d
