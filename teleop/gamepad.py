"""A gamepad or joystick through Linux evdev (``/dev/input/event*``; the ``evdev``
package, imported lazily so the rest of :mod:`teleop` works without it).

One absolute axis (``GamepadSpec.axis``, e.g. ``ABS_Y``) gives the rate (a fraction of
full deflection: ``(value - centre) / half range`` from the axis' ``absinfo``, negated
when ``invert``) or, in position mode, ``fraction * position_range`` m. A dead-man button
(``deadman``) must be held for any motion; ``stop_button`` latches a stop; optional
step buttons step on their press (value 1; auto-repeat value 2 ignored).

Events are applied per the evdev protocol: a frame of events takes effect at its
``SYN_REPORT``; after ``SYN_DROPPED`` the frame is discarded up to the next
``SYN_REPORT`` and the state re-read from the device (``absinfo``, ``active_keys``).
The stick sends nothing while it is still, so the sign of life is the open device; a
read error (unplugged: ``ENODEV``) is a disconnect, hence no motion, and the device is
not reopened by itself.

:class:`GamepadState` is the event decoder (fed ``evdev.InputEvent`` objects);
:class:`GamepadDevice` reads a device into it.
"""
from __future__ import annotations

import errno
import time

from .device import DeviceError, InsertionDevice, Reading
from .spec import GamepadSpec

__all__ = ["GamepadState", "GamepadDevice", "import_evdev", "find_gamepads"]


def import_evdev():
    try:
        import evdev
    except ImportError as e:
        raise DeviceError("gamepad: the 'evdev' package is needed (pip install evdev; Linux only)") from e
    return evdev


def _code(ecodes, name: str | None, where: str) -> int | None:
    if name is None:
        return None
    if name not in ecodes.ecodes:
        raise DeviceError(f"gamepad: {where} = {name!r} is not an evdev event code")
    return ecodes.ecodes[name]


class GamepadState:
    """Decoder of one device's events into the current axis fraction, buttons and
    steps. ``absinfo``: the axis' ``evdev.AbsInfo`` (min, max, current value)."""

    def __init__(self, spec: GamepadSpec, absinfo):
        ev = import_evdev()
        self.ecodes = ev.ecodes
        self.spec = spec
        self.axis = _code(ev.ecodes, spec.axis, "axis")
        self.deadman = _code(ev.ecodes, spec.deadman, "deadman")
        self.stop_btn = _code(ev.ecodes, spec.stop_button, "stop_button")
        self.fwd = _code(ev.ecodes, spec.step_forward, "step_forward")
        self.back = _code(ev.ecodes, spec.step_back, "step_back")
        self.lo, self.hi = int(absinfo.min), int(absinfo.max)
        if self.hi <= self.lo:
            raise DeviceError(f"gamepad: axis {spec.axis} has an empty range [{self.lo}, {self.hi}]")
        self.value = int(absinfo.value)
        self.keys: set[int] = set()
        self._pending: list = []
        self._dropped = False
        self.steps = 0
        self.stop = False
        self.need_resync = False

    @property
    def fraction(self) -> float:
        c, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        f = max(-1.0, min(1.0, (self.value - c) / half))
        return -f if self.spec.invert else f

    @property
    def enabled(self) -> bool:
        return self.deadman is None or self.deadman in self.keys

    def feed(self, event) -> None:
        e = self.ecodes
        if event.type == e.EV_SYN:
            if event.code == e.SYN_DROPPED:
                self._pending, self._dropped = [], True
            elif event.code == e.SYN_REPORT:
                if self._dropped:
                    self._dropped, self.need_resync = False, True
                else:
                    for ev in self._pending:
                        self._apply(ev)
                self._pending = []
            return
        if not self._dropped:
            self._pending.append(event)

    def _apply(self, ev) -> None:
        e = self.ecodes
        if ev.type == e.EV_ABS and ev.code == self.axis:
            self.value = int(ev.value)
        elif ev.type == e.EV_KEY:
            if ev.value == 1:
                if ev.code not in self.keys:
                    if ev.code == self.fwd:
                        self.steps += 1
                    elif ev.code == self.back:
                        self.steps -= 1
                    elif ev.code == self.stop_btn:
                        self.stop = True
                self.keys.add(ev.code)
            elif ev.value == 0:
                self.keys.discard(ev.code)

    def resync(self, value: int, active_keys) -> None:
        """State re-read from the device after SYN_DROPPED (no steps are invented)."""
        self.value = int(value)
        self.keys = set(int(k) for k in active_keys)
        self.need_resync = False

    def take(self) -> tuple[int, bool]:
        """(steps, stop) since the last take."""
        s, st = self.steps, self.stop
        self.steps, self.stop = 0, False
        return s, st


def find_gamepads() -> list[str]:
    """Paths of the evdev devices that have an absolute axis and buttons."""
    ev = import_evdev()
    out = []
    for p in ev.list_devices():
        try:
            d = ev.InputDevice(p)
            caps = d.capabilities()
            if ev.ecodes.EV_ABS in caps and ev.ecodes.EV_KEY in caps:
                out.append(p)
            d.close()
        except OSError:
            continue
    return out


class GamepadDevice(InsertionDevice):
    """Args: an evdev device path (or an open ``evdev.InputDevice``), the gamepad
    settings, and ``mode`` (``rate`` or ``position``)."""

    modes = ("rate", "position")

    def __init__(self, device, spec: GamepadSpec | None = None, mode: str = "rate"):
        ev = import_evdev()
        self.spec = spec or GamepadSpec()
        self.mode = mode
        try:
            self.dev = ev.InputDevice(device) if isinstance(device, str) else device
        except OSError as e:
            raise DeviceError(f"gamepad: cannot open {device!r}: {e.strerror}") from e
        axis = _code(ev.ecodes, self.spec.axis, "axis")
        abs_caps = dict(self.dev.capabilities().get(ev.ecodes.EV_ABS, []))
        if axis not in abs_caps:
            raise DeviceError(f"gamepad: {self.dev.path} ({self.dev.name}) has no axis {self.spec.axis}")
        self.state = GamepadState(self.spec, self.dev.absinfo(axis))
        self.state.resync(self.dev.absinfo(axis).value, self.dev.active_keys())
        self.channel_info = f"gamepad {self.dev.name!r} on {self.dev.path}"
        self._connected = True

    def poll(self, sim_time: float) -> Reading:
        if self._connected:
            try:
                while True:
                    event = self.dev.read_one()
                    if event is None:
                        break
                    self.state.feed(event)
                if self.state.need_resync:
                    self.state.resync(self.dev.absinfo(self.state.axis).value, self.dev.active_keys())
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                    self._connected = False
        steps, stop = self.state.take()
        f = self.state.fraction
        return Reading(rate=f if self.mode == "rate" else None,
                       position=f * self.spec.position_range if self.mode == "position" else None,
                       steps=steps, stop=stop, enable=self.state.enabled,
                       stamp=time.monotonic() if self._connected else None, connected=self._connected)

    def shutdown(self) -> None:
        try:
            self.dev.close()
        except OSError:
            pass
