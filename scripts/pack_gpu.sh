#!/usr/bin/env bash
# Pack what a bare, offline GPU machine (Python 3.12, jax with CUDA, numpy, scipy; no MuJoCo) needs
# to run mjx_biped, in pieces that fit the device tool's calls (64 MiB each, the repository's tree included):
#
#   .carry/g1/base.tar.xz     MuJoCo 3.17.0 + MJX + their pure-Python needs, pytest (gpu_run.sh gpu-tests), and
#                             warp-lang 1.18.0's Python files and headers (~10 MB): enough for sim.impl = "jax"
#   .carry/gK/warpso.xz.K     warp/bin/warp.so (xz, ~78 MB) in N parts, part 1 beside the base in g1, each carry
#                             at most PART_BYTES (with all N, sim.impl = "warp" works)
#   .carry/g*/warpso.parts    how many parts (N), in every carry: the call that brings the last one reassembles
#   .carry/cache/cache.tgz    not made here: the compile caches a lanes call brought back (scripts/take_in_part.sh)
#
# The device tool refuses a call whose tree (tracked and untracked-not-ignored files) plus carry pass 64 MiB, before
# any machine starts (session 27: 42.6 MB of tree beside a 23 MB carry). So PART_BYTES defaults to what the tree
# leaves: 64 MiB - tree - 6,000,000 (room for a few sessions' take-ins), at most 23,000,000. The tree grows with each
# take-in: run `RESPLIT=1 scripts/pack_gpu.sh` (seconds) before a session's first call, and unpack every part
# (warpso.parts says how many).
# Left out as a GPU run does not load them: MuJoCo's experimental/ (studio, viewers), MJX test data,
# warp's CPU compiler (warp-clang.so: Warp then runs on CUDA devices only), examples and tests.
# scripts/gpu_run.sh unpacks them on the GPU machine (see its header for the call sequence).
# Usage (from the project root, ~8 min on 2 cores): scripts/pack_gpu.sh
#   RESPLIT=1 scripts/pack_gpu.sh   only split the carries' present warp.so parts again at PART_BYTES (seconds)
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
exclude=$(git rev-parse --git-path info/exclude)  # a worktree's .git is a file
mkdir -p "$(dirname "$exclude")"
grep -qx '/.carry/' "$exclude" 2>/dev/null || echo '/.carry/' >> "$exclude"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
c=${GPU_RUN_CARRY:-.carry}  # the carries' folder (as gpu_run.sh reads it)
tree_bytes() {  # what the device tool carries of the tree: tracked and untracked-not-ignored files
  git ls-files -z --cached --others --exclude-standard | xargs -0 -r stat -c %s 2>/dev/null | awk '{s += $1} END {print s + 0}'
}
if [ -n "${PART_BYTES:-}" ]; then part_bytes=$PART_BYTES; else
  tree=$(tree_bytes)
  part_bytes=$((67108864 - tree - 6000000)); [ "$part_bytes" -le 23000000 ] || part_bytes=23000000
  echo "pack_gpu: tree $tree bytes: carries of at most $part_bytes bytes (PART_BYTES)"
fi
split_warp() {  # split_warp XZ: $c/g1..gN/warpso.xz.K at most part_bytes per carry, g1 holding the base too
  local xz=$1 first n k g
  first=$((part_bytes - $(stat -c %s "$c"/g1/base.tar.xz)))
  [ "$first" -gt 0 ] || { echo "pack_gpu: PART_BYTES=$part_bytes leaves no room beside the base in g1" >&2; exit 1; }
  for g in "$c"/g*/cache.tgz; do  # the compile caches' old place ($c/g4) is a part's now
    if [ -f "$g" ]; then mkdir -p "$c"/cache && mv -f "$g" "$c"/cache/cache.tgz; fi
  done
  rm -f "$c"/g*/warpso.xz.* "$c"/g*/warpso.parts
  head -c "$first" "$xz" > "$tmp/p1"
  tail -c +$((first + 1)) "$xz" | split -b "$part_bytes" -d -a 2 - "$tmp/rest."  # rest.00, rest.01, ...
  n=1
  for f in "$tmp"/rest.*; do [ -e "$f" ] || continue; n=$((n + 1)); mv "$f" "$tmp/p$n"; done  # none: one part
  for k in $(seq 1 "$n"); do mkdir -p "$c"/g$k; mv "$tmp/p$k" "$c"/g$k/warpso.xz.$k; done
  for k in $(seq 1 "$n"); do echo "$n" > "$c"/g$k/warpso.parts; done
  for g in "$c"/g*; do  # a carry of an earlier, longer split
    k=${g##*/g}; [ "$k" -le "$n" ] 2>/dev/null || rm -rf "$g"
  done
  for k in $(seq 1 "$n"); do cat "$c"/g$k/warpso.xz.$k; done | cmp - "$xz"
  ls -l $(for k in $(seq 1 "$n"); do echo "$c"/g$k; done)
}
if [ "${RESPLIT:-}" = 1 ]; then
  [ -f "$c"/g1/warpso.parts ] || { echo "pack_gpu: RESPLIT=1: no carries here ($c/g1/warpso.parts)" >&2; exit 1; }
  n=$(tr -dc 0-9 < "$c"/g1/warpso.parts)
  for k in $(seq 1 "$n"); do cat "$c"/g$k/warpso.xz.$k; done > "$tmp/warpso.xz"
  split_warp "$tmp/warpso.xz"
  exit 0
fi
dl=(python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d "$tmp/whl")
"${dl[@]}" mujoco==3.17.0 mujoco-mjx==3.17.0 warp-lang==1.18.0 absl-py etils trimesh glfw pyopengl \
  websockets fsspec importlib_resources zipp typing_extensions pytest pluggy iniconfig packaging
python3 -m pip install -q --no-deps --no-compile --target "$tmp/site" --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --only-binary=:all: "$tmp"/whl/*.whl
(cd "$tmp/site" && rm -rf mujoco/experimental mujoco/mjx/test_data warp/examples warp/tests warp/bin/warp-clang.so \
  && find . -name '*_test.py' -delete && find . -name __pycache__ -prune -exec rm -rf {} +)
mkdir -p "$c"/g1
rm -f "$c"/g1/base.tar.xz
tar cf - -C "$tmp/site" --exclude=warp/bin/warp.so . | xz -9e -T0 > "$c"/g1/base.tar.xz
xz -9e -T0 -c "$tmp/site/warp/bin/warp.so" > "$tmp/warpso.xz"
split_warp "$tmp/warpso.xz"
