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
# Bodies start uniform in their ranges (morph.init = uniform) where they evolve; the frozen control starts, and stays,
# at the table body.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/cpu/morphology}; shift || true
mb=(${MJX_BIPED:-.venv/bin/mjx-biped})
if [ "${SIZE:-small}" = full ]; then size=(); else
  size=(--runs 10 --set ga.population=24 --set ga.generations=15 --set sim.lifetime=5.0); fi
mkdir -p "$out"
run() {  # run NAME CONFIG [SET...]
  local name=$1 cfg=$2; shift 2
  if [ -f "$out/$name/summary.json" ] && grep -q '"complete": true' "$out/$name/summary.json"; then return; fi
  local res=(); [ -d "$out/$name" ] && res=(--resume)
  "${mb[@]}" evolve "$cfg" --out "$out/$name" "${res[@]}" "${size[@]}" --set condition="$name" "$@"
}
run morph configs/def-morph.toml --set morph.init=uniform "$@"
run leg configs/def-leg.toml --set morph.init=uniform "$@"
run frozen configs/def-morph.toml --set morph.frozen=true "$@"
${PYTHON:-.venv/bin/python} scripts/evidence/morph_study.py "$out" morph leg frozen
