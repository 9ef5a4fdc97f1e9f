# Positioning at a fixed point (paper Section V.C, Fig. 7), catheter length 60 mm: the
# catheter length is the tip's distance along the tube beyond the tube entrance (the tip
# is 5 mm in at insertion 0, so the insertion stops at length - 5 mm = 0.055 m). The robot
# controller is off (cables straight) while inserting at 10 mm/s, so the tip rests where
# the tube wall pushes it; it starts when the insertion stops (t = 5.5 s) and the error must
# converge. 166 mm exceeds the 142.3 mm tube: the trajectory continues straight beyond
# the tube's exit (extension 0.0 m) and the catheter's distal end is in free space.
name: positioning_60mm
description: Positioning with catheter length 60 mm (paper Fig. 7).
catheter: ../catheters/paper_catheter.yaml
environment: ../environments/paper_rigid_tube.yaml
duration: 25.0
trajectory: {source: tube, extension: 0.0, window: 0.01}
insertion: {kind: constant_speed, speed: 0.01, start: 0.0, stop: 0.055}
fe_loop: {rate: 200.0, method: modes, max_contacts: 32}
robot_loop: {K_P: 0.2, K_D: 0.002, mode: decoupled, feedforward: false, start_time: 5.5, max_step: 0.001}
plant:
  rate: 200.0
  mismatch:
    stiffness_scale: {shaft: 0.8, bending_section: 1.2}
    cable_offset_scale: 0.95
    cable_angle_offset: 0.03
  drives: {cable_step: 1.0e-5, cable_max_speed: 0.005, insertion_step: 1.0e-6, insertion_max_speed: 0.01}
  tracker: {rate: 20.0, latency: 0.05, noise_rms: 3.0e-4, drop_probability: 0.02, seed: 2}
log_rate: 20.0
