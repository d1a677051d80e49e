# Candidate cell configurations for `python -m evaluate calibrate` (each: cell.* / primitives.* overrides).
# Measured only on the baseline rows (crumple, RAND, AEP, ORACLE); see evaluate/experiments/calibrate.py.
# Each starts from the fast cell (cell=sim_fast), so a name means the same
# cloth whichever cell is the default.
configs:
  # The cell before calibration (the default until issue 14), kept as cell=sim_fast.
  sim_fast: [cell=sim_fast]
  # Finer and 27x softer in bending (thickness^3): jersey bends almost freely.
  soft_025: [cell=sim_fast, cell.garment.spacing=0.025, cell.garment.thickness=0.0005]
  # ... with layers that stick (cloth-cloth 1.5) on a mat that holds less (0.6; the mat's priority
  # makes cloth-mat contacts use it).
  soft_025_sticky: [cell=sim_fast, cell.garment.spacing=0.025, cell.garment.thickness=0.0005, cell.garment.friction=1.5, cell.physics.mat_friction=0.6, cell.physics.mat_priority=1]
  # ... and a heavier adult-weight shirt (0.2 kg).
  soft_025_sticky_heavy: [cell=sim_fast, cell.garment.spacing=0.025, cell.garment.thickness=0.0005, cell.garment.friction=1.5, cell.physics.mat_friction=0.6, cell.physics.mat_priority=1, cell.garment.mass=0.2]
  # The 3.5 cm mesh (150 vertices, today's speed) with the 0.5 mm shell, on a grippy silicone mat:
  # cloth-mat friction 1.5 (the mat's priority), cloth-cloth 0.5. A pull drags the shirt less and
  # folds the lifted part over itself more.
  grippy: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1]
  # ... with 5 ms steps: fewer crumples with cloth through cloth (2 of 10 against 4 of 10 at 8 ms).
  # ... with elliptic friction cones: pyramidal ones at cloth-mat 1.5 let resting cloth sink up to
  # 18 mm into the mat. The default until the slipping pinch (slip_0475).
  grippy_elliptic: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic]
  grippy_5ms: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.timestep=0.005]
  # ... with layers that stick (cloth-cloth 1.2): pulling a fold's top layer drags the layer under it.
  grippy_sticky: [cell=sim_fast, cell.garment.thickness=0.0005, cell.garment.friction=1.2, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1]
  # ... and a pinch, not a patch: the jaws take the cloth within 2 cm of the tip (2.5 cm before;
  # 2 cm is the farthest a point can lie from the 3.5 cm mesh's nearest vertex, so a pick on the cloth seldom misses).
  grippy_sticky_pinch: [cell=sim_fast, cell.garment.thickness=0.0005, cell.garment.friction=1.2, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.tool.grasp_radius=0.02]
  # The calibrated soft cloth with a pinch that can slip: a grasp holds grasp_strength (N) per
  # vertex in the jaws; loaded past that it slips out. A thin pinch drops a shirt it lifts part-way
  # (a crumple's drop height, and so its coverage, varies as on the real cell); a bunch holds.
  slip_045: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.45]
  # The calibrated default (cell=sim).
  slip_0475: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.475]
  # ... a little weaker (0.46 N): chosen on the crumple statistics alone, 30 crumples on each of two
  # seeds (default_rng([0, i]) 40.2 ± 10.0 %, [1, i] 38.4 ± 10.5 %; 0.475 N: 38.3 ± 9.3 %, 37.8 ± 9.4 %).
  slip_046: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.46]
  # The default with a pinch that needs relief (cell.tool.pinch_relief): at the surface, the soft
  # jaws slide over cloth lying flat (the cloth within the grasp radius spans under 6 mm in height),
  # unless they reach the cloth's free edge. Measured: RAND 59.0 %, AEP 77.5 %, ORACLE 20.9 actions
  # (without the edge's exception: RAND 59.1 %, AEP 66.9 %, ORACLE 8 of 10; README levers table).
  relief_6mm: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.475, cell.tool.pinch_relief=0.006]
  # ... with the free edge caught only where the jaws land within 1 cm of the outline
  # (cell.tool.edge_catch_radius): a soft jaw slides under a flat hem it lands on, not one beside
  # it, while a person (and the ORACLE, which picks at vertices) clicks the corner itself. Measured:
  # 5 of 8 in band, RAND 60.0 %, AEP 71.7 %, ORACLE 15.0 actions (README levers table); not kept.
  relief_6mm_hem1cm: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.475, cell.tool.pinch_relief=0.006, cell.tool.edge_catch_radius=0.01]
  # The paper code's crumple height: its lift pose (CENTER_LIFT_POSE) is 0.55 m above the grab
  # pose, which sits 1 cm above the worksurface (the text's 0.3 m is the lift pose's z in the arm's
  # frame). The shirt hangs free before each drop, and lands more spread: the pinch was chosen again
  # on the crumple statistics alone (30 crumples on each of two seeds: 0.5 N 43.5 ± 10.8 % and
  # 41.8 ± 10.9 %; 0.52 N 41.8 ± 11.0 % and 38.8 ± 6.6 %; 0.475 N 46.5 ± 14.3 %). Measured: 3 of 8
  # in band (RAND 66.2 %, AEP 75.4 %, ORACLE 19.6 actions; README levers table); not kept.
  drop_055: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.5, primitives.drop_height=0.55]
  slip_05: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.5]
  # ... and jaws that reach one layer (12 mm) below the top one in a flattening pick: a pull on a
  # fold drags the layer under it too.
  slip_0475_deep: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.475, cell.tool.grasp_depth=0.012]
  # ... and a pinch, not a patch: jaws that take the cloth within 2 cm of the tip, not 2.5 cm (2 cm is
  # the farthest a point can lie from the 3.5 cm mesh's nearest vertex, so a pick on the cloth still
  # grasps, mostly one vertex). Measured: the crumple's grabs slip out low, 68 % coverage; not kept.
  slip_0475_pinch: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.475, cell.tool.grasp_radius=0.02]
  # A finer mesh: 2 cm edges (395 vertices against 150). A soft shell on 3.5 cm triangles folds
  # sharply enough for an edge to slip through a triangle; on 2 cm ones it seldom does. The jaws'
  # 2.5 cm take about 3x the vertices, so the pinch's strength per vertex was chosen again on the
  # crumple statistics alone (30 crumples each: 0.16 N 40.5 ± 8.2 %, 0.18 N 38.6 ± 8.8 %, 0.2 N
  # 37.2 ± 5.6 %).
  mesh_2cm: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.garment.spacing=0.02, cell.tool.grasp_strength=0.18]
  # An adult shirt (0.5 m chest for 0.3 m, 0.2 kg for 0.1 kg) on the default cloth, with the
  # workspace, the camera's height and the crumple's grab offset scaled by 5/3, so the flat shirt
  # fills the image as before (46,032 px by the cell's colour rule) on the same 3.5 cm mesh (365
  # vertices). A heavier shirt slips out of a 0.475 N pinch sooner, so the pinch was chosen again on
  # the crumple statistics alone (30 crumples default_rng([0, i]): 0.6 N 47.8 ± 17.1 %, 0.7 N
  # 42.0 ± 12.1 %, 0.8 N 37.6 ± 9.4 %, 1.0 N 36.3 ± 11.2 %, never slipping 32.4 ± 6.8 %; [1, i]:
  # 0.7 N 38.7 ± 10.2 %, 1.0 N 32.2 ± 4.9 %): 0.7 N, in band on both seeds.
  adult_shirt: [cell=sim_fast, cell.garment.thickness=0.0005, cell.physics.mat_friction=1.5, cell.physics.mat_priority=1, cell.physics.cone=elliptic, cell.tool.grasp_strength=0.7, cell.garment.chest_width=0.5, cell.garment.body_length=0.6333, cell.garment.sleeve_length=0.2, cell.garment.mass=0.2, cell.camera.distance=1.295, cell.workspace.size_x=1.1667, cell.workspace.size_y=0.8333, primitives.crumple_offset=0.1667]
