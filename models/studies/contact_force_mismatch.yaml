# The sensorless contact-force estimate (paper Table I, scenario contact_force_rod) over
# the contact geometry and the model mismatch, nominal vs identified controller model.
# Contact geometry: where the post (x = 60 mm, fixed in the world) meets the catheter is
# set by the insertion, drawn in 80 ... 90 mm (Table I's A1-A3 span; no insertion motion:
# insertion.stop unset, speed 0) and the tip target depth (trajectory.start z: Table I's
# B1-B3). Mismatch: the simulated robot's bending-section modulus x0.8 ... x1.4 (its
# shaft stays at the scenario's x0.8). Controller model: the nominal catheter, or the one
# identified on the case's robot by the virtual calibration of catheter-identify-stiffness
# (catheter_drake/studies/task.py). 4 x 2 x 3 grid x 6 insertion draws = 144 cases of 8 s.
# Agreement = 1 - |estimated - reference| / reference of the final contact force.
# Run: catheter-study contact_force_mismatch --out out/studies/contact_force
name: contact_force_mismatch
description: Contact-force estimate over contact geometry and stiffness mismatch, nominal vs identified model.
scenario: contact_force_rod
seed: 3
samples: 6
parameters:
  plant.mismatch.stiffness_scale.bending_section: {grid: [0.8, 1.0, 1.2, 1.4]}
  study.controller_model: {values: [nominal, identified]}
  trajectory.start: {values: [[0.0, 0.0, -0.014], [0.0, 0.0, -0.016], [0.0, 0.0, -0.018]]}
  insertion.start: {uniform: [0.080, 0.090]}
set: {insertion.stop: null}
outputs: [contact_force_agreement, contact_force_estimated_final_N, contact_force_reference_final_N,
          true.final_error_mm, controller_scales.bending_section, controller_scales.shaft]
