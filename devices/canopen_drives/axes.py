"""Axis configuration of the catheter robot's stepper drives, and SI <-> drive-count conversion.

Five axes: four bending cables wound on capstans (``kind: cable``) and one insertion
carriage on a lead screw (``kind: insertion``). Positions inside the code are metres of
cable displacement (positive = cable pulled in) or of insertion (positive = forward);
the drives count microsteps ("counts", the CiA 402 position unit of this project's
stepper drives, factor group = 1 count per microstep).

    counts per metre = steps_per_rev * microsteps * gear / (2 * pi * capstan_radius)   (cable)
    counts per metre = steps_per_rev * microsteps * gear / lead                        (insertion)

``gear`` is motor revolutions per capstan (or lead-screw) revolution; ``direction`` (+1 or
-1) is the sign from SI displacement to drive counts (wiring/winding sense).

Loaded from YAML with :func:`catheter_drake.yamlio.load_dataclass` (see
``models/axes/catheter_robot_axes.yaml``).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Literal, Optional

import numpy as np

from catheter_drake.resources import model_path
from catheter_drake.yamlio import Where, check, load_dataclass

__all__ = ["AxisConfig", "BusConfig", "AxesConfig", "load_axes", "DEFAULT_AXES_FILE"]

DEFAULT_AXES_FILE = model_path("axes", "catheter_robot_axes.yaml")

CABLE_NAMES = ("cable_1", "cable_2", "cable_3", "cable_4")
INSERTION_NAME = "insertion"
_INT32 = 2**31 - 1
TIMING_MODES = ("auto", "process", "thread")
# longest gap between two host heartbeats seen by a listener, from the bus-timing process with
# both cores loaded and the host's GIL held (tools/bench_bus_timing.py, BENCHMARKS.md), s; the
# drives' consumer time (host_heartbeat_timeout) must exceed it by this factor
MEASURED_HEARTBEAT_GAP = 0.12
HOST_HEARTBEAT_MARGIN = 1.5
CAN_BITRATES = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)   # CiA 301 table


@dataclasses.dataclass
class AxisConfig:
    """One stepper axis. Lengths in m, velocities in m/s, accelerations in m/s^2."""

    name: str
    kind: Literal["cable", "insertion"]
    node_id: int
    steps_per_rev: int
    microsteps: int
    gear: float
    direction: int
    min_position: float
    max_position: float
    max_velocity: float
    max_acceleration: float
    following_error_window: float
    capstan_radius: Optional[float] = None
    lead: Optional[float] = None
    quick_stop_deceleration: Optional[float] = None
    following_error_timeout: float = 0.02

    def validate(self, where: Where) -> None:
        check(1 <= self.node_id <= 127, where.child("node_id"), self.node_id, "must be a CANopen node id in 1..127")
        check(self.steps_per_rev > 0, where.child("steps_per_rev"), self.steps_per_rev, "must be > 0")
        check(self.microsteps > 0, where.child("microsteps"), self.microsteps, "must be > 0")
        check(self.gear > 0, where.child("gear"), self.gear, "must be > 0")
        check(self.direction in (1, -1), where.child("direction"), self.direction, "must be +1 or -1")
        if self.kind == "cable":
            check(self.capstan_radius is not None, where.child("capstan_radius"), None,
                  "a cable axis needs capstan_radius (m)")
            check(self.capstan_radius > 0, where.child("capstan_radius"), self.capstan_radius, "must be > 0 (m)")
            check(self.lead is None, where.child("lead"), self.lead, "a cable axis has no lead (use capstan_radius)")
        else:
            check(self.lead is not None, where.child("lead"), None, "an insertion axis needs lead (m per revolution)")
            check(self.lead > 0, where.child("lead"), self.lead, "must be > 0 (m per revolution)")
            check(self.capstan_radius is None, where.child("capstan_radius"), self.capstan_radius,
                  "an insertion (lead-screw) axis has no capstan_radius")
        check(self.min_position < self.max_position, where.child("max_position"), self.max_position,
              f"must be > min_position ({self.min_position} m)")
        for f in ("max_velocity", "max_acceleration", "following_error_window", "following_error_timeout"):
            check(getattr(self, f) > 0, where.child(f), getattr(self, f), "must be > 0")
        if self.quick_stop_deceleration is not None:
            check(self.quick_stop_deceleration >= self.max_acceleration, where.child("quick_stop_deceleration"),
                  self.quick_stop_deceleration, "must be >= max_acceleration (a quick stop may not be gentler)")
        lim = max(abs(self.min_position), abs(self.max_position)) * self.counts_per_metre
        check(lim < _INT32, where.child("max_position"), self.max_position,
              "limits exceed the drive's 32-bit position range")

    # -- conversion ----------------------------------------------------------------------------
    @property
    def counts_per_metre(self) -> float:
        """Drive counts (microsteps) per metre of cable displacement or insertion."""
        per_rev = self.steps_per_rev * self.microsteps * self.gear
        if self.kind == "cable":
            return per_rev / (2.0 * math.pi * self.capstan_radius)
        return per_rev / self.lead

    def to_counts(self, metres: float) -> int:
        """SI position (m) -> drive counts (rounded to the nearest microstep, direction applied)."""
        return int(round(self.direction * metres * self.counts_per_metre))

    def to_metres(self, counts: int) -> float:
        """Drive counts -> SI position (m)."""
        return self.direction * counts / self.counts_per_metre

    def speed_counts(self, metres_per_s: float) -> int:
        """A speed or acceleration magnitude (m/s, m/s^2) -> counts/s, counts/s^2 (unsigned)."""
        return max(1, int(round(abs(metres_per_s) * self.counts_per_metre)))

    @property
    def count_limits(self) -> tuple[int, int]:
        """Software position limits (0x607D sub 1 min, sub 2 max) in counts, direction applied."""
        a, b = self.to_counts(self.min_position), self.to_counts(self.max_position)
        return (min(a, b), max(a, b))

    @property
    def qs_deceleration(self) -> float:
        """Quick-stop deceleration (m/s^2); default 4x the profile acceleration."""
        return self.quick_stop_deceleration or 4.0 * self.max_acceleration


@dataclasses.dataclass
class BusConfig:
    """CAN bus timing. Periods in s. ``bitrate`` (bit/s) is passed to the CAN interface;
    None leaves it to python-can's configuration (``CAN_BITRATE``, ``~/.canrc``) or the
    interface's own default (500 kbit/s for pcan and kvaser). ``realtime_priority``: the
    host's SYNC/heartbeat/watchdog thread asks for SCHED_FIFO at this priority where the
    OS permits it (CAP_SYS_NICE or an rtprio limit; otherwise it logs and runs normally).

    ``timing``: where SYNC and the host heartbeat are produced: ``process`` (the bus-timing
    process, :mod:`.timing`, out of reach of the host's GIL; Linux), ``thread`` (the host's
    cycle thread), ``auto`` (process, except on python-can's in-process ``virtual`` buses,
    which other processes cannot reach, and off Linux). ``host_stall_timeout``: the timing process stops the host
    heartbeat (and so the drives) when the host's keep-alive is older than this.
    ``timing_priority``: SCHED_FIFO priority the timing process asks for (else nice -10)."""

    sync_period: float = 0.01
    heartbeat_period: float = 0.02
    heartbeat_timeout: float = 0.05
    host_heartbeat_period: float = 0.02
    host_heartbeat_timeout: float = 0.2
    host_node_id: int = 0x7F
    missed_pdo_cycles: int = 3
    bitrate: Optional[int] = None
    realtime_priority: int = 0      # SCHED_FIFO priority of the host's cycle thread (1..99); 0: normal
    timing: str = "auto"            # auto | process | thread
    host_stall_timeout: float = 1.0
    timing_priority: int = 40

    def validate(self, where: Where) -> None:
        check(0.001 <= self.sync_period <= 0.1, where.child("sync_period"), self.sync_period, "must be in [0.001, 0.1] s")
        check(self.heartbeat_period >= 0.001, where.child("heartbeat_period"), self.heartbeat_period, "must be >= 1 ms")
        check(self.heartbeat_timeout > self.heartbeat_period, where.child("heartbeat_timeout"), self.heartbeat_timeout,
              f"must exceed heartbeat_period ({self.heartbeat_period} s)")
        check(self.heartbeat_timeout <= 0.08, where.child("heartbeat_timeout"), self.heartbeat_timeout,
              "must be <= 0.08 s so a lost drive is stopped within 100 ms")
        check(self.host_heartbeat_timeout > self.host_heartbeat_period, where.child("host_heartbeat_timeout"),
              self.host_heartbeat_timeout, f"must exceed host_heartbeat_period ({self.host_heartbeat_period} s)")
        check(self.host_heartbeat_timeout >= HOST_HEARTBEAT_MARGIN * MEASURED_HEARTBEAT_GAP,
              where.child("host_heartbeat_timeout"), self.host_heartbeat_timeout,
              f"must be >= {HOST_HEARTBEAT_MARGIN * MEASURED_HEARTBEAT_GAP:g} s: {HOST_HEARTBEAT_MARGIN:g} x the "
              f"longest host-heartbeat gap measured under load ({MEASURED_HEARTBEAT_GAP:g} s, BENCHMARKS.md), "
              f"or the drives stop on a busy PC")
        check(1 <= self.host_node_id <= 127, where.child("host_node_id"), self.host_node_id, "must be in 1..127")
        check(self.bitrate is None or self.bitrate in CAN_BITRATES, where.child("bitrate"), self.bitrate,
              f"must be one of the CiA 301 bit rates {CAN_BITRATES} (bit/s)")
        check(0 <= self.realtime_priority <= 99, where.child("realtime_priority"), self.realtime_priority,
              "must be 0 (normal scheduling) or a SCHED_FIFO priority 1..99")
        check(self.timing in TIMING_MODES, where.child("timing"), self.timing, f"must be one of {TIMING_MODES}")
        check(0.1 <= self.host_stall_timeout <= 2.0, where.child("host_stall_timeout"), self.host_stall_timeout,
              "must be in [0.1, 2.0] s (longer than the host's GIL stalls, short enough to stop a hung host)")
        check(0 <= self.timing_priority <= 99, where.child("timing_priority"), self.timing_priority,
              "must be 0 (nice only) or a SCHED_FIFO priority 1..99")
        check(self.missed_pdo_cycles >= 1, where.child("missed_pdo_cycles"), self.missed_pdo_cycles, "must be >= 1")
        check(self.missed_pdo_cycles * self.sync_period <= 0.08, where.child("missed_pdo_cycles"),
              self.missed_pdo_cycles, "missed_pdo_cycles * sync_period must be <= 0.08 s (100 ms stop budget)")


@dataclasses.dataclass
class AxesConfig:
    """The robot's drive set: bus timing plus exactly cable_1..cable_4 and insertion."""

    axes: list[AxisConfig]
    bus: BusConfig = dataclasses.field(default_factory=BusConfig)

    def validate(self, where: Where) -> None:
        names = [a.name for a in self.axes]
        want = list(CABLE_NAMES) + [INSERTION_NAME]
        check(sorted(names) == sorted(want), where.child("axes"), names, f"must name exactly the axes {want}")
        ids = [a.node_id for a in self.axes]
        check(len(set(ids)) == len(ids), where.child("axes"), ids, "node ids must be distinct")
        check(self.bus.host_node_id not in ids, where.child("bus").child("host_node_id"), self.bus.host_node_id,
              "must differ from every drive's node id")
        for i, a in enumerate(self.axes):
            want_kind = "insertion" if a.name == INSERTION_NAME else "cable"
            check(a.kind == want_kind, where.child("axes").child(i).child("kind"), a.kind,
                  f"axis {a.name} must be of kind {want_kind}")
        # canonical order: cable_1..cable_4, insertion
        self.axes = sorted(self.axes, key=lambda a: want.index(a.name))

    @property
    def cables(self) -> list[AxisConfig]:
        return self.axes[:4]

    @property
    def insertion(self) -> AxisConfig:
        return self.axes[4]

    def si_to_counts(self, cable_displacement, insertion: float) -> np.ndarray:
        """(cable displacements (4,) m, insertion m) -> counts (5,) int64 in axis order."""
        c = np.asarray(cable_displacement, dtype=float).reshape(-1)
        if c.shape != (4,):
            raise ValueError(f"cable_displacement must have 4 entries (m), got shape {c.shape}")
        vals = list(c) + [float(insertion)]
        return np.array([a.to_counts(v) for a, v in zip(self.axes, vals)], dtype=np.int64)

    def counts_to_si(self, counts) -> tuple[np.ndarray, float]:
        """counts (5,) in axis order -> (cable displacements (4,) m, insertion m)."""
        m = np.array([a.to_metres(int(n)) for a, n in zip(self.axes, counts)])
        return m[:4], float(m[4])


def load_axes(path: str | Path = DEFAULT_AXES_FILE) -> AxesConfig:
    """Load and validate an axes YAML file (raises ConfigError naming file, field, value, rule)."""
    return load_dataclass(AxesConfig, path)
