"""Teleoperation of the catheter's insertion (issue 7): insertion input devices with one
interface (:mod:`catheter_drake.teleop.device`, python-can ``BusABC`` style) and interchangeable
back-ends (Meshcat controls, terminal keyboard, evdev gamepad, serial handle, scripted),
the Drake system that turns a device into the ``insertion_request`` output
(:mod:`catheter_drake.teleop.input_system`), the contact-force insertion gate (:mod:`catheter_drake.teleop.gate`),
operator feedback in Meshcat (:mod:`catheter_drake.teleop.display`), the settings file
(:mod:`catheter_drake.teleop.spec`, ``models/teleop/*.yaml``) and the application (:mod:`catheter_drake.teleop.app`,
console command ``catheter_drake/cli/teleop.py``).
"""
from .device import BACKENDS, DeviceError, InsertionDevice, Reading, open_device
from .spec import TeleopSpec, load_teleop

__all__ = ["BACKENDS", "DeviceError", "InsertionDevice", "Reading", "open_device", "TeleopSpec", "load_teleop"]
