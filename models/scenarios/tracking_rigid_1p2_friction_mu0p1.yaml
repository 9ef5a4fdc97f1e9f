# tracking_rigid_1p2 (the paper's Figs. 5-6 experiment, same insertion, gains and mismatch)
# with Coulomb wall friction mu = 0.1 on the tube and tendon-sheath friction mu_c = 0.1 on every
# cable, both in the simulated robot only: the controller's FE model stays frictionless
# (issue 15, closed loop, controller model (a)).
name: tracking_rigid_1p2_friction_mu0p1
description: Tracking at 1.2 mm/s with wall friction mu = 0.1 and tendon-sheath friction mu_c = 0.1 in the simulated robot; the controller's model frictionless (issue 15).
catheter: ../catheters/paper_catheter.yaml
environment: ../environments/paper_rigid_tube.yaml
duration: 112.5
trajectory: {source: tube, window: 0.01}
insertion: {kind: constant_speed, speed: 1.2e-3, start: 0.0, stop: 0.1275}
fe_loop: {rate: 200.0, method: modes, max_contacts: 32}
robot_loop: {K_P: 0.2, K_D: 0.002, mode: decoupled, feedforward: false, max_step: 0.001}
plant:
  catheter: ../catheters/paper_catheter_cable_friction.yaml
  environment: ../environments/paper_rigid_tube_mu0p1.yaml
  rate: 200.0
  mismatch:
    stiffness_scale: {shaft: 0.8, bending_section: 1.2}
    cable_offset_scale: 0.95
    cable_angle_offset: 0.03
  drives: {cable_step: 1.0e-5, cable_max_speed: 0.005, insertion_step: 1.0e-6, insertion_max_speed: 0.01}
  tracker: {rate: 20.0, latency: 0.05, noise_rms: 3.0e-4, drop_probability: 0.02, seed: 1}
log_rate: 20.0
