"""Device drivers, installed as ``catheter_drake.devices``: the NDI Aurora tracker
(:mod:`.aurora`: protocol, pyserial driver, emulator, calibration, Drake system) and the
CANopen CiA 402 stepper drives (:mod:`.canopen_drives`: host side over python-can and
canopen, emulated drives, EDS)."""
