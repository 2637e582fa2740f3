#!/usr/bin/env bash
# Regenerate the fidelity reference set (tests/data/fidelity/) from the ORIGINAL programs of the paper
# (benjack795/solomon-reimp, built headless by ../shared/reference/ode-harness/build.sh). Nothing of the
# original's code enters the project: only genomes and the original's numbers are written.
#
# Usage: scripts/evidence/fidelity_reference.sh GIT_DIR WORK [OUT]
#   GIT_DIR  git directory of a copy of benjack795/solomon-reimp (e.g. from the `fetch` tool)
#   WORK     scratch directory (builds, GA runs; ~100 MB)
#   OUT      where the set is written (default tests/data/fidelity)
# Environment: HARNESS (default ../shared/reference/ode-harness, i.e. /work/shared/reference/ode-harness),
#   PYTHON (default .venv/bin/python), GA_RUNS (runs per body, default 2), GENS (default 4),
#   TOP (evolved walkers kept per run, default 30), RANDOM_WALKERS (random walkers per body, default 40).
#
# Every step is skipped when its output exists, so a stopped run continues. CPU cost on one core:
# builds 2-5 min; each GA run of population 150 is GENS+1 evaluated generations of ~85-130 s
# (4 runs ~ 30-45 min); the evaluations ~1 min per body per harness build.
#
# What it does:
#  1. build.sh builds harness_sqbase / harness_bigtuck (the programs' final-winner path, unmodified) and the
#     programs' own GA; a second build of the harness with STARTZ moved by 1 micrometre (a one-line edit,
#     0.33 -> 0.330001) measures the original's own chaos floor.
#  2. A driver of our own around the original GA (its main runs unmodified, then the final generation's
#     `walkers` are written out: fitness and 114 genes per line). main_bigtuck.cpp at the paper's commit
#     ships testing values (POPSIZE 5, GENS 1): both are set to the paper's population 150 and GENS here.
#     The GA seeds itself from the clock (srand(time(NULL)) and std::random_device), so runs cannot be
#     repeated exactly; the epoch at start and the program's own file seed (clock()) are recorded.
#  3. Random walkers drawn as the original's generation 0 (weights randint(-5..5)/100, sigma N(c0, 0.01)
#     with c0 = |randint(-5..5)|/100 per group of 10, sigma <= 0 -> 0.01 as the program does), numpy seed 19.
#  4. The best TOP walkers of each run's final generation + the random ones are evaluated by the harness
#     (60 s): fitness, steps, fell, x at 1..60 s, steps with a foot on the floor, steps with a new sphere
#     contact; by the STARTZ+1um harness and on double-precision ODE (fitness only). Per walker and second, the steps with a foot on
#     the floor, from the harness's TRACE mode (one walker at a time).
#  5. Packed into OUT/{sq,bt}.npz and OUT/meta.json (scripts/evidence/fidelity_pack.py).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd); root=$(dirname "$(dirname "$here")")
git_dir=$(cd "$1" && pwd); work=$(mkdir -p "$2" && cd "$2" && pwd); out=${3:-$root/tests/data/fidelity}
harness=${HARNESS:-$root/../shared/reference/ode-harness}
[ -d "$harness" ] || harness=/work/shared/reference/ode-harness
py=${PYTHON:-$root/.venv/bin/python}
runs=${GA_RUNS:-2}; gens=${GENS:-4}; top=${TOP:-30}; nrand=${RANDOM_WALKERS:-40}
ode=$work/ode; zode=$work/ode-startz; ga=$work/ga
log() { echo "[fidelity_reference] $*"; }

# 1. the harness, the original GA sources and the STARTZ+1um harness
if [ ! -x "$ode/harness_sqbase" ] || [ ! -x "$ode/harness_bigtuck" ]; then
  log "building the original programs into $ode"
  GENS=$gens "$harness/build.sh" "$git_dir" "$ode"
