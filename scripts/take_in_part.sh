#!/usr/bin/env bash
# Take in a part run elsewhere: TGZ (as `scripts/gpu_run.sh lanes` writes it, holding results/paper/..., or as
# `scripts/gpu_run.sh morph-study` writes it, holding results/paper-morph/...) replaces DEST if it continues it,
# without the writing machine's own files.
#   results/paper, the protocol: protocol.part_ahead (our parts.jsonl a prefix of its own, every condition at
#     least as far); then `mjx-biped analyze results/paper` (with the original's GA runs beside, --beside
#     results/fidelity/original-ga.json, where that file is); and the first time a condition is found finished,
#     its best winner is rendered into its directory (`mjx-biped render`: filmstrip.png, gait.mp4; a machine
#     without OpenGL says so and leaves the command to run).
#   results/paper-morph, the full-size body study: storage.runs.experiments_ahead (each of our conditions in it,
#     the same experiment, at least as far); once all three are finished, the study's README, figures, bodies and
#     MJCF (SIZE=full scripts/morph_study.sh, which then only analyses).
# Exit 0 taken in, 1 not ahead (nothing changed), 2 bad input.
#   scripts/take_in_part.sh TGZ [DEST]   (DEST defaults to the archive's own results/paper or results/paper-morph)
# A cache.tgz beside TGZ (what a lanes call brings back) is kept as .carry/cache/cache.tgz for the next machine.
# TGZ may have come back in parts (TGZ.part-00, -01, ...: gpu_run.sh split_back): name TGZ, the parts are joined.
set -euo pipefail
cd "$(dirname "$0")/.."
tgz=${1:?usage: scripts/take_in_part.sh TGZ [DEST]}
py=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
# An archive past the device tool's 16 MiB comes back in parts TGZ.part-00, -01, ... (gpu_run.sh split_back)
if [ ! -e "$tgz" ] && [ -f "$tgz.part-00" ]; then
  cat "$tgz".part-* > "$tmp/joined.tgz" && echo "take_in_part: $(basename "$tgz") joined from $(ls "$tgz".part-* | wc -l) parts"
  tgz_dir=$(dirname "$tgz"); tgz=$tmp/joined.tgz
fi
[ -f "$tgz" ] || { echo "take_in_part: $tgz: not a file (nor its parts $tgz.part-00, ...)" >&2; exit 2; }
tar xzf "$tgz" -C "$tmp" || { echo "take_in_part: $tgz: not a readable .tgz" >&2; exit 2; }
if [ -d "$tmp/results/paper" ]; then kind=paper; elif [ -d "$tmp/results/paper-morph" ]; then kind=paper-morph; else
  echo "take_in_part: $tgz holds neither results/paper nor results/paper-morph" >&2; exit 2; fi
dest=${2:-results/$kind}
# The machine's compile caches beside it (gpu_run.sh keep_cache) start the next bare machine warm: kept as
# .carry/cache/cache.tgz (GPU_RUN_CARRY moves .carry), the newest replacing the one before.
cache=${tgz_dir:-$(dirname "$tgz")}/cache.tgz
if [ -f "$cache" ]; then
  if tar tzf "$cache" >/dev/null 2>&1; then
    keep=${GPU_RUN_CARRY:-.carry}/cache; mkdir -p "$keep" && cp "$cache" "$keep/cache.tgz.new" \
      && mv -f "$keep/cache.tgz.new" "$keep/cache.tgz" && echo "take_in_part: compile caches kept as $keep/cache.tgz"
  else
    echo "take_in_part: $cache is not a readable archive: not kept" >&2
  fi
fi
if [ $kind = paper-morph ]; then
  "$py" - "$dest" "$tmp/results/paper-morph" <<'PY'
import sys
from pathlib import Path
from mjx_biped.storage import runs, store
try:
    ahead, why = runs.experiments_ahead(sys.argv[1], sys.argv[2])
except runs.RunsError as e:
    ahead, why = False, str(e)
if not ahead:
    print(f"take_in_part: not taken in: {why}", file=sys.stderr)
    sys.exit(1)
store.replace_tree(Path(sys.argv[1]), Path(sys.argv[2]), ignore=runs.MACHINE_LOCAL)
print("take_in_part: taken in:", why)
PY
  rc=0; SIZE=full ANALYSE_ONLY=1 PYTHON="$py" scripts/morph_study.sh "$dest" || rc=$?
  [ $rc -eq 0 ] || [ $rc -eq 3 ] || echo "take_in_part: the study's analysis failed (exit $rc): taken in all the same" >&2
  exit 0
fi
"$py" - "$dest" "$tmp/results/paper" <<'PY'
import sys
from mjx_biped.storage.runs import RunsError
from mjx_biped.studies import protocol
try:
    print("take_in_part: taken in:", protocol.take_in(sys.argv[1], sys.argv[2]))
except RunsError as e:
    print(f"take_in_part: {e}", file=sys.stderr)
    sys.exit(1)
PY
# The original program's GA runs beside the protocol's in REPORT.md (scripts/evidence/original_ga_curves.py
# writes the file; BESIDE= leaves it out, BESIDE=FILE names another).
beside=${BESIDE-$( if [ "$dest" = results/paper ] && [ -f results/fidelity/original-ga.json ]; then
  echo results/fidelity/original-ga.json; fi )}
"$py" -m mjx_biped.cli analyze "$dest" ${beside:+--beside "$beside"}
"$py" - "$dest" <<'PY'
import subprocess, sys
from pathlib import Path
from mjx_biped.storage import runs
from mjx_biped.studies import protocol
for name in protocol.CONDITIONS_IN_ORDER:
    d = Path(sys.argv[1]) / name
    if (d / "filmstrip.png").is_file() or not protocol._complete(d):
        continue
    run_dir, best = runs.best_winner(d)
    cmd = [sys.executable, "-m", "mjx_biped.cli", "render", str(run_dir), "--seconds", "5", "--out", str(d)]
    print(f"take_in_part: {name} finished: rendering its best walker ({run_dir.name}, {best['fitness']:.2f} m)")
    if subprocess.run(cmd).returncode:
        print(f"take_in_part: render failed; run it where OpenGL works: {' '.join(cmd[2:])}", file=sys.stderr)
PY
