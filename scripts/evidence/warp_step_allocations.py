"""How many Warp arrays one MuJoCo Warp step allocates, and where (issue 46's graph-ab: a CUDA graph holding memory
nodes may not become a child node of another graph, which is how XLA would record a Warp call under
``sim.warp_graph = "xla"``; in Warp's own capture, the default, the allocations become the captured graph's).

Runs one warm-up step, then counts every new ``wp.array`` of a second ``mujoco_warp.step`` on Warp's CPU device,
by the MuJoCo Warp function that asked for it.

    python scripts/evidence/warp_step_allocations.py [--body sq] [--worlds 4]
"""
from __future__ import annotations

import argparse
import collections
import sys
import traceback
from pathlib import Path

root = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(root), str(root / "tests")]

import warp as wp  # noqa: E402
import warp._src.types as wtypes  # noqa: E402
from mujoco.mjx.third_party import mujoco_warp as mjw  # noqa: E402

from conftest import TINY  # noqa: E402
from mjx_biped import config  # noqa: E402
from mjx_biped.physics import model  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--body", default="sq", choices=("def", "sq", "bt"))
    p.add_argument("--worlds", type=int, default=4)
    a = p.parse_args()
    m, _ = model.build(config.resolve(overrides={**TINY, "body.morphology": a.body}))
    wp.init()
    counts: collections.Counter = collections.Counter()
    new = wtypes.array._init_new

    def counting(self, *args, **kw):
        frames = [f for f in traceback.extract_stack() if "mujoco_warp" in f.filename and "warp_util" not in f.filename]
        counts[f"{frames[-1].filename.rsplit('/', 1)[-1]}:{frames[-1].name}" if frames else "?"] += 1
        return new(self, *args, **kw)

    with wp.ScopedDevice("cpu"):
        mw, dw = mjw.put_model(m), mjw.make_data(m, nworld=a.worlds)
        mjw.step(mw, dw)  # warm: kernels built, first-call caches filled
        wtypes.array._init_new = counting
        try:
            mjw.step(mw, dw)
        finally:
            wtypes.array._init_new = new
    print(f"{a.body}, {a.worlds} worlds: {sum(counts.values())} new Warp arrays in one mujoco_warp.step")
    for where, n in counts.most_common():
        print(f"  {n:3d}  {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
