# The paper's rigid S-tube (paper_rigid_tube.yaml) with Coulomb wall friction mu = 0.3 (issue 15):
# a phantom's wall, for the simulated robot (plant.environment) of the friction scenarios.
# The paper's rigid tube (Zhang et al. RA-L 2019, Section V.A-B, Figs. 4b and 5):
# inner diameter 28 mm, centreline bending twice in the XZ plane (an S-curve that drops).
# Centreline: start at the origin along +x, then
#   straight 20 mm
#   arc R = 60 mm, 40 deg, bending towards -z   (bend_direction = pi: away from up = +z)
#   straight 18.553 mm, inclined 40 deg downwards
#   arc R = 60 mm, 40 deg, bending back up      (bend_direction = 0: towards the transported normal)
#   straight 20 mm, horizontal again
# Resulting numbers (trigonometry): drop = 2 R (1 - cos 40) + 18.553 sin 40
#   = 28.074 + 11.926 = 40.000 mm (end point z = -40.0 mm);
# x-extent = 20 + 2 R sin 40 + 18.553 cos 40 + 20 = 20 + 77.135 + 14.212 + 20 = 131.35 mm
# (the S part itself spans 91.35 mm of x); arc length 142.33 mm.
# Angles in rad: 40 deg = 0.6981317007977318, pi = 3.141592653589793.
name: paper_rigid_tube_mu0p3
description: >-
  Rigid S-shaped tube of the paper's trajectory-tracking experiment: 28 mm inner diameter,
  centreline along +x bending twice in the XZ plane, dropping 40 mm over 131 mm of x.
tube:
  centreline:
    start: [0.0, 0.0, 0.0]
    direction: [1.0, 0.0, 0.0]
    up: [0.0, 0.0, 1.0]
    pieces:
      - {kind: straight, length: 0.020}
      - {kind: arc, radius: 0.060, angle: 0.6981317007977318, bend_direction: 3.141592653589793}
      - {kind: straight, length: 0.018553}
      - {kind: arc, radius: 0.060, angle: 0.6981317007977318, bend_direction: 0.0}
      - {kind: straight, length: 0.020}
  inner_radius: 0.014
  wall: rigid
  friction: 0.3
  open_ends: true
obstacles: []
