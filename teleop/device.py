"""The insertion input device interface, in the style of python-can's ``BusABC``: one
abstract class, interchangeable back-ends each in its own module, a factory
(:func:`open_device`, like ``can.Bus(interface=...)``) and context-manager use.

A back-end is polled, never threaded: :meth:`InsertionDevice.poll` is called from the
simulator's thread once per input period (so a Meshcat back-end calls Meshcat from the
thread that created it, DESIGN.md section 7), must not block, and returns a
:class:`Reading`: what the operator is asking for *now*. Turning readings into an
insertion request (modes, deadband, scaling, speed limit, silence) is the job of
:class:`catheter_drake.teleop.input_system.InsertionInput`, the Drake system with the
``insertion_request`` output; back-ends only translate their hardware.

Back-ends: ``meshcat`` (:mod:`catheter_drake.teleop.meshcat_controls`), ``keyboard``
(:mod:`catheter_drake.teleop.keyboard`), ``gamepad`` (:mod:`catheter_drake.teleop.gamepad`, Linux evdev), ``serial``
(:mod:`catheter_drake.teleop.serial_handle`), ``constant``/``steps``/``replay``
(:mod:`catheter_drake.teleop.scripted`).
"""
from __future__ import annotations

import importlib
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

__all__ = ["Reading", "InsertionDevice", "DeviceError", "open_device", "BACKENDS"]


class DeviceError(RuntimeError):
    """An input device could not be opened or used; the message names the device."""


@dataclass
class Reading:
    """One poll of an input device.

    * ``rate``: fraction of full deflection in [-1, 1] (rate mode; positive inserts), or
      None if the device has no continuous input;
    * ``position``: m of insertion relative to the device's own zero (position mode), or
      None; with ``absolute`` the position *is* the insertion target (no clutch offset:
      the Meshcat position slider, which shows the insertion);
    * ``steps``: step inputs since the last poll (+ forward, - back), each
      ``TeleopSpec.step_size`` m;
    * ``enable``: the dead-man switch is held (True for devices without one);
    * ``stop``: the operator asked to stop (stop button / key): latched by the system;
    * ``stamp``: the device clock's time of the last sign of life (see
      :meth:`InsertionDevice.clock`), None = never heard from;
    * ``connected``: False once the device is gone (unplugged, port closed).
    """

    rate: float | None = None
    position: float | None = None
    absolute: bool = False
    steps: int = 0
    enable: bool = True
    stop: bool = False
    stamp: float | None = None
    connected: bool = True


class InsertionDevice(ABC):
    """Abstract insertion input device (python-can ``BusABC`` style).

    Subclasses set :attr:`channel_info` (a human description of what is open) and
    implement :meth:`poll`; :meth:`shutdown` releases the hardware (idempotent).
    """

    channel_info: str = "unknown"
    #: the device's native modes (``rate``, ``position``)
    modes: tuple[str, ...] = ("rate",)

    @abstractmethod
    def poll(self, sim_time: float) -> Reading:
        """Non-blocking read of everything that arrived since the last poll."""

    def clock(self, sim_time: float) -> float:
        """The clock ``Reading.stamp`` is in: wall (monotonic) time by default;
        scripted devices live in simulation time."""
        return time.monotonic()

    def reset(self, insertion: float) -> None:
        """Called once before the run with the initial insertion (m): a device that
        shows the insertion (the Meshcat position slider) puts itself there."""

    def on_hold(self, insertion: float) -> None:
        """Called at every update in which the request holds (silent, disabled, stopped)
        with the held insertion (m): an absolute device shows it, so that resuming does
        not jump."""

    def shutdown(self) -> None:
        """Release the device (idempotent)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.channel_info!r})"


#: back-end name -> "module:Class" (imported lazily, so evdev is only needed for ``gamepad``)
BACKENDS = {
    "meshcat": "catheter_drake.teleop.meshcat_controls:MeshcatControls",
    "keyboard": "catheter_drake.teleop.keyboard:KeyboardDevice",
    "gamepad": "catheter_drake.teleop.gamepad:GamepadDevice",
    "serial": "catheter_drake.teleop.serial_handle:SerialHandle",
    "constant": "catheter_drake.teleop.scripted:ConstantSpeed",
    "steps": "catheter_drake.teleop.scripted:StepProfile",
    "replay": "catheter_drake.teleop.scripted:LogReplay",
}


def open_device(interface: str, *args, **kwargs) -> InsertionDevice:
    """Open back-end ``interface`` (a key of :data:`BACKENDS`) with its own arguments."""
    if interface not in BACKENDS:
        raise DeviceError(f"unknown input interface {interface!r} (known: {', '.join(BACKENDS)})")
    module, cls = BACKENDS[interface].split(":")
    return getattr(importlib.import_module(module), cls)(*args, **kwargs)
