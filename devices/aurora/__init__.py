"""NDI Aurora electromagnetic tracker: protocol, driver, emulator, calibration, Drake system.

Modules: ``protocol`` (wire format, CRC, decoders), ``driver`` (pyserial driver with
a reader thread), ``emulator`` (device emulator on a pty or an in-process
transport), ``calibration`` (tracker-to-world rigid registration), ``system``
(Drake LeafSystem ``AuroraTracker``; imports pydrake, so import it explicitly).
"""
