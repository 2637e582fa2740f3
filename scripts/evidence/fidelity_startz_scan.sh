#!/usr/bin/env bash
# The original program's own sensitivity to its start height, beyond the 1 um floor (issue 47).
#
# Usage: scripts/evidence/fidelity_startz_scan.sh ODE_DIR WORK [ROWS] STARTZ...
#   ODE_DIR  the original programs laid out and ODE built by ../shared/reference/ode-harness/build.sh
#   WORK     scratch directory (one sub-directory per start height: the edited main_sqbase.cpp, the
#            harness, out.txt)
#   ROWS     how many walkers of tests/data/fidelity/lineages_sq.npz, from the first (default 80: all;
#            40 = lineages 3 and 4)
#   STARTZ   start heights to build and run, e.g. 0.33001 0.3301 0.331 0.342 (the original's is 0.33; the
#            project's default body.start_height = "flush" starts the walker 12 mm higher, 0.342)
# For each height: main_sqbase.cpp with its one line '#define STARTZ  0.33 ' changed (checked to apply),
# built into the reference harness (../shared/reference/ode-harness/harness.cpp, -O0 as build.sh does),
# run on the walkers unmodified; then per lineage the share of walkers keeping >= 75 % of the original's
# distance (fidelity_lineage_judge.py's mark) and the median ratio. Prints a markdown table.
# Only genomes and the original's outputs are read or written in the project, never its code.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd); root=$(dirname "$(dirname "$here")")
ode=$(cd "${1:?usage: fidelity_startz_scan.sh ODE_DIR WORK [ROWS] STARTZ...}" && pwd); work=$(mkdir -p "$2" && cd "$2" && pwd); shift 2
rows=80; if [[ "${1:-}" =~ ^[0-9]+$ ]]; then rows=$1; shift; fi
harness=${HARNESS:-$root/../shared/reference/ode-harness}
[ -d "$harness" ] || harness=/work/shared/reference/ode-harness
py=${PYTHON:-$root/.venv/bin/python}; [ -x "$py" ] || py=/work/main/.venv/bin/python
"$py" -c "import numpy as np, sys; m = np.load('$root/tests/data/fidelity/lineages_sq.npz'); np.savetxt(sys.argv[1], m['genomes'][:$rows], fmt='%.17g')" "$work/genomes.txt"
for z in "$@"; do
  d=$work/sz$z; mkdir -p "$d"; cp -r "$ode/drawstuff" "$ode/texturepath.h" "$d/"
  sed "s/^#define STARTZ  0.33 /#define STARTZ  $z /" "$ode/main_sqbase.cpp" > "$d/main_sqbase.cpp"
  grep -q "^#define STARTZ  $z " "$d/main_sqbase.cpp" || { echo "STARTZ edit did not apply for $z" >&2; exit 1; }
  [ -x "$d/harness_sqbase" ] || g++ -O0 -DPROG="\"main_sqbase.cpp\"" -I"$d" -I "$ode/ode-0.16/include" "$harness/harness.cpp" \
      -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$d/harness_sqbase"
  [ -s "$d/out.txt" ] && [ "$(wc -l < "$d/out.txt")" -ge "$rows" ] || nice -n 5 "$d/harness_sqbase" "$work/genomes.txt" "$d/out.txt" > /dev/null
done
"$py" - "$root/tests/data/fidelity/lineages_sq.npz" "$work" "$@" <<'PY'
import sys
import numpy as np
m = np.load(sys.argv[1]); work = sys.argv[2]
print("| STARTZ | lineage | walkers | keep >= 75 % | median ratio | failing walkers (rows of lineages_sq.npz) |")
print("|---|---|---|---|---|---|")
for z in ["0.330001 (fitness_startz)"] + sys.argv[3:]:
    if z.startswith("0.330001"):
        f = m["fitness_startz"]
    else:
        f = np.loadtxt(f"{work}/sz{z}/out.txt", ndmin=2)[:, 1]
    n = len(f); o = m["fitness"][:n]; run = m["run"][:n]
    for lin in np.unique(run):
        k = run == lin
        bad = np.flatnonzero(k & (f < 0.75 * o))
        print(f"| {z} | {lin} | {k.sum()} | {100 * np.mean(f[k] >= 0.75 * o[k]):.0f} % | {np.median(f[k] / o[k]):.2f} | "
              f"{', '.join(map(str, bad)) or '—'} |")
PY