fi
if [ ! -x "$zode/harness_sqbase" ] || [ ! -x "$zode/harness_bigtuck" ]; then
  log "building the STARTZ + 1 micrometre harness into $zode"
  mkdir -p "$zode"; cp -r "$ode/drawstuff" "$ode/texturepath.h" "$zode/"
  for p in sqbase bigtuck; do
    sed 's/^#define STARTZ  0.33 /#define STARTZ  0.330001 /' "$ode/main_$p.cpp" > "$zode/main_$p.cpp"
    ! cmp -s "$ode/main_$p.cpp" "$zode/main_$p.cpp" || { echo "STARTZ edit did not apply to main_$p.cpp"; exit 1; }
    g++ -O0 -DPROG="\"main_$p.cpp\"" -I"$zode" -I "$ode/ode-0.16/include" "$harness/harness.cpp" \
        -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$zode/harness_$p"
  done
fi

# 1b. the same programs on ODE built in double precision (the original ships single): how much its
#     fitness moves with float rounding alone, the floor any other engine's agreement is bounded by.
dode=$work/ode-double
if [ ! -x "$dode/harness_sqbase" ] || [ ! -x "$dode/harness_bigtuck" ]; then
  log "building the programs on double-precision ODE into $dode"
  mkdir -p "$dode"; cp -r "$ode/drawstuff" "$ode/texturepath.h" "$ode/main_sqbase.cpp" "$ode/main_bigtuck.cpp" "$dode/"
  if [ ! -f "$dode/ode-0.16/ode/src/.libs/libode.a" ]; then
    rm -rf "$dode/ode-0.16"
    (cd "$dode" && git --git-dir="$git_dir" ls-tree -r HEAD ode-0.16 | while read -r mode _ sha path; do
      git --git-dir="$git_dir" cat-file -e "$sha" 2>/dev/null || continue
      mkdir -p "$(dirname "$path")"; git --git-dir="$git_dir" cat-file blob "$sha" > "$path"
      [ "$mode" != 100755 ] || chmod +x "$path"
    done)
    (cd "$dode/ode-0.16" && find . -type f -exec touch -d '2020-01-01 00:00' {} + \
      && find . -name aclocal.m4 -exec touch -d '2020-01-01 00:01' {} + \
      && find . -name configure -exec touch -d '2020-01-01 00:02' {} + \
      && find . \( -name Makefile.in -o -name '*.h.in' \) -exec touch -d '2020-01-01 00:03' {} + \
      && find . \( -name configure -o -name config.guess -o -name config.sub -o -name install-sh -o -name depcomp \
             -o -name missing -o -name libtool -o -name compile -o -name '*.sh' \) -exec chmod +x {} + \
      && ./configure --enable-double-precision --disable-demos > configure.log 2>&1 && make -j"$(nproc)" > make.log 2>&1)
  fi
  # The programs draw with the double-precision drawstuff calls there: the harness's stubs take doubles.
  sed -e 's/void dsDrawBox(const float \*, const float \*, const float \*)/void dsDrawBox(const double *, const double *, const double *)/' \
      -e 's/void dsDrawSphere(const float \*, const float \*, float)/void dsDrawSphere(const double *, const double *, const float)/' \
      -e 's/void dsDrawCapsule(const float \*, const float \*, float, float)/void dsDrawCapsule(const double *, const double *, float, float)/' \
      -e 's/void dsDrawCylinder(const float \*, const float \*, float, float)/void dsDrawCylinder(const double *, const double *, float, float)/' \
      "$harness/harness.cpp" > "$dode/harness_double.cpp"
  for p in sqbase bigtuck; do
    g++ -O0 -DPROG="\"main_$p.cpp\"" -I"$dode" -I "$dode/ode-0.16/include" "$dode/harness_double.cpp" \
        -L "$dode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$dode/harness_$p"
  done
fi

# 2. the GA driver (ours) around the original GA
mkdir -p "$ga"
if [ ! -x "$ga/gadrv_sqbase" ] || [ ! -x "$ga/gadrv_bigtuck" ]; then
  log "building the GA driver"
  cat > "$ga/ga_driver.cpp" <<'EOF'
