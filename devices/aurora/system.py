"""Drake LeafSystem for the Aurora: latches the driver's newest sample into discrete state.

The device handle (an :class:`~catheter_drake.devices.aurora.driver.AuroraDriver`) lives on the
System, not in the Context. The driver's reader thread fills its buffer; a
periodic discrete update (every ``period_s``) copies the newest sample of the
chosen tool into the discrete state

    [x, y, z (world frame, m, calibration applied), valid (1.0/0.0),
     sample host time (s, time.monotonic), frame number]

and the outputs read that state:

* ``tip_position`` (3): world frame, metres, after the tracker-to-world
  calibration; holds the last good value while invalid.
* ``tip_valid`` (1): 1.0, or 0.0 when there is no sample, the tool is missing
  or unoccupied, out of the characterised volume, the transform is not finite,
  the device flags a hardware fault (system status, see
  ``Pose.invalid_reason``), or the sample is older than ``stale_after_s`` (host
  wall-clock age, since this block faces hardware).

Each change of validity is logged with its reason (``invalid_reason`` holds
the present one, None while valid).
"""
from __future__ import annotations

import logging
import time
from collections import deque
from pathlib import Path

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from .calibration import RigidCalibration

log = logging.getLogger(__name__)


class AuroraTracker(LeafSystem):
    """Tracker block. ``driver_or_factory``: an AuroraDriver or a callable returning one.

    ``calibration``: a RigidCalibration, a path to a calibration file, or None
    (identity). ``tool_index``: which enabled tool (index into the driver's
    sorted port handles). ``period_s``: latch period (s). ``stale_after_s``:
    maximum sample age (s) for ``tip_valid``.
    """

    STATE_SIZE = 6

    def __init__(self, driver_or_factory, calibration=None, period_s: float = 0.025,
                 stale_after_s: float = 0.1, tool_index: int = 0):
        super().__init__()
        if period_s <= 0 or stale_after_s <= 0:
            raise ValueError(f"period_s and stale_after_s must be > 0, got {period_s}, {stale_after_s}")
        if tool_index < 0:
            raise ValueError(f"tool_index must be >= 0, got {tool_index}")
        driver = driver_or_factory if hasattr(driver_or_factory, "latest") else driver_or_factory()
        if not hasattr(driver, "latest"):
            raise TypeError(f"driver factory returned {type(driver).__name__}, which has no latest()")
        if getattr(driver, "state", None) == "closed":
            driver.open()
        if isinstance(calibration, (str, Path)):
            calibration = RigidCalibration.load(calibration)
        self.driver = driver
        self.calibration = calibration or RigidCalibration.identity()
        self.period_s = float(period_s)
        self.stale_after_s = float(stale_after_s)
        self.tool_index = int(tool_index)
        self.latch_log: deque = deque(maxlen=100000)  # (frame number, monotonic time latched) on each new frame
        self._last_frame = None
        self.invalid_reason: str | None = "no sample yet"
        x0 = np.zeros(self.STATE_SIZE)
        x0[5] = -1.0
        self._state_index = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, 0.0, self._latch)
        self.DeclareVectorOutputPort("tip_position", BasicVector(3), self._calc_position,
                                     {self.discrete_state_ticket(self._state_index)})
        self.DeclareVectorOutputPort("tip_valid", BasicVector(1), self._calc_valid,
                                     {self.discrete_state_ticket(self._state_index)})

    def handle(self) -> int | None:
        handles = self.driver.handles
        if not handles:
            return None
        if self.tool_index >= len(handles):
            raise IndexError(f"tool_index {self.tool_index} but the tracker has {len(handles)} enabled tools")
        return handles[self.tool_index]

    def _latch(self, context, discrete_state):
        x = np.array(context.get_discrete_state(self._state_index).get_value())
        h = self.handle()
        pose = None if h is None else self.driver.latest(h)
        now = time.monotonic()
        valid = 0.0
        if pose is None:
            reason = "no sample from the tracker"
        else:
            age = now - pose.host_time_s
            reason = pose.invalid_reason or (
                None if age <= self.stale_after_s else f"sample {1e3 * age:.0f} ms old "
                                                       f"(stale after {1e3 * self.stale_after_s:.0f} ms)")
            if reason is None:
                p = self.calibration.apply(pose.position_m)
                if np.all(np.isfinite(p)):
                    x[0:3] = p          # only a good sample moves the output: otherwise it holds
                    valid = 1.0
                else:
                    reason = "non-finite position after calibration"
            x[4] = pose.host_time_s
            x[5] = -1.0 if pose.frame_number is None else float(pose.frame_number)
            if pose.frame_number != self._last_frame:
                self._last_frame = pose.frame_number
                self.latch_log.append((pose.frame_number, now))
        x[3] = valid
        if reason != self.invalid_reason:
            if reason is None:
                log.info("aurora tracker: tip valid again")
            elif self.invalid_reason is None:
                log.warning("aurora tracker: tip invalid: %s", reason)
            self.invalid_reason = reason
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(x)

    def _calc_position(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[0:3])

    def _calc_valid(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[3:4])
