#!/usr/bin/env bash
# Runs of the original programs' own GA side by side, one per core, for the fidelity reference set:
# on a machine with many cores (the GPU machine's CPUs) while its GPU does the project's side.
#
# Usage: scripts/evidence/ode_ga_parallel.sh BIN_DIR OUT_DIR [LIMIT_S] BODY:COUNT ...
#   BIN_DIR  gadrv_sqbase, gadrv_bigtuck, gadrv_default built by scripts/evidence/fidelity_def_program.sh
#            (statically linked, so that they run on a machine without ODE)
#   OUT_DIR  run R of BODY (def, sq, bt) goes to OUT_DIR/BODY_R (R counts on from what is there):
#            walkers_gen{g}.txt per generation, walkers.txt, the program's SEED_*.csv, start_epoch.txt
#   LIMIT_S  stop each run after this many seconds (default 540); finished generations stay written
# The original seeds its GA from the clock (srand(time(NULL))): the runs start 1.2 s apart so that
# no two share a seed.
set -euo pipefail
bin=$(cd "$1" && pwd); out=$2; shift 2
limit=540; if [[ ${1:-} =~ ^[0-9]+$ ]]; then limit=$1; shift; fi
mkdir -p "$out"
declare -A prog=([def]=default [sq]=sqbase [bt]=bigtuck)
for spec in "$@"; do
  body=${spec%%:*}; n=${spec##*:}
  [ -n "${prog[$body]:-}" ] || { echo "ode_ga_parallel: unknown body $body (def, sq, bt)" >&2; exit 2; }
  r=1
  for _ in $(seq 1 "$n"); do
    while [ -e "$out/${body}_$r" ]; do r=$((r + 1)); done
    d=$out/${body}_$r; mkdir -p "$d"; date +%s > "$d/start_epoch.txt"
    # rc 124: stopped at LIMIT_S (the subshell inherits set -e, so the status is caught, not fatal)
    (cd "$d" && { rc=0; timeout "$limit" "$bin/gadrv_${prog[$body]}" > stdout.log 2>&1 || rc=$?; echo "$rc" > rc.txt; }) &
    sleep 1.2
  done
done
wait
for d in "$out"/*/; do echo "$(basename "$d"): rc $(cat "$d/rc.txt"), generations written $(ls "$d" | grep -c '^walkers_gen')"; done
