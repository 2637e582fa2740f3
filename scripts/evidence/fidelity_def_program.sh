#!/usr/bin/env bash
# The original program's default body (condition "def"), which the paper's repository does not ship
# (reference notes A13: def is the sq code path without its attachments), built as a headless
# evaluator and GA beside the sq and bt ones; and a GA driver for every body that writes each
# generation's population.
#
# Usage: scripts/evidence/fidelity_def_program.sh ODE_DIR [GENS]
#   ODE_DIR  the original programs laid out and ODE built by ../shared/reference/ode-harness/build.sh
#   GENS     generations after generation 0 for the GA drivers (default 4)
#
# main_default.cpp = main_sqbase.cpp (a660dd8) with exactly these edits, each checked to apply:
#   1. UPPERLENGTH 0.1575 -> 0.3155 and LOWERLENGTH 0.1457 -> 0.2915 (the default leg, [CODE-2D]'s
#      lengths; the sq legs are half of them);
#   2. STARTZ 0.33 -> 0.641 (the hip height of the incremental code's formula at the default length,
#      0.02 + L_th + L_sh + 0.014 [CODE-SQI l.386]; the project's literal def start height);
#   3. the block "//EXTRA BODIES" ... up to "//HINGE PARAMS" (the sphere, the base and their two welds)
#      replaced by setting their handles to 0, so that no geom of the walker is the sphere or base and
#      the contact callback's fall rule exempts only feet and shanks, as the project's def does.
# Nothing else changes: masses, inertias, joints, limits, motors, controller, GA, ERP/CFM, contacts.
#
# Built in ODE_DIR:
#   harness_default          the final-winner path as harness_sqbase (the shared harness.cpp; its TRACE
#                            mode writes 0 0 0 for the absent base)
#   startz/harness_default   the same with STARTZ 1 micrometre up (the program's own chaos floor)
#   ga/gadrv_{sqbase,bigtuck,default}  the program's own GA (POPSIZE 150, GENS generations), unmodified
#                            but for one hook after each sort of the population: generation g's walkers
#                            (GA fitness and 114 genes, best first) go to walkers_gen{g}.txt in the
#                            working directory; walkers.txt is the last generation's, as before.
# Only genomes and the original's outputs are ever written into the project, never its code.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd); root=$(dirname "$(dirname "$here")")
ode=$(cd "${1:?usage: fidelity_def_program.sh ODE_DIR [GENS]}" && pwd); gens=${2:-4}
harness=${HARNESS:-$root/../shared/reference/ode-harness}
[ -d "$harness" ] || harness=/work/shared/reference/ode-harness
cc() { g++ -O0 -I"$ode" -I "$ode/ode-0.16/include" "$@" -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread; }
need() { grep -q "$1" "$2" || { echo "fidelity_def_program: edit '$1' did not apply to $2" >&2; exit 1; }; }

src=$ode/main_sqbase.cpp dst=$ode/main_default.cpp
awk '
  /^#define UPPERLENGTH 0\.1575/ { sub(/0\.1575/, "0.3155") }
  /^#define LOWERLENGTH 0\.1457/ { sub(/0\.1457/, "0.2915") }
  /^#define STARTZ  0\.33 /      { sub(/0\.33 /, "0.641 ") }
  /\/\/EXTRA BODIES/ { print "        exbody[0] = 0; exbody[1] = 0; exbox[0] = 0; exbox[1] = 0; // def: no sphere, no base"; skip = 1; next }
  /\/\/HINGE PARAMS/ { skip = 0 }
  !skip { print }
' "$src" > "$dst"
need '^#define UPPERLENGTH 0.3155' "$dst"; need '^#define LOWERLENGTH 0.2915' "$dst"; need '^#define STARTZ  0.641 ' "$dst"
need 'def: no sphere, no base' "$dst"
! grep -q 'dCreateSphere (space,SPHERERAD)\|dCreateBox (space,BASELENGTH' "$dst" \
  || { echo "fidelity_def_program: the sphere/base block is still in $dst" >&2; exit 1; }
