#!/usr/bin/env bash
# Take in a protocol part run elsewhere: PAPER_TGZ (as `scripts/gpu_run.sh lanes` writes it, holding
# results/paper/...) replaces results/paper if it continues it (protocol.part_ahead: our parts.jsonl a
# prefix of its own, every condition at least as far), without the writing machine's own files; then
# `mjx-biped analyze results/paper`. Exit 0 taken in, 1 not ahead (nothing changed), 2 bad input.
#   scripts/take_in_part.sh PAPER_TGZ [DEST]   (DEST defaults to results/paper)
set -euo pipefail
cd "$(dirname "$0")/.."
tgz=${1:?usage: scripts/take_in_part.sh PAPER_TGZ [DEST]}
dest=${2:-results/paper}
py=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
[ -f "$tgz" ] || { echo "take_in_part: $tgz: not a file" >&2; exit 2; }
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
tar xzf "$tgz" -C "$tmp" || { echo "take_in_part: $tgz: not a readable .tgz" >&2; exit 2; }
[ -d "$tmp/results/paper" ] || { echo "take_in_part: $tgz holds no results/paper" >&2; exit 2; }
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
"$py" -m mjx_biped.cli analyze "$dest"
