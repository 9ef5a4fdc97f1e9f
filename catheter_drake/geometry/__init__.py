"""The catheter's surroundings: centrelines (lines, arcs, splines; nearest point and
transported frames, :mod:`.centreline`) and environments (tubes and primitive obstacles,
with the contact query that gives gaps and normals, :mod:`.environment`). SI units."""
