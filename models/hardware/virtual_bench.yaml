# Devices of the virtual bench (catheter_drake.systems.bench): the five emulated CiA 402
# drives on python-can's in-process "virtual" bus and the emulated NDI Aurora on a pty.
# The bench passes the pty it serves as the scenario's hardware.aurora_port; the port
# below is only used when no override is given. SI units (m, m/s, s).
axes: ../axes/catheter_robot_axes.yaml
can_interface: virtual_rated     # python-can virtual bus with bit rates (the emulator's plugin)
can_channel: catheter_bench
aurora_port: /dev/ttyUSB0
aurora_baudrate: 115200
aurora_binary: false
# tracker -> world registration; the bench mounts its field generator with the same
# transform (p_world = R p_tracker + t), so a wrong calibration shows as a tip offset
calibration: bench_calibration.yaml
tool_index: 0
tracker_period: 0.01
tracker_stale_after: 0.1
drives_period: 0.01
supervisor_period: 0.01
watchdog_period: 0.005
limits:
  cable_min: -0.008
  cable_max: 0.008
  cable_max_speed: 0.005
  insertion_min: 0.0
  insertion_max: 0.15
  insertion_max_speed: 0.005
# Host-side bus timing for the bench: the emulated drives share this Python process (and
# its GIL) with the controller's FE model, so they answer late more often than real drives;
# the bench uses timeouts nearer the 100 ms budget (rules of the axes file still apply):
# a lost drive is seen after 60 ms (heartbeat) or 6 unanswered SYNCs. The drives' own
# watch on the host's heartbeat (a dead host: not one of the faults the host must stop on
# within 100 ms, a second line of defence) is given 250 ms here: at 90 ms a GIL stall of
# the shared process tripped it now and then in the test suite (EMCY 0x8130 before any
# injected fault). On the in-process virtual bus SYNC and heartbeat come from the host's
# cycle thread (bus.timing auto), not from the bus-timing process of a real rig.
# The host's CAN cycle and receive threads run under SCHED_FIFO 20 where permitted (and the
# emulated drives', standing for hardware, at 30): under a loaded CPU this cut the cycle's
# p99 lateness from ~12 ms to 0.1-0.3 ms (BENCHMARKS.md, tools/bench_can.py --load 2).
bus:
  realtime_priority: 20
  heartbeat_timeout: 0.06
  missed_pdo_cycles: 6
  host_heartbeat_timeout: 0.25
