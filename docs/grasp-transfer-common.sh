# Sourced by docs/grasp-transfer-runs.sh and docs/grasp-transfer-grid.sh (needs R, the runs folder): the CLI, and
# `timed`, which makes every step resumable (a step whose output exists is skipped) and logs its wall time.
DG=${DG:-nice -n 10 python -m deformgrasp.app.cli}  # DG=echo: print the commands (a dry run)
mkdir -p "$R/logs"

timed() {  # timed NAME OUTPUT CMD...: run CMD unless OUTPUT exists, log it, record its wall time (s) in RUNS/times.tsv
  local name=$1 output=$2; shift 2
  [ -e "$output" ] && return 0
  local t0; t0=$(date +%s)
  # a failed step says so (its output goes to the log only; set -e would end the script without a word) and
  # returns its status, so the caller's set -e stops there; its partial output is not OUTPUT, so a rerun redoes it
  "$@" > "$R/logs/$name.log" 2>&1 || { local rc=$?; echo "$name failed (exit $rc): see $R/logs/$name.log" >&2; return $rc; }
  # one short line per append (O_APPEND): runs started side by side (JOBS=2) do not interleave
  printf '%s\t%s\n' "$name" "$(( $(date +%s) - t0 ))" >> "$R/times.tsv"
}
