# Tracking through the rigid S-tube at 2.4 mm/s (paper Figs. 5-6).
# The paper's tracking experiment (Zhang et al. RA-L 2019, Section V.B, Figs. 5-6): the tip
# follows the tube centreline while the operator inserts at a constant speed; K_P = 0.2,
# K_D = 0.002, tracker at 20 Hz. The simulated robot is deliberately mismatched (stiffer
# bending section, softer shaft, cables 5 % closer to the axis and rotated by 0.03 rad),
# so the controller's FE model is not the robot it controls.
# Insertion: the tip starts 5 mm inside the tube (insertion 0) and stops at 0.1275 m. The
# catheter runs on the inner side of the two bends, so at the end of the S-curve its tip is
# 5.3 mm further along the centreline than insertion + 5 mm: the stop leaves the tip 4.5 mm
# before the end of the 142.3 mm centreline (arc length of P 137.8 mm, simulated robot at
# 2.4 mm/s), so P never reaches the trajectory's end and every error is a bending-plane one.
name: tracking_rigid_2p4
description: Tracking through the rigid S-tube at 2.4 mm/s (paper Figs. 5-6).
catheter: ../catheters/paper_catheter.yaml
environment: ../environments/paper_rigid_tube.yaml
duration: 57.0
trajectory: {source: tube, window: 0.01}
insertion: {kind: constant_speed, speed: 2.4e-3, start: 0.0, stop: 0.1275}
fe_loop: {rate: 200.0, method: modes, max_contacts: 32}
robot_loop: {K_P: 0.2, K_D: 0.002, mode: decoupled, feedforward: false, max_step: 0.001}
plant:
  rate: 200.0
  mismatch:
    stiffness_scale: {shaft: 0.8, bending_section: 1.2}
    cable_offset_scale: 0.95
    cable_angle_offset: 0.03
  drives: {cable_step: 1.0e-5, cable_max_speed: 0.005, insertion_step: 1.0e-6, insertion_max_speed: 0.01}
  tracker: {rate: 20.0, latency: 0.05, noise_rms: 3.0e-4, drop_probability: 0.02, seed: 1}
log_rate: 20.0
