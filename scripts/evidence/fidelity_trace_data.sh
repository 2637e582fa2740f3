#!/usr/bin/env bash
# Per-body traces of the original program for tests/data/fidelity/trace_sq.npz and trace_bt.npz (issue 27).
#
# Usage: scripts/evidence/fidelity_trace_data.sh ODE_DIR WORK
#   ODE_DIR  the original programs laid out and ODE built by ../shared/reference/ode-harness/build.sh
#   WORK     scratch directory
# Builds scripts/evidence/fidelity_harness_full.cpp around main_sqbase.cpp twice: as is, and with STARTZ moved
# up by 1 m (a one-line edit: the walker starts in the air, so the first steps show the joints, welds
# and motors without contacts). Runs reference walker 38 of tests/data/fidelity/sq.npz (mutation
# rates <= 0 set to 0.01, as the GA does) for 3 steps in each and packs, per body (ODE's order:
# hip block L, torso, thigh R, thigh L, shank R, shank L, foot R, foot L, hip block R, sphere, base),
# the start positions (MASSDUMP) and the per-step position, quaternion, velocity and angular velocity.
# trace_bt.npz: the same on the ground for bt walker 0 (main_bigtuck.cpp; the last body is the
# counterweight). trace_def.npz: walker 38 on the ground and in the air on the original's default body
# (main_default.cpp of scripts/evidence/fidelity_def_program.sh, run on ODE_DIR first; 9 bodies).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd); root=$(dirname "$(dirname "$here")")
ode=$(cd "$1" && pwd); work=$(mkdir -p "$2" && cd "$2" && pwd)
py=${PYTHON:-$root/.venv/bin/python}
mkdir -p "$work/ground" "$work/air"
cp -r "$ode/drawstuff" "$ode/texturepath.h" "$work/air/"
sed 's/^#define STARTZ  0.33 /#define STARTZ  1.33 /' "$ode/main_sqbase.cpp" > "$work/air/main_sqbase.cpp"
! cmp -s "$ode/main_sqbase.cpp" "$work/air/main_sqbase.cpp" || { echo "STARTZ edit did not apply"; exit 1; }
[ -f "$ode/main_default.cpp" ] || "$here/fidelity_def_program.sh" "$ode"
sed 's/^#define STARTZ  0.641 /#define STARTZ  1.641 /' "$ode/main_default.cpp" > "$work/air/main_default.cpp"
! cmp -s "$ode/main_default.cpp" "$work/air/main_default.cpp" || { echo "STARTZ edit did not apply (default)"; exit 1; }
cp -r "$ode/drawstuff" "$ode/texturepath.h" "$ode/main_sqbase.cpp" "$ode/main_default.cpp" "$work/ground/"
cp "$ode/main_bigtuck.cpp" "$work/ground/"
for w in ground air; do
  cp "$here/fidelity_harness_full.cpp" "$work/$w/harness_full.cpp"
  for p in sqbase bigtuck default; do
    [ -f "$work/$w/main_$p.cpp" ] || continue
    g++ -O2 -DPROG="\"main_$p.cpp\"" -I"$work/$w" -I "$ode/ode-0.16/include" "$work/$w/harness_full.cpp" \
        -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$work/$w/full_$p"
  done
done
"$py" - "$root" "$work" <<'PY'
import subprocess, sys
from pathlib import Path
import numpy as np
root, work = Path(sys.argv[1]), Path(sys.argv[2])
names = ["hipblock_L", "torso", "thigh_R", "thigh_L", "shank_R", "shank_L", "foot_R", "foot_L", "hipblock_R"]
for body, prog, k, wheres, last in (("sq", "sqbase", 38, ("ground", "air"), ["sphere", "base"]),
                                     ("bt", "bigtuck", 0, ("ground",), ["sphere", "counterweight"]),
                                     ("def", "default", 38, ("ground", "air"), [])):
    g = np.load(root / f"tests/data/fidelity/{'bt' if body == 'bt' else 'sq'}.npz")["genomes"][k].astype(np.float64)
    g = np.where(np.arange(g.size) % 19 == 18, np.where(g <= 0, 0.01, g), g)
    np.savetxt(work / "g.txt", g[None], fmt="%.17g")
    out = {"genome_index": k, "bodies": np.array(names + last)}
    nb = len(out["bodies"])
    for w in wheres:
        r = subprocess.run([str(work / w / f"full_{prog}"), str(work / "g.txt"), str(work / f"{w}.out"), "0", "3",
                            str(work / f"{w}.trace")], env={"MASSDUMP": "1"}, capture_output=True, text=True, check=True)
        start = np.array([[float(v) for v in ln.split()[3:6]] for ln in r.stdout.splitlines() if ln.startswith("body ")])
        a = np.loadtxt(work / f"{w}.trace", ndmin=2)
        out[f"{w}_start_pos"] = start                                  # (bodies, 3)
        out[f"{w}_bodies"] = a[:, 1:1 + nb * 13].reshape(len(a), nb, 13)  # pos 3, quat 4, vel 3, angvel 3
    np.savez_compressed(root / f"tests/data/fidelity/trace_{body}.npz", **out)
    print(body, {k: np.shape(v) for k, v in out.items()})
PY
