# The dataset of the grasp-transfer experiments (docs/grasp-transfer.md) on the parametric families.
# deformgrasp run --config docs/recipes/grasp-transfer-parametric.yaml --out param-transfer --workers 2 \
#     --stages ingest,watertight,voxels,points,render,grasps,parts,grasp_parts,collision  (collision: for evaluate --sim)
name: grasp-transfer-parametric
source: parametric:140           # 140 shapes per family (version 3 families)
seed: 0
# ~80 train (the template library of up to 64 per family is drawn from them), ~10 val (model
# selection), ~50 test per family (enough for a paired standard error <= 0.005 on top-5)
splits: {train: 0.57, val: 0.07, test: 0.36}
stages:
  watertight:
    fidelity_samples: 100        # the families are closed already (method already_closed): the 20k-sample
                                 # fidelity figures (0 here) were 2.5 of the 2.6 s per object
  points:
    uniform_points: 0            # occupancy query points: unused by train, half the points stage's time
    near_surface_points: 0
  render:
    num_views: 12
    width: 160                   # objects 0.06-0.40 m at 0.55-0.75 m: the smallest mug spans ~20 px
    height: 160
    camera_distance: metric      # the camera knows nothing of the object's size (the relative default leaks it)
    distance_m: [0.55, 0.75]
