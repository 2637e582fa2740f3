#!/usr/bin/env bash
# Pack what a bare, offline GPU machine (Python 3.12, jax with CUDA, numpy, scipy; no MuJoCo) needs
# to run mjx_biped, in pieces that fit the device tool's calls (64 MiB each, the repo included):
#
#   .carry/g1/base.tar.xz     MuJoCo 3.17.0 + MJX + their pure-Python needs, pytest (gpu_run.sh gpu-tests), and
#                             warp-lang 1.18.0's Python files and headers (~20 MB): enough for sim.impl = "jax"
#   .carry/g1/warpso.xz.1     first part of warp/bin/warp.so (xz; base + it 30 MB)
#   .carry/g2/warpso.xz.2     its second part (30 MB)
#   .carry/g3/warpso.xz.3     the rest (~28 MB): with all three parts, sim.impl = "warp" works too
#   .carry/g*/warpso.parts    how many parts (3), in every carry: the call that brings the last one reassembles
#
# Left out as a GPU run does not load them: MuJoCo's experimental/ (studio, viewers), MJX test data,
# warp's CPU compiler (warp-clang.so: Warp then runs on CUDA devices only), examples and tests.
# scripts/gpu_run.sh unpacks them on the GPU machine (see its header for the call sequence).
# Usage (from the project root, ~8 min on 2 cores): scripts/pack_gpu.sh
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
grep -qx '/.carry/' .git/info/exclude 2>/dev/null || echo '/.carry/' >> .git/info/exclude
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
dl=(python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d "$tmp/whl")
"${dl[@]}" mujoco==3.17.0 mujoco-mjx==3.17.0 warp-lang==1.18.0 absl-py etils trimesh glfw pyopengl \
  websockets fsspec importlib_resources zipp typing_extensions pytest pluggy iniconfig packaging
python3 -m pip install -q --no-deps --no-compile --target "$tmp/site" --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --only-binary=:all: "$tmp"/whl/*.whl
(cd "$tmp/site" && rm -rf mujoco/experimental mujoco/mjx/test_data warp/examples warp/tests warp/bin/warp-clang.so \
  && find . -name '*_test.py' -delete && find . -name __pycache__ -prune -exec rm -rf {} +)
mkdir -p .carry/g1 .carry/g2 .carry/g3
rm -f .carry/g1/* .carry/g2/* .carry/g3/*
tar cf - -C "$tmp/site" --exclude=warp/bin/warp.so . | xz -9e -T0 > .carry/g1/base.tar.xz
xz -9e -T0 -c "$tmp/site/warp/bin/warp.so" > "$tmp/warpso.xz"
# Carries of at most 30 MB each (base + part 1, part 2, the rest): any call fits beside a repository of up to
# ~34 MB in the device tool's 64 MiB (the tree was ~18 MB at def 454 with results/paper's five conditions, and
# grows with each finished condition's populations and renders)
first=$((30000000 - $(stat -c %s .carry/g1/base.tar.xz)))
head -c "$first" "$tmp/warpso.xz" > .carry/g1/warpso.xz.1
tail -c +$((first + 1)) "$tmp/warpso.xz" > "$tmp/rest"
split -b 30000000 -d -a 1 "$tmp/rest" "$tmp/part"  # part0, part1 (no pipe: head's early exit would SIGPIPE tail)
[ ! -e "$tmp/part2" ] || { echo "pack_gpu: warp.so's xz no longer fits three carries of 30 MB" >&2; exit 1; }
mv "$tmp/part0" .carry/g2/warpso.xz.2
mv "$tmp/part1" .carry/g3/warpso.xz.3
for g in g1 g2 g3; do echo 3 > .carry/$g/warpso.parts; done
cat .carry/g1/warpso.xz.1 .carry/g2/warpso.xz.2 .carry/g3/warpso.xz.3 | cmp - "$tmp/warpso.xz"
ls -l .carry/g1 .carry/g2 .carry/g3
