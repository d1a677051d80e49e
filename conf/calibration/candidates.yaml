# Candidate cell configurations for `python -m evaluate calibrate` (each: cell.* / primitives.* overrides).
# Measured only on the baseline rows (crumple, RAND, AEP, ORACLE); see evaluate/calibrate.py.
configs:
  current: []
  # Finer and 27x softer in bending (thickness^3): jersey bends almost freely.
  soft_025: [cell.garment.spacing=0.025, cell.garment.thickness=0.0005]
  # ... with layers that stick (cloth-cloth 1.5) on a mat that holds less (0.6; the mat's priority
  # makes cloth-mat contacts use it).
  soft_025_sticky: [cell.garment.spacing=0.025, cell.garment.thickness=0.0005, cell.garment.friction=1.5, cell.physics.mat_friction=0.6, cell.physics.mat_priority=1]
  # ... and a heavier adult-weight shirt (0.2 kg).
  soft_025_sticky_heavy: [cell.garment.spacing=0.025, cell.garment.thickness=0.0005, cell.garment.friction=1.5, cell.physics.mat_friction=0.6, cell.physics.mat_priority=1, cell.garment.mass=0.2]
