# Contact-force validation (paper Section V.D, Fig. 8 e-f, Table I): a single contact
# between the catheter and a rod (models/environments/soft_rod.yaml: a capsule post of
# radius 3 mm across the insertion path, 10 mm below it; the paper's 210 mm rod with
# E = 1.4 GPa deflects far less than the tracker resolves under these forces, so it is
# rigid here). Nine target/contact combinations: three insertions (the contact moves
# along the bending section: A1-A3) x three tip targets (a line along +x at depth
# target_z below the insertion axis: B1-B3), chosen so that every target is reachable
# with the catheter resting on the post (checked on the nominal FE model: 2.5-28.6 mN of
# contact force; at 75 mm insertion targets below -13.6 mm are out of reach, the post
# blocks the bend). Each case starts straight at its insertion (no insertion motion)
# and runs `duration` s of closed loop; the estimate is the controller FE model's contact
# force, the reference the simulated (mismatched) robot's.
name: contact_force_rod
description: Contact-force estimation vs the simulated robot's contact force, nine cases (paper Table I).
catheter: ../catheters/paper_catheter.yaml
environment: ../environments/soft_rod.yaml
duration: 8.0
trajectory: {source: line, start: [0.0, 0.0, -0.018], direction: [1.0, 0.0, 0.0], length: 0.2, window: 0.02}
insertion: {kind: constant_speed, speed: 0.0, start: 0.085, stop: 0.085}
fe_loop: {rate: 200.0, method: modes, max_contacts: 32}
robot_loop: {K_P: 0.2, K_D: 0.002, mode: decoupled, feedforward: false, max_step: 0.001}
plant:
  rate: 200.0
  mismatch:
    stiffness_scale: {shaft: 0.8, bending_section: 1.2}
    cable_offset_scale: 0.95
    cable_angle_offset: 0.03
  drives: {cable_step: 1.0e-5, cable_max_speed: 0.005, insertion_step: 1.0e-6, insertion_max_speed: 0.01}
  tracker: {rate: 20.0, latency: 0.05, noise_rms: 3.0e-4, drop_probability: 0.02, seed: 3}
contact_cases:
  - {name: A1-B1, insertion: 0.080, target_z: -0.014}
  - {name: A1-B2, insertion: 0.080, target_z: -0.016}
  - {name: A1-B3, insertion: 0.080, target_z: -0.018}
  - {name: A2-B1, insertion: 0.085, target_z: -0.014}
  - {name: A2-B2, insertion: 0.085, target_z: -0.016}
  - {name: A2-B3, insertion: 0.085, target_z: -0.018}
  - {name: A3-B1, insertion: 0.090, target_z: -0.014}
  - {name: A3-B2, insertion: 0.090, target_z: -0.016}
  - {name: A3-B3, insertion: 0.090, target_z: -0.018}
log_rate: 20.0
