#!/usr/bin/env bash
# Everything a GPU machine needs, in one script: unpack the carried packages (if any), then run a
# named job with its output under $OUT (default ./gpu-out), in a few files.
#
#   scripts/gpu_run.sh JOB [ARGS]
#     unpack             only unpack (and keep warp's first part for the next call)
#     cache              only $OUT/cache.tgz: the machine's compile caches (lanes writes it too; see below)
#     bench-jax          MJX-JAX: bench sq at 3,000 and 21,000 worlds (fused and separate step), def at
#                        3,000, sq and def at 3,000 on the old physics (Coulomb, rigid joints); a full-size sq generation pair (20 x 150 x 60 s: generation 0, then 1 with
#                        the elites kept) and def with and without elite re-simulation
#     bench-warp         MJX-Warp: the same sq/def bench; bench-physics at 10 s on the genomes of bench-jax's
#                        sq run: warp vs warp (determinism); warp, 3/6, 4/8 vs 8/16 with 16/32 as noise floor
#     gen-warp           MJX-Warp: the full-size sq generation pair
#     physics EXP_DIR    bench-physics on EXP_DIR: 3/6, warp:4/8, 4/8 against 8/16, noise floor 16/32, at 10 s
#     reproduce MINUTES  one part of the paper's protocol (scripts/reproduce_part.sh) in the machine's copy of
#                        results/paper (kept for the next warm call); $OUT/paper.tgz holds it as results/paper
#     lanes MINUTES LANE... [-- OPTIONS]  the protocol's lanes side by side on one GPU, one process each
#                        (reproduce --only LANE, e.g. def sq,sq-r,sq-p bt,bt-r,bt-p), in the machine's copy of
#                        results/paper as reproduce does; each process gets XLA_PYTHON_CLIENT_MEM_FRACTION
#                        0.75 / lanes (LANE_MEM_FRACTION sets it; LANE_XLA_FLAGS adds XLA options to theirs alone);
#                        then analyze and $OUT/paper.tgz; per lane
#                        $OUT/lane-N.log. OPTIONS go to every reproduce (e.g. --set sim.impl=warp). The lanes
#                        run under CUDA MPS, started and stopped here (MPS=0: time-sliced; see mps_start)
#     lanes-ab MINUTES [-- OPTIONS]  two lane layouts in one call, MINUTES each (LANES_A, default the body groups;
#                        LANES_B, default sq, sq-r, bt, bt-r apart), both continuing the protocol; their rates side by
#                        side in $OUT/lanes-ab.md (scripts/lanes_rate.py: adopt B at >= 10 % more condition-generations
#                        per minute), each half's logs as $OUT/ab-a.tgz, ab-b.tgz; paper.tgz after the second
#     fidelity-evolve [SET...]  the fidelity evolution check: def, sq and bt (BODIES="def sq bt"), 6 runs each
#                        (RUNS=6), the original preset, population 150, generations 0 + 4 (60 s); extra
#                        --set KEY=VALUE arguments apply to all; the experiments come back as
#                        $OUT/fidelity-evolve.tgz (fid-BODY/)
#     warp-det EXP_DIR   MJX-Warp with sim.warp_deterministic: the sq bench at 3,000 and 21,000 worlds (its
#                        cost), and bench-physics warp_det:4/8 twice on EXP_DIR's genomes (bit-identical?)
#     measure SQ_EXP DEF_EXP  the figures still missing, on MJX-Warp (warp needs both carries): the sq bench at
#                        3,000 and 21,000 worlds (the baseline beside warp-det on this card), the old physics
#                        (Coulomb, rigid joints, servo at the stops) at 3,000 on Warp and JAX, warp:4/8 twice on DEF_EXP's genomes,
#                        warp:3/6 and warp:4/8 against warp:8/16 with warp:16/32 as noise floor on SQ_EXP's, and
#                        the protocol's topology groups (sq, bt: generation 0 + 1, full size) one after another
#                        against side by side in two processes (wall times in $OUT/measure.log)
#     anatomy            where the fixed cost of a batched MJX-Warp step goes (sq, 3,000 and 9,000 worlds,
#                        500 steps): bench under Warp's graph modes WARP (the default), WARP_STAGED_EX and JAX,
#                        and with tight buffers (TIGHT=CONTACTS/ROWS per world, default 8/24: ~2x the most def and sq
#                        used on the CPU, 8 random walkers x 800 steps; the runs' are 64-82/76-94), and with the
#                        episode's scan unrolled 4x against 1x (fewer loop iterations for the host); bench-anatomy's
#                        bare mjx.step (alone, and after the episode's position stage) and pure MuJoCo Warp; at
#                        3,000 worlds and 200 steps mujoco's testspeed benchmarks on the project's model and a kernel
#                        profile (traces in $OUT/anatomy-trace.tgz, their xplane.pb in anatomy-xplane.tgz); the
#                        solver iterations, contacts and rows of def and sq at 3,000 worlds over 1,000 steps (5 s).
#                        ~5-6 min on one H100 (one more on a bare machine, whose first call builds Warp's kernels)
#     warp-ab [EXP_DIR]  issue 46's one-Warp-call step (sim.warp_step = merged) against today's three calls: the bench
#                        of sq and def at 3,000 and 9,000 worlds, each way in this one call, and with EXP_DIR bench-physics
#                        on its genomes at 10 s, warp_merged:4/8 and warp:4/8 again (the run-to-run floor) against
#                        warp:4/8; scripts/evidence/warp_batch_check.py (issue 45: per-world bodies on this GPU, the body
#                        map's fields, the leg gene's fields and the body map's worlds against bodies compiled alone, by
#                        graph mode and on MJX-JAX; $OUT/warp-check.jsonl); def with body.joint_compliance = ode_rows at
#                        3,000 worlds (issue 47: its cost per step beside the default's); scripts/warp_ab_verdict.py's
#                        last line says adopt or keep (>= 5 % faster at every size and within the repeat's floor), after
#                        sq's A/B and bench-physics and again after def's. What decides most runs first. ~10 min on a
#                        bare H100 without carried compile caches
#     split-ab [EXP_DIR] sim.warp_step = "split" (the step cut where the controller acts: the kinematics once, two
#                        Warp calls) against "separate": the sq and def bench at 3,000 and 9,000 worlds each way,
#                        bench-physics of it against the run-to-run floor on EXP_DIR's genomes, and
#                        scripts/warp_ab_verdict.py --step split's last line (adopt or keep); ~4-5 min warm
#     loop-ab [EXP_DIR]  sim.warp_solver_loop = "fixed" (the solver's iterations as a fixed loop, not a CUDA graph
#                        conditional node) against "conditional" on the split step: as split-ab, the verdict by
#                        scripts/warp_ab_verdict.py --solver-loop fixed; ~4-5 min warm
#     stage2-ab          the protocol's stage 2 layout (sq-p beside bt-p, 3,000 worlds a process) against its worlds
#                        over four processes (LAYOUTS), each layout's processes under CUDA MPS timed over one window
#                        (scripts/evidence/concurrent_bench.py); summed world-steps per second in the log; ~3 min warm
#     graph-ab [EXP_DIR] sim.warp_graph = xla (XLA recording each Warp call: warp-lang graph mode JAX, the solver's
#                        fixed loop) against the default (Warp's own graphs), then with XLA's command buffers over the
#                        scan's loops too (XLA_FLAGS): sq and def bench at 3,000 and 9,000 worlds, sq's profile under
#                        the last, bench-physics warp_xla:4/8 on EXP_DIR's genomes; ~4-5 min warm
#     chunk-ab [EXP_DIR] sim.warp_step = "chunk" (a chunk of steps per Warp call, the controller and the bookkeeping as
#                        Warp kernels) against "split", the default: as split-ab, the verdict by
#                        scripts/warp_ab_verdict.py --step chunk; ~4 min warm
#     gaps               where the episode's idle GPU sits: bench-anatomy's profile of sq (3,000 worlds, 200 steps)
#                        on the split step (the default) with sim.warp_solver_loop conditional and fixed, and on the
#                        separate step (GAPS_VARIANTS="STEP:LOOP ..." instead, e.g. "chunk:conditional"), each record's gaps by neighbouring kernels and the
#                        host's events in them; traces as $OUT/gaps-trace.tgz; ~2 min warm
#     gpu-tests          scripts/evidence/warp_batch_check.py at 64 worlds (8 alone) at XLA's default optimisation
#                        (legs, morph-def, morph-bt on Warp), records in $OUT/warp-check.jsonl; then the test suite's
#                        GPU tests (pytest -m gpu: body genes on MJX-Warp, 64 worlds against each body compiled
#                        alone), at XLA's default optimisation; the 64 worlds again under CUDA MPS at a memory
#                        fraction of 0.08 (as the failed run was); ~6-7 min; the report is $OUT/gpu-tests.log (commit
#                        it under results/gpu/). SIDE=1: beside the lanes in their MPS, ONE file $OUT/gpu-tests.tgz
#     matmul-ab          sim.matmul = float32 against XLA's default (TF32 here): the sq bench at 3,000 and 9,000 worlds
#                        on MJX-JAX and on MJX-Warp, each way; ~2-3 min warm
#     warp-diag          issue 45's GPU failure taken apart, round 2: scripts/evidence/warp_batch_check.py one process
#                        per setting (the mapped worlds' zero states at 64 worlds and XLA's default optimisation, HLO
#                        dumped; 16 worlds; -O0; graph mode NONE; --record before; sim.warp_graph = xla; the three-call step; the
#                        evolution's path; MJX-JAX); records in $OUT/warp-check.jsonl, HLO in warp-hlo.tgz; ~4-5 min
#     morph-study MINUTES [-- OPTIONS]  issue 45's full-size body study (SIZE=full scripts/morph_study.sh: def-morph,
#                        def-leg, the body-frozen control) as three processes side by side under MPS, MINUTES each, in
#                        the machine's copy of results/paper-morph; $OUT/paper-morph.tgz (scripts/take_in_part.sh), logs
#     winners-eval [CONDITIONS]  the protocol's finished winners re-evaluated on MJX-Warp (8 starts each, 1e-6 rad apart),
#                        at sim.matmul default and float32 (scripts/evidence/winners_chaos.py): whether the stored
#                        distances reproduce where they were made; ONE file $OUT/winners-eval.tgz; a side job beside
#                        the lanes as resume-exp, or alone; ~5-8 min
#     paper-evaluate [CONDITIONS]  issue 44: each finished condition's winners re-run by `mjx-biped evaluate` (8
#                        starts, joint noise 1e-6 rad) on MJX-Warp, what `analyze` reports beside the stored distances,
#                        into the lanes' copy of the protocol where there is one (their paper.tgz then carries them);
#                        also ONE file $OUT/paper-evaluate.tgz (tar xzf it in the repository root after the lanes'
#                        take-ins); a side job, ~1 min each
#     resume-exp EXP_DIR MINUTES  a side job: the experiment EXP_DIR of the tree (e.g. a partial fidelity run kept in
#                        results/fidelity) continued for MINUTES beside the lanes (their MPS, a tenth of the memory);
#                        it comes back with its log as the one file $OUT/resume-exp.tgz (tar xzf it in the repo root)
#     ode-ga LIMIT_S BODY:N...  runs of the original programs' GA on this machine's CPUs (the static builds
#                        of scripts/evidence/fidelity_def_program.sh, carried xz'd in .carry/g2/ode/), one per
#                        core (scripts/evidence/ode_ga_parallel.sh); they come back as $OUT/ode-ga.tgz
#   Each job writes $OUT/JOB.log (all output) and $OUT/JOB.jsonl (bench records); reproduce also
#   $OUT/paper.tgz. A failed measurement is reported in the log and the job goes on with the next.
#   GPU_RUN_DRY=1 prints the commands instead of running them (after unpacking; tests/test_gpu_run.py);
#   GPU_RUN_CARRY (default .carry) and GPU_RUN_STASH (default /tmp/mjx_biped_gpu) move the folders.
#
# On the device tool's bare GPU machine (no network, no MuJoCo): run scripts/pack_gpu.sh here first,
# then make these calls, each within the machine's 30 s warm window of the one before (N parts: warpso.parts; `RESPLIT=1 scripts/pack_gpu.sh` first, sizing them to the tree):
#   1  carry [".carry/g1"]     command: scripts/gpu_run.sh unpack   (MuJoCo unpacked: sim.impl=jax works; warp part 1 kept)
#   2  carry [".carry/g2"]     command: scripts/gpu_run.sh unpack   (warp part 2 kept), and so on to part N-1
#   N  carry [".carry/gN"]     command: scripts/gpu_run.sh unpack   (warp.so reassembled: sim.impl=warp works)
#   +  carry [".carry/cache"]  command: scripts/gpu_run.sh JOB      (the compile caches unpacked, then the job)
# (each carry at most 23 MB beside the tree, in the tool's 64 MiB; a job that needs only MJX-JAX can run in call 1)
# A lanes call also brings back $OUT/cache.tgz (MuJoCo Warp's kernels and XLA's programs, at most 15 MiB):
# scripts/take_in_part.sh keeps it as .carry/cache/cache.tgz; unpack restores it (from whichever call carries it),
# and the next bare machine's first generation skips Warp's ~57 s of kernel builds.
# The device tool brings back at most 8 files of at most 16 MiB: a lanes call writes one log per lane, lanes.log,
# paper.tgz (in parts paper.tgz.part-00, -01, ... past 15 MiB: split_back) and cache.tgz, so 4 lanes leave room
# for one file of a job beside them (tar several into one).
# Size each call to the device time left: paper.tgz is written when the lanes end, so a call the device
# stops at its limit brings back no generations (lanes MINUTES plus ~20 s, plus ~80 s of first compiles
# on a bare machine, must end inside timeout_s and the session's device time).
# Later calls on the same warm machine need no carry. If call N finds a part missing (the machine was
# given back between the calls), it says which and stops: repeat from call 1.
#
# On a GPU machine of your own, with network: pip install -e ".[warp]" (plus jax[cuda13]), then run
# any job the same way; nothing is unpacked when .carry/ is absent.
set -euo pipefail
self=$(cd "$(dirname "$0")" && pwd)/$(basename "$0")  # lanes-ab calls lanes through it
cd "$(dirname "$0")/.."
job=${1:?usage: scripts/gpu_run.sh unpack|bench-jax|bench-warp|gen-warp|physics EXP_DIR|reproduce MINUTES|fidelity-evolve [--set K=V ...]|warp-det EXP_DIR|anatomy|warp-ab [EXP_DIR]|split-ab [EXP_DIR]|loop-ab [EXP_DIR]|gaps|graph-ab [EXP_DIR]|chunk-ab [EXP_DIR]|stage2-ab|gpu-tests|warp-diag|matmul-ab|morph-study MINUTES|ode-ga LIMIT_S BODY:N...|winners-eval [CONDITIONS]|paper-evaluate [CONDITIONS]|resume-exp EXP_DIR MINUTES}
shift
out=${OUT:-$PWD/gpu-out}
mkdir -p "$out"
stash=${GPU_RUN_STASH:-/tmp/mjx_biped_gpu}
carry=${GPU_RUN_CARRY:-.carry}
py=${PYTHON:-python3}
mkdir -p "$stash"

