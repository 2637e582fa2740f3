"""A speed-only MJX-Warp setting against the three-call step with the conditional solver loop on Warp's CPU backend,
beyond tests/test_warp.py's def: the episodes' fitness of 20 strong-reflex walkers (1 s) for def with Coulomb
contacts (no slip force: the merged call without com_pos), bt with body genes (the body map) and sq with the leg
gene's per-world fields (the protocol's sq-r). Prints one line per case.

    python scripts/evidence/warp_step_identity.py [KEY=VALUE]   # default sim.warp_step=merged; e.g. sim.warp_step=split,
                                                               # sim.warp_solver_loop=fixed
"""
from __future__ import annotations

import sys
from pathlib import Path

root = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(root), str(root / "tests")]

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from conftest import TINY, random_genomes  # noqa: E402
from mjx_biped import config  # noqa: E402
from mjx_biped.evolution.evaluator import Evaluator  # noqa: E402
from test_warp import WARP_BODIES  # noqa: E402

CASES = (("coulomb", {}, {"sim.friction_model": "coulomb"}),
         ("bt-morph", WARP_BODIES["bt"][0], WARP_BODIES["bt"][1]),
         ("sq-legs", {}, {"body.morphology": "sq", "body.leg_gene": True}))


def bodies(ev: Evaluator, cfg) -> np.ndarray | None:
    """(2, 10, ...) body genotypes: body genes' values in their ranges with rates, or leg multipliers in [1, 2]."""
    if cfg.morph.genes:
        lay = ev.body_map.layout
        b = np.random.default_rng(3).uniform(0, 1, (2, 10, 2 * lay.n_genes)).astype(np.float32)
        b[..., ::2] = np.random.default_rng(4).uniform(lay.lo, lay.hi, (2, 10, lay.n_genes))
        return b
    if cfg.body.leg_gene:
        return np.stack([np.random.default_rng(5).uniform(1, 2, (2, 10)), np.full((2, 10), 0.01)], -1).astype(np.float32)
    return None


BASELINE = {"sim.warp_step": "separate", "sim.warp_solver_loop": "conditional"}


def main() -> None:
    key, value = config.parse_override(sys.argv[1] if len(sys.argv) > 1 else "sim.warp_step=merged")
    if key not in config.SPEED_ONLY:
        raise SystemExit(f"{key}: not a speed-only setting ({', '.join(config.SPEED_ONLY)})")
    g = random_genomes(np.random.default_rng(9), (2, 10))
    g[..., ::2] *= 30.0
    print(f"{key} = {value} against {BASELINE}", flush=True)
    for name, table, over in CASES:
        fitness = []
        for setting in (BASELINE, {**BASELINE, key: value}):
            cfg = config.resolve(table, {**TINY, "sim.impl": "warp", **setting, **over})
            ev = Evaluator([cfg])
            b = bodies(ev, cfg)
            fitness.append(np.asarray(ev([jnp.asarray(g)], [None if b is None else jnp.asarray(b)])[0].fitness))
        print(f"{name}: bit-identical {np.array_equal(*fitness)}, distinct walkers {len(np.unique(fitness[0]))}", flush=True)


if __name__ == "__main__":
    main()
