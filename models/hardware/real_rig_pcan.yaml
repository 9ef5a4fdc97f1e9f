# TEMPLATE device file for a real rig on a PEAK PCAN adapter through PEAK's PCAN-Basic
# library (python-can interface "pcan"; Windows, or Linux with libpcanbasic installed).
# Copy it, edit every value for your rig, and run with
# --plant hardware --devices my_rig.yaml. Relative paths are resolved against this file's
# directory. SI units (m, m/s, s). PCAN opens at 500 kbit/s unless told otherwise: the
# axes file's bus.bitrate is passed to it.
#
# --- CAN ------------------------------------------------------------------------------
can_interface: pcan
can_channel: PCAN_USBBUS1      # first PCAN-USB; PCAN_USBBUS2 for the second, ...
# SYNC and the host heartbeat are sent by a second process that opens the same channel
# (the axes file's bus.timing). Should your PCAN-Basic refuse a second client on a channel
# (start-up then fails naming the bus-timing process), send them from the host's thread:
# bus: {timing: thread}
# --- Aurora (NDI) ---------------------------------------------------------------------
# The system control unit's USB serial port. Prefer the stable by-id name (ls -l
# /dev/serial/by-id/): it survives a replug that renumbers /dev/ttyUSBn, and the driver
# reopens it after an unplug. Your user must be in the dialout group.
aurora_port: /dev/serial/by-id/usb-NDI_NDI_Host_USB_Converter_XXXXXXXX-if00-port0
aurora_baudrate: 115200        # requested with COMM after reset (9600 ... 921600, 230400)
aurora_binary: false           # true: poll with BX (binary) instead of TX
# Tool ROM files: Aurora sensors carry their SROM in the tool connector and need none.
# For a tool without one, give its tool definition (.rom, e.g. from NDI ToolBox) by SCU
# port number; it is written to the port with PVWR before PINIT at every bring-up.
# aurora_tool_roms: {"02": catheter_tip.rom}
tool_index: 0                  # which enabled tool is the catheter tip (sorted port handles)
# Reply time-outs (s) by command; the defaults suit a real Aurora (INIT/PINIT 5 s, RESET
# after a break 7 s, 0.2 s before the baud switch). Raise them only if bring-up times out.
# aurora_timeouts: {INIT: 8.0, PINIT: 8.0}
# Tracker -> world registration: make it with
#   catheter-aurora-calibrate pairs.csv real_rig_calibration.yaml --units mm
# (7 or more point pairs measured in both frames), then keep the file beside this one.
calibration: real_rig_calibration.yaml
tracker_period: 0.01           # latch period of the tracker block (s)
tracker_stale_after: 0.1       # a sample older than this is not valid (s)

# --- drives --------------------------------------------------------------------------
# Axes file: node ids, axis scaling (counts per metre), limits and the bus timing.
axes: ../axes/real_rig_axes.yaml
# drive_eds: my_drive.eds      # your drives' EDS (default: the shipped stepper.eds); only
                               # the objects it lists are configured at start-up
drives_period: 0.01            # command/measurement period of the drives block (s)
supervisor_period: 0.01
watchdog_period: 0.005         # tracker watchdog (wall clock, s)
# Commands are clipped to these ranges (m) and rates (m/s) before the bus; the drives'
# own limits (axes file, 0x607D) act as well.
limits:
  cable_min: -0.008
  cable_max: 0.008
  cable_max_speed: 0.005
  insertion_min: 0.0
  insertion_max: 0.15
  insertion_max_speed: 0.005
