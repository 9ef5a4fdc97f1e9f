# TEMPLATE: the stepper axes of YOUR robot (copy, edit, and name the copy in your device
# file's `axes:`). Loaded by catheter_drake.devices.canopen_drives.axes; unknown keys and
# out-of-range values are refused with the file, field and rule named.
# SI units: m, m/s, m/s^2, s. Drive positions are microstep counts.
#
# Axis scaling (counts per metre), from the mechanics of each axis:
#   cable:     steps_per_rev * microsteps * gear / (2 * pi * capstan_radius)
#   insertion: steps_per_rev * microsteps * gear / lead
# gear = motor revolutions per capstan (or lead-screw) revolution. Check it on the rig: jog
# one axis by a known distance and measure (see README "Running on a real robot").
# direction: +1 if a positive displacement (cable pulled in / carriage forward) is a
# positive count on the drive, else -1 (wiring and winding sense).
# Limits: the stroke the catheter tolerates around the zero set by homing; they are also
# written to each drive's 0x607D and enforced by the host before the bus.
bus:
  bitrate: 1000000             # bit/s, as set on the drives (CiA 301 rates only); remove
                               # the line to take python-can's CAN_BITRATE / ~/.canrc
  sync_period: 0.01            # 100 Hz SYNC
  heartbeat_period: 0.02       # drives' heartbeat producer (0x1017)
  heartbeat_timeout: 0.05      # host: a drive silent this long stops every axis (<= 0.08 s)
  host_heartbeat_period: 0.02  # host heartbeat, watched by the drives (0x1016)
  host_heartbeat_timeout: 0.2  # drives: host silent this long -> they quick-stop themselves;
                               # >= 1.5 x the worst gap measured under load (120 ms, BENCHMARKS.md)
  timing: auto                 # SYNC and host heartbeat from the bus-timing process (out of
                               # reach of the GIL) on every bus but python-can's in-process
                               # virtual ones; thread: from the host's cycle thread
  host_stall_timeout: 1.0      # the timing process stops the heartbeat (so the drives stop)
                               # when the host fed it no keep-alive this long (2 x the worst
                               # stall measured with both cores loaded, 0.5 s)
  timing_priority: 40          # SCHED_FIFO of the timing process where permitted, else nice -10
  host_node_id: 127            # the PC's node id (must differ from every drive)
  missed_pdo_cycles: 3         # SYNCs a drive may leave unanswered
  realtime_priority: 20        # SCHED_FIFO for the host's CAN threads where permitted
                               # (ulimit -r 20 or CAP_SYS_NICE); 0 = normal scheduling
axes:
  # node_id: the drive's CANopen node id (DIP switches / its configuration tool)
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
