# Stepper axes of the cable-driven catheter robot (loaded by devices.canopen_drives.axes).
# SI units: m, m/s, m/s^2, s. Drive positions are microstep counts.
# Cables: 1.8 deg (200 steps/rev) hybrid steppers, 16 microsteps, 5:1 planetary gear,
# 5 mm capstan radius  ->  200*16*5/(2*pi*0.005) = 509295.8 counts/m (0.00196 mm/count).
# Insertion: 200 steps/rev, 16 microsteps, direct drive, 2 mm-lead screw
#   ->  200*16/0.002 = 1.6e6 counts/m.
# Cable displacement: positive = cable pulled in (shortened at the tip). Limits are the
# stroke the catheter tolerates around the pretensioned zero set by homing.
bus:
  sync_period: 0.01            # 100 Hz SYNC
  heartbeat_period: 0.02       # drives' producer heartbeat 0x1017
  heartbeat_timeout: 0.05      # host-side consumer timeout for each drive
  host_heartbeat_period: 0.02  # host's own heartbeat (consumed by the drives, 0x1016)
  host_heartbeat_timeout: 0.2   # >= 1.5 x the worst heartbeat gap measured under load (BENCHMARKS.md)
  host_stall_timeout: 1.0       # host keep-alive older than this: heartbeat stops (2 x the worst measured)
  timing: auto                  # SYNC/heartbeat from the bus-timing process (thread on virtual buses)
  host_node_id: 127
  missed_pdo_cycles: 3
  bitrate: 1000000
axes:
  - {name: cable_1, kind: cable, node_id: 1, steps_per_rev: 200, microsteps: 16, gear: 5.0,
     capstan_radius: 0.005, direction: 1, min_position: -0.010, max_position: 0.010,
     max_velocity: 0.010, max_acceleration: 0.050, following_error_window: 0.0005}
  - {name: cable_2, kind: cable, node_id: 2, steps_per_rev: 200, microsteps: 16, gear: 5.0,
     capstan_radius: 0.005, direction: -1, min_position: -0.010, max_position: 0.010,
     max_velocity: 0.010, max_acceleration: 0.050, following_error_window: 0.0005}
  - {name: cable_3, kind: cable, node_id: 3, steps_per_rev: 200, microsteps: 16, gear: 5.0,
     capstan_radius: 0.005, direction: 1, min_position: -0.010, max_position: 0.010,
     max_velocity: 0.010, max_acceleration: 0.050, following_error_window: 0.0005}
  - {name: cable_4, kind: cable, node_id: 4, steps_per_rev: 200, microsteps: 16, gear: 5.0,
     capstan_radius: 0.005, direction: -1, min_position: -0.010, max_position: 0.010,
     max_velocity: 0.010, max_acceleration: 0.050, following_error_window: 0.0005}
  - {name: insertion, kind: insertion, node_id: 5, steps_per_rev: 200, microsteps: 16, gear: 1.0,
     lead: 0.002, direction: 1, min_position: 0.0, max_position: 0.200,
     max_velocity: 0.010, max_acceleration: 0.050, following_error_window: 0.0005}
