"""Fitness distribution of a random generation 0, per condition (closing-note figures of issues 2 and 3).

Usage: python scripts/evidence/gen0_distribution.py def,sq,bt,sq-r,bt-r LIFETIME_S POPULATION
Evaluates one random initial population (ga.init, seed 0) of each condition's config for LIFETIME_S
seconds and prints the fitness quantiles, falls and mean lifetime.
"""

import sys
import time

import jax
import numpy as np

from mjx_biped import runtime

runtime.configure()
from mjx_biped import config, genotype  # noqa: E402
from mjx_biped.evolution import evaluator, ga  # noqa: E402

conds = sys.argv[1].split(",")
life, pop = float(sys.argv[2]), int(sys.argv[3])
for c in conds:
    cfg = config.load(f"configs/{c}.toml", {"runs": 1, "ga.population": pop, "sim.lifetime": life, "preload": ""})
    ev = evaluator.Evaluator([cfg])
    s = ga.init(jax.random.PRNGKey(0), cfg.ga, 1, genotype.layout_of(cfg))
    t = time.time()
    o = jax.block_until_ready(ev([s.genomes], [s.legs]))[0]
    t = time.time() - t
    f = np.asarray(o.fitness)[0]
    print(f"{c:5s} gen0 n={pop} life={life}s: fitness min {f.min():.3f} q25 {np.quantile(f, .25):.3f} "
          f"median {np.median(f):.3f} q75 {np.quantile(f, .75):.3f} max {f.max():.3f}; "
          f"fell {int(np.asarray(o.fell).sum())}/{pop}, mean steps {np.asarray(o.steps).mean():.0f}, "
          f"nonfinite {int(np.asarray(o.nonfinite).sum())}  ({t:.1f}s)", flush=True)
