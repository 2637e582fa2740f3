#!/usr/bin/env bash
# Pack warp-lang (MJX's Warp implementation, sim.impl = "warp") for a GPU machine with no network,
# whose calls carry at most 64 MiB: the wheel's package (without examples and tests) as one
# tar.xz (~98 MB), cut into three parts under .carry/w1 .. w3 (24 MB, 62 MB, the rest) so that
# each fits in one call beside the MuJoCo wheels (.whl/, 38 MB, which travel with part 1).
#
# On the GPU machine, three calls, each started within the machine's warm window of the last:
#   1 (carry .whl .carry/w1): cp .carry/w1/part /tmp/w1.part; pip install ... --target /tmp/site .whl/*.whl
#   2 (carry .carry/w2):      cp .carry/w2/part /tmp/w2.part
#   3 (carry .carry/w3):      cat /tmp/w1.part /tmp/w2.part .carry/w3/part | xz -dc -T0 | tar x -C /tmp/site
# then, with PYTHONPATH=/tmp/site:$PWD, e.g.
#   python3 -m mjx_biped.cli bench --bodies sq --batches 3000 21000 --no-native --set sim.impl=warp
# Usage (from the project root): scripts/pack_warp.sh
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
grep -qx '/.carry/' .git/info/exclude 2>/dev/null || echo '/.carry/' >> .git/info/exclude
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 -d "$tmp" warp-lang==1.18.0
python3 -m pip install -q --no-deps --no-compile --target "$tmp/site" "$tmp"/warp_lang-*.whl
tar cf - -C "$tmp/site" --exclude='warp/examples' --exclude='warp/tests' --exclude='__pycache__' \
  warp warp_lang-1.18.0.dist-info | xz -9e -T0 > "$tmp/warp.tar.xz"
mkdir -p .carry/w1 .carry/w2 .carry/w3
head -c 24000000 "$tmp/warp.tar.xz" > .carry/w1/part
tail -c +24000001 "$tmp/warp.tar.xz" | head -c 62000000 > .carry/w2/part
tail -c +86000001 "$tmp/warp.tar.xz" > .carry/w3/part
cat .carry/w1/part .carry/w2/part .carry/w3/part | cmp - "$tmp/warp.tar.xz"
ls -l .carry/w*/part
