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
