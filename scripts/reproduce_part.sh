#!/usr/bin/env bash
# One machine session's share of the paper's full protocol, into results/paper (commit it after each
# part; the next part resumes from its checkpoints). On the device tool's GPU machine, the tracked
# results/paper travels with the working tree and comes back as $OUT/paper.tgz.
# Usage: scripts/reproduce_part.sh MINUTES [reproduce options, e.g. --set sim.impl=warp]
#   PAPER_DIR (default results/paper) and MJX_BIPED (default: python3 -m mjx_biped.cli) may be set.
set -euo pipefail
minutes=${1:?usage: scripts/reproduce_part.sh MINUTES [reproduce options]}
shift
dir=${PAPER_DIR:-results/paper}
read -r -a mb <<< "${MJX_BIPED:-python3 -m mjx_biped.cli}"
res=()
if [ -d "$dir" ] && [ -n "$(ls -A "$dir")" ]; then res=(--resume); fi
rc=0
"${mb[@]}" reproduce --out "$dir" "${res[@]}" --max-minutes "$minutes" "$@" || rc=$?
[ "$rc" = 0 ] || [ "$rc" = 3 ] || exit "$rc"  # 3: stopped at the time limit, checkpoints written
"${mb[@]}" analyze "$dir"
# The archive holds the protocol as results/paper wherever it ran: tar xzf paper.tgz in the project root.
if [ -n "${OUT:-}" ]; then tar czf "$OUT/paper.tgz" -C "$(dirname "$dir")" --transform "s,^$(basename "$dir"),results/paper," "$(basename "$dir")"; fi