echo "main_default.cpp: $(diff "$src" "$dst" | grep -c '^[<>]') lines differ from main_sqbase.cpp"

# The shared harness reads the base's position in TRACE mode; def has none.
sed 's/const dReal \*b = dBodyGetPosition(w->exbody\[1\]);/static const dReal zero3[3] = {0, 0, 0}; const dReal *b = w->exbody[1] ? dBodyGetPosition(w->exbody[1]) : zero3;/' \
  "$harness/harness.cpp" > "$ode/harness_nobase.cpp"
need 'zero3' "$ode/harness_nobase.cpp"
cc -DPROG="\"main_default.cpp\"" "$ode/harness_nobase.cpp" -o "$ode/harness_default"
mkdir -p "$ode/startz"
sed 's/^#define STARTZ  0.641 /#define STARTZ  0.641001 /' "$dst" > "$ode/startz/main_default.cpp"
need '^#define STARTZ  0.641001 ' "$ode/startz/main_default.cpp"
cp -r "$ode/drawstuff" "$ode/texturepath.h" "$ode/startz/"
g++ -O0 -DPROG="\"main_default.cpp\"" -I"$ode/startz" -I "$ode/ode-0.16/include" "$ode/harness_nobase.cpp" \
  -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$ode/startz/harness_default"
echo "built $ode/harness_default and $ode/startz/harness_default"

mkdir -p "$ode/ga"
cat > "$ode/ga/ga_driver_gens.cpp" <<'EOF'
// Runs the original program's GA (its main, #included; one hook call added after each sort of the
// population) and writes each generation's walkers, best first: GA fitness and the 114 genes.
#include <cstdio>
static void drv_generation_done();
#define main orig_main
#include PROG
#undef main
static void drv_write(const char *name) {
    FILE *f = fopen(name, "w");
    for (size_t i = 0; i < walkers.size(); i++) {
        fprintf(f, "%.17g", walkers[i]->fitness);
        for (double g : walkers[i]->geno) fprintf(f, " %.17g", g);
        fprintf(f, "\n");
    }
    fclose(f);
}
static void drv_generation_done() {
    static int gen = 0;
    char name[64];
    snprintf(name, sizeof name, "walkers_gen%d.txt", gen++);
    drv_write(name);
}
int main(int argc, char **argv) {
    int rc = orig_main(argc, argv);
    drv_write("walkers.txt");
    return rc;
}
EOF
for p in sqbase bigtuck default; do
  # main_bigtuck.cpp at the paper's commit ships testing values (POPSIZE 5, GENS 1)
  sed -e "s/^#define POPSIZE [0-9]* /#define POPSIZE 150 /" -e "s/^#define GENS [0-9]* /#define GENS $gens /" \
      -e 's/walkers = fitsort(walkers);/walkers = fitsort(walkers); drv_generation_done();/' \
      "$ode/main_$p.cpp" > "$ode/ga/main_${p}_gens.cpp"
  f=$ode/ga/main_${p}_gens.cpp
  need '^#define POPSIZE 150 ' "$f"; need "^#define GENS $gens " "$f"
  [ "$(grep -c 'drv_generation_done();' "$f")" = 2 ] || { echo "fidelity_def_program: hook not applied twice in $f" >&2; exit 1; }
  cp -r "$ode/drawstuff" "$ode/texturepath.h" "$ode/ga/"
  g++ -O0 -DPROG="\"main_${p}_gens.cpp\"" -I"$ode/ga" -I "$ode/ode-0.16/include" "$ode/ga/ga_driver_gens.cpp" \
    "$harness/stubs.cpp" -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$ode/ga/gadrv_${p}_g$gens"
  echo "built $ode/ga/gadrv_${p}_g$gens"
done