unxz() {  # xz -dc of stdin (Python's lzma where xz is missing)
  if command -v xz >/dev/null; then xz -dc -T0; else
    "$py" -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.stdin.buffer), sys.stdout.buffer)'; fi
}

# CUDA MPS for the lanes: without it the lane processes take turns on the GPU; with it their kernels run
# at the same time (1.58x more condition-generations per minute on one H200, results/bench/2026-12-23-mps.md).
# MPS=0 turns it off. It needs the daemon's binary and a client that can reach it: a probe process runs one
# JAX op through it first, and if that fails the daemon is stopped and the lanes run time-sliced, said so.
mps_ours=0
mps_start() {
  if [ "${MPS:-1}" = 0 ]; then echo "gpu_run: MPS=0: lanes time-sliced"; return 1; fi
  if ! command -v nvidia-cuda-mps-control >/dev/null; then
    echo "gpu_run: no nvidia-cuda-mps-control on PATH: lanes time-sliced"; return 1
  fi
  export CUDA_MPS_PIPE_DIRECTORY=$stash/mps-pipe CUDA_MPS_LOG_DIRECTORY=$stash/mps-log
  mkdir -p "$CUDA_MPS_PIPE_DIRECTORY" "$CUDA_MPS_LOG_DIRECTORY"
  if echo get_server_list | nvidia-cuda-mps-control >/dev/null 2>&1; then
    echo "gpu_run: CUDA MPS already running ($CUDA_MPS_PIPE_DIRECTORY): lanes share it"
  elif nvidia-cuda-mps-control -d; then
    mps_ours=1
  else
    echo "gpu_run: CUDA MPS could not start: lanes time-sliced"
    unset CUDA_MPS_PIPE_DIRECTORY CUDA_MPS_LOG_DIRECTORY; return 1
  fi
  if [ -z "${GPU_RUN_DRY:-}" ] && ! XLA_PYTHON_CLIENT_PREALLOCATE=false "$py" -c 'import jax, jax.numpy as jnp; assert jax.default_backend() == "gpu"; jnp.ones(8).sum().block_until_ready()' \
      > "$stash/mps-probe.log" 2>&1; then
    echo "gpu_run: CUDA MPS started but a JAX client failed through it ($stash/mps-probe.log): lanes time-sliced"
    tail -3 "$stash/mps-probe.log"; mps_stop; return 1
  fi
  echo "gpu_run: CUDA MPS on: the lanes' kernels run at the same time"
}
mps_stop() {  # only a daemon this call started (one found running belongs to whoever started it); what runs after
  # it runs without MPS either way
  if [ "$mps_ours" = 1 ]; then echo quit | nvidia-cuda-mps-control && echo "gpu_run: CUDA MPS stopped"; mps_ours=0; fi
  unset CUDA_MPS_PIPE_DIRECTORY CUDA_MPS_LOG_DIRECTORY
}

