# Contact-force validation (Zhang et al. RA-L 2019, Section V.D, Fig. 8 e-f, Table I).
# The catheter (7 mm diameter, radius 3.5 mm) is inserted from the origin along +x with no
# tube. A single rigid post, a capsule of radius 3 mm whose axis runs along y at x = 60 mm,
# z = -10 mm (from y = -30 mm to y = +30 mm), stands beside that straight path, below it:
# at rest the catheter surface clears the post by 10 - 3 - 3.5 = 3.5 mm, and bending the
# catheter towards -z (pulling the cable on its -z side) presses it onto the post, giving
# the single contact whose force the FE model estimates.
# The paper's rod is 210 mm long with E = 1.4 GPa: much stiffer than the catheter's
# bending section, so it is modelled as rigid (stiffness: null); its deflection under the
# few hundred mN of Table I is well below the tracker's accuracy.
name: soft_rod
description: >-
  Contact-force validation: one rigid post (capsule, radius 3 mm, axis along y at
  x = 60 mm, z = -10 mm) below the straight insertion path along +x.
obstacles:
  - kind: capsule
    a: [0.060, -0.030, -0.010]
    b: [0.060, 0.030, -0.010]
    radius: 0.003
    stiffness: null
