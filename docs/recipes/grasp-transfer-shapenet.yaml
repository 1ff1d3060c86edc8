# The grasp-transfer dataset on ShapeNetCore with the paper's categories (docs/grasp-transfer.md).
# deformgrasp run --config docs/recipes/grasp-transfer-shapenet.yaml --source shapenet:/data/ShapeNetCore.v1 \
#     --out shapenet-transfer --workers 8 --stages ingest,watertight,voxels,points,render,grasps,parts,grasp_parts
name: grasp-transfer-shapenet
seed: 0
# remote control, mug, knife, headphones (ShapeNet's "earphone" synset); by synset id, so the
# taxonomy's names do not matter
categories: ['04074963', '03797390', '03624134', '03261776']
splits: {train: 0.7, val: 0.05, test: 0.25}
stages:
  watertight:
    # ShapeNet meshes are unit-normalised: each category gets its longest side in metres here, the
    # size a real one has (remote 0.20 m, mug 0.12 m, knife 0.25 m, headphones 0.18 m)
    size_mode: rules
    size_rules: {remote_control: 0.20, remote: 0.20, mug: 0.12, knife: 0.25, earphone: 0.18, headphone: 0.18}
  points:
    uniform_points: 0
    near_surface_points: 0
  render:
    num_views: 12
    width: 160
    height: 160
    camera_distance: metric      # relative distances would be the same for every object after the size rules'
    distance_m: [0.45, 0.6]      # longest side, but carry its other extents; metric carries nothing
