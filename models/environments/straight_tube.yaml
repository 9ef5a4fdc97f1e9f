# A straight tube for tests: inner radius 14 mm (28 mm diameter, like the paper's tube),
# 200 mm long, centreline from the origin along +x.
name: straight_tube
description: Straight rigid tube, 28 mm inner diameter, 200 mm along +x from the origin.
tube:
  centreline:
    start: [0.0, 0.0, 0.0]
    direction: [1.0, 0.0, 0.0]
    up: [0.0, 0.0, 1.0]
    pieces:
      - {kind: straight, length: 0.200}
  inner_radius: 0.014
