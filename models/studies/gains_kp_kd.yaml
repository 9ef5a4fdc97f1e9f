# Which PD gains of the robot controller (eqs. 21-23) hold: K_P x K_D over the paper's
# K_P = 0.2, K_D = 0.002, tracking through the rigid S-tube at 1.2 mm/s with the
# scenario's mismatched robot. 5 x 4 grid, 2 tracker-noise seeds per point = 40 cases of
# 112.5 s simulated; the report has a heat map of the median error over the grid.
# Run: catheter-study gains_kp_kd --out out/studies/gains
name: gains_kp_kd
description: Tracking error over the robot controller's K_P x K_D (rigid S-tube, 1.2 mm/s).
scenario: tracking_rigid_1p2
seed: 2
samples: 2
parameters:
  robot_loop.K_P: {grid: [0.05, 0.1, 0.2, 0.4, 0.8]}
  robot_loop.K_D: {grid: [0.0, 0.002, 0.01, 0.05]}
outputs: [true.max_error_mm, true.mean_error_mm, true.final_error_mm, measured.max_error_mm,
          fe_failures, realtime_factor]