// Runs the original program's GA (its main, #included unmodified) and then writes the final
// generation's walkers, best first: fitness and the 114 genes per line.
#define main orig_main
#include PROG
#undef main
#include <cstdio>
int main(int argc, char **argv) {
    int rc = orig_main(argc, argv);
    FILE *f = fopen("walkers.txt", "w");
    for (size_t i = 0; i < walkers.size(); i++) {
        fprintf(f, "%.17g", walkers[i]->fitness);
        for (double g : walkers[i]->geno) fprintf(f, " %.17g", g);
        fprintf(f, "\n");
    }
    fclose(f);
    return rc;
}
EOF
  sed "s/^#define POPSIZE 150 /#define POPSIZE 150 /; s/^#define GENS 500 /#define GENS $gens /" "$ode/main_sqbase.cpp" > "$ode/ga_sqbase_driver.cpp"
  sed "s/^#define POPSIZE 5 /#define POPSIZE 150 /; s/^#define GENS 1 /#define GENS $gens /" "$ode/main_bigtuck.cpp" > "$ode/ga_bigtuck_driver.cpp"
  for p in sqbase bigtuck; do
    grep -q "^#define POPSIZE 150 " "$ode/ga_${p}_driver.cpp" && grep -q "^#define GENS $gens " "$ode/ga_${p}_driver.cpp" \
      || { echo "POPSIZE/GENS edit did not apply to main_$p.cpp"; exit 1; }
    g++ -O0 -DPROG="\"ga_${p}_driver.cpp\"" -I"$ode" -I "$ode/ode-0.16/include" "$ga/ga_driver.cpp" "$harness/stubs.cpp" \
        -L "$ode/ode-0.16/ode/src/.libs" -lode -lpthread -o "$ga/gadrv_$p"
  done
fi
for body in sq bt; do
  p=sqbase; [ $body = bt ] && p=bigtuck
  for r in $(seq 1 "$runs"); do
    d=$ga/${body}_$r
    [ -s "$d/walkers.txt" ] && continue
    log "GA run $body $r (population 150, $gens generations)"
    rm -rf "$d"; mkdir -p "$d"; date +%s > "$d/start_epoch.txt"
    (cd "$d" && nice -n 10 "$ga/gadrv_$p" > stdout.log 2>&1)
  done
done

# 3-4. the walkers, evaluated by the original programs
for body in sq bt; do
  p=sqbase; [ $body = bt ] && p=bigtuck
  g=$work/${body}_genomes.txt
  if [ ! -s "$g" ]; then
    "$py" "$here/fidelity_pack.py" select --body "$body" --ga "$ga" --runs "$runs" --top "$top" \
      --random "$nrand" --out "$g"
  fi
  [ -s "$work/${body}_ode.txt" ] || { log "evaluating $body (original)"; nice -n 10 "$ode/harness_$p" "$g" "$work/${body}_ode.txt" > /dev/null; }
  [ -s "$work/${body}_startz.txt" ] || { log "evaluating $body (original, STARTZ + 1 um)"; nice -n 10 "$zode/harness_$p" "$g" "$work/${body}_startz.txt" > /dev/null; }
  [ -s "$work/${body}_double.txt" ] || { log "evaluating $body (double-precision ODE)"; nice -n 10 "$dode/harness_$p" "$g" "$work/${body}_double.txt" > /dev/null 2>&1; }
  [ -s "$work/${body}_feet.txt" ] || { log "foot contacts per second of $body (original, TRACE mode)"
    nice -n 10 "$py" "$here/fidelity_pack.py" feet --harness "$ode/harness_$p" --genomes "$g" --out "$work/${body}_feet.txt"; }
done

# 5. the set
"$py" "$here/fidelity_pack.py" pack --work "$work" --ga "$ga" --runs "$runs" --top "$top" --out "$out" \
  --git-dir "$git_dir"
log "wrote $out"