unpack() {
  local site=$stash/site
  if [ -f $carry/g1/base.tar.xz ] && [ ! -f "$site/.base" ]; then
    mkdir -p "$site" && unxz < "$carry/g1/base.tar.xz" | tar x -C "$site" && touch "$site/.base"
  fi
  # warp.so travels as xz parts warpso.xz.1..N, part K in .carry/gK (scripts/pack_gpu.sh; N in warpso.parts):
  # each call keeps the parts it brings in the stash, and the call that brings the last one reassembles them.
  local f k n=""
  for f in "$carry"/g*/warpso.xz.*; do if [ -f "$f" ]; then cp "$f" "$stash/"; fi; done
  for f in "$carry"/g*/warpso.parts; do if [ -f "$f" ]; then n=$(tr -dc 0-9 < "$f"); break; fi; done
  if [ -n "$n" ] && [ -f "$carry/g$n/warpso.xz.$n" ] && [ ! -f "$site/warp/bin/warp.so" ]; then
    for k in $(seq 1 "$n"); do
      if [ ! -f "$stash/warpso.xz.$k" ]; then
        echo "gpu_run: warp part $k is not on this machine (it was given back after that call): carry .carry/g$k" \
          "again, the carries 1 to $n in order, each call within the machine's warm window" >&2
        exit 3
      fi
    done
    # A temporary file of this process's own: two jobs started together (ode-ga beside another) both
    # reassemble, and the second rename just replaces the first's identical file.
    part=$(mktemp "$site/warp/bin/warp.so.XXXXXX")
    for k in $(seq 1 "$n"); do cat "$stash/warpso.xz.$k"; done | unxz > "$part"
    mv -f "$part" "$site/warp/bin/warp.so"
  fi
  if [ -f "$site/.base" ]; then export PYTHONPATH=$site:$PWD; else export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}; fi
  export PYTHONUNBUFFERED=1 MJX_BIPED_CACHE=${MJX_BIPED_CACHE:-$stash/cache}
  # A bare machine's first generation builds MuJoCo Warp's kernels (~57 s of its ~82 s) and XLA's programs: the
  # caches an earlier machine brought back ($OUT/cache.tgz, kept as .carry/cache/cache.tgz) start this one warm.
  # H100 and H200 are both sm_90, so Warp's kernels fit either; an XLA program built for another card is a miss.
  if [ -f "$carry/cache/cache.tgz" ] && [ ! -f "$MJX_BIPED_CACHE/.carried" ]; then
    mkdir -p "$MJX_BIPED_CACHE"
    if tar xzf "$carry/cache/cache.tgz" -C "$MJX_BIPED_CACHE"; then
      touch "$MJX_BIPED_CACHE/.carried"; echo "gpu_run: compile caches unpacked from $carry/cache/cache.tgz"
    else
      echo "gpu_run: $carry/cache/cache.tgz is not a readable archive: the caches start empty"
    fi
  fi
}

