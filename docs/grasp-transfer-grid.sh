#!/bin/bash
# Issue 25's grid, whose aggregates docs/grasp-transfer-tables.py turns into the tables of docs/grasp-transfer.md
# and README.md. Per seed and library size: one training (modes head, the defaults) and one evaluation of every
# variant at the true pose with --sim; then, at the smallest library size, the pose rows (yaw error 5/15/30 deg,
# centre error 5/10 mm); then `aggregate` into RUNS/aggregate and RUNS/aggregate-pose. Resumable (a step whose
# output exists is skipped; the aggregates are always redone, so they never miss a finished run); wall times
# in RUNS/times.tsv.
#   bash docs/grasp-transfer-grid.sh DATASET RUNS [SEEDS] [TEMPLATES]
#   JOBS=2 bash docs/grasp-transfer-grid.sh ...    # two seeds at a time (xargs -P), one torch thread per run
# SEEDS: default "0 1 2 3 4". TEMPLATES: default "4 16 64"; a default count above the smallest family's train
# split is skipped with the reason printed. A count named in TEMPLATES always runs; a family with fewer train
# shapes then has all of them as its templates (printed, and recorded in each checkpoint's library_counts).
# The dataset needs its collision table (--sim).
set -euo pipefail
DS=$1
R=$2
SEEDS=${3:-0 1 2 3 4}
TEMPLATES=${4:-}
JOBS=${JOBS:-1}
. "$(dirname "$0")/grasp-transfer-common.sh"  # DG, timed
mkdir -p "$R/eval" "$R/pose"
# every variant (config.VARIANTS; tests/test_docs_grasp_transfer.py checks this list against it)
VARIANTS="[deformed,rigid,rigid_scale,deformed_random,rigid_random,deformed_lattice,rigid_scale_lattice,oracle_scale,oracle_ffd]"
# the pose rows: the query variants a robot has and the two bounds (the random picks add nothing to a pose row)
POSE_VARIANTS="[deformed,rigid,rigid_scale,oracle_scale,oracle_ffd]"
# POSES= (set and empty) skips the pose rows, e.g. for a held-out grid of the true pose only
POSES=${POSES-"yaw5:pose_yaw_deg=5 yaw15:pose_yaw_deg=15 yaw30:pose_yaw_deg=30 ctr5:pose_center_mm=5 ctr10:pose_center_mm=10"}

# the smallest family's train split (the template library is drawn from it: train/library.py)
smallest=$(python - "$DS" <<'EOF'
import collections, glob, sys
import pyarrow.parquet as pq
n = collections.Counter()
for f in glob.glob(f"{sys.argv[1]}/objects/*.parquet"):
    t = pq.read_table(f, columns=["category", "split"]).to_pylist()
    n.update(r["category"] for r in t if r["split"] == "train")
print(min(n.values()), " ".join(f"{c}={k}" for c, k in sorted(n.items())))
EOF
)
read -r min_train families <<< "$smallest"
if [ -z "$TEMPLATES" ]; then
  for n in 4 16 64; do
    if [ "$n" -gt "$min_train" ]; then
      echo "skipping templates_per_family=$n: the smallest family's train split has $min_train shapes ($families)"
    else
      TEMPLATES="$TEMPLATES $n"
    fi
  done
elif [ -z "${GRID_CHILD:-}" ]; then
  for n in $TEMPLATES; do
    [ "$n" -gt "$min_train" ] && echo "templates_per_family=$n: families with fewer train shapes ($families) get all of theirs"
  done
fi
read -r -a counts <<< "$(printf '%s\n' $TEMPLATES | sort -n | tr '\n' ' ')"  # smallest first: it gets the pose rows
[ ${#counts[@]} -gt 0 ] || { echo "no library size left to run"; exit 1; }

if [ "$JOBS" -gt 1 ]; then  # one chain per seed (its trainings share the seed's retrieval), JOBS of them at a time
  printf '%s\n' $SEEDS | GRID_CHILD=1 JOBS=1 xargs -P "$JOBS" -I{} bash "$0" "$DS" "$R" {} "$TEMPLATES"
else
  for s in $SEEDS; do
    # the largest library's run trains the retrieval embedding the seed's other runs share (it is trained on
    # every train-split shape, whatever the library size), so it runs first
    first=${counts[${#counts[@]}-1]}
    base="$R/modes-n$first-s$s/checkpoint.pt"
    order=("$first")
    for n in "${counts[@]}"; do [ "$n" = "$first" ] || order+=("$n"); done
    for n in "${order[@]}"; do
      name="modes-n$n-s$s"
      retrieval=()
      [ "$n" = "$first" ] || retrieval=(--retrieval "$base")
      timed "train-$name" "$R/$name/checkpoint.pt" $DG train "$DS" "$R/$name" --set seed="$s" --set threads=1 \
        --set templates_per_family="$n" "${retrieval[@]}"
      timed "eval-$name" "$R/eval/$name/summary.json" $DG evaluate "$R/$name/checkpoint.pt" "$DS" "$R/eval/$name" \
        --set threads=1 --set panels=0 --set variants="$VARIANTS" --sim
    done
    name="modes-n${counts[0]}-s$s"
    for pose in $POSES; do
      timed "pose-${pose%%:*}-$name" "$R/pose/${pose%%:*}/$name/summary.json" $DG evaluate "$R/$name/checkpoint.pt" \
        "$DS" "$R/pose/${pose%%:*}/$name" --set threads=1 --set panels=0 --set variants="$POSE_VARIANTS" \
        --set "${pose#*:}"
    done
  done
fi
[ -n "${GRID_CHILD:-}" ] && exit 0

done_dirs() { for d in "$@"; do [ -e "$d/summary.json" ] && echo "$d"; done; }
mapfile -t evals < <(done_dirs "$R"/eval/modes-n*-s*)
mapfile -t poses < <(done_dirs "$R"/pose/*/modes-n*-s*)
$DG aggregate "${evals[@]}" --out "$R/aggregate" > "$R/logs/aggregate.log" 2>&1
[ ${#poses[@]} -eq 0 ] || $DG aggregate "${poses[@]}" --out "$R/aggregate-pose" > "$R/logs/aggregate-pose.log" 2>&1
echo "tables: python docs/grasp-transfer-tables.py $R/aggregate $R/aggregate-pose --times $R/times.tsv --commit \$(git rev-parse --short HEAD)"
