# Stiffness calibration set-up (tools/identify_stiffness.py): a rigid introducer sheath
# along +x that ends at the world origin, 0.2 mm radial clearance around the 7 mm
# catheter. At insertion q the catheter (paper_catheter.yaml, base at x = -0.195 m)
# protrudes 5 mm + q beyond the sheath's exit, free in space; a known tip load then
# deflects only the protruding part, so protrusions shorter and longer than the 50 mm
# bending section weigh the two segments' stiffness differently.
name: calibration_sheath
description: Rigid introducer sheath ending at the origin (0.2 mm clearance), for stiffness calibration.
tube:
  centreline:
    start: [-0.200, 0.0, 0.0]
    direction: [1.0, 0.0, 0.0]
    up: [0.0, 0.0, 1.0]
    pieces:
      - {kind: straight, length: 0.200}
  inner_radius: 0.0037
  open_ends: true
