# Default teleoperation settings (teleop/spec.py documents every field; SI units).
# Rate mode: full deflection of the input = 2 mm/s of insertion (the paper's insertion
# speeds are 0.6-2.4 mm/s); the request never moves faster than 3 mm/s. Contact force
# (sum of the controller FE model's estimated contact forces): warning at 0.15 N,
# insertion blocked at 0.3 N until the operator retracts 1 mm.
name: default
mode: rate
rate: 50.0
deadband: 0.05
position_deadband: 2.0e-5
rate_scale: 2.0e-3
max_speed: 3.0e-3
step_size: 5.0e-4
min_insertion: 0.0
max_insertion: 0.2
timeout: 0.25
forces: {warning: 0.15, limit: 0.3, retract_release: 1.0e-3, measure: sum, source: estimated}
keyboard: {first_hold: 0.6, repeat_hold: 0.12, speed_fraction: 1.0}
gamepad: {axis: ABS_Y, invert: true, deadman: BTN_TL, stop_button: BTN_SOUTH}
serial: {baudrate: 115200, metres_per_count: 1.0e-5, full_scale: 1000}
