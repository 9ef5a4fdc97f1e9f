# Jacobian rotation through contact (paper Section V.E.1, Figs. 1 and 10), coupled control.
# The catheter (insertion 85 mm, tip straight at x = 90 mm) must reach a point beneath
# the rod post (models/environments/soft_rod.yaml) at (80, 0, -18) mm, so it bends down
# around the post and the contact turns the cable-to-tip mapping. Coupled: the 3D error to
# that fixed target with the unprojected 3 x 4 Jacobian (insertion direction included).
# Decoupled: the target is the line z = -18 mm along +x; only the bending-plane error is
# servoed (insertion owns the rest). No model mismatch and no tracker noise: the
# simulation isolates the control law, as in the paper.
name: jacobian_rotation_coupled
description: Jacobian rotation through contact, coupled control (paper Fig. 10).
catheter: ../catheters/paper_catheter.yaml
environment: ../environments/soft_rod.yaml
duration: 15.0
trajectory: {source: line, start: [0.0, 0.0, -0.018], direction: [1.0, 0.0, 0.0], length: 0.2, window: 0.02}
insertion: {kind: constant_speed, speed: 0.0, start: 0.085, stop: 0.085}
fe_loop: {rate: 200.0, method: modes, max_contacts: 32}
robot_loop: {K_P: 0.2, K_D: 0.002, mode: coupled, feedforward: false, target: [0.080, 0.0, -0.018], max_step: 0.001}
plant:
  rate: 200.0
  drives: {cable_step: 1.0e-5, cable_max_speed: 0.005, insertion_step: 1.0e-6, insertion_max_speed: 0.01}
  tracker: {rate: 20.0, latency: 0.0, noise_rms: 0.0, drop_probability: 0.0, seed: 4}
log_rate: 20.0
