"""The quasi-static FE model of the catheter in constraint space (paper, Section II):
corotational beam elements (:mod:`.beam`), cable routings and their rows
(:mod:`.cables`), contact rows (:mod:`.contacts`), the banded tangent and its Cholesky
factor (:mod:`.banded`), the constraint-space products (:mod:`.constraint_space`),
rotations (:mod:`.so3`), the catheter file (:mod:`.catheter`) and the model that steps
them (:mod:`.model`). SI units, world frame."""
