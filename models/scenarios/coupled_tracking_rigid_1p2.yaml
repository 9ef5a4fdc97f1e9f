# The paper's tracking experiment (tracking_rigid_1p2: rigid S-tube, 1.2 mm/s, K_P = 0.2,
# K_D = 0.002, mismatched robot, 20 Hz tracker) with COUPLED control (paper Section III.A,
# Fig. 1): the robot controller servoes the 3D error tip - P with the unprojected 3 x 4
# Jacobian instead of the bending-plane error with the projected 2 x 4 one. Its
# pseudo-inverse also asks the cables for zero tip motion along the trajectory tangent, a
# task only co-contraction can address; P being the nearest point, the error has no
# along-track part to feed that back, so the co-contraction integrates. Compare with
# tracking_rigid_1p2 (BENCHMARKS.md, "Coupled control in the tracking experiment"); the same
# insertion (stop 0.1275 m, the tip 4.5 mm before the end of the centreline: see there).
name: coupled_tracking_rigid_1p2
description: Tracking through the rigid S-tube at 1.2 mm/s with coupled control (paper Fig. 1).
catheter: ../catheters/paper_catheter.yaml
environment: ../environments/paper_rigid_tube.yaml
duration: 112.5
trajectory: {source: tube, window: 0.01}
insertion: {kind: constant_speed, speed: 1.2e-3, start: 0.0, stop: 0.1275}
fe_loop: {rate: 200.0, method: modes, max_contacts: 32}
robot_loop: {K_P: 0.2, K_D: 0.002, mode: coupled, feedforward: false, max_step: 0.001}
plant:
  rate: 200.0
  mismatch:
    stiffness_scale: {shaft: 0.8, bending_section: 1.2}
    cable_offset_scale: 0.95
    cable_angle_offset: 0.03
  drives: {cable_step: 1.0e-5, cable_max_speed: 0.005, insertion_step: 1.0e-6, insertion_max_speed: 0.01}
  tracker: {rate: 20.0, latency: 0.05, noise_rms: 3.0e-4, drop_probability: 0.02, seed: 1}
log_rate: 20.0
