# deformgrasp default recipe. Every key is validated; `deformgrasp run --set stage.key=value`
# overrides any of them. Units: metres, seconds. Stage sections not given use their defaults;
# `deformgrasp recipe` prints the fully resolved recipe with every default.
version: 1
name: default
seed: 0
# bundled (pybullet_data's objects, no download), shapenet:PATH or dir:PATH
source: bundled
categories: []          # empty: all; names or ShapeNet synset ids, e.g. [remote] or ["04074963"]
limit: null             # take only the first N objects (by object_id)
splits: {train: 0.8, val: 0.1, test: 0.1}
run:
  chunk_size: 8         # objects written together; a kill redoes at most one chunk per worker
  timeout_s: 600        # per object; over it is an errors row
  target_part_mb: 256   # merged Parquet shard size
stages:
  ingest:
    max_file_mb: 512
  grasps:               # Dex-Net 1.0 antipodal grasps scored by robust force closure (defaults: Dex-Net)
    num_grasps: 100       # kept per object, best rfc first (the paper reports top-50/top-5 averages)
    friction_coef: 0.5
    max_width: 0.05       # gripper opening, m (Dex-Net yumi_metal_spline)
    min_width: 0.0025     # minimum contact distance, m
    finger_thickness: 0.01
    finger_width: 0.02
    finger_length: 0.04
    tip_past_center: 0.01
    palm_thickness: 0.01
    num_surface_points: 500   # per sampling round
    samples_per_point: 2
    num_candidates: 400       # stop sampling at this many distinct candidates; all are rfc-scored
    max_rounds: 4
    cone_sampling: uniform    # or dexnet (r = mu*U(0,1), biased toward the normal)
    dedup_distance: 0.0025
    dedup_angle_deg: 10.0
    rfc_samples: 25
    sigma_gripper_trans: 0.005
    sigma_gripper_rot: 0.001
    sigma_object_trans: 0.01
    sigma_object_rot: 0.01
    sigma_friction: 0.1       # a std (Dex-Net's 0.1 is a variance: std 0.32)
    n_approaches: 16
    collision_spacing: 0.0025
    ferrari_canny: true
    num_cone_faces: 8
    soft_finger_radius: 0.01
  watertight:
    resolution: 128       # flood-fill cells along the longest side ("128^3-equivalent")
    max_faces: 20000      # output face budget (decimated, re-validated)
    max_input_faces: 2000000
    barrier: 0.55         # cells; gaps narrower than ~1.1 cells are closed
    half_thickness: 0.25  # cells; a single-sided sheet becomes a 0.5-cell-thick solid
    size_mode: longest    # longest: size rules below; source: the URDF mesh scale
    size_rules: {remote: 0.20, mug: 0.12, knife: 0.25, hammer: 0.30}   # longest side, m
    default_size: 0.15    # m; keeps the smallest side of most objects inside a 0.085 m gripper
    fidelity_samples: 20000
