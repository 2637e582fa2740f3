#!/usr/bin/env bash
# Body and brain co-evolution, a worked study: def with free segment lengths and masses (configs/def-morph.toml)
# against the leg-only condition (configs/def-leg.toml) and the body-frozen control (def-morph's genes fixed at
# the table body), the same budget and seed, then scripts/evidence/morph_study.py (Mann-Whitney, the winners'
# bodies, figures) into OUT/README.md.
#
#   scripts/morph_study.sh [OUT] [--set KEY=VALUE ...]
#     OUT  default results/cpu/morphology; the size below is CPU-small (SIZE=full: the paper's 20 x 150 x 500 x 60 s,
#          a GPU run: SIZE=full scripts/morph_study.sh runs/morphology)
#   MJX_BIPED (default .venv/bin/mjx-biped) and PYTHON (default .venv/bin/python) may be set, e.g. on the GPU
#   machine MJX_BIPED="python3 -m mjx_biped.cli" PYTHON=python3.
#   LANES=1 runs the three conditions side by side, one process each (on one GPU: scripts/gpu_run.sh morph-study),
#   each logging to LOG_DIR/NAME.log (default OUT); MAX_MINUTES=M stops each after M minutes at a checkpoint
#   (evolve --max-minutes): the same command then resumes them. Exit 3 while a condition is unfinished (the
#   study's README waits for all three), 0 with the README written. ANALYSE_ONLY=1 evolves nothing (the README
#   of a study run elsewhere, once its conditions are finished: scripts/take_in_part.sh).
# Bodies start uniform in their ranges (morph.init = uniform) where they evolve; the frozen control starts, and stays,
# at the table body.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/cpu/morphology}; shift || true
mb=(${MJX_BIPED:-.venv/bin/mjx-biped})
if [ "${SIZE:-small}" = full ]; then size=(); else
  size=(--runs 10 --set ga.population=24 --set ga.generations=15 --set sim.lifetime=5.0); fi
limit=(); [ -z "${MAX_MINUTES:-}" ] || limit=(--max-minutes "$MAX_MINUTES")
mkdir -p "$out"
finished() { [ -f "$out/$1/summary.json" ] && grep -q '"complete": true' "$out/$1/summary.json"; }
run() {  # run NAME CONFIG [SET...]
  local name=$1 cfg=$2; shift 2
  if finished "$name" || [ -n "${ANALYSE_ONLY:-}" ]; then return; fi
  local res=(); [ -d "$out/$name" ] && res=(--resume)
  if [ -n "${LANES:-}" ]; then
    "${mb[@]}" evolve "$cfg" --out "$out/$name" "${res[@]}" "${size[@]}" "${limit[@]}" --set condition="$name" "$@" \
      > "${LOG_DIR:-$out}/$name.log" 2>&1 &
  else
    "${mb[@]}" evolve "$cfg" --out "$out/$name" "${res[@]}" "${size[@]}" "${limit[@]}" --set condition="$name" "$@" \
      || { rc=$?; [ $rc -eq 3 ] || exit $rc; }  # 3: stopped by MAX_MINUTES at a checkpoint
  fi
}
run morph configs/def-morph.toml --set morph.init=uniform "$@"
run leg configs/def-leg.toml --set morph.init=uniform "$@"
run frozen configs/def-morph.toml --set morph.frozen=true "$@"
failed=0
for pid in $(jobs -p); do wait "$pid" || { rc=$?; [ $rc -eq 3 ] || failed=$rc; }; done
[ $failed -eq 0 ] || { echo "morph_study: a condition failed (exit $failed): see ${LOG_DIR:-$out}/*.log" >&2; exit $failed; }
for name in morph leg frozen; do
  finished "$name" || { echo "morph_study: $name is not finished yet: the same command resumes it"; exit 3; }
done
${PYTHON:-.venv/bin/python} scripts/evidence/morph_study.py "$out" morph leg frozen
