"""CANopen CiA 402 stepper drives: axis config, state machine, host-side axis group, emulated drives."""
