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
    ferrari_canny: false      # optional metric (one qhull per kept grasp, ~0.3 ms each); NaN when off
    num_cone_faces: 8
    soft_finger_radius: 0.01
  watertight:
    resolution: 128       # flood-fill cells along the longest side ("128^3-equivalent")
    max_faces: 20000      # output face budget (decimated, re-validated)
    max_input_faces: 1000000   # larger sources are refused with an errors row (raise it for huge scans)
    barrier: 0.55         # cells; gaps narrower than ~1.1 cells are closed
    half_thickness: 0.25  # cells; a single-sided sheet becomes a 0.5-cell-thick solid
    size_mode: auto       # rules: size_rules / default_min_side; source: the source's own scale; auto: source for parametric
    size_rules: {remote: 0.20, remote_control: 0.20, mug: 0.12, knife: 0.25, hammer: 0.30}   # longest side, m (ShapeNet names remotes remote_control)
    default_min_side: 0.04  # m, smallest side of any other object (Dex-Net obj_target_scale)
    fidelity_samples: 20000
  voxels:
    resolutions: [32]       # grid sizes n; one row per (object, n)
    padding: 0.05           # cube side = longest bbox side x (1 + padding)
  points:
    surface_points: 16384
    uniform_points: 25000
    near_surface_points: 25000
    box_padding: 0.1        # uniform cube side = longest bbox side x 1.1 (Occupancy Networks)
    sigma: 0.01             # near-surface std, x longest bbox side
  render:               # multi-view RGB/depth/mask of the textured source mesh (3D-R2N2 defaults)
    num_views: 24
    width: 137
    height: 137
    view_mode: random     # random (uniform in the ranges) | grid (even azimuths on grid_rings elevations)
    azimuth_deg: [0.0, 360.0]
    elevation_deg: [25.0, 30.0]
    distance_ratio: [0.65, 0.95]   # x max_distance_diagonals x bbox diagonal
    max_distance_diagonals: 1.75
    fov_deg: 49.13434264120263   # 2 atan(16/35): 35 mm lens, 32 mm sensor, over the longer image side
    grid_rings: 1
    up_axis: auto         # auto: y for shapenet sources, z otherwise
    renderer: auto        # auto | tiny (CPU) | egl (GPU plugin; auto uses it only when it really renders)
    textures: true
    background_rgb: [255, 255, 255]
    light_direction: [-0.4, -0.8, -1.0]   # towards the light; camera frame: above-left, behind the camera
    light_frame: camera   # camera | world (object frame)
    light_color: [1.0, 1.0, 1.0]
    ambient: 0.6
    diffuse: 0.35
    specular: 0.05
    shadow: false
    png_level: 1          # ISA-L deflate level of the PNGs, 0-3: 0 is fastest with ~25% larger PNGs
    max_total_vertices: 2000000
  parts:
    warn_distance: 0.005    # m; a watertight face farther than this from every labelled source face is warned about
  grasp_parts:
    prefer: {mug: handle}   # category -> part whose grasps are marked preferred ("grasp the mug by its handle")
    keep_only_preferred: false
  collision:              # the source's convex parts when the mesh is their union, else CoACD in a child process
    input_faces: 2000       # decimate the watertight mesh for CoACD (coverage is measured on the full mesh)
    threshold: 0.08         # CoACD's own defaults (0.05, -1, 2000, 20, 150, 3) are ~10x slower
    max_convex_hull: 16
    resolution: 500
    mcts_nodes: 8
    mcts_iterations: 30
    mcts_max_depth: 2
    max_ch_vertex: 256
    timeout_s: 120
    threads: 1
    coverage_points: 4096
    coverage_tol_m: 0.001
    source_parts: true      # all source parts closed and convex (random_urdfs): they are the hulls (merged to the cap)
    convex_fill: 0.98       # a mesh filling this share of its convex hull is that one hull
    merge_free_volume: 0.001  # below the cap, merge two parts anyway when that adds < 0.1% empty volume