BACK_MAX_BYTES=$((15 * 1024 * 1024))  # the device tool brings a file back up to 16 MiB (caches, split archives)
split_back() {  # split_back FILE: a file past BACK_MAX_BYTES becomes FILE.part-00, -01, ... (take_in_part.sh joins
  # them), since the device tool does not bring back a file over 16 MiB (results/paper's archive grew to 19.5 MB
  # once five conditions had finished, session 25)
  local f=$1
  [ -f "$f" ] && [ "$(stat -c %s "$f")" -gt "$BACK_MAX_BYTES" ] || return 0
  rm -f "$f".part-*; split -b "$BACK_MAX_BYTES" -d -a 2 "$f" "$f.part-" && rm -f "$f" \
    && echo "gpu_run: $(basename "$f") split in $(ls "$f".part-* | wc -l) parts of at most $((BACK_MAX_BYTES >> 20)) MiB"
}
keep_cache() {  # $OUT/cache.tgz: the machine's compile caches for the next bare machine (.carry/cache/cache.tgz)
  [ -d "$MJX_BIPED_CACHE" ] || return 0
  # Warp's generated sources (.cu, .cpp) are not needed to load its built kernels (on the CPU backend all 35 modules
  # load from a cache without them, 4.8 -> 1.0 MB; 2026-12-24): left out, as is the marker of a carried cache.
  local ex=(--exclude ./.carried --exclude '*.cu' --exclude '*.cpp') size room total=0 n=0 f b picked=()
  # everything, unless it is far past what compresses into the limit (not worth a minute of the call's compressing)
  if [ "$(du -sb "$MJX_BIPED_CACHE" | cut -f1)" -le $((4 * BACK_MAX_BYTES)) ]; then
    tar czf "$out/cache.tgz" -C "$MJX_BIPED_CACHE" "${ex[@]}" .
    if [ "$(stat -c %s "$out/cache.tgz")" -le "$BACK_MAX_BYTES" ]; then
      echo "gpu_run: compile caches kept as \$OUT/cache.tgz (., $(du -h "$out/cache.tgz" | cut -f1)): save it as .carry/cache/cache.tgz"
      return 0
    fi
  fi
  # else Warp's kernels (the larger part of a first generation) and, beside them, the newest of XLA's programs that
  # fit (counted uncompressed: a compiled program compresses little; the lanes' own are the newest there)
  if [ -d "$MJX_BIPED_CACHE/warp" ]; then
    tar czf "$out/cache.tgz" -C "$MJX_BIPED_CACHE" "${ex[@]}" warp
    size=$(stat -c %s "$out/cache.tgz")
    if [ "$size" -le "$BACK_MAX_BYTES" ]; then
      room=$((BACK_MAX_BYTES - size - 65536))
      while read -r f; do
        n=$((n + 1)); b=$(stat -c %s "$MJX_BIPED_CACHE/$f")
        if [ $((total + b)) -le "$room" ]; then picked+=("$f"); total=$((total + b)); fi
      done < <(find "$MJX_BIPED_CACHE" -maxdepth 1 -type f -name '*-cache' -printf '%T@ %f\n' | sort -rn | cut -d' ' -f2-)
      [ ${#picked[@]} -eq 0 ] || tar czf "$out/cache.tgz" -C "$MJX_BIPED_CACHE" "${ex[@]}" warp "${picked[@]}"
      echo "gpu_run: compile caches kept as \$OUT/cache.tgz (warp and the newest ${#picked[@]} of $n XLA programs," \
        "$(du -h "$out/cache.tgz" | cut -f1)): save it as .carry/cache/cache.tgz"
      return 0
    fi
  fi
  rm -f "$out/cache.tgz"; echo "gpu_run: compile caches over $((BACK_MAX_BYTES >> 20)) MiB compressed: not kept" \
    "(Warp's kernels: $(du -sh "$MJX_BIPED_CACHE/warp" 2>/dev/null | cut -f1), of them sources" \
    "$(find "$MJX_BIPED_CACHE/warp" \( -name '*.cu' -o -name '*.cpp' \) -print0 2>/dev/null | du -ch --files0-from=- 2>/dev/null | tail -1 | cut -f1))"
}

mb() {  # one measurement: a failure is logged and the job goes on
  if [ -n "${GPU_RUN_DRY:-}" ]; then echo "mjx-biped $*"; return; fi
  "$py" -m mjx_biped.cli "$@" || echo "gpu_run: FAILED (exit $?): mjx-biped $*"
}
big=(3000 21000); small=3000; steps=500; life=10

bench() {  # bench IMPL: the issue's bench table for one implementation
  local impl=$1 rec=$out/$job.jsonl
  if [ "$impl" = jax ]; then
    for st in fused separate; do
      mb bench --bodies sq --batches "${big[@]}" --steps "$steps" --no-native --set sim.impl=jax --set sim.step=$st --out "$rec"
    done
    # the cost of the ODE contact and joint models: the old physics at 3,000 worlds
    mb bench --bodies sq def --batches "$small" --steps "$steps" --no-native --set sim.impl=jax \
      --set sim.friction_model=coulomb --set body.joint_compliance=rigid --out "$rec"
  else
    mb bench --bodies sq --batches "${big[@]}" --steps "$steps" --no-native --set sim.impl=warp --out "$rec"
  fi
  mb bench --bodies def --batches "$small" --steps "$steps" --no-native --set sim.impl="$impl" --out "$rec"
}

generations() {  # generations IMPL: full-size generation pairs (generation 0, then 1 with elites kept)
  local impl=$1
  rm -rf "$stash/sq-$impl"
  mb evolve configs/sq.toml --out "$stash/sq-$impl" --set ga.generations=1 --set sim.impl="$impl"
  if [ "$impl" = jax ]; then
    for re in false true; do
      rm -rf "$stash/def-$impl-re$re"
      mb evolve configs/def.toml --out "$stash/def-$impl-re$re" --set ga.generations=1 \
        --set ga.reevaluate_elites=$re --set sim.impl="$impl"
    done
  fi
}

# ab_bench REC BODY KEY BASELINE CANDIDATE [--set K=V ...]: BODY's bench at 3,000 and 9,000 worlds on MJX-Warp with
# KEY = BASELINE, then CANDIDATE (the --set options held fixed for both); step_ab REC BODY CANDIDATE: that for
# sim.warp_step against separate. step_physics REC EXP_DIR CANDIDATE [REFERENCE]: bench-physics of
# warp_CANDIDATE:4/8 and a REFERENCE repeat (the run-to-run floor; default warp:4/8) against REFERENCE on EXP_DIR's
# genomes (none without EXP_DIR). ab_verdict REC OPTION...: scripts/warp_ab_verdict.py's lines (--step CANDIDATE or
# --solver-loop fixed), the last "adopt KEY = CANDIDATE" or "keep KEY = BASELINE".
ab_bench() {
  local rec=$1 body=$2 key=$3 base=$4 cand=$5 v; shift 5
  for v in "$base" "$cand"; do
    mb bench --bodies "$body" --batches 3000 9000 --steps "$steps" --no-native --set sim.impl=warp "$@" --set "$key=$v" \
      --out "$rec"
  done
}
step_ab() { ab_bench "$1" "$2" sim.warp_step separate "$3"; }
step_physics() {
  local ref=${4:-warp:4/8}
  [ -z "$2" ] || mb bench-physics "$2" --top 20 --lifetime "$life" --settings "warp_$3:4/8" "$ref" --reference "$ref" \
    --out "$1"
}
paper_files() {  # paper_files DIR CONDITIONS TGZ: the conditions' evaluate records in DIR as results/paper/... in TGZ
  (cd "$1" && shopt -s nullglob && local files=() c \
    && for c in ${2//,/ }; do files+=("$c"/run_*/fall_rate.json "$c"/fall_rates.jso[n]); done \
    && tar czf "$3" --transform "s,^,results/paper/," "${files[@]}")
}
ab_verdict() { [ -n "${GPU_RUN_DRY:-}" ] || "$py" scripts/warp_ab_verdict.py "$@" || true; }
step_verdict() { ab_verdict "$1" --step "$2"; }

# check CASES -- MODES: a part of scripts/evidence/warp_batch_check.py (per-world bodies against bodies compiled
# alone), its records appended to $OUT/warp-check.jsonl; CHECK_SIZE its --worlds/--alone (default 16 worlds, 2
# alone), MJX_BIPED_TEST_FULL_OPT=1 in the environment XLA's default optimisation instead of the tests' -O0, CHECK_XLA
# flags added to XLA_FLAGS (e.g. an HLO dump).
check() {
  local cases=() modes=(); while [ "$1" != -- ]; do cases+=("$1"); shift; done; shift; modes=("$@")
  local cmd=(scripts/evidence/warp_batch_check.py ${CHECK_SIZE:---worlds 16 --alone 2} ${CHECK_SET:-} --cases "${cases[@]}" --modes "${modes[@]}")
  if [ -n "${GPU_RUN_DRY:-}" ]; then
    echo "${CHECK_XLA:+CHECK_XLA='$CHECK_XLA' }${XLA_PYTHON_CLIENT_MEM_FRACTION:+XLA_PYTHON_CLIENT_MEM_FRACTION=$XLA_PYTHON_CLIENT_MEM_FRACTION }${MJX_BIPED_TEST_FULL_OPT:+MJX_BIPED_TEST_FULL_OPT=1 }python ${cmd[*]}"
  else XLA_FLAGS="${XLA_FLAGS:-}${CHECK_XLA:+ $CHECK_XLA}" "$py" "${cmd[@]}" --out "$out/warp-check.jsonl" \
    || echo "gpu_run: FAILED (exit $?): warp_batch_check.py"; fi
}

unpack
# The protocol's compile caches go back to the next machine (keep_cache, under the tool's file limit), but a
# measurement job's programs crowd them out (session 24: 49 MB, so only Warp's kernels went back): those jobs keep
# their XLA programs apart and share Warp's kernels.
case "$job" in
  lanes|lanes-ab|reproduce|morph-study|resume-exp|unpack|cache) ;;
  *) export WARP_CACHE_PATH=${WARP_CACHE_PATH:-$MJX_BIPED_CACHE/warp} MJX_BIPED_CACHE=$stash/cache-measure
     [ -z "${GPU_RUN_DRY:-}" ] || echo "gpu_run: XLA's cache for this job: $MJX_BIPED_CACHE (Warp's: $WARP_CACHE_PATH)" >&2 ;;
esac
case "$job" in
  unpack) ls -la "$stash" ;;
  cache) keep_cache ;;
  bench-jax)
    { [ -n "${GPU_RUN_DRY:-}" ] || "$py" -c 'import jax, mujoco; print("devices", jax.devices(), "jax", jax.__version__, "mujoco", mujoco.__version__)'
      nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || true
      bench jax; generations jax; } 2>&1 | tee "$out/$job.log" ;;
  bench-warp)
    { bench warp
      mb bench-physics "$stash/sq-jax" --top 20 --lifetime "$life" --settings warp:4/8 --reference warp:4/8 --out "$out/$job.jsonl"
      mb bench-physics "$stash/sq-jax" --top 20 --lifetime "$life" --settings warp:4/8 3/6 4/8 --reference 8/16 --floor 16/32 --out "$out/$job.jsonl"
    } 2>&1 | tee "$out/$job.log" ;;
  gen-warp) generations warp 2>&1 | tee "$out/$job.log" ;;
  physics)
    exp=${1:?usage: scripts/gpu_run.sh physics EXP_DIR}
    { mb bench-physics "$exp" --top 20 --lifetime "$life" --settings 3/6 warp:4/8 4/8 --reference 8/16 --floor 16/32 --out "$out/$job.jsonl"
    } 2>&1 | tee "$out/$job.log" ;;
  reproduce)
    # The protocol continues in the machine's own copy ($stash/paper, made from the tree's results/paper on
    # the first call): a later call on the same warm machine goes on from there, whatever the tree it carries.
    work=${PAPER_DIR:-$stash/paper}
    if [ -n "${GPU_RUN_DRY:-}" ]; then echo "PAPER_DIR=$work scripts/reproduce_part.sh $*"; exit 0; fi
    [ -d "$work" ] || cp -a results/paper "$work"
    { PAPER_DIR=$work MJX_BIPED="$py -m mjx_biped.cli" scripts/reproduce_part.sh \
        "${1:?usage: scripts/gpu_run.sh reproduce MINUTES}" "${@:2}"; split_back "$out/paper.tgz"; } 2>&1 | tee "$out/$job.log" ;;
  lanes)
    minutes=${1:?usage: scripts/gpu_run.sh lanes MINUTES LANE... [-- OPTIONS]}; shift
    lanes=(); while [ $# -gt 0 ] && [ "$1" != -- ]; do lanes+=("$1"); shift; done
    [ "${1:-}" != -- ] || shift
    [ ${#lanes[@]} -gt 0 ] || { echo "gpu_run: lanes: name at least one lane, e.g. def sq,sq-r,sq-p" >&2; exit 2; }
    work=${PAPER_DIR:-$stash/paper}
    frac=${LANE_MEM_FRACTION:-$(awk "BEGIN { printf \"%.3f\", 0.75 / ${#lanes[@]} }")}
    # LANE_XLA_FLAGS: XLA options for the lane processes alone (e.g. graph-ab's command buffers over loops, beside
    # --set sim.warp_graph=xla); XLA reads them when a process's backend starts, and its compile cache keys on them
    [ -z "${LANE_XLA_FLAGS:-}" ] || export XLA_FLAGS="${XLA_FLAGS:+$XLA_FLAGS }$LANE_XLA_FLAGS"
    if [ -n "${GPU_RUN_DRY:-}" ]; then
      mps_start || true
      for lane in "${lanes[@]}"; do
        echo "${LANE_XLA_FLAGS:+XLA_FLAGS='$XLA_FLAGS' }XLA_PYTHON_CLIENT_MEM_FRACTION=$frac mjx-biped reproduce --out $work --resume --only $lane --max-minutes $minutes $*"
      done; mps_stop; exit 0
    fi
    [ -d "$work" ] || cp -a results/paper "$work"
    {
      mps_start || true
      pids=(); i=0
      for lane in "${lanes[@]}"; do
        XLA_PYTHON_CLIENT_MEM_FRACTION=$frac "$py" -m mjx_biped.cli reproduce --out "$work" --resume --only "$lane" \
          --max-minutes "$minutes" "$@" > "$out/lane-$i.log" 2>&1 &
        pids+=($!); i=$((i + 1))
      done
      i=0
      for pid in "${pids[@]}"; do rc=0; wait "$pid" || rc=$?; echo "gpu_run: lane ${lanes[$i]}: exit $rc"; i=$((i + 1)); done
      mps_stop
      "$py" -m mjx_biped.cli analyze "$work" || echo "gpu_run: FAILED: analyze"
      # What a bare machine's first generation rebuilds (~80 s): the caches travel to the next one (keep_cache)
      du -sh "$MJX_BIPED_CACHE" 2>/dev/null | sed 's/^/gpu_run: cache size /' || true
      tar czf "$out/paper.tgz" -C "$(dirname "$work")" --transform "s,^$(basename "$work"),results/paper," "$(basename "$work")"
      split_back "$out/paper.tgz"
      keep_cache || echo "gpu_run: compile caches not kept (the protocol part above is)"
    } 2>&1 | tee "$out/$job.log" ;;
  lanes-ab)
    # Two lane layouts one after the other on this card, MINUTES each, both going on with the protocol: A (default
    # the body groups, 2 lanes) then B (default sq and sq-r, bt and bt-r apart, 4 lanes; each -p condition beside its
    # source); each half's logs in $OUT/ab-a.tgz, ab-b.tgz, their rates set side by side in $OUT/lanes-ab.md
    # (scripts/lanes_rate.py). B's first generation builds its new shapes (a minute of its half).
    minutes=${1:?usage: scripts/gpu_run.sh lanes-ab MINUTES [-- OPTIONS]}; shift
    [ "${1:-}" != -- ] || shift
    read -r -a lanes_a <<< "${LANES_A:-sq,sq-r,sq-p bt,bt-r,bt-p}"
    read -r -a lanes_b <<< "${LANES_B:-sq,sq-p sq-r bt,bt-p bt-r}"
    for half in a b; do
      if [ $half = a ]; then set_lanes=("${lanes_a[@]}"); else set_lanes=("${lanes_b[@]}"); fi
      OUT=$out LANE_MEM_FRACTION= "$self" lanes "$minutes" "${set_lanes[@]}" -- "$@" || echo "gpu_run: lanes-ab: half $half failed"
      mkdir -p "$out/ab-$half"; mv "$out"/lane-*.log "$out/lanes.log" "$out/ab-$half/" 2>/dev/null || true
    done
    "$py" scripts/lanes_rate.py "$out/ab-a" "$out/ab-b" > "$out/lanes-ab.md" || echo "gpu_run: lanes-ab: no rates"
    cat "$out/lanes-ab.md" 2>/dev/null || true
    for half in a b; do tar czf "$out/ab-$half.tgz" -C "$out" "ab-$half" && rm -rf "${out:?}/ab-$half"; done ;;
  fidelity-evolve)
    bodies=(${BODIES:-def sq bt})
    { for body in "${bodies[@]}"; do
        rm -rf "$stash/fid-$body"
        mb evolve "configs/$body.toml" --out "$stash/fid-$body" --runs "${RUNS:-6}" --set ga.preset=original \
          --set ga.generations=4 "$@"
      done
      [ -n "${GPU_RUN_DRY:-}" ] || tar czf "$out/$job.tgz" -C "$stash" "${bodies[@]/#/fid-}"
    } 2>&1 | tee "$out/$job.log" ;;
  warp-det)
    exp=${1:?usage: scripts/gpu_run.sh warp-det EXP_DIR}
    { mb bench --bodies sq --batches "${big[@]}" --steps "$steps" --no-native --set sim.impl=warp \
        --set sim.warp_deterministic=true --out "$out/$job.jsonl"
      mb bench-physics "$exp" --top 20 --lifetime "$life" --settings warp_det:4/8 --reference warp_det:4/8 --out "$out/$job.jsonl"
    } 2>&1 | tee "$out/$job.log" ;;
  measure)
    sqx=${1:?usage: scripts/gpu_run.sh measure SQ_EXP DEF_EXP}; defx=${2:?usage: scripts/gpu_run.sh measure SQ_EXP DEF_EXP}
    rec=$out/$job.jsonl
    {
      mb bench --bodies sq --batches "${big[@]}" --steps "$steps" --no-native --set sim.impl=warp --out "$rec"
      for impl in warp jax; do
        mb bench --bodies sq def --batches "$small" --steps "$steps" --no-native --set sim.impl=$impl \
          --set sim.friction_model=coulomb --set body.joint_compliance=rigid --set controller.at_stop=servo --out "$rec"
      done
      mb bench-physics "$defx" --top 20 --lifetime "$life" --settings warp:4/8 --reference warp:4/8 --out "$rec"
      mb bench-physics "$sqx" --top 20 --lifetime "$life" --settings warp:3/6 warp:4/8 --reference warp:8/16 \
        --floor warp:16/32 --out "$rec"
      if [ -z "${GPU_RUN_DRY:-}" ]; then
        groups() { for b in sq bt; do rm -rf "$stash/grp-$1-$b"; done; }
        groups seq; t0=$(date +%s.%N)
        for b in sq bt; do mb evolve "configs/$b.toml" --out "$stash/grp-seq-$b" --set ga.generations=1 --set sim.impl=warp; done
        t1=$(date +%s.%N)
        groups par
        # Each process would preallocate 75 % of the GPU's memory; the second then runs out of it.
        for b in sq bt; do XLA_PYTHON_CLIENT_MEM_FRACTION=0.45 \
          mb evolve "configs/$b.toml" --out "$stash/grp-par-$b" --set ga.generations=1 --set sim.impl=warp & done
        wait; t2=$(date +%s.%N)
        echo "gpu_run: topology groups sq + bt (20 x 150, generation 0 + 1, warp): one after another" \
          "$("$py" -c "print(round($t1 - $t0, 1))") s, side by side $("$py" -c "print(round($t2 - $t1, 1))") s"
      fi
    } 2>&1 | tee "$out/$job.log" ;;
  anatomy)
    rec=$out/$job.jsonl; ab=(3000 9000); w=(--set sim.impl=warp)
    trace=$stash/anatomy-trace
    { mb bench --bodies sq --batches "${ab[@]}" --steps "$steps" --no-native "${w[@]}" \
        --warp-graph WARP WARP_STAGED_EX JAX --out "$rec"
      mb bench --bodies sq --batches "${ab[@]}" --steps "$steps" --no-native "${w[@]}" --warp-capacity "${TIGHT:-8/24}" --out "$rec"
      mb bench --bodies sq --batches "${ab[@]}" --steps "$steps" --no-native "${w[@]}" --unroll 1 4 --out "$rec"
      mb bench-anatomy --parts bare position warp --bodies sq --batches "${ab[@]}" --steps "$steps" "${w[@]}" --out "$rec"
      [ -n "${GPU_RUN_DRY:-}" ] || rm -rf "$trace"
      mb bench-anatomy --parts testspeed profile --bodies sq --batches 3000 --steps 200 "${w[@]}" --trace-dir "$trace" \
        --out "$rec"
      mb bench-anatomy --parts census --bodies def sq --batches 3000 --steps 1000 "${w[@]}" --out "$rec"
      # the traces' JSON (what parse_trace reads) and their xplane.pb apart: a large xplane cannot cost the JSON
      [ -n "${GPU_RUN_DRY:-}" ] || [ ! -d "$trace" ] || {
        (cd "$stash" && find anatomy-trace -name '*.json.gz' | tar czf "$out/anatomy-trace.tgz" -T -
         find anatomy-trace -name '*.xplane.pb' | tar czf "$out/anatomy-xplane.tgz" -T -); ls -la "$out"; }
    } 2>&1 | tee "$out/$job.log" ;;
  split-ab)
    # sim.warp_step = "split" (MuJoCo Warp's step cut where the controller acts: its kinematics once, two Warp calls
    # per step; bit-identical to today's three on Warp's CPU backend) against today's "separate": sq's bench at
    # 3,000 and 9,000 worlds each way, bench-physics of warp_split:4/8 and a warp:4/8 repeat against warp:4/8 on
    # EXP_DIR's genomes, the verdict, def's bench each way, the verdict again (its last line: adopt or keep).
    rec=$out/$job.jsonl
    { step_ab "$rec" sq split; step_physics "$rec" "${1:-}" split; step_verdict "$rec" split
      step_ab "$rec" def split; step_verdict "$rec" split
    } 2>&1 | tee "$out/$job.log" ;;
  chunk-ab)
    # sim.warp_step = "chunk" (a chunk of split steps in ONE Warp call, the controller, slip force and bookkeeping as
    # Warp kernels: physics.warp_control; on Warp's CPU backend 1e-9 from split over 10 steps) against "split", the
    # default, both at sim.matmul = float32 (the kernels' precision; split's XLA products are TF32 by default): sq's
    # bench at 3,000 and 9,000 worlds each way, bench-physics of warp_chunk:4/8 and a warp_split32:4/8 repeat against
    # warp_split32:4/8 on EXP_DIR's genomes, the verdict, def's bench each way, the verdict again.
    # 2,000 steps a run (not 500): a Warp graph captured again when XLA hands the call new buffers costs a chunk's
    # capture (~6,000 launches) per run, which a short run would count as per-step time (the evolution's program
    # runs 12,000 steps a call). Each bench line and record says how often the Warp calls' Python bodies ran per timed
    # run (warp_host_runs: graph captures here, 0 once every call replays) and their host time: a chunk captured
    # again on every call shows as steps/chunk_steps runs; a fixed few a run the verdict spreads over a generation's
    # 12,000 steps, as the evolution pays them (warp_ab_verdict.generation_latency).
    # sq's times first: where chunk is not 5 % faster at every size (warp_ab_verdict.py --speed), bench-physics and
    # def are not run (~2 of ~4 minutes; CHUNK_AB_ALL=1 runs them anyway).
    rec=$out/$job.jsonl; steps=${AB_STEPS:-2000}
    { ab_bench "$rec" sq sim.warp_step split chunk --set sim.matmul=float32
      if [ -n "${GPU_RUN_DRY:-}${CHUNK_AB_ALL:-}" ] || "$py" scripts/warp_ab_verdict.py "$rec" --step chunk --speed; then
        step_physics "$rec" "${1:-}" chunk warp_split32:4/8; step_verdict "$rec" chunk
        ab_bench "$rec" def sim.warp_step split chunk --set sim.matmul=float32; step_verdict "$rec" chunk
      else echo "gpu_run: chunk-ab: bench-physics and def not run (sq's chunk step not faster; CHUNK_AB_ALL=1 runs them)"
      fi
    } 2>&1 | tee "$out/$job.log" ;;
  loop-ab)
    # sim.warp_solver_loop = "fixed" (MuJoCo Warp's solver iterations as a fixed loop, converged worlds skipping;
    # bit-identical on Warp's CPU backend) against "conditional" (a CUDA graph conditional node, whose body's start
    # idles the GPU ~0.11 ms per episode step: the gaps job, 2026-12-25), both on the split step: sq's bench at 3,000
    # and 9,000 worlds each way, bench-physics of warp_split_fixed:4/8 and a warp_split:4/8 repeat against
    # warp_split:4/8 on EXP_DIR's genomes, the verdict, def's bench each way, the verdict again (its last line).
    rec=$out/$job.jsonl
    loop=(sim.warp_solver_loop conditional fixed --set sim.warp_step=split)
    { ab_bench "$rec" sq "${loop[@]}"; step_physics "$rec" "${1:-}" split_fixed warp_split:4/8
      ab_verdict "$rec" --solver-loop fixed
      ab_bench "$rec" def "${loop[@]}"; ab_verdict "$rec" --solver-loop fixed
    } 2>&1 | tee "$out/$job.log" ;;
  stage2-ab)
    # issue 44's stage 2 runs sq-p beside bt-p, one condition of 3,000 worlds per process, where a step's fixed cost
    # dominates: LAYOUTS (default the stage as it runs, then its worlds over four processes) each started together
    # under CUDA MPS and timed over one shared window (scripts/evidence/concurrent_bench.py's barrier); records in
    # $OUT/stage2-ab.jsonl, each layout's summed world-steps per second at the log's end. ~3 min warm.
    rec=$out/$job.jsonl; cb=scripts/evidence/concurrent_bench.py
    { mps_start || true
      for layout in ${LAYOUTS:-sq:3000,bt:3000 sq:1500,sq:1500,bt:1500,bt:1500}; do
        IFS=, read -ra procs <<< "$layout"; n=${#procs[@]}; i=0
        [ -n "${GPU_RUN_DRY:-}" ] || rm -rf "$stash/barrier-$layout"  # a warm machine's earlier call left its marks
        frac=$("$py" -c "print(round(0.8 / $n, 3))")
        for p in "${procs[@]}"; do
          cmd=("$cb" --layout "$layout" --body "${p%%:*}" --worlds "${p#*:}" --steps "${STEPS:-12000}" --repeats 2
               --barrier "$stash/barrier-$layout" --n "$n" --id "$i" --set sim.impl=warp --out "$rec")
          if [ -n "${GPU_RUN_DRY:-}" ]; then echo "XLA_PYTHON_CLIENT_MEM_FRACTION=$frac python ${cmd[*]}"
          else XLA_PYTHON_CLIENT_MEM_FRACTION=$frac "$py" "${cmd[@]}" & fi
          i=$((i + 1))
        done
        wait
      done
      mps_stop
      [ -n "${GPU_RUN_DRY:-}" ] || [ ! -f "$rec" ] || "$py" "$cb" --summarize "$rec"
    } 2>&1 | tee "$out/$job.log" ;;
  gaps)
    # issue 46: where the episode's idle GPU sits (anatomy's profile of sq at 3,000 worlds, 200 steps: the gaps by
    # neighbouring kernels and the host's events in them): the default split step, with the solver's fixed loop, and the
    # three-call step before it;
    # the traces' JSON as $OUT/gaps-trace.tgz (scripts/parse_trace.py re-reads it). ~2 min on a warm machine.
    rec=$out/$job.jsonl; trace=$stash/gaps-trace
    { [ -n "${GPU_RUN_DRY:-}" ] || rm -rf "$trace"
      for v in ${GAPS_VARIANTS:-split:conditional split:fixed separate:conditional}; do
        mb bench-anatomy --parts profile --bodies sq --batches 3000 --steps 200 --set sim.impl=warp \
          --set sim.warp_step=${v%%:*} --set sim.warp_solver_loop=${v#*:} --trace-dir "$trace/${v/:/-}" --out "$rec"
      done
      [ -n "${GPU_RUN_DRY:-}" ] || [ ! -d "$trace" ] \
        || (cd "$stash" && find gaps-trace -name '*.json.gz' | tar czf "$out/gaps-trace.tgz" -T -)
    } 2>&1 | tee "$out/$job.log" ;;
  graph-ab)
    # issue 46: XLA, not Warp, capturing each Warp call (warp-lang's graph mode JAX: the call is a node XLA's command
    # buffers may record, where Warp's own graph is not), so the host need not run two Python callbacks and the XLA
    # work between them every step. MuJoCo Warp's conditional solver loop cannot be a child graph
    # (CUDA_ERROR_NOT_SUPPORTED: the anatomy's graph-mode line), so with the fixed loop. A risk: MuJoCo Warp allocates
    # 40 arrays in each step (results/cpu/2026-12-25-warp-step-allocations.txt), and a graph holding memory nodes may
    # not be a child node either; then the xla lines fail in ~2 min and say so. sq, then def, at 3,000 and
    # 9,000 worlds: the default (split, conditional, Warp's graphs), split + fixed under XLA's graphs, and the same with
    # XLA's command buffers also taking the scan's while loops and conditionals; then the profile of sq at 3,000
    # worlds under the last (its gaps against the gaps job's), and with EXP_DIR bench-physics of warp_xla:4/8 and
    # a warp_split:4/8 repeat against warp_split:4/8 on its genomes (under the loops' flags). ~4-5 min warm.
    rec=$out/$job.jsonl; x=(--set sim.impl=warp --set sim.warp_step=split); xla=(--set sim.warp_graph=xla --set sim.warp_solver_loop=fixed)
    loops="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1"
    with_loops() {  # mb with XLA's command buffers over the loops too (XLA reads XLA_FLAGS when its backend starts)
      if [ -n "${GPU_RUN_DRY:-}" ]; then echo "XLA_FLAGS=$loops mjx-biped $*"; return; fi
      XLA_FLAGS="${XLA_FLAGS:+$XLA_FLAGS }$loops" mb "$@"
    }
    { for body in sq def; do
        b=(bench --bodies "$body" --batches 3000 9000 --steps "$steps" --no-native "${x[@]}" --out "$rec")
        mb "${b[@]}"; mb "${b[@]}" "${xla[@]}"; with_loops "${b[@]}" "${xla[@]}"
      done
      with_loops bench-anatomy --parts profile --bodies sq --batches 3000 --steps 200 "${x[@]}" "${xla[@]}" --out "$rec"
      [ -z "${1:-}" ] || with_loops bench-physics "$1" --top 20 --lifetime "$life" --settings warp_xla:4/8 warp_split:4/8 \
        --reference warp_split:4/8 --out "$rec"
      ab_verdict "$rec" --graph xla; ab_verdict "$rec" --graph xla-loops  # the last line: with the loops' flags
    } 2>&1 | tee "$out/$job.log" ;;
  warp-ab)
    # In the order of what decides most, as a bare machine without carried compile caches may reach its limit
    # first (each program ~20 s to build there, Warp's kernels ~1 min): sq's A/B (the protocol's critical path),
    # the per-world bodies' first cases (the protocol's leg fields; the body map by graph mode and on MJX-JAX),
    # bench-physics and the verdict, then def's A/B, ode_rows' cost and the remaining check cases.
    rec=$out/$job.jsonl; w=(--set sim.impl=warp)
    { step_ab "$rec" sq merged
      check fields-def fields-bt legs morph-def -- warp
      check morph-def -- warp:NONE jax
      step_physics "$rec" "${1:-}" merged; step_verdict "$rec" merged
      step_ab "$rec" def merged
      # issue 47: what ode_rows (every hinge's five soft rows in the solver) costs per step on MJX-Warp, beside def above
      mb bench --bodies def --batches 3000 --steps "$steps" --no-native "${w[@]}" --set body.joint_compliance=ode_rows --out "$rec"
      step_verdict "$rec" merged
      check morph-bt -- warp warp:NONE jax
      check legs -- warp:NONE jax
      check legs morph-def morph-bt -- warp:WARP_STAGED_EX
    } 2>&1 | tee "$out/$job.log" ;;
  gpu-tests)
    # First the failed GPU test's setting (2026-12-24: 64 worlds, XLA's default optimisation), since session 26 with
    # each step's qpos stacked from the loop's carry (make_trajectories' default, the zero states' cure:
    # results/gpu/2026-12-25-h100-s26/): the protocol's leg fields, then def's and bt's body maps; then the tests.
    # SIDE=1: a side job beside the lanes, started after them in the same call (`(sleep 40; SIDE=1 scripts/gpu_run.sh
    # gpu-tests > /dev/null 2>&1) & scripts/gpu_run.sh lanes ...; wait`): everything in the lanes' CUDA MPS at
    # SIDE_MEM_FRACTION of the memory (default 0.1), so the MPS repeat at the end is the whole job and is left out;
    # its files come back as ONE file, $OUT/gpu-tests.tgz (gpu-tests.log, warp-check.jsonl), beside the lanes' six.
    final=$out
    if [ -n "${SIDE:-}" ]; then
      [ -d "$stash/mps-pipe" ] && export CUDA_MPS_PIPE_DIRECTORY=$stash/mps-pipe CUDA_MPS_LOG_DIRECTORY=$stash/mps-log
      export XLA_PYTHON_CLIENT_MEM_FRACTION=${SIDE_MEM_FRACTION:-0.1}
      out=$stash/$job; mkdir -p "$out"
    fi
    { CHECK_SIZE="--worlds 64 --alone 8" MJX_BIPED_TEST_FULL_OPT=1 check legs morph-def morph-bt -- warp
      if [ -n "${GPU_RUN_DRY:-}" ]; then
        echo "${XLA_PYTHON_CLIENT_MEM_FRACTION:+XLA_PYTHON_CLIENT_MEM_FRACTION=$XLA_PYTHON_CLIENT_MEM_FRACTION }pytest -m gpu -s -v -p no:cacheprovider tests/test_warp.py"
      else MJX_BIPED_TEST_FULL_OPT=1 "$py" -m pytest -m gpu -s -v -p no:cacheprovider tests/test_warp.py \
        || echo "gpu_run: FAILED (exit $?): pytest -m gpu"; fi
      # The failed run was under CUDA MPS (beside the lanes) at a memory fraction of 0.08: the 64 worlds again so
      if [ -z "${SIDE:-}" ] && { [ -n "${GPU_RUN_DRY:-}" ] || mps_start; }; then
        CHECK_SIZE="--worlds 64 --alone 8" XLA_PYTHON_CLIENT_MEM_FRACTION=0.08 MJX_BIPED_TEST_FULL_OPT=1 \
          check legs morph-def -- warp
        mps_stop
      fi
    } 2>&1 | tee "$out/$job.log"
    if [ -n "${SIDE:-}" ]; then
      if [ -n "${GPU_RUN_DRY:-}" ]; then echo "tar czf $final/$job.tgz -C $out ."
      else tar czf "$final/$job.tgz" -C "$out" .; fi
    fi ;;
  matmul-ab)
    # sim.matmul: what full float32 matrix products cost against XLA's default (TF32 on this card): sq at 3,000 and
    # 9,000 worlds on MJX-JAX (the physics' products) and on MJX-Warp (only the controller's), each way. ~2-3 min warm.
    rec=$out/$job.jsonl
    { for impl in jax warp; do
        for v in default float32; do
          mb bench --bodies sq --batches 3000 9000 --steps "$steps" --no-native --set sim.impl=$impl --set sim.matmul=$v \
            --out "$rec"
        done
      done
    } 2>&1 | tee "$out/$job.log" ;;
  warp-diag)
    # Issue 45's GPU failure, round 2. Round 1 (session 25, results/gpu/2026-12-25-h100-s25/): warp-lang's "unknown
    # stream" is cured by keeping the streams Warp did not create registered (backend.keep_external_streams, now
    # always); the mapped worlds' all-zero states from step 1 stay at 64 worlds and XLA's default optimisation, in the
    # trajectories program only (the evolution's own path, fitness-def, agreed to 2.3e-6). One process per line, each
    # case once: that setting as it is, with XLA's optimised programs dumped; 16 worlds; -O0 (dumped too); Warp's graph
    # mode NONE (no graph replay); each step's qpos stacked from the state it starts from (--record before); XLA
    # recording the Warp calls (sim.warp_graph = xla, the fixed loop); the three-call step; the evolution's path;
    # MJX-JAX at full float32. The trajectories programs' HLO as $OUT/warp-hlo.tgz. ~4-5 min. (Session 26, one H100,
    # results/gpu/2026-12-25-h100-s26/: only --record before cured the zeros, since then make_trajectories' default;
    # the other lines name --record after, the setting they took apart.)
    w64="--worlds 64 --alone 2"; hlo=$stash/warp-hlo; dump="--xla_dump_to=$hlo/NAME --xla_dump_hlo_module_re=.*trajectories.*"
    after="--record after"
    [ -n "${GPU_RUN_DRY:-}" ] || rm -rf "$hlo"
    { CHECK_SIZE=$w64 CHECK_SET=$after CHECK_XLA=${dump/NAME/full-64} MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- warp
      CHECK_SIZE="--worlds 16 --alone 2" CHECK_SET=$after MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- warp
      CHECK_SIZE=$w64 CHECK_SET=$after CHECK_XLA=${dump/NAME/O0-64} check morph-def -- warp
      CHECK_SIZE=$w64 CHECK_SET=$after MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- warp:NONE
      CHECK_SIZE=$w64 CHECK_SET="--record before" MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- warp
      CHECK_SIZE=$w64 CHECK_SET="$after --set sim.warp_graph=xla --set sim.warp_solver_loop=fixed" \
        MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- warp
      CHECK_SIZE=$w64 CHECK_SET="$after --set sim.warp_step=separate" MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- warp
      CHECK_SIZE="--worlds 64 --alone 4" CHECK_SET="--set sim.lifetime=0.25" MJX_BIPED_TEST_FULL_OPT=1 \
        check fitness-def -- warp
      CHECK_SIZE=$w64 CHECK_SET=$after MJX_BIPED_TEST_FULL_OPT=1 check morph-def -- jax@highest
      # each dump's FFI calls: their outputs aliased to operands or not, and where the scans' stacked outputs come from
      [ -n "${GPU_RUN_DRY:-}" ] || [ ! -d "$hlo" ] \
        || { find "$hlo" -name '*after_optimizations.txt' -exec "$py" scripts/evidence/hlo_aliasing.py {} +
             (cd "$stash" && find warp-hlo -name '*after_optimizations.txt' | tar czf "$out/warp-hlo.tgz" -T -); }
    } 2>&1 | tee "$out/$job.log" ;;
  ode-ga)
    limit=${1:?usage: scripts/gpu_run.sh ode-ga LIMIT_S BODY:N ...}; shift
    if [ -n "${GPU_RUN_DRY:-}" ]; then echo "scripts/evidence/ode_ga_parallel.sh $stash/ode $out/ode $limit $*"; exit 0; fi
    mkdir -p "$stash/ode"
    for f in "$carry"/g2/ode/*.xz; do unxz < "$f" > "$stash/ode/$(basename "$f" .xz)"; chmod +x "$stash/ode/$(basename "$f" .xz)"; done
    scripts/evidence/ode_ga_parallel.sh "$stash/ode" "$out/ode" "$limit" "$@" 2>&1 | tee "$out/$job.log"
    tar czf "$out/$job.tgz" -C "$out" ode && rm -rf "$out/ode" ;;
  morph-study)
    # Issue 45's full-size study (scripts/morph_study.sh, SIZE=full: def-morph, def-leg and the body-frozen control,
    # 20 x 150 x 500 x 60 s each) as three processes side by side under CUDA MPS, MINUTES each, in the machine's copy
    # of results/paper-morph (kept for the next warm call; resumed from the tree's own where there is one); each
    # process's log as $OUT/NAME.log; then $OUT/paper-morph.tgz (as results/paper-morph: scripts/take_in_part.sh
    # takes it in) and the compile caches. OPTIONS (--set KEY=VALUE) go to every condition.
    minutes=${1:?usage: scripts/gpu_run.sh morph-study MINUTES [-- OPTIONS]}; shift
    [ "${1:-}" != -- ] || shift
    work=$stash/paper-morph
    if [ -n "${GPU_RUN_DRY:-}" ]; then
      echo "XLA_PYTHON_CLIENT_MEM_FRACTION=${MORPH_MEM_FRACTION:-0.25} SIZE=full LANES=1 MAX_MINUTES=$minutes" \
        "scripts/morph_study.sh $work $*"; exit 0
    fi
    [ -d "$work" ] || { if [ -d results/paper-morph ]; then cp -a results/paper-morph "$work"; else mkdir -p "$work"; fi; }
    { mps_start || true
      rc=0
      XLA_PYTHON_CLIENT_MEM_FRACTION=${MORPH_MEM_FRACTION:-0.25} SIZE=full LANES=1 MAX_MINUTES=$minutes LOG_DIR=$out \
        MJX_BIPED="$py -m mjx_biped.cli" PYTHON="$py" scripts/morph_study.sh "$work" "$@" || rc=$?
      echo "gpu_run: morph_study: exit $rc (3: stopped by the time limit, the next call resumes it)"
      mps_stop
      tar czf "$out/paper-morph.tgz" -C "$(dirname "$work")" --transform "s,^$(basename "$work"),results/paper-morph," \
        "$(basename "$work")"
      split_back "$out/paper-morph.tgz"
      keep_cache || echo "gpu_run: compile caches not kept (the study's part above is)"
    } 2>&1 | tee "$out/$job.log" ;;
  winners-eval)
    # Issue 44: are the protocol's stored winner distances reproducible where they were made? On this CPU the stored
    # value lies above all of 7 MJX-JAX starts moved by 1e-6 rad for 98 of the 100 finished winners, native MuJoCo
    # inside their spread for 75 (results/fidelity/paper-winners-chaos.md). Here the finished
    # conditions' winners again on the evolution's own MJX-Warp (8 starts each, the first unperturbed), at its TF32
    # controller products (sim.matmul = default) and then at full float32: winners_chaos.py's records per setting,
    # all in ONE file $OUT/winners-eval.tgz (remade after each setting). A side job beside the lanes (their MPS, a
    # tenth of the memory; start it as resume-exp is started) or alone, ~5-8 min.
    conds=${1:-def,sq,sq-r,bt,bt-r}
    [ -d "$stash/mps-pipe" ] && export CUDA_MPS_PIPE_DIRECTORY=$stash/mps-pipe CUDA_MPS_LOG_DIRECTORY=$stash/mps-log
    mkdir -p "$stash/winners-eval"
    for mm in default float32; do
      cmd=(scripts/evidence/winners_chaos.py --exp results/paper --conditions "$conds" --trials 8 --noise 1e-6
           --impl warp --no-native --set "sim.matmul=$mm" --out "$stash/winners-eval/warp-$mm")
      if [ -n "${GPU_RUN_DRY:-}" ]; then echo "python ${cmd[*]}"; continue; fi
      XLA_PYTHON_CLIENT_MEM_FRACTION=${SIDE_MEM_FRACTION:-0.1} "$py" "${cmd[@]}" 2>&1 | tee -a "$stash/winners-eval/$job.log" \
        || echo "gpu_run: FAILED: winners_chaos.py sim.matmul=$mm" | tee -a "$stash/winners-eval/$job.log"
      tar czf "$out/$job.tgz" -C "$stash" winners-eval
    done ;;
  paper-evaluate)
    # Issue 44: each finished condition's winners re-run by `mjx-biped evaluate` (8 starts, joint noise 1e-6 rad, on
    # the evolution's MJX-Warp): a stored distance is the lucky draw the GA kept (winners-eval), the median of these
    # trials the fair comparison with the paper's deterministic ODE, which `analyze` reports beside it once every run
    # of a condition has them. The run_*/fall_rate.json files come back as ONE file $OUT/paper-evaluate.tgz (tar xzf
    # it in the repository root, then mjx-biped analyze results/paper). A side job beside the lanes (their MPS, a
    # tenth of the memory) or alone, ~1 min a condition.
    # Written into the lanes' copy of the protocol where it is there (a take-in replaces results/paper by the lanes'
    # paper.tgz, which then carries them), else into the tree's.
    conds=${1:-def,sq,sq-r,bt,bt-r}
    [ -d "$stash/mps-pipe" ] && export CUDA_MPS_PIPE_DIRECTORY=$stash/mps-pipe CUDA_MPS_LOG_DIRECTORY=$stash/mps-log
    pdir=${PAPER_DIR:-$stash/paper}; [ -d "$pdir" ] || pdir=results/paper
    for c in ${conds//,/ }; do
      XLA_PYTHON_CLIENT_MEM_FRACTION=${SIDE_MEM_FRACTION:-0.1} mb evaluate "$pdir/$c" --trials 8 --noise 1e-6 \
        2>&1 | tee -a "$stash/$job.log" || echo "gpu_run: FAILED: evaluate $pdir/$c" | tee -a "$stash/$job.log"
    done
    [ -n "${GPU_RUN_DRY:-}" ] || paper_files "$pdir" "$conds" "$out/$job.tgz" ;;
  resume-exp)
    # A side job beside the lanes: an experiment kept in the repository (a partial one brought back before)
    # continued for MINUTES in the machine's copy of the tree, in the lanes' CUDA MPS where it runs, with a tenth
    # of the GPU's memory; it and its log come back as ONE file, $OUT/resume-exp.tgz (the tool's 8-file limit).
    exp=${1:?usage: scripts/gpu_run.sh resume-exp EXP_DIR MINUTES}; mins=${2:?usage: scripts/gpu_run.sh resume-exp EXP_DIR MINUTES}
    [ -d "$stash/mps-pipe" ] && export CUDA_MPS_PIPE_DIRECTORY=$stash/mps-pipe CUDA_MPS_LOG_DIRECTORY=$stash/mps-log
    XLA_PYTHON_CLIENT_MEM_FRACTION=${SIDE_MEM_FRACTION:-0.1} mb resume "$exp" --max-minutes "$mins" 2>&1 \
      | tee "$stash/$job.log"
    [ -n "${GPU_RUN_DRY:-}" ] || tar czf "$out/$job.tgz" "$exp" -C "$stash" "$job.log" ;;
  *) echo "gpu_run: unknown job $job" >&2; exit 2 ;;
esac
