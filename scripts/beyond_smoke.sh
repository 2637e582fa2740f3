#!/usr/bin/env bash
# Smoke-scale comparison of the conditions beyond the paper: default vs lateral joints, on flat
# and rough ground. Each condition: 20 runs x POP walkers x GENS generations x LIFE s, then the fall
# rate of every winner (TRIALS perturbed starts, held-out terrains on rough ground) on its own
# ground and, for the flat-evolved ones, on rough ground; then the analysis.
# Usage: scripts/beyond_smoke.sh OUT_DIR [POP GENS LIFE TRIALS MINUTES_PER_CONDITION]
set -euo pipefail
out=${1:?usage: scripts/beyond_smoke.sh OUT_DIR [POP GENS LIFE TRIALS MINUTES]}
pop=${2:-30}; gens=${3:-10}; life=${4:-10}; trials=${5:-20}; minutes=${6:-}
mb=${MJX_BIPED:-mjx-biped}
limit=()
[ -n "$minutes" ] && limit=(--max-minutes "$minutes")
for c in def def-lateral def-rough def-lateral-rough; do
  cfg=configs/$c.toml
  [ "$c" = def ] && cfg=configs/def.toml
  res=()
  { [ -f "$out/$c/checkpoint.npz" ] || [ -f "$out/$c/checkpoint.prev.npz" ]; } && res=(--resume)
  $mb evolve "$cfg" --out "$out/$c" "${res[@]}" "${limit[@]}" --set condition=\"$c\" --set runs=20 \
    --set ga.population="$pop" --set ga.generations="$gens" --set sim.lifetime="$life" --set checkpoint_every=1
done
for c in def def-lateral def-rough def-lateral-rough; do
  if grep -q '"complete": true' "$out/$c/summary.json"; then
    $mb evaluate "$out/$c" --trials "$trials"
    case $c in def|def-lateral) $mb evaluate "$out/$c" --trials "$trials" --terrain rough ;; esac
  fi
done
$mb analyze "$out"
