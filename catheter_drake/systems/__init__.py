"""Drake systems over the numerical core: controller block, simulated robot, insertion
sources, Meshcat visualiser, run logger and the station builder (DESIGN.md section 5)."""
