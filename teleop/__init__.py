"""Teleoperation of the catheter's insertion (issue 7): insertion input devices with one
interface (:mod:`teleop.device`, python-can ``BusABC`` style) and interchangeable
back-ends (Meshcat controls, terminal keyboard, evdev gamepad, serial handle, scripted),
the Drake system that turns a device into the ``insertion_request`` output
(:mod:`teleop.input_system`), the contact-force insertion gate (:mod:`teleop.gate`),
operator feedback in Meshcat (:mod:`teleop.display`), the settings file
(:mod:`teleop.spec`, ``models/teleop/*.yaml``) and the application (:mod:`teleop.app`,
console command ``tools/teleop.py``).
"""
from .device import BACKENDS, DeviceError, InsertionDevice, Reading, open_device
from .spec import TeleopSpec, load_teleop

__all__ = ["BACKENDS", "DeviceError", "InsertionDevice", "Reading", "open_device", "TeleopSpec", "load_teleop"]
