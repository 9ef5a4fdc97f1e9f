# Position mode: the device (Meshcat insertion slider, encoder handle, gamepad axis)
# sets the insertion target through a clutch; the request follows at most 3 mm/s.
name: position
mode: position
max_speed: 3.0e-3
position_deadband: 2.0e-5
forces: {warning: 0.15, limit: 0.3, retract_release: 1.0e-3}
serial: {baudrate: 115200, metres_per_count: 1.0e-5, full_scale: 1000}
