# Tracking error through the rigid S-tube at 1.2 mm/s (paper Figs. 5-6) against the
# simulated robot's bending-section stiffness (x0.6 ... x1.4 of the controller model's
# modulus: plant.mismatch.stiffness_scale.bending_section; the scenario's other mismatches
# stay) and the tracker's noise (0 ... 1 mm RMS, 3D). Five stiffness levels x 20 noise
# draws = 100 cases of 112.5 s simulated; replicate r has the same noise level and seed
# at every stiffness level. Run: catheter-study tracking_mismatch_noise --out out/studies/mismatch
name: tracking_mismatch_noise
description: Tracking error at 1.2 mm/s over the bending-section modulus mismatch and the tracker noise.
scenario: tracking_rigid_1p2
seed: 1
samples: 20
parameters:
  plant.mismatch.stiffness_scale.bending_section: {grid: [0.6, 0.8, 1.0, 1.2, 1.4]}
  plant.tracker.noise_rms: {uniform: [0.0, 1.0e-3]}
outputs: [true.max_error_mm, true.mean_error_mm, true.straight_mean_error_mm, measured.max_error_mm,
          fe_failures, plant_failures, realtime_factor]
keep_logs: false
