#!/bin/bash
# Every training and evaluation behind docs/grasp-transfer.md, in the order they were run; resumable (a
# step whose output exists is skipped). Wall times go to RUNS/times.tsv.
#   bash docs/grasp-transfer-runs.sh DATASET RUNS
# DATASET: built with docs/recipes/grasp-transfer-parametric.yaml (or -shapenet.yaml for ShapeNet).
# One thread per run (threads=1), niced: the machine it ran on was shared.
set -euo pipefail
DS=${1:-param-transfer}
R=${2:-runs}
mkdir -p "$R/eval"
. "$(dirname "$0")/grasp-transfer-common.sh"  # DG, timed

run() {  # run NAME SEED [--retrieval CKPT] [--set K=V ...]: train NAME, then evaluate it (every variant)
  local name=$1 seed=$2; shift 2
  timed "train-$name" "$R/$name/checkpoint.pt" $DG train "$DS" "$R/$name" --set seed="$seed" --set threads=1 "$@"
  timed "eval-$name" "$R/eval/$name/summary.json" $DG evaluate "$R/$name/checkpoint.pt" "$DS" "$R/eval/$name" \
    --set threads=1
}

for s in 0 1 2; do
  base="$R/modes-n16-s$s/checkpoint.pt"  # trains the retrieval embedding the seed's other runs share
  run "modes-n16-s$s" "$s" --set templates_per_family=16
  for n in 4 8 64; do
    run "modes-n$n-s$s" "$s" --retrieval "$base" --set templates_per_family="$n"
  done
  for head in free scale; do
    run "$head-n4-s$s" "$s" --retrieval "$base" --set templates_per_family=4 --set head="$head"
  done
done
# the aggregates are always redone (they are cheap), so a rerun never keeps one that misses a finished run
$DG aggregate "$R"/eval/*-s? --out "$R/aggregate" > "$R/logs/aggregate.log"
# physical success (evaluate --sim; the dataset needs its collision table)
for name in modes-n4-s0 modes-n16-s0; do
  timed "sim-$name" "$R/sim/$name/summary.json" $DG evaluate "$R/$name/checkpoint.pt" "$DS" "$R/sim/$name" \
    --set threads=1 --sim
done
# issue 25's grid with 5 seeds and --sim is docs/grasp-transfer-grid.sh; these rows were added after the grid above was
# run (not yet run on it): the pose axis, every variant placed with a
# yaw error of 5/15/30 degrees or a centre error of 5/10 mm (drawn per object, pose_seed 0), and the oracles
POSE_VARIANTS="[deformed,rigid,rigid_scale,deformed_random,rigid_random,oracle_scale,oracle_ffd]"
for s in 0 1 2 3 4; do
  for n in 4 16; do
    name="modes-n$n-s$s"
    [ -e "$R/$name/checkpoint.pt" ] || continue
    for pose in "yaw0 pose_yaw_deg=0" "yaw5 pose_yaw_deg=5" "yaw15 pose_yaw_deg=15" "yaw30 pose_yaw_deg=30" \
                "ctr5 pose_center_mm=5" "ctr10 pose_center_mm=10"; do
      set -- $pose
      timed "pose-$1-$name" "$R/pose/$1/$name/summary.json" $DG evaluate "$R/$name/checkpoint.pt" "$DS" \
        "$R/pose/$1/$name" --set threads=1 --set variants="$POSE_VARIANTS" --set "$2"
    done
  done
done
$DG aggregate "$R"/pose/*/modes-n*-s? --out "$R/aggregate-pose" > "$R/logs/aggregate-pose.log"
